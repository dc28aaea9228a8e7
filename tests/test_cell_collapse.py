"""A DEM cell that loses its confinement under the continuum's increment (issue 15: the biaxial scene's
band cell g00043 opened in x at step 26 and its servo chattered: two failures, the run stopped).

``[material.REGION.dem] on_collapse = "hold"`` (multiscale.coupling.law): the cell's advance must leave
every wall at least ``collapse_fraction`` x its consolidation pressure; a cell that loses a wall (or
whose servo fails) keeps its committed state, its points keep their previous friction and dilatancy, and
the event is recorded; any other failure stops the run as before. Checked on a real 150-grain cell
driven by a large lateral extension (10 % in x with 0.2 % of axial compression: the walls are left at
0.556 / 0.863 / 0.829 Pa of the 100 kPa of consolidation, measured; on today's code the probe's x servo
then chatters, index 23.1, and the run stops after two attempts), through the fem kind's region
law: parameters kept bit for bit, the committed restart byte for byte, the records, the next update
committing normally, and a resume from the snapshot after the event repeating that next update bit for
bit (LIGGGHTS is deterministic for a given restart and deck).
"""
import hashlib
import json
import pickle
import shutil
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT, mpirun_cmd, mpirun_env

from multiscale.coupling.farm import CellFailure, CellFarm, Job
from multiscale.coupling.law import CellLawConfig, DEMCellLaw
from multiscale.errors import CellCollapseError, DEMError, ParameterError, ScenarioError, ServoError
from multiscale.scenario import Table

pytestmark = pytest.mark.dem

E, NU = 5.6e6, 0.11
OPEN = np.array([[0.10, -0.002, 0.0, 0.0, 0.0, 0.0]])     # opens the cell in x (module docstring)
NEXT = np.array([[0.0, -1e-3, 0.0, 0.0, 0.0, 0.0]])       # an ordinary compression increment after it


@pytest.fixture(scope="module")
def cell150(tmp_path_factory):
    if shutil.which("liggghts") is None:
        pytest.skip("liggghts binary not installed")
    from multiscale.dem.cell import DEMCell
    from multiscale.dem.params import DEMParams
    return DEMCell.prepare(tmp_path_factory.mktemp("collapse") / "cell", DEMParams(n_particles=150, relax_chunks=4),
                           seed=3)


def material(cell_dir, **dem):
    data = {"model": "drucker_prager", "E": E, "nu": NU, "allow_dilatancy_above_friction": True,
            "dem": {"mapping": "gauss", "prepared": str(cell_dir), "seed": 1, "initial_probe": [0.0, -1e-3, 0.0],
                    "stress_axes": ["x"], **dem}}
    return Table(data, "material.sand", "test.toml")


def region_law(cell_dir, out, resuming=False, **dem):
    from mpi4py import MPI
    from multiscale.constitutive.drucker_prager import DruckerPrager
    from multiscale.coupling.region_law import DEMRegionLaw
    model = DruckerPrager(E, NU, allow_dilatancy_above_friction=True)
    law = DEMRegionLaw.from_material(material(cell_dir, **dem), "sand", "drucker_prager", model, out)
    law.bind(1, out, MPI.COMM_WORLD)
    law.resuming = resuming
    return law


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def step(law, strain, fr, di, gamma=1e-3):
    stress = np.array([[-1e5, -1.2e5, -1e5, 0.0, 0.0, 0.0]])
    return law.update(strain, stress, np.array([gamma]), fr, di)


