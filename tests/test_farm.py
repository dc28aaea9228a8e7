"""The cell farm (multiscale.coupling.farm, issue 14 item 3).

Scheduling: the LPT assignment against exact expected assignments on crafted costs, against brute
force (the optimum over every assignment) on small random cases, where Graham's bound
makespan <= (4/3 - 1/(3m)) x optimum must hold, and reaches it on Graham's tight example.
Farm: within one process the jobs start longest first; under ``mpirun -n 2`` the cells of a DEM region
whose only element (and so all its Gauss points and cells) is on one rank run on both ranks, and the
history and every cell's committed states equal the serial run's bit for bit.
"""
import itertools
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from multiscale.coupling.farm import CellFarm, Job, fill_estimates, imbalance, lpt, schedule, slot_loads
from multiscale.errors import DEMError, ParameterError
from multiscale.output import read_csv

from conftest import ROOT, mpirun_cmd, mpirun_env, run_cli, triaxial_box_loading


def brute_force_makespan(costs, m):
    best = np.inf
    for a in itertools.product(range(m), repeat=len(costs)):
        best = min(best, slot_loads(costs, a, m).max())
    return best


def test_lpt_crafted_assignments():
    # Graham's tight example for m = 3: 5 5 4 4 3 3 3. LPT: 5->0, 5->1, 4->2, 4->2, 3->0, 3->1, 3->0
    s = schedule([5, 5, 4, 4, 3, 3, 3], 3)
    assert list(s["slots"]) == [0, 1, 2, 2, 0, 1, 0]
    assert s["makespan"] == 11.0
    assert brute_force_makespan([5, 5, 4, 4, 3, 3, 3], 3) == 9.0      # (5+4, 5+4, 3+3+3)
    assert s["makespan"] / 9.0 == pytest.approx(4 / 3 - 1 / 9, rel=1e-15)   # the bound is reached
    # equal costs alternate (ties: lower job first, lower slot first): 8 cells on 2 slots, balanced
    s = schedule(np.ones(8), 2)
    assert list(s["slots"]) == [0, 1] * 4 and s["imbalance"] == 1.0
    # job order does not matter, only costs: the longest goes first wherever it is
    assert list(lpt([1.0, 7.0, 2.0, 3.0], 2)) == [1, 0, 1, 1]
    # one job on 2 slots: imbalance 2 (a slot idle); nothing to run: 1
    assert schedule([3.0], 2)["imbalance"] == 2.0
    assert imbalance(np.zeros(4)) == 1.0 and list(lpt([], 3)) == []
    # a heavy cell among light ones gets a slot of its own
    assert list(lpt([1, 1, 1, 1, 6, 1, 1], 2)) == [1, 1, 1, 1, 0, 1, 1]


def test_lpt_within_grahams_bound_of_brute_force(rng):
    worst = 0.0
    for m in (2, 3):
        for n in range(1, 8):
            for _ in range(12):
                c = rng.lognormal(0.0, 0.7, n)
                opt = brute_force_makespan(c, m)
                got = schedule(c, m)["makespan"]
                assert opt <= got * (1 + 1e-12)
                assert got <= (4 / 3 - 1 / (3 * m)) * opt * (1 + 1e-12), (c, m)
                worst = max(worst, got / opt)
    assert worst > 1.0    # LPT is not always optimal on these: the comparison is not trivial


def test_schedule_inputs_and_estimates():
    with pytest.raises(ParameterError, match="at least one slot"):
        lpt([1.0], 0)
    with pytest.raises(ParameterError, match="finite and non-negative"):
        lpt([1.0, np.nan], 2)
    # unknown costs: grains x the median seconds per grain of the known ones; none known: grain count
    assert list(fill_estimates([np.nan, np.nan], [200, 400])) == [200.0, 400.0]
    assert list(fill_estimates([2.0, np.nan, 4.0], [200, 300, 200])) == [2.0, 4.5, 4.0]


class Recorder:
    """A stand-in for a cell that records the order its runs start in (the farm's ordering only; the
    real cells run in the MPI test below)."""

    def __init__(self, name, log):
        self.name, self.log = name, log

    def advance(self, deps):
        self.log.append(self.name)
        return {"deps": deps}


