"""The two DEM engines (multiscale.dem.engine): parity, crash isolation, probes, the deck reader.

Parity is exact: both engines run the same deck in the same LIGGGHTS code (the ``liggghts`` binary is
a thin ``main`` linked to ``libliggghts.so.3``), each run starting from the committed restart, so the
restarts are byte-identical and every record equal to the last bit (measured: no difference at all,
walls and periodic, prepare / advance / probe / advance_and_probe / triaxial). The tests assert
equality, not a tolerance.
"""
import os
import shutil
import signal
import threading
import time

import numpy as np
import pytest

from multiscale import interrupt
from multiscale.dem import DEMCell, DEMParams
from multiscale.dem import deck as deckmod
from multiscale.dem import engine, library
from multiscale.dem.runner import make_runner
from multiscale.errors import DEMError

pytestmark = pytest.mark.dem

HAVE = shutil.which("liggghts") is not None
needs_liggghts = pytest.mark.skipif(not HAVE, reason="liggghts not installed")
N = 200


def _same(a, b, path=""):
    """Exact equality of two records (dicts / arrays / numbers), run directories excepted."""
    if isinstance(a, dict):
        assert set(a) == set(b), (path, set(a) ^ set(b))
        for k in a:
            if k in ("rundir", "run", "wall_time"):
                continue
            _same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple, np.ndarray)) and not isinstance(a, str):
        x, y = np.asarray(a), np.asarray(b)
        assert x.shape == y.shape, path
        if x.dtype.kind in "fc":
            assert np.array_equal(x, y, equal_nan=True), (path, np.nanmax(np.abs(x - y)))
        elif x.dtype.kind == "O":
            for i, (u, v) in enumerate(zip(x.ravel(), y.ravel())):
                _same(u, v, f"{path}[{i}]")
        else:
            assert np.array_equal(x, y), path
    else:
        assert a == b or (a != a and b != b), (path, a, b)


def _history(boundary, root):
    """prepare, advance, probe (mixed), advance_and_probe, triaxial: every record, on the current engine."""
    cell = DEMCell.prepare(root, DEMParams(n_particles=N, boundary=boundary), seed=5)
    out = {"prepared": cell.state}
    out["advance"] = cell.advance([0.0, 0.0, -1e-3])
    out["probe"] = cell.probe([0.0, 0.0, -1e-3], stress_controlled=(True, True, False))
    out["fused"] = cell.advance_and_probe([3e-4, 3e-4, -1e-3], [3e-4, 3e-4, -1e-3], (True, True, False))
    out["state"] = cell.state
    tri = cell.triaxial(0.004, n_records=8)
    tri.pop("_meta")
    out["triaxial"] = tri
    cs = cell.contact_stress()
    out["contacts"] = {k: v for k, v in cs.items() if k != "rundir"}
    restarts = sorted((cell.workdir / "states").glob("*.restart"))
    return cell, out, [p.read_bytes() for p in restarts]


@needs_liggghts
@pytest.mark.parametrize("boundary", ["walls", "periodic"])
def test_engines_give_the_same_history(boundary, tmp_path):
    runs = {}
    for eng in ("process", "library"):
        with engine.using(eng):
            cell, rec, restarts = _history(boundary, tmp_path / eng)
        assert type(cell.runner).__name__ == ("LibraryRunner" if eng == "library" else "LiggghtsRunner")
        runs[eng] = (rec, restarts)
    (a, ra), (b, rb) = runs["process"], runs["library"]
    _same(a, b)
    assert len(ra) == len(rb) == 3 and ra == rb     # committed restarts byte for byte


def _deck_lines(log_text):
    return [ln[len("OUT "):] for ln in log_text.splitlines() if ln.startswith("OUT ")]


@needs_liggghts
def test_deck_reader_matches_liggghts_file_reader(tmp_path):
    """Continuations, comments, quotes, a loop left by 'jump' inside 'if', a loop ended by 'next', a
    forward jump, and a loop variable re-defined by the next run: the library engine prints what the
    binary prints (LIGGGHTS' own file reader is the reference)."""
    deck = "\n".join([
        "# a comment line", "", "print   'OUT one'   # trailing comment",
        "variable a equal \"2 &", "   +3\"", "print \"OUT a = ${a}\"",
        "print \"OUT hash # inside quotes\"",
        "variable it loop 5", "label lp", "print \"OUT it ${it}\"",
        "if \"${it} == 3\" then \"jump SELF out\"", "next it", "jump SELF lp", "label out",
        "variable k loop 2", "label lk", "print \"OUT k ${k}\"", "next k", "jump SELF lk",
        "jump SELF fwd", "print \"OUT skipped\"", "label fwd", "print \"OUT &", "end\"",
    ]) + "\n"
    logs = {}
    for eng in ("process", "library"):
        r = make_runner(engine=eng)
        for k in range(2):      # twice: the left-over loop variable 'it' must not survive into run 2
            d = tmp_path / f"{eng}{k}"
            log, _ = r.run(r.write_input(d, deck))
            logs[(eng, k)] = _deck_lines(log.read_text())
    ref = logs[("process", 0)]
    assert ref == ["one", "a = 5", "hash # inside quotes", "it 1", "it 2", "it 3", "k 1", "k 2", "end"], ref
    for key, v in logs.items():
        assert v == ref, key
    cmds = library.deck_commands("a &\n  b\nc   \n  \nd &")
    assert cmds == [(1, "a   b"), (3, "c"), (4, ""), (5, "d &")]