def test_a_cell_that_opens_is_held_keeps_everything_and_resumes(cell150, tmp_path, capsys):
    out = tmp_path / "run"
    law = region_law(cell150.workdir, out, on_collapse="hold")
    fr0, di0 = law.initial(1)
    cell = law.inner.cells[0]
    s0, restart0 = cell.meta["state"], digest(cell.restart_path)

    # update 1: the 10 % lateral extension opens the cell
    f1, d1 = step(law, OPEN, fr0, di0)
    assert np.array_equal(f1, fr0) and np.array_equal(d1, di0)       # the previous parameters, exactly
    assert cell.meta["state"] == s0 and digest(cell.restart_path) == restart0   # nothing committed
    assert type(cell).load(cell.workdir).meta["state"] == s0
    (h,) = law.log.held
    assert (h["kind"], h["axis"], h["op"], h["streak"]) == ("open_wall", "x", "advance_probe", 1)
    assert h["limit"] == 0.01 * 1e5 and 0.0 <= h["wall_stress"] < h["limit"]   # measured 0.556 Pa
    assert law.log.n_probed == 0 and law.log.n_advanced == 0
    text = capsys.readouterr().out
    assert "update 1: cells 1 (+0 new), ran 0 (0 probed)" in text and ", 1 held" in text
    assert "cell 0 (g00000) held (open_wall, 1 of at most 3 in a row): the cell lost its confinement on axis x" in text
    root = out / "cells" / "sand"
    from multiscale.output import read_csv
    assert list(read_csv(root / "cells.csv")["cells_held"]) == [1.0]
    held_rows = (root / "held.csv").read_text().splitlines()
    assert held_rows[0].startswith("# DEM cells of region sand held") and len(held_rows) == 3
    assert held_rows[2].startswith("1,0,0,g00000,advance_probe,open_wall,x,")
    assert held_rows[1].endswith(",streak,deps_1,deps_2,deps_3")    # the dropped increment, recorded
    assert [float(v) for v in held_rows[2].split(",")[-3:]] == [float(v) for v in law.inner.log.held[0]["increment"]]
    summ = law.collapse_summary()
    assert summ["holds"] == 1 and summ["updates_with_holds"] == [1] and summ["holds_per_cell"] == {"rank0/g00000": 1}
    snap = tmp_path / "snap"
    law.save(snap)

    # update 2: an ordinary increment commits and gives new parameters; the hold streak ends
    f2, d2 = step(law, OPEN + NEXT, f1, d1, gamma=2e-3)
    assert cell.meta["state"] == s0 + 1 and law.log.held == [] and law.log.n_probed == 1
    assert not np.array_equal(f2, f1)
    assert law.inner.held_streak.tolist() == [0] and law.inner.held_total.tolist() == [1]
    # the cell was given only the second increment (the first one was dropped with the hold)
    st = cell.state
    rec0 = type(cell).load(cell150.workdir).state
    L, L0 = np.subtract(st["hi"], st["lo"]), np.subtract(rec0["hi"], rec0["lo"])
    # x and z did not move: their lengths are the consolidated cell's to the last bit (measured). y is not
    # exact: the walls move at +-rate L / 2 with the current length L over n_move steps, and that time
    # integration gives the log strain -1e-3 (1 + 1e-3 / (4 n_move)) (measured 6.5104387e-7 relative
    # at n_move = 384 against 1e-3 / 1536 = 6.5104167e-7; the rest, 2e-12, is of the order of the next
    # term (1e-3 / n_move)^2 = 7e-12): rel 1e-9 leaves it 100 x room and still sees a dropped increment
    # carried over (-3e-3) or a wrong step count
    assert L[0] == L0[0] and L[2] == L0[2]
    n = st["record"]["n_move"]
    assert np.log(L / L0)[1] == pytest.approx(-1e-3 * (1 + 1e-3 / (4 * n)), rel=1e-9)
    state2 = json.loads((cell.workdir / "states" / f"{s0 + 1:04d}.json").read_text())

    # resume from the snapshot taken after the hold: update 2 again, bit for bit
    law2 = region_law(cell150.workdir, out, resuming=True, on_collapse="hold")
    law2.initial(1)
    law2.load(snap)
    assert law2.inner.held_total.tolist() == [1] and law2.inner.held_streak.tolist() == [1]
    assert len((root / "held.csv").read_text().splitlines()) == 3
    g2, e2 = step(law2, OPEN + NEXT, f1, d1, gamma=2e-3)
    assert np.array_equal(g2, f2) and np.array_equal(e2, d2)
    c2 = law2.inner.cells[0]
    assert c2.meta["state"] == s0 + 1
    again = json.loads((c2.workdir / "states" / f"{s0 + 1:04d}.json").read_text())
    assert again["stress"] == state2["stress"] and again["wall_stress"] == state2["wall_stress"]
    assert list(read_csv(root / "cells.csv")["cells_held"]) == [1.0, 0.0]