def test_one_rank_runs_longest_first_and_records_costs():
    log = []
    cells = [Recorder(i, log) for i in range(4)]
    farm = CellFarm(None, workers=1)
    jobs = [Job(f"/nonexistent/{i}", "advance", (np.full(3, i),), estimate=e) for i, e in
            enumerate([1.0, 3.0, 2.0, 3.0])]
    out = farm.run(jobs, cells)
    assert log == [1, 3, 2, 0]                       # longest first, ties by job order
    assert [o["deps"][0] for o in out] == [0, 1, 2, 3]   # results in the owner's order
    st = farm.last
    assert st.n_slots == 1 and st.imbalance == 1.0 and st.ranks_used() == [0]
    assert [j["estimate_s"] for j in st.jobs] == [1.0, 3.0, 2.0, 3.0]
    assert all(j["cost_s"] >= 0 for j in st.jobs) and st.makespan_s == pytest.approx(st.total_s)


class Flaky(Recorder):
    """A stand-in whose first run fails as a LIGGGHTS run would (DEMError)."""

    def advance(self, deps):
        if self.name not in self.log:
            self.log.append(self.name)
            raise DEMError("LIGGGHTS failed: lost particles")
        return super().advance(deps)


def test_a_failed_run_is_retried_once_and_a_missing_folder_is_named(tmp_path):
    log = []
    farm = CellFarm(None, workers=2)
    jobs = [Job(f"/nonexistent/{i}", "advance", (np.zeros(3),), estimate=1.0) for i in range(2)]
    out = farm.run(jobs, [Flaky("a", log), Recorder("b", log)])
    assert sorted(log) == ["a", "a", "b"] and len(out) == 2          # a failed, was retried, succeeded
    # a job of a cell this process does not hold is opened from its folder: a folder that is not there
    # (a rank without the shared filesystem) stops the run with a message naming it, after the others ran
    farm = CellFarm(None, workers=1)
    with pytest.raises(DEMError, match=r"(?s)cell 7 \(.*nowhere\) cannot be opened on rank 0 .*no cell\.json.*"
                                       r"filesystem that all ranks see"):
        farm.run([Job(str(tmp_path / "nowhere"), "advance", (np.zeros(3),), label="7")])
    assert farm.last.jobs[0]["rank"] == 0


# -- the farm across ranks on real cells ---------------------------------------------------------------
# one hexahedron (every Gauss point, so every cell, on the rank that owns it), mapping "gauss": 8 cells of
# 150 grains; triaxial compression with the lateral faces at 100 kPa, two steps
ONE_ELEMENT = """
kind = "fem"
[mesh]
type = "box"
upper = [1.0, 1.0, 1.0]
cells = [1, 1, 1]
[material]
model = "drucker_prager"
E = 40e6
nu = 0.2
allow_dilatancy_above_friction = true
[material.dem]
mapping = "gauss"
prepared = "{prepared}"
initial_probe = [0.0, 0.0, -2e-3]
workers = 1
""" + triaxial_box_loading(-0.004, 2, xdmf=False)


@pytest.fixture(scope="module")
def small_cell(tmp_path_factory):
    if shutil.which("liggghts") is None:
        pytest.skip("liggghts binary not installed")
    from multiscale.dem.cell import DEMCell
    from multiscale.dem.params import DEMParams
    return DEMCell.prepare(tmp_path_factory.mktemp("farm") / "cell", DEMParams(n_particles=150), seed=2)


def _states(root):
    """{cell folder: every committed state file} under a run's cells/all/rank*/: the restarts' bytes, and
    the state records (JSON) without their run folder's path (which names the run's --out and owner)."""
    out = {}
    for d in sorted(root.glob("rank*/g*")):
        out[d.name] = {}
        for p in sorted((d / "states").iterdir()):
            if p.suffix == ".json":
                rec = json.loads(p.read_text())
                rec["record"].pop("rundir", None)   # (the prepared state has none)
                out[d.name][p.name] = rec
            else:
                out[d.name][p.name] = p.read_bytes()
    return out


