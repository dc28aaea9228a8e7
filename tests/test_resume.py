"""A resume always finishes the job (issue 13, section 2).

* ``run_steps`` with ``--resume`` of a phase that committed nothing starts it (no dead end), and the
  phase's cost clock adds up over segments;
* a LIGGGHTS child dies with a SIGKILLed Python parent (parent-death signal);
* Ctrl-C (a real SIGINT to ``multiscale run``) prints one line, exits 130 and leaves no LIGGGHTS child;
  the interrupted section 5.2 run, resumed, equals the uninterrupted one and its costs add up;
* FE runs with DEM regions resume: stopped after a checkpoint (in process) and SIGKILLed (subprocess),
  the resumed history equals the uninterrupted one.

"Equal" is exact: DEM runs are deterministic for a given restart file and deck (same binary, one
process each), and a resume reruns the same decks from the same restart files (the snapshot of the
cells' committed states). Histories are compared column by column with ``np.array_equal`` (NaN = NaN
in the initial row); timing columns are left out.
"""
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from multiscale.output import read_csv

from conftest import ROOT

LIGGGHTS = shutil.which("liggghts")
needs_liggghts = pytest.mark.skipif(LIGGGHTS is None, reason="liggghts binary not installed")


def dem_children(pid: int) -> list[int]:
    """Live children of ``pid`` that run LIGGGHTS: ``liggghts`` processes (process engine) and library
    workers (``multiscale/dem/worker.py``, library engine)."""
    out = []
    for c, n in children(pid):
        try:
            cmd = Path(f"/proc/{c}/cmdline").read_bytes()
        except OSError:
            continue
        if n == "liggghts" or b"dem/worker.py" in cmd:
            out.append(c)
    return out


def children(pid: int) -> list[tuple[int, str]]:
    """Live (not zombie) child processes of ``pid``: (pid, command name)."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            st = Path(f"/proc/{d}/stat").read_text()
        except OSError:
            continue
        name, rest = st[st.index("(") + 1:st.rindex(")")], st[st.rindex(")") + 2:].split()
        if int(rest[1]) == pid and rest[0] != "Z":
            out.append((int(d), name))
    return out


def alive(pid: int) -> bool:
    """The process exists and is not a zombie (an orphan's zombie may wait for a reaper in a container)."""
    try:
        st = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return st[st.rindex(")") + 2:].split()[0] != "Z"


def wait_for(cond, timeout, what):
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.01)
    return time.monotonic() - t0


def same_history(a: dict, b: dict, skip=("wall", "dem_advance", "makespan", "imbalance")):   # timings
    assert list(a) == list(b)
    for k in a:
        if any(s in k for s in skip):
            continue
        assert np.array_equal(a[k], b[k], equal_nan=True), k


# -- run_steps: a phase that committed nothing starts on resume; costs add up -------------------------
def _mp_run(out, resume=False, stop_after=None):
    from multiscale.clock import Clock
    from multiscale.constitutive import invariants as inv
    from multiscale.constitutive.drucker_prager import DruckerPrager
    from multiscale.coupling.run import run_steps
    from multiscale.material_point import MaterialPoint
    from multiscale.parameters import Constant
    mp = MaterialPoint(DruckerPrager(40e6, 0.2), "triaxial_compression", 1e5, -0.02, 8)

    def row(k, st, fr, di):
        return {"step": k, "eps_zz": st.eps[0, 2], "stress_ratio": inv.stress_ratio(st.sig)[0]}
    clock = Clock()
    h = run_steps(mp, Constant(0.9, 0.1), 8, out, row, resume=resume, stop_after=stop_after, progress=False,
                  clock=clock)
    return h, clock.totals()


def test_resume_of_a_phase_that_committed_nothing_starts_it(tmp_path):
    full, c_full = _mp_run(tmp_path / "a")
    # --resume of an empty folder (the phase had not started): it starts instead of refusing
    h, c = _mp_run(tmp_path / "b", resume=True)
    same_history(full, h)
    assert c["segments"] == c_full["segments"] == 1


def test_phase_clock_adds_up_over_segments(tmp_path):
    full, _ = _mp_run(tmp_path / "a")
    _mp_run(tmp_path / "b", stop_after=3)
    h, c = _mp_run(tmp_path / "b", resume=True)
    same_history(full, h)
    assert c["segments"] == 2
    # the phase's wall time covers every step, also those of the first segment (each row holds the
    # wall seconds of its own step, measured in the segment that made it): before the clock was
    # committed with the steps, the resumed summary held the last segment's time only
    steps_wall = float(np.sum(h["continuum_wall_s"][1:] + h["law_wall_s"][1:]))
    assert c["wall_s"] >= steps_wall