OPENING_BOX = """kind = "fem"
[mesh]
type = "box"
lower = [0.0, 0.0, 0.0]
upper = [1.0, 1.0, 1.0]
cells = [1, 1, 1]
cell = "hexahedron"
[material]
model = "drucker_prager"
E = 5.6e6
nu = 0.11
allow_dilatancy_above_friction = true
[material.dem]
mapping = "region"
prepared = "{prepared}"
initial_probe = [0.0, 0.0, -1e-3]
stress_axes = ["x"]
on_collapse = "hold"
max_holds = 1
[initial_stress]
type = "isotropic"
pressure = 100e3
[[dirichlet]]
boundary = "xmin"
component = "x"
[[dirichlet]]
boundary = "xmax"
component = "x"
value = 0.2
[[dirichlet]]
boundary = "ymin"
component = "y"
[[dirichlet]]
boundary = "ymax"
component = "y"
[[dirichlet]]
boundary = "zmin"
component = "z"
[[dirichlet]]
boundary = "zmax"
component = "z"
value = -0.004
[stepping]
steps = 2
[output]
xdmf = false
"""


def test_a_run_stopped_by_its_cells_still_writes_its_summary(cell150, tmp_path):
    """A fem run that ends in a DEMError (here the max_holds stop: one element, every dof prescribed, 10 %
    lateral extension a step opens the cell twice, max_holds = 1) still writes history.csv and summary.json
    of its committed steps, saying that it stopped, why, and what was held before (review s5: summary.json,
    its dem_collapse included, was not written at all)."""
    from conftest import run_cli
    from multiscale.output import read_csv
    toml = tmp_path / "open.toml"
    toml.write_text(OPENING_BOX.format(prepared=cell150.workdir))
    out = tmp_path / "out"
    p = run_cli("run", toml, "--out", out, check=False)
    assert p.returncode == 2 and "was held in 2 consecutive updates" in p.stderr, p.stdout + p.stderr
    assert "committed load step(s) are written to" in p.stderr and "Traceback" not in p.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] is False and s["stopped_by"] == "dem"
    assert s["stopped"].startswith("cell 0 (") and "max_holds = 1" in s["stopped"]
    assert "Last failure (open_wall)" in s["stopped_message"] and "lost its confinement" in s["stopped_message"]
    assert (s["steps"], s["final_t"]) == (1, 0.5)          # the committed step, not the one that failed
    c = s["dem_collapse"]["all"]
    assert (c["holds"], c["updates_with_holds"], c["holds_per_cell"]) == (2, [1, 2], {"rank0/g00000": 2})
    assert list(read_csv(out / "history.csv")["step"]) == [0.0, 1.0]


def test_a_held_cell_runs_no_unloading_probes(cell150, tmp_path):
    """moduli = "unloading" measures the compliance of each probed cell with three unloading probes of its
    new committed state. A held cell's would be discarded (nothing committed, no parameters measured), so
    none is run (review s5: it ran all three). Counted as the run folders the cell makes per update (one
    per LIGGGHTS run): the held update 1 (was 4), the committed update 2 (advance+probe and 3 probes)."""
    law = region_law(cell150.workdir, tmp_path / "run", on_collapse="hold", moduli="unloading")
    fr0, di0 = law.initial(1)
    runs = law.inner.cells[0].workdir / "runs"
    n0 = len(list(runs.iterdir()))
    f1, d1 = step(law, OPEN, fr0, di0)
    assert len(law.log.held) == 1 and np.array_equal(f1, fr0) and np.array_equal(d1, di0)
    n1 = len(list(runs.iterdir()))
    assert n1 - n0 == 1, sorted(p.name for p in runs.iterdir())
    f2, d2 = step(law, OPEN + NEXT, f1, d1, gamma=2e-3)
    assert law.log.held == [] and law.log.n_probed == 1
    assert sorted(p.name[5:] for p in runs.iterdir())[-4:] == ["advance_probe", "probe", "probe", "probe"]
    assert len(list(runs.iterdir())) - n1 == 4
    (rec,) = law.inner.records[-1]
    assert rec["measured"] in (True, False) and np.isfinite(rec["plastic_fraction"])   # the compliance was used


def test_unknown_failures_still_stop_a_hold_run(cell150, tmp_path):
    """A LIGGGHTS error (here: an unreadable restart) is not a collapse: retried once, then the run stops."""
    c = cell150.clone(tmp_path / "broken")
    c.restart_path.write_bytes(b"not a restart")
    job = Job(str(c.workdir), "advance_probe", (np.array([0.0, -1e-3, 0.0]),) * 2 + ((True, False, False),),
              hold=True, min_wall_stress=1e3)
    with pytest.raises(DEMError, match="failed 2 times; the run stops at its last committed step"):
        CellFarm(None, 1, 1).run([job])


