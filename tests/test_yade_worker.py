"""The YADE worker (multiscale.yade.engine, multiscale.yade.worker): the cells' scripts run in a long-lived
``yade`` process instead of one process each.

References: the process engine (one ``yade -n -x script.py`` per run) on the same cell history. The
worker must give the same ``result.json`` files byte for byte and the same committed states: the
saved scenes are compared through :func:`multiscale.yade.script.render_state_dump` (every body's and
contact's state, the cell, the engines, as exact decimals), because the ``.yade.gz`` files also hold
wall-clock fields (creation time and pid tags, iterations per second, engine timings) that differ
between any two runs, even two processes. Failures (a MultiscaleFailure, a Python error, a SIGKILL, a
timeout) must be DEMErrors that commit nothing, and the pool must serve the next run.

Real YADE, 100-grain cells (about 35 CPU s in all, 1-2 min wall on the shared machine).
"""
import json
import os
import signal
import threading
import time

import numpy as np
import pytest

from multiscale.dem import engine
from multiscale.errors import DEMError
from multiscale.yade import YadeCell, YadeParams, script
from multiscale.yade import engine as yengine
from multiscale.yade.runner import YadeRunner

pytestmark = pytest.mark.dem

H1 = np.array([[-1.0e-3, 4.0e-4, -2.0e-4],
               [1.0e-4, 5.0e-4, 3.0e-4],
               [-3.0e-4, 2.0e-4, 2.0e-4]])
SC = (True, True, False)
#: what a committed state's json may differ in between engines: the run's times and its folder
RUN_FIELDS = ("cpu_time", "wall_time", "rundir")


def _history(root, name: str):
    """prepare, advance, advance, probe, fused advance+probe (a commit), clone + advance, on ``name``."""
    with engine.using(name):
        cell = YadeCell.prepare(root / name / "cell", YadeParams(n_particles=100, confining=1.0e5), seed=1)
        assert cell.runner.engine == name
        recs = [cell.advance(H1), cell.advance(-0.5 * H1), cell.probe(H1, SC)]
        recs += list(cell.advance_and_probe(0.5 * H1, H1, SC))
        clone = cell.clone(root / name / "clone")
        recs.append(clone.advance(-H1))
    return cell, clone, recs


@pytest.fixture(scope="module")
def histories(tmp_path_factory):
    root = tmp_path_factory.mktemp("yadeworker")
    yengine.pool.shutdown()                  # no idle worker left by an earlier test module
    started = yengine.pool.stats()["yade_workers_started"]
    out = {name: _history(root, name) for name in ("process", "library")}
    return root, out, yengine.pool.stats()["yade_workers_started"] - started


def _dump(root, paths) -> dict:
    return YadeRunner().calculate(root / "dump", script.render_state_dump(paths)).result


def _strip(state: dict) -> dict:
    state = dict(state, record={k: v for k, v in state["record"].items() if k not in RUN_FIELDS})
    return state


def test_parity_with_the_process_engine_bit_for_bit(histories):
    root, h, started = histories
    (pc, pcl, prec), (lc, lcl, lrec) = h["process"], h["library"]
    assert started == 1                      # one worker ran the whole library history (sequential)
    assert isinstance(lc.runner, yengine.WorkerRunner) and type(pc.runner) is YadeRunner
    # every run's result.json, byte for byte (prepare, 3 advances, 2 probes; the clone's advance)
    for a, b in ((pc, lc), (pcl, lcl)):
        runs = sorted(p.name for p in (a.workdir / "runs").iterdir())
        assert runs == sorted(p.name for p in (b.workdir / "runs").iterdir()) and len(runs) in (1, 6)
        for r in runs:
            assert (a.workdir / "runs" / r / "result.json").read_bytes() == \
                (b.workdir / "runs" / r / "result.json").read_bytes(), r
    # the records returned: stresses and series equal to the last bit
    for ra, rb in zip(prec, lrec):
        assert np.array_equal(ra["stress_raw"], rb["stress_raw"]) and np.array_equal(ra["h"], rb["h"])
        assert np.array_equal(ra["series"]["stress"], rb["series"]["stress"])
    # committed states: the json (but the run's times and folder) and the saved scenes
    paths = []
    for a, b in ((pc, lc), (pcl, lcl)):
        ka = [s["index"] for s in a.committed_states()]
        assert ka == [s["index"] for s in b.committed_states()]
        for k in ka:
            assert _strip(a.state_json(k)) == _strip(b.state_json(k))
            paths += [a.state_path(k), b.state_path(k)]
    d = _dump(root, paths)
    for pa, pb in zip(paths[::2], paths[1::2]):
        assert len(d[str(pa)]["bodies"]) == 100 and len(d[str(pa)]["interactions"]) > 100
        assert d[str(pa)] == d[str(pb)], pa.name
    # the comparison can fail: two successive states differ
    assert d[str(paths[0])] != d[str(paths[2])]