@pytest.mark.dem
def test_cells_of_one_rank_run_on_both_ranks_with_the_serial_history(small_cell, tmp_path):
    sc = tmp_path / "one_element.toml"
    sc.write_text(ONE_ELEMENT.format(prepared=small_cell.workdir))
    run_cli("run", sc, "--out", tmp_path / "serial")
    p = subprocess.run(mpirun_cmd(2) + [sys.executable, "-m", "multiscale", "run", str(sc), "--out",
                                         str(tmp_path / "mpi")],
                       cwd=ROOT, env=mpirun_env(), capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    root_s, root_m = tmp_path / "serial" / "cells" / "all", tmp_path / "mpi" / "cells" / "all"
    # every cell is owned by one rank (the one element's), and 8 of them exist as serially
    owners = sorted(d.name for d in root_m.glob("rank*"))
    assert len(owners) == 1
    assert len(list(root_m.glob("rank*/g*"))) == len(list(root_s.glob("rank*/g*"))) == 8
    # ... but both ranks ran cells in every update
    costs = read_csv(root_m / "costs.csv")
    for k in (1, 2):
        assert set(costs["rank"][costs["update"] == k]) == {0, 1}, costs
    assert set(costs["owner"]) == {int(owners[0][4:])}
    cells_m, cells_s = read_csv(root_m / "cells.csv"), read_csv(root_s / "cells.csv")
    assert list(cells_m["dem_slots"]) == [2, 2] and list(cells_m["dem_ranks_used"]) == [2, 2]
    assert list(cells_s["dem_slots"]) == [1, 1] and list(cells_s["dem_imbalance"]) == [1.0, 1.0]
    assert np.all(cells_m["dem_imbalance"] >= 1.0)
    # the same decks ran from the same restarts: every committed state is byte for byte the serial one
    a, b = _states(root_s), _states(root_m)
    assert list(a) == list(b) and all(len(v) == 6 for v in a.values())   # (restart, json) x (start + 2 steps)
    assert a == b
    # and so the history is the serial one bit for bit (the one element's FE solve is the same on its rank)
    h_s, h_m = read_csv(tmp_path / "serial" / "history.csv"), read_csv(tmp_path / "mpi" / "history.csv")
    for k in h_s:
        if k.endswith("_s") or "wall" in k or "time" in k:
            continue
        assert np.array_equal(h_s[k], h_m[k], equal_nan=True), k
    assert h_s["stress_ratio"][-1] > 0.05     # the cells' friction drove the response


def test_costs_csv_is_appended_and_cut_back_to_a_resumed_checkpoint(tmp_path):
    from pathlib import Path
    from multiscale.constitutive.drucker_prager import DruckerPrager
    from multiscale.coupling.farm import FarmStats, cost_rows
    from multiscale.coupling.config import read_coupling
    from multiscale.coupling.region_law import DEMRegionLaw
    from multiscale.scenario import Table
    law = DEMRegionLaw("band", "drucker_prager", DruckerPrager(5.6e6, 0.11),
                       read_coupling(Table({}, "material.band.dem"), "fem", Path(".")))
    f = tmp_path / "costs.csv"
    for k in (1, 2, 3):
        st = FarmStats(n_slots=2, jobs=[{"owner": 0, "index": i, "rank": i % 2, "slot": i % 2,
                                         "estimate_s": 1.0, "cost_s": 0.1 * k + i} for i in range(2)])
        law._append_costs(f, cost_rows(st, k))
    c = read_csv(f)
    assert list(c["update"]) == [1, 1, 2, 2, 3, 3] and list(c["rank"]) == [0, 1] * 3
    assert c["cost_s"][3] == 0.2 + 1            # repr of the float: read back exactly
    assert f.read_text().startswith("# DEM cell runs of region band")
    DEMRegionLaw._truncate_costs(f, 2)          # --resume from the checkpoint of update 2
    assert list(read_csv(f)["update"]) == [1, 1, 2, 2]
    law._append_costs(f, cost_rows(st, 3))
    assert list(read_csv(f)["update"]) == [1, 1, 2, 2, 3, 3]