@pytest.fixture(scope="module")
def lib_cell(tmp_path_factory):
    if not HAVE:
        pytest.skip("liggghts not installed")
    with engine.using("library"):
        return DEMCell.prepare(tmp_path_factory.mktemp("eng") / "cell", DEMParams(n_particles=N), seed=9)


def _busy_worker(timeout=30.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        with engine.pool.lock:
            ws = list(engine.pool.busy)
        if ws:
            return ws[0]
        time.sleep(0.002)
    raise AssertionError("no busy worker")


def _kill_in_run(box):
    """SIGKILL the busy worker 50 ms into a 'run' command of its deck; box["pid"] = its pid."""
    w = _busy_worker()
    cmds = library.deck_commands((w.directory / w.deck).read_text())
    while w.alive():
        _, k = w.index()
        if 0 <= k < len(cmds) and cmds[k][1].startswith("run"):
            time.sleep(0.05)
            box["pid"] = w.pid
            os.kill(w.pid, signal.SIGKILL)
            return
        time.sleep(0.001)


DEPS = [0.0, 0.0, -3e-3]


@needs_liggghts
def test_killed_worker_error_replacement_and_retry(lib_cell, tmp_path):
    """kill -9 of the worker in the middle of a run: DEMError naming the command and the signal, the
    committed state unchanged, the worker replaced, and the coupling layer's retry (the cell farm's,
    multiscale.coupling.farm) succeeds with the record of an undisturbed run (equal to the last bit:
    same deck, same restart)."""
    from multiscale.coupling.farm import CellFarm, Job
    with engine.using("library"):
        ref = lib_cell.clone(tmp_path / "ref")
        want = ref.advance(DEPS)
        cell = DEMCell.load(lib_cell.clone(tmp_path / "victim").workdir)
    before = cell.digest()
    box, calls = {}, []
    replaced0 = engine.pool.stats()["workers_replaced"]

    def attempt():
        calls.append(1)
        if len(calls) > 1:
            return cell.advance(DEPS)
        t = threading.Thread(target=_kill_in_run, args=(box,))
        t.start()
        try:
            return cell.advance(DEPS)
        except DEMError as e:
            box["error"] = str(e)
            box["digest"] = cell.digest()
            raise
        finally:
            t.join()

    class Victim:       # the cell, whose first advance has its worker killed mid-run
        workdir = cell.workdir

        @staticmethod
        def advance(deps):
            return attempt()

    got, = CellFarm(None, workers=1, retries=1).run([Job(str(cell.workdir), "advance", (DEPS,))], [Victim()])
    assert len(calls) == 2 and "pid" in box
    msg = box["error"]
    assert "killed by signal 9" in msg and "in.lmp line" in msg and ": run " in msg, msg
    assert "log tail" in msg and str(cell.workdir) in msg
    assert box["digest"] == before                     # the failed attempt committed nothing
    assert engine.pool.stats()["workers_replaced"] >= replaced0 + 1
    _same(got, want)
    assert cell.state["index"] == ref.state["index"] == 1


@needs_liggghts
def test_liggghts_error_inside_the_library(lib_cell, tmp_path, monkeypatch):
    """A bad command in the deck: LIGGGHTS' ERROR ends the worker; the DEMError gives LIGGGHTS' message,
    the command and its line; the state is intact and the next run (a new worker) succeeds."""
    with engine.using("library"):
        cell = lib_cell.clone(tmp_path / "bad")
    bad = tmp_path / "templates"
    shutil.copytree(deckmod.TEMPLATES, bad)
    text = (bad / "cell.in").read_text().replace("neigh_modify    delay 0", "neigh_modify    delay 0\nbogus_command 1")
    (bad / "cell.in").write_text(text)
    before = cell.digest()
    # no idle worker left by earlier tests: the run after the failure must start a new one (with an idle
    # worker in the pool it would take that one instead, and no start would be counted)
    engine.pool.shutdown()
    w0 = engine.pool.stats()
    monkeypatch.setattr(deckmod, "TEMPLATES", bad)
    with pytest.raises(DEMError) as e:
        cell.probe([0.0, 0.0, -1e-3])
    msg = str(e.value)
    assert "Unknown command: bogus_command 1" in msg and "exited with code 1" in msg, msg
    assert "): bogus_command 1" in msg and "in.lmp line" in msg
    assert cell.digest() == before
    w_dead = engine.pool.stats()
    assert w_dead["workers_replaced"] >= w0["workers_replaced"] + 1
    monkeypatch.undo()
    rec = cell.advance([0.0, 0.0, -1e-3])
    assert rec["converged"] and cell.state["index"] == 1
    w1 = engine.pool.stats()
    assert w1["workers_started"] >= w_dead["workers_started"] + 1


@needs_liggghts
def test_probe_leaves_no_trace(lib_cell, tmp_path):
    """A probe changes nothing on disk, and the worker that ran it keeps nothing of it: an advance after
    the probe equals, to the last bit, the same advance on a clone that was never probed."""
    with engine.using("library"):
        a = lib_cell.clone(tmp_path / "a")
        b = lib_cell.clone(tmp_path / "b")
    before = a.digest()
    a.probe([0.0, 0.0, -2e-3], stress_controlled=(True, True, False))
    a.probe([1e-3, 1e-3, -2e-3])
    assert a.digest() == before
    _same(a.advance([0.0, 0.0, -1e-3]), b.advance([0.0, 0.0, -1e-3]))
    assert (a.workdir / "states" / "0001.restart").read_bytes() == (b.workdir / "states" / "0001.restart").read_bytes()


@needs_liggghts
def test_library_cpu_time_counts_the_workers(lib_cell, tmp_path):
    """The CPU clock (multiscale.clock.cpu_s) must count the LIGGGHTS work done in the library workers,
    which are not waited-for children while they run. Reference: the same advance (same deck, same
    restart, same steps) on the process engine, whose child CPU the kernel accounts for. Measured here
    (200 grains, 3 repetitions): library / process = 0.81-0.85 (the process also pays its start-up);
    without the workers' share the library side was 0.00-0.03 of it (Python alone). Bounds 0.5-1.2
    leave room for a loaded machine."""
    from multiscale.clock import cpu_s
    cost = {}
    for eng in ("library", "process"):
        with engine.using(eng):
            c = lib_cell.clone(tmp_path / eng)
            c0 = cpu_s()
            c.advance([0.0, 0.0, -6e-3])
            cost[eng] = cpu_s() - c0
    assert cost["process"] > 0.2, cost          # enough stepping for the ratio to mean something
    assert 0.5 < cost["library"] / cost["process"] < 1.2, cost


@needs_liggghts
def test_interrupt_stops_the_workers(lib_cell, tmp_path):
    """interrupt.stop_children (what Ctrl-C calls) kills a busy worker: the run ends with Interrupted,
    not a DEMError (so it is not retried), and nothing is committed."""
    with engine.using("library"):
        cell = lib_cell.clone(tmp_path / "int")
    before = cell.digest()

    def stop():
        w = _busy_worker()
        cmds = library.deck_commands((w.directory / w.deck).read_text())
        while w.alive():
            _, k = w.index()
            if 0 <= k < len(cmds) and cmds[k][1].startswith("run"):
                interrupt.stop_children()
                return
            time.sleep(0.001)

    t = threading.Thread(target=stop)
    t.start()
    try:
        with pytest.raises(interrupt.Interrupted):
            cell.advance(DEPS)
    finally:
        t.join()
        interrupt.reset()
    assert cell.digest() == before


def test_missing_library_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setattr(engine.settings, "library", "/nonexistent/libliggghts.so.3")
    engine.pool.shutdown()
    d = tmp_path / "r"
    r = make_runner(engine="library")
    with pytest.raises(DEMError, match="libliggghts3"):
        r.run(r.write_input(d, "print hello\n"))


def test_deck_check_refuses_file_reader_commands():
    for bad in ("include other.in", "jump other.in", "jump SELF", 'if "1 == 1" then "jump other.in lbl"'):
        with pytest.raises(ValueError, match="engine"):
            library.check_deck(library.deck_commands(bad + "\n"))
    library.check_deck(library.deck_commands('if "${conv} == 1" then "jump SELF doneR"\njump SELF loopR\n'))


@needs_liggghts
def test_memory_budget_closes_idle_workers(lib_cell, tmp_path, monkeypatch):
    """Beyond the budget an idle worker is closed; the next run starts a new one and gives the same
    record (to the last bit: no cell state lives in a worker)."""
    with engine.using("library"):
        a, b = lib_cell.clone(tmp_path / "a"), lib_cell.clone(tmp_path / "b")
    ra = a.advance([0.0, 0.0, -1e-3])
    monkeypatch.setattr(engine.settings, "memory_budget_mb", 1.0)
    s0 = engine.pool.stats()
    rb = b.advance([0.0, 0.0, -1e-3])
    s1 = engine.pool.stats()
    assert s1["workers_closed_for_memory"] == s0["workers_closed_for_memory"] + 1
    assert not engine.pool.idle
    _same(ra, rb)