def test_failures_are_classified_and_pickle():
    e = CellCollapseError("lost x", kind="open_wall", axis="x", wall_stress=0.015, limit=1e3)
    e2 = pickle.loads(pickle.dumps(e))
    assert isinstance(e2, DEMError) and (e2.kind, e2.axis, e2.wall_stress, e2.limit) == ("open_wall", "x", 0.015, 1e3)
    f = CellFailure.of(e2)
    assert (f.kind, f.axis, f.wall_stress, f.limit, f.summary) == ("open_wall", "x", 0.015, 1e3, "lost x")
    s = CellFailure.of(ServoError("chatter\ndeck: d", kind="chatter", axis="x", target=0.015, chatter_index=272.0))
    assert (s.kind, s.axis, s.limit, s.summary) == ("servo_chatter", "x", 0.015, "chatter") and np.isnan(s.wall_stress)
    assert CellFailure.of(ServoError("x", kind="not_converged", axis="y", wall_stress=1.0, target=2.0)).kind \
        == "servo_not_converged"
    assert pickle.loads(pickle.dumps(f)) == f


class _Cell:
    def __init__(self, i):
        self.workdir = f"/nowhere/g{i:05d}"


def test_consecutive_holds_are_bounded():
    """max_holds consecutive holds are allowed, one more stops the run; a committed update resets the count."""
    law = DEMCellLaw.__new__(DEMCellLaw)
    law.cfg = CellLawConfig(model="drucker_prager", on_collapse="hold", max_holds=2)
    law.cells, law.groups = [_Cell(0), _Cell(1)], [np.array([0]), np.array([1, 2])]
    law.held_streak, law.held_total = np.zeros(0, int), np.zeros(0, int)   # as after loading an old snapshot
    jobs = [Job("a", "advance_probe", (np.array([0.1, 0.0, 0.0]),)), Job("b", "advance", (np.zeros(3),))]
    fail = {1: CellFailure("open_wall", "x", 0.01, 1e3, "lost x\nrun: r")}
    fr, di = np.array([0.5, 0.6, 0.7]), np.array([0.1, 0.2, 0.4])
    r = law._hold(fail, jobs, fr, di)
    assert r[0]["friction"] == pytest.approx(0.65, rel=1e-15) and r[0]["dilatancy"] == pytest.approx(0.3, rel=1e-15)
    assert (r[0]["cell"], r[0]["streak"], r[0]["op"], r[0]["message"]) == (1, 1, "advance", "lost x")
    law._hold(fail, jobs, fr, di)
    with pytest.raises(DEMError, match=r"held in 3 consecutive updates \(on_collapse = \"hold\", max_holds = 2\)"):
        law._hold(fail, jobs, fr, di)
    law.held_streak[:] = 0
    law._hold(fail, jobs, fr, di)
    assert law._hold({}, jobs, fr, di) == [] and law.held_streak.tolist() == [0, 0]
    assert law.held_total.tolist() == [0, 4]