def test_interrupt_line_names_the_step_and_the_command():
    from multiscale import interrupt
    try:
        interrupt.reset()
        interrupt.started("demos/x.toml", "results/x")
        interrupt.phase("prepare")
        assert interrupt.message() == ("multiscale: interrupted in prepare; continue with: "
                                       "multiscale run demos/x.toml --resume results/x")
        interrupt.committed("independent", 0, 25)
        assert "at step 1/25 of independent (none of its steps committed yet)" in interrupt.message()
        interrupt.committed("independent", 7, 25)
        assert interrupt.message() == ("multiscale: interrupted at step 8/25 of independent (steps up to 7 are "
                                       "kept); continue with: multiscale run demos/x.toml --resume results/x")
        interrupt.rerun_only()
        assert interrupt.message().endswith("this kind keeps no checkpoints, rerun from the start with: "
                                            "multiscale run demos/x.toml --resume results/x")
    finally:
        interrupt.reset()


@needs_liggghts
@pytest.mark.dem
def test_dem_triaxial_resume_keeps_the_preparation_time(tmp_path):
    """kind dem_triaxial: a --resume reuses the prepared cell and reports the preparation's wall time
    (it reported the time of loading the cell, ~0 s)."""
    from multiscale.runners import runner
    from multiscale.scenario import Table

    def root():
        r = Table({"kind": "dem_triaxial", "seed": 2, "cell": {"n_particles": 150},
                   "triaxial": {"axial_strain": 0.002, "n_records": 5}}, "", "s.toml")
        r.string("kind")
        return r
    s1 = runner("dem_triaxial")(root(), tmp_path)
    s2 = runner("dem_triaxial")(root(), tmp_path, resume=tmp_path)
    assert s1["prepared"] == "prepared" and s2["prepared"] == "resumed"
    assert s2["wall_time_prepare"] == s1["wall_time_prepare"] > 0.1


# -- children never outlive the run -------------------------------------------------------------------
LONG_DECK = """atom_style atomic
atom_modify map array sort 0 0.0
region box block 0 1 0 1 0 1
create_box 1 box
create_atoms 1 single 0.5 0.5 0.5
mass 1 1.0
pair_style none
timestep 0.001
fix 1 all nve
run 2000000000
"""


@needs_liggghts
@pytest.mark.parametrize("threaded", [False, True])
def test_liggghts_child_dies_with_a_killed_parent(tmp_path, threaded):
    """SIGKILL of the Python process (nothing of it runs after): its LIGGGHTS child, which would run for
    hours, is gone at once (parent-death signal). Also for a child started from a worker thread, as the
    cell pool does."""
    code = ("import sys; from pathlib import Path; from multiscale.dem.runner import LiggghtsRunner\n"
            "from concurrent.futures import ThreadPoolExecutor\n"
            "run = lambda: LiggghtsRunner().calculate(Path(sys.argv[1]), sys.argv[2])\n"
            + ("ThreadPoolExecutor(1).submit(run).result()\n" if threaded else "run()\n"))
    p = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "run"), LONG_DECK], cwd=ROOT)
    try:
        wait_for(lambda: any(n == "liggghts" for _, n in children(p.pid)), 60, "the liggghts child")
        kid = [c for c, n in children(p.pid) if n == "liggghts"][0]
        time.sleep(0.3)          # it is really running its deck
        assert alive(kid)
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=10)
        wait_for(lambda: not alive(kid), 5, f"liggghts {kid} to end after its parent was killed")
    finally:
        if p.poll() is None:
            p.kill()


# -- Ctrl-C and resume of the section 5.2 scenario ----------------------------------------------------
TRIAXIAL = """kind = "dem_multiscale_triaxial"
seed = 3
[cell]
n_particles = 300
[test]
confining = 1e5
axial_strain = 0.008
steps = 4
[continuum]
model = "drucker_prager"
element = "point"
[coupling]
modes = ["independent", "stress_dilatancy"]
workers = 1
"""

MODES = ("independent", "stress_dilatancy")