def test_failures_are_dem_errors_and_the_pool_serves_the_next_run(histories, tmp_path):
    root, h, _ = histories
    with engine.using("library"):
        cell = h["library"][0].clone(tmp_path / "fail", state=1)
        before = cell.digest()
        yengine.pool.start(1)
        replaced = yengine.pool.stats()["yade_workers_replaced"]
        pids = {w.pid for w in yengine.pool.idle}
        # a MultiscaleFailure: the relaxation cannot reach an unreachable tolerance
        cell.params.ufr_tol, cell.params.relax_chunks, cell.params.skip_relax = 1e-30, 1, False
        with pytest.raises(DEMError, match="relaxation after the increment did not reach equilibrium") as e:
            cell.advance(H1)
        assert "log tail" in str(e.value) and "script.py" in str(e.value)
        cell = YadeCell.load(cell.workdir)
        assert cell.digest() == before
        # a Python error in a script
        with pytest.raises(DEMError, match="Python error in the script: RuntimeError: boom"):
            cell.runner.calculate(tmp_path / "boom", "raise RuntimeError('boom')\n")
        # the same worker, still usable, runs the next advance: equal to the process engine's
        rec = cell.advance(-0.5 * H1)
        assert {w.pid for w in yengine.pool.idle} & pids
        assert yengine.pool.stats()["yade_workers_replaced"] == replaced
    ref = h["process"][0]
    ref_run = json.loads((ref.workdir / "runs" / "0002_advance" / "result.json").read_text())
    assert rec["stress_raw"].tolist() == ref_run["stress"]


def _kill_during(cell, pool):
    """SIGKILL the worker once it runs ``cell``'s script (seen in its log), from a second thread."""
    def killer():
        end = time.monotonic() + 120
        while time.monotonic() < end:
            logs = list((cell.workdir / "runs").glob("*/log.txt"))
            with pool.lock:
                busy = list(pool.busy)
            if busy and any("Running script" in p.read_text() for p in logs):
                time.sleep(0.3)
                os.kill(busy[0].pid, signal.SIGKILL)
                return
            time.sleep(0.05)
    t = threading.Thread(target=killer)
    t.start()
    return t


def test_a_killed_or_timed_out_worker_is_a_dem_error_and_replaced(histories, tmp_path):
    root, h, _ = histories
    with engine.using("library"):
        cell = h["library"][0].clone(tmp_path / "kill", state=1)
        before = cell.digest()
        replaced = yengine.pool.stats()["yade_workers_replaced"]
        t = _kill_during(cell, yengine.pool)
        # 30 x slower than the quasi-static rate: ~30 x 200 steps, seconds of YADE, killed after 0.3 s
        with pytest.raises(DEMError, match=r"the YADE worker \(pid \d+\) was killed by signal 9 while running"):
            cell.advance(H1, rate=cell.strain_rate() / 30)
        t.join()
        assert cell.digest() == before
        assert yengine.pool.stats()["yade_workers_replaced"] == replaced + 1
        # a timeout: the worker is killed, nothing committed
        cell.runner.timeout = 0.01
        with pytest.raises(DEMError, match="timed out after 0.01 s"):
            cell.advance(H1)
        assert cell.digest() == before
        assert yengine.pool.stats()["yade_workers_replaced"] == replaced + 2
        # the next run (a new worker) commits the advance the process engine committed
        cell = YadeCell.load(cell.workdir)
        rec = cell.advance(-0.5 * H1)
    ref = json.loads((h["process"][0].workdir / "runs" / "0002_advance" / "result.json").read_text())
    assert rec["stress_raw"].tolist() == ref["stress"] and cell.meta["state"] == 2