def test_a_max_holds_stop_is_raised_on_every_rank(tmp_path):
    """Under the region law the stop is kept (``defer_stop``), not raised inside one rank's update, and
    reaches every rank through the region's collective log (review s5: a one-rank raise left the other
    ranks waiting in the log's allreduce until MPI aborted the job). Under ``mpirun -n 2`` a stop on rank 1
    only is the message of both ranks; none on either gives ''."""
    law = DEMCellLaw.__new__(DEMCellLaw)
    law.cfg = CellLawConfig(model="drucker_prager", on_collapse="hold", max_holds=1)
    law.cells, law.groups = [_Cell(0)], [np.array([0])]
    law.held_streak, law.held_total = np.zeros(1, int), np.zeros(1, int)
    law.defer_stop = True
    jobs = [Job("a", "advance_probe", (np.array([0.1, 0.0, 0.0]),))]
    fail = {0: CellFailure("open_wall", "x", 0.01, 1e3, "lost x\nrun: r")}
    fr, di = np.array([0.5]), np.array([0.1])
    law._hold(fail, jobs, fr, di)
    assert law.pending_stop is None
    law._hold(fail, jobs, fr, di)                    # the second hold in a row: kept, not raised
    assert "held in 2 consecutive updates" in str(law.pending_stop)
    script = tmp_path / "stop.py"
    script.write_text(
        "from mpi4py import MPI\n"
        "from multiscale.coupling.region_law import DEMRegionLaw\n"
        "from multiscale.errors import DEMError\n"
        "c = MPI.COMM_WORLD\n"
        "class Inner:\n"
        "    pending_stop = DEMError('cell 3 held in 2 consecutive updates') if c.rank == 1 else None\n"
        "r = DEMRegionLaw.__new__(DEMRegionLaw)\n"
        "r.comm, r.inner = c, Inner()\n"
        "first = r._collective_stop()\n"
        "second = r._collective_stop()\n"
        "print(f'rank {c.rank}: {first!r} then {second!r}', flush=True)\n")
    p = subprocess.run(mpirun_cmd(2) + [sys.executable, str(script)], cwd=ROOT, env=mpirun_env(),
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    for rank in (0, 1):
        assert f"rank {rank}: 'cell 3 held in 2 consecutive updates' then ''" in p.stdout, p.stdout


def test_held_cells_are_gathered_on_rank_0_only(tmp_path):
    """The held cells' records go to rank 0, which alone reports them; the other ranks get None (review s5:
    they were all-gathered to every rank). Under ``mpirun -n 2``, one held cell on each rank."""
    script = tmp_path / "gather.py"
    script.write_text(
        "from types import SimpleNamespace\n"
        "from mpi4py import MPI\n"
        "from multiscale.coupling.region_law import DEMRegionLaw\n"
        "c = MPI.COMM_WORLD\n"
        "r = DEMRegionLaw.__new__(DEMRegionLaw)\n"
        "r.comm, r.inner = c, SimpleNamespace(log=SimpleNamespace(held=[{'cell': 10 + c.rank}]))\n"
        "print(f'rank {c.rank}: {r._held_to_rank0()!r}', flush=True)\n")
    p = subprocess.run(mpirun_cmd(2) + [sys.executable, str(script)], cwd=ROOT, env=mpirun_env(),
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "rank 0: [{'cell': 10, 'rank': 0}, {'cell': 11, 'rank': 1}]" in p.stdout, p.stdout
    assert "rank 1: None" in p.stdout, p.stdout


def test_collapse_keys_are_checked_before_any_work(tmp_path):
    from multiscale.coupling.config import read_coupling
    cell = tmp_path / "c"

    def read(**dem):
        t = material(cell, **dem).table("dem")
        del t.data["prepared"]
        return read_coupling(t, "fem", tmp_path, regions=("sand",))

    assert read().on_collapse == "stop"
    c = read(on_collapse="hold")
    assert (c.on_collapse, c.collapse_fraction, c.max_holds) == ("hold", 0.01, 3)
    assert read(on_collapse="hold", collapse_fraction=0.05, max_holds=1).cell_law_options()["collapse_fraction"] == 0.05
    for dem, msg in [({"on_collapse": "skip"}, "on_collapse"),
                     ({"collapse_fraction": 0.05}, 'collapse_fraction: only used with on_collapse = "hold"'),
                     ({"max_holds": 2}, 'max_holds: only used with on_collapse = "hold"'),
                     ({"on_collapse": "hold", "collapse_fraction": 0.0}, "collapse_fraction"),
                     ({"on_collapse": "hold", "collapse_fraction": 0.9}, "collapse_fraction"),
                     ({"on_collapse": "hold", "max_holds": 0}, "max_holds"),
                     ({"on_collapse": "hold", "cell_engine": "yade"}, "LIGGGHTS cells")]:
        with pytest.raises(ScenarioError, match=msg):
            read(**dem)
    with pytest.raises(ParameterError, match="on_collapse"):
        CellLawConfig(model="drucker_prager", on_collapse="skip")
    # the other kinds have no such key: the shear band's reader refuses it by name, saying where it belongs
    t = Table({"on_collapse": "hold"}, "dem", "test.toml")
    with pytest.raises(ScenarioError, match=r"on_collapse: not a key of kind 'shear_band'.*\[material.REGION.dem\]"):
        read_coupling(t, "shear_band", tmp_path)