@pytest.fixture(scope="module")
def triaxial_reference(tmp_path_factory):
    """An uninterrupted 300-grain section 5.2 run (prepare, DNS, both modes: about 20 s)."""
    if LIGGGHTS is None:
        pytest.skip("liggghts binary not installed")
    d = tmp_path_factory.mktemp("triaxial")
    (d / "s.toml").write_text(TRIAXIAL)
    p = subprocess.run([sys.executable, "-m", "multiscale", "run", str(d / "s.toml"), "--out", str(d / "full")],
                       cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout + p.stderr
    return d


@pytest.mark.dem
def test_ctrl_c_one_line_exit_130_no_child_then_resume_finishes(triaxial_reference, tmp_path):
    """The issue's dead end: interrupted in the independent mode, then --resume. Here the run folder
    starts with the reference's prepared cell and DNS (so the modes run from the same restart files)
    and is started with --resume: the modes, which had not started, start. A real SIGINT goes to the
    Python process while a LIGGGHTS child runs step 2 of the independent mode: one line, exit 130, the
    child gone. A second --resume continues the independent mode (committed steps kept) and starts the
    stress-dilatancy mode: both histories equal the uninterrupted ones exactly."""
    ref = triaxial_reference
    scen = ref / "s.toml"
    out = tmp_path / "run"
    out.mkdir()
    for name in ("prepared", "dns"):
        shutil.copytree(ref / "full" / name, out / name)
    shutil.copy2(ref / "full" / "prepare_clock.json", out)

    cmd = [sys.executable, "-m", "multiscale", "run", str(scen), "--resume", str(out)]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for line in p.stdout:
            if "[independent] step 1/4" in line:
                break
        wait_for(lambda: dem_children(p.pid), 60, "a LIGGGHTS child in step 2")
        kids = dem_children(p.pid)
        os.kill(p.pid, signal.SIGINT)
        rest, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    from multiscale.coupling.run import committed_step
    k = committed_step(out / "independent")
    assert k is not None and k >= 1
    assert lines[0] == (f"multiscale: interrupted at step {k + 1}/4 of independent (steps up to {k} are kept); "
                        f"continue with: multiscale run {scen} --resume {out}")
    for c in kids:
        assert not alive(c), f"liggghts {c} outlived the interrupted run"
    assert not (out / "stress_dilatancy" / "checkpoint" / "latest.json").exists()

    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout + p.stderr
    for m in MODES:
        same_history(read_csv(ref / "full" / m / "history.csv"), read_csv(out / m / "history.csv"))
    s, s_ref = json.loads((out / "summary.json").read_text()), json.loads((ref / "full" / "summary.json").read_text())
    assert s["independent"]["segments"] == 2 and s["stress_dilatancy"]["segments"] == 1
    assert s["segments"] == 2 and s_ref["segments"] == 1 and s_ref["independent"]["segments"] == 1
    assert s["prepare_wall_time_s"] == s_ref["prepare_wall_time_s"] > 0       # carried over, not 0
    assert s["dns"]["wall_time_s"] == s_ref["dns"]["wall_time_s"]
    # the independent mode's cost covers the steps of both segments (each history row holds its step's
    # wall seconds), and the relative cost is that total over the DNS's
    h = read_csv(out / "independent" / "history.csv")
    steps_wall = float(np.sum(h["continuum_wall_s"][1:] + h["law_wall_s"][1:]))
    assert s["independent"]["wall_time_s"] >= steps_wall
    assert s["independent"]["cost_relative_to_dns"] == pytest.approx(
        s["independent"]["wall_time_s"] / s["dns"]["wall_time_s"], rel=1e-12)
    assert "summed over the segments" in s["time_accounting"]


# -- FE runs with DEM regions resume ------------------------------------------------------------------
@pytest.mark.dem
def test_fem_dem_adaptive_stopped_and_resumed_equals_uninterrupted(coupling_cell, tmp_path):
    """Adaptive cells (tolerance 0) on the heterogeneous 4-triangle specimen, 3 steps; stopped after the
    checkpoint of step 1 and resumed: the history, the cell log (cells created by splits after the
    resume included) and the cells' final committed states equal the uninterrupted run's."""
    from multiscale.scenarios.fem import StoppedAfter
    from multiscale.runners import runner
    from multiscale.scenario import load
    from test_adaptive_cells import HETEROGENEOUS
    f = tmp_path / "s.toml"
    f.write_text(HETEROGENEOUS.format(mapping='mapping = "adaptive"\ntolerance = 0.0', prepared=coupling_cell.workdir)
                 .replace("steps = 2", "steps = 3"))
    run = runner("fem")
    run(load(f), tmp_path / "full")
    with pytest.raises(StoppedAfter):
        run(load(f), tmp_path / "cut", stop_after=1)
    assert int(np.load(tmp_path / "cut" / "checkpoint_1ranks_rank0.npz")["step"]) == 1
    s = run(load(f), tmp_path / "cut", resume=tmp_path / "cut")
    same_history(read_csv(tmp_path / "full" / "history.csv"), read_csv(tmp_path / "cut" / "history.csv"))
    log_a = read_csv(tmp_path / "full" / "cells" / "all" / "cells.csv")
    log_b = read_csv(tmp_path / "cut" / "cells" / "all" / "cells.csv")
    for k in ("update", "cells", "new_cells", "cells_run", "cells_probed"):
        assert np.array_equal(log_a[k], log_b[k]), k
    assert log_a["cells"][-1] > log_a["cells"][0]     # the grouping split after the resumed step too
    # every cell's final committed state: the same restart bytes
    from multiscale.dem.cell import DEMCell
    cells = sorted(p.name for p in (tmp_path / "full" / "cells" / "all" / "rank0").glob("g*"))
    assert cells == sorted(p.name for p in (tmp_path / "cut" / "cells" / "all" / "rank0").glob("g*"))
    for name in cells:
        a = DEMCell.load(tmp_path / "full" / "cells" / "all" / "rank0" / name)
        b = DEMCell.load(tmp_path / "cut" / "cells" / "all" / "rank0" / name)
        assert a.meta["state"] == b.meta["state"]
        assert a.restart_path.read_bytes() == b.restart_path.read_bytes(), name
    assert s["segments"] == 2


@pytest.mark.dem
def test_fem_dem_sigkilled_and_resumed_equals_uninterrupted(coupling_cell, tmp_path):
    """The two-element specimen with one cell per element, run by the command line and SIGKILLed once
    step 1 is checkpointed (a LIGGGHTS child of step 2 running): no child outlives it, and
    ``--resume`` gives the uninterrupted history."""
    from test_coupling_fem import SCENARIO
    f = tmp_path / "s.toml"
    f.write_text(SCENARIO.format(mapping="element", prepared=coupling_cell.workdir))
    base = [sys.executable, "-m", "multiscale", "run", str(f)]
    p = subprocess.run(base + ["--out", str(tmp_path / "full")], cwd=ROOT, capture_output=True, text=True,
                       timeout=900)
    assert p.returncode == 0, p.stdout + p.stderr
    out = tmp_path / "cut"
    p = subprocess.Popen(base + ["--out", str(out)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True)
    try:
        for line in p.stdout:
            if line.startswith("[dem all] update 1:"):
                break
        ck = out / "checkpoint_1ranks_rank0.npz"
        wait_for(lambda: ck.exists() and dem_children(p.pid), 120,
                 "the step-1 checkpoint and a LIGGGHTS child of step 2")
        kids = dem_children(p.pid)
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    for c in kids:
        wait_for(lambda: not alive(c), 5, f"LIGGGHTS child {c} to end with its killed parent")
    step = int(np.load(out / "checkpoint_1ranks_rank0.npz")["step"])
    assert 1 <= step < 3
    p = subprocess.run(base + ["--resume", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout + p.stderr
    assert re.search(rf"fem: resumed at t = \S+ \(step {step}\)", p.stdout), p.stdout
    same_history(read_csv(tmp_path / "full" / "history.csv"), read_csv(out / "history.csv"))
    s = json.loads((out / "summary.json").read_text())
    assert s["segments"] == 2 and s["steps"] == 3


def test_fem_resume_when_ranks_were_killed_between_their_checkpoints(tmp_path):
    """Under ``mpirun -n 2``: rank 1's newest checkpoint is one step behind rank 0's (the job was killed
    between the two writes). The resume continues from the step both ranks have (rank 0's previous
    checkpoint) and gives the uninterrupted history (<= 1e-12 relative: the same partition and solver,
    only round-off of the restart-free FE state, which the npz keeps exactly)."""
    pytest.importorskip("dolfinx")
    from conftest import mpirun_cmd, mpirun_env
    from test_fem_scenario import BASE
    f = tmp_path / "s.toml"
    f.write_text(BASE.replace("cells = [1, 1, 1]", "cells = [2, 2, 2]"))
    run = mpirun_cmd(2) + [sys.executable, "-m", "multiscale", "run", str(f)]
    for args in (["--out", str(tmp_path / "full")], ["--out", str(tmp_path / "cut")]):
        p = subprocess.run(run + args, cwd=ROOT, env=mpirun_env(), capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stdout + p.stderr
    cut = tmp_path / "cut"
    last = int(np.load(cut / "checkpoint_2ranks_rank1.npz")["step"])
    # rank 1 "killed" before writing its last checkpoint: its previous one is its newest
    (cut / "checkpoint_2ranks_rank1_previous.npz").replace(cut / "checkpoint_2ranks_rank1.npz")
    assert int(np.load(cut / "checkpoint_2ranks_rank1.npz")["step"]) == last - 1
    assert int(np.load(cut / "checkpoint_2ranks_rank0.npz")["step"]) == last
    p = subprocess.run(run + ["--resume", str(cut)], cwd=ROOT, env=mpirun_env(), capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    assert f"(step {last - 1})" in p.stdout
    a, b = read_csv(tmp_path / "full" / "history.csv"), read_csv(cut / "history.csv")
    assert list(a["step"]) == list(b["step"])
    for k in ("sig_zz", "sig_xx", "eps_v", "mu", "gamma_p"):
        assert np.allclose(a[k], b[k], rtol=1e-12, atol=1e-300), k