#: a script that leaves everything it can in the worker: bodies, a periodic cell, engines, materials,
#: the scripts' global names (SERIES with rows, DRIVE, servo), a changed time step and iteration count
JUNK = """
import json, math
O.periodic = True
O.cell.hSize = Matrix3(1, 0.1, 0, 0, 1, 0, 0, 0, 1)
O.materials.append(FrictMat(young=1e6, frictionAngle=0.1))
for k in range(20):
    O.bodies.append(utils.sphere((0.05 * k, 0.5, 0.5), 0.02))
O.engines = [ForceResetter(), NewtonIntegrator(damping=0.7), PyRunner(command="servo()", iterPeriod=1)]
O.dt = 1e-3
def servo():
    SERIES["step"].append(-1)
SERIES = {"step": [1, 2, 3]}
DRIVE = {"L": [[1.0] * 3] * 3, "servo": {0: -1.0}, "shear": {}, "rmax": 5.0, "kp": 3.0}
P = {"mu": 99.0}
O.run(10, True)
json.dump({"n": len(O.bodies)}, open("result.json", "w"))
"""


def test_a_run_after_another_cell_in_the_same_worker_equals_a_fresh_process(histories, tmp_path):
    root, h, _ = histories
    src = h["process"][0]
    with engine.using("process"):
        ref = src.clone(tmp_path / "fresh", state=2).probe(-H1, (False, True, False))
    with engine.using("library"):
        yengine.pool.shutdown()
        cell = src.clone(tmp_path / "after", state=2)
        # the worker first runs another cell (seed 2, 80 grains, other friction) and a junk script
        other = YadeCell.prepare(tmp_path / "other", YadeParams(n_particles=80, confining=2.0e5, mu=0.3), seed=2)
        assert other.runner.calculate(tmp_path / "junk", JUNK).result == {"n": 20}
        rec = cell.probe(-H1, (False, True, False))
        assert yengine.pool.stats()["yade_workers_peak"] >= 1 and len(yengine.pool.idle) == 1
    a = (tmp_path / "fresh" / "runs" / "0000_probe" / "result.json").read_bytes()
    b = (tmp_path / "after" / "runs" / "0000_probe" / "result.json").read_bytes()
    assert a == b
    assert np.array_equal(ref["series"]["stress"], rec["series"]["stress"])


def test_threads_take_one_worker_each_and_equal_the_process_runs(histories, tmp_path):
    root, h, _ = histories
    src = h["library"][0]
    with engine.using("library"):
        yengine.pool.shutdown()
        cells = [src.clone(tmp_path / f"t{k}", state=2) for k in range(2)]
        yengine.pool.peak_workers = 0
        recs = [None, None]

        def run(k):
            recs[k] = cells[k].probe(H1, SC)
        ts = [threading.Thread(target=run, args=(k,)) for k in range(2)]
        for t in ts:
            t.start()
        for t in ts:
            t.join()
        assert 1 <= yengine.pool.peak_workers <= 2
    # the parity history's probe ran from the same state 2 with the same H: the same result.json
    ref = (h["process"][0].workdir / "runs" / "0003_probe" / "result.json").read_bytes()
    for c in cells:
        assert (c.workdir / "runs" / "0000_probe" / "result.json").read_bytes() == ref


def test_engine_selection_and_memory_summary(histories):
    assert yengine.make_runner(engine="process").engine == "process"
    assert isinstance(yengine.make_runner(engine="library"), yengine.WorkerRunner)
    assert isinstance(yengine.make_runner(), yengine.WorkerRunner)     # the default ("library")
    with pytest.raises(DEMError, match="DEM engine must be one of"):
        yengine.make_runner(engine="threads")
    m = engine.memory_summary()
    assert m["yade_worker_runs"] >= 1 and m["yade_worker_peak_rss_mb"] > 50


def test_a_worker_started_inside_an_mpi_job_is_not_a_rank_of_it(monkeypatch, tmp_path):
    # as a rank of `mpirun -n 2 multiscale run ...`: YADE's launcher would run in its MPI mode (and wait
    # for a master after the script) if the job's variables reached it
    monkeypatch.setenv("OMPI_COMM_WORLD_RANK", "1")
    monkeypatch.setenv("OMPI_COMM_WORLD_SIZE", "2")
    yengine.pool.shutdown()
    text = ("import json, os, yade.runtime\njson.dump({'mpi_mode': yade.runtime.opts.mpi_mode, "
            "'rank': os.environ.get('OMPI_COMM_WORLD_RANK')}, open('result.json', 'w'))\n")
    try:
        res = yengine.make_runner(engine="library").calculate(tmp_path / "mpi", text)
    finally:
        yengine.pool.shutdown()      # no worker with this environment for the other tests
    assert res.result == {"mpi_mode": False, "rank": None}
