"""Resident cells of the library engine (multiscale.dem.engine, deck.resident_plan): a cell's next deck
continues in the worker instance that committed its last advance, instead of ``clear`` +
``read_restart`` + the whole set-up.

Reference: the restart path (``engine.using("library", resident=False)``, itself equal to the process
engine to the last bit, tests/test_dem_engine.py). Measured: the continued runs give the same records
and byte-identical committed restarts (no tolerance: the grain state in memory is the state the
restart holds, the continuation re-issues every variable and servo fix, and each ``run`` rebuilds its
neighbour lists and forces at set-up as after a restart; the only printed difference, the first thermo
row's mesh forces, is zeroed as a restart prints it). So the tests assert equality. Each test also
checks that the path it is about was really taken (the pool's counters), so that it can fail.
"""
import os
import shutil
import signal
import time

import numpy as np
import pytest

from multiscale.dem import DEMCell, DEMParams
from multiscale.dem import deck as deckmod
from multiscale.dem import engine

from test_dem_engine import _same

pytestmark = pytest.mark.dem

HAVE = shutil.which("liggghts") is not None
needs_liggghts = pytest.mark.skipif(not HAVE, reason="liggghts not installed")
N = 200
MIXED = (True, True, False)


@pytest.fixture(scope="module")
def cell0(tmp_path_factory):
    if not HAVE:
        pytest.skip("liggghts not installed")
    with engine.using("library", resident=False):
        return DEMCell.prepare(tmp_path_factory.mktemp("res") / "cell", DEMParams(n_particles=N), seed=4)


def _restarts(cell):
    return [p.read_bytes() for p in sorted((cell.workdir / "states").glob("*.restart"))]


def _same_grains(ca, cb, k):
    """Committed state k of two cells: every grain's columns (deck.GRAIN_COLUMNS) after a `run 0` from
    its restart (on the restart path), equal to the last bit."""
    with engine.using("library", resident=False):
        ga, gb = ca.dump_grains(k)[0], cb.dump_grains(k)[0]
    for col in ga:
        assert np.array_equal(ga[col], gb[col]), (k, col)


def _two_idle_workers():
    """At least two idle workers, so that two cells run alternately keep one each (the pool hands a
    cell without a worker of its own the least recently used one)."""
    ws = [engine.pool.acquire() for _ in range(2)]
    for w in ws:
        engine.pool.release(w)


def _chain(cell):
    """advance, stress-path advance, probe, advance, advance_and_probe, advance, two relaxed stress-path
    advances (x and z servo-controlled, as the shear band's consolidation), triaxial: every record."""
    out = [cell.advance([0.0, 0.0, -1e-3]),
           cell.advance([0.0, 0.0, -1.5e-3], stress_controlled=MIXED),
           cell.probe([0.0, 0.0, -1e-3], stress_controlled=MIXED),
           cell.advance([2e-4, 2e-4, -1e-3])]
    out += list(cell.advance_and_probe([0.0, 0.0, -1e-3], [0.0, 0.0, -1e-3], MIXED))
    out.append(cell.advance([0.0, 0.0, -1e-3], stress_controlled=MIXED))
    with cell.temporary_params(advance_skip_relax=False):
        out += [cell.advance([0.0, -1e-3, 0.0], stress_controlled=(True, False, True)) for _ in range(2)]
    tri = cell.triaxial(0.002, n_records=5)
    tri.pop("_meta")
    out.append(tri)
    return out


@needs_liggghts
def test_resident_cell_equals_the_restart_path(cell0, tmp_path):
    runs = {}
    for resident in (False, True):
        s0 = engine.pool.stats()
        with engine.using("library", resident=resident):
            c = cell0.clone(tmp_path / f"r{int(resident)}")
            runs[resident] = (_chain(c), _restarts(c), c)
        s1 = engine.pool.stats()
        resumed = s1["resident_runs"] - s0["resident_runs"]
        restored = s1["resident_restores"] - s0["resident_restores"]
        # resident: every run but the 1st advance (it follows a clone) continues in memory: after the
        # probe and after the fused run the worker restored the committed state (2 restores)
        assert (resumed, restored) == ((8, 2) if resident else (0, 0)), (resident, resumed, restored)
        assert s1["resident_restores_failed"] == s0["resident_restores_failed"]
    (a, ra, ca), (b, rb, cb) = runs[False], runs[True]
    _same(a, b)
    # committed restarts: byte for byte where the committing deck ran whole (the clone's state 0 and the
    # advance after the clone); a deck continued in memory re-creates the servo, wall and
    # integration fixes (in the restart path's order), so LIGGGHTS' helper fixes that they create come
    # later in its list and the restart's fix sections in another order (same size). The state itself
    # is equal: every grain's position, velocity, spin and force (forces from the contact history too)
    # after a `run 0` from each restart, to the last bit.
    assert len(ra) == len(rb) == 8 and [len(x) for x in ra] == [len(x) for x in rb]
    assert [ra[k] == rb[k] for k in (0, 1)] == [True] * 2
    for k in range(8):
        _same_grains(ca, cb, k)
    assert (cb.workdir / "runs" / "0001_advance" / "resume.lmp").exists()
    assert not (ca.workdir / "runs" / "0001_advance" / "resume.lmp").exists()
    # the restores ran the set-up of the probe's and the fused run's deck; their links are gone
    rundirs = sorted((cb.workdir / "runs").iterdir())
    assert [d.name[5:] for d in rundirs if (d / "restore.lmp").exists()] == ["probe", "advance_probe"]
    assert not list((cb.workdir / "runs").glob("*/restore.restart"))


@needs_liggghts
def test_fused_steps_keep_the_commit_resident(cell0, tmp_path):
    """The coupling's pattern: fused advance+probe steps in a row. After each, the worker restores the
    committed state (the restart the fused deck wrote, through a hard link, while the parent parses and
    commits), so every step but the first continues in memory; records and committed grain states
    equal the restart path's to the last bit."""
    runs = {}
    for resident in (False, True):
        s0 = engine.pool.stats()
        with engine.using("library", resident=resident):
            c = cell0.clone(tmp_path / f"f{int(resident)}")
            out = []
            for k in range(3):
                out += list(c.advance_and_probe([0.0, 0.0, -1e-3], [0.0, 0.0, -1e-3], MIXED))
            runs[resident] = (out, c)
        s1 = engine.pool.stats()
        got = tuple(s1[k] - s0[k] for k in ("resident_runs", "resident_reloads", "resident_restores",
                                             "resident_restores_failed"))
        assert got == ((2, 1, 3, 0) if resident else (0, 0, 0, 0)), (resident, got)
    (a, ca), (b, cb) = runs[False], runs[True]
    _same(a, b)
    for k in range(1, 4):
        _same_grains(ca, cb, k)


@needs_liggghts
def test_probe_leaves_no_trace_in_a_resident_cell(cell0, tmp_path):
    """A probe continued in memory from the held committed state: nothing committed; after it the worker
    restores the committed state, and the next advance continues from that (not from the probe's end
    state) and equals the advance of a clone that was never probed."""
    with engine.using("library", resident=True):
        a, b = cell0.clone(tmp_path / "a"), cell0.clone(tmp_path / "b")
        _two_idle_workers()
        a.advance([0.0, 0.0, -1e-3])
        b.advance([0.0, 0.0, -1e-3])
        before = a.digest()
        s0 = engine.pool.stats()
        a.probe([0.0, 0.0, -2e-3], stress_controlled=MIXED)
        s1 = engine.pool.stats()
        assert s1["resident_runs"] == s0["resident_runs"] + 1          # the probe did continue in memory
        assert s1["resident_restores"] == s0["resident_restores"] + 1  # ... and its worker restores the commit
        assert a.digest() == before
        ra = a.advance([0.0, 0.0, -1e-3])
        s2 = engine.pool.stats()
        # ... from which the advance continued
        assert s2["resident_restores_failed"] == s1["resident_restores_failed"]
        assert s2["resident_runs"] == s1["resident_runs"] + 1 and s2["resident_reloads"] == s1["resident_reloads"]
        rb = b.advance([0.0, 0.0, -1e-3])
    _same(ra, rb)
    # (the second advances continued in memory: their restarts list the fixes in another order, see above)
    assert _restarts(a)[:2] == _restarts(b)[:2]
    _same_grains(a, b, 2)


@needs_liggghts
def test_killed_worker_holding_a_cell_reloads_from_the_commit(cell0, tmp_path):
    """kill -9 of the idle worker that holds a cell: the next run starts a new worker, reloads the
    committed restart and gives the record of an undisturbed run."""
    with engine.using("library", resident=True):
        ref, c = cell0.clone(tmp_path / "ref"), cell0.clone(tmp_path / "c")
        ref.advance([0.0, 0.0, -1e-3])
        want = ref.advance([0.0, 0.0, -1e-3])
        c.advance([0.0, 0.0, -1e-3])
        w = c.runner.worker
        assert w is not None and w.held is not None and w.held["restart"] == str(c.restart_path.resolve())
        os.kill(w.pid, signal.SIGKILL)
        t0 = time.monotonic()
        while w.alive() and time.monotonic() - t0 < 10:
            time.sleep(0.01)
        s0 = engine.pool.stats()
        got = c.advance([0.0, 0.0, -1e-3])
        s1 = engine.pool.stats()
    assert s1["workers_replaced"] >= s0["workers_replaced"] + 1
    assert s1["resident_runs"] == s0["resident_runs"] and s1["resident_reloads"] == s0["resident_reloads"] + 1
    _same(got, want)
    _same_grains(c, ref, 2)


@needs_liggghts
def test_eviction_under_a_tiny_memory_budget(cell0, tmp_path, monkeypatch):
    """Beyond the memory budget the idle worker holding a cell is closed (the cell evicted to its
    committed restart); the next run reloads it and gives the same record."""
    with engine.using("library", resident=True):
        ref, c = cell0.clone(tmp_path / "ref"), cell0.clone(tmp_path / "c")
        ref.advance([0.0, 0.0, -1e-3])
        want = ref.advance([0.0, 0.0, -1e-3])
        monkeypatch.setattr(engine.settings, "memory_budget_mb", 1.0)
        s0 = engine.pool.stats()
        c.advance([0.0, 0.0, -1e-3])
        s1 = engine.pool.stats()
        assert s1["workers_closed_holding_a_cell"] >= s0["workers_closed_holding_a_cell"] + 1
        assert not engine.pool.idle and not c.runner.worker.alive()
        got = c.advance([0.0, 0.0, -1e-3])
        s2 = engine.pool.stats()
    assert s2["resident_runs"] == s1["resident_runs"] and s2["resident_reloads"] == s1["resident_reloads"] + 1
    _same(got, want)


@needs_liggghts
def test_changed_setup_is_not_continued(cell0, tmp_path):
    """A parameter of the kept set-up changed between runs (the friction): the deck's signature differs,
    so the next run reloads the restart and runs its whole deck, as the restart path does."""
    with engine.using("library", resident=True):
        a, b = cell0.clone(tmp_path / "a"), cell0.clone(tmp_path / "b")
        _two_idle_workers()
        for c in (a, b):
            c.advance([0.0, 0.0, -1e-3])
        b.update_params(mu=0.4)
        s0 = engine.pool.stats()
        b.advance([0.0, 0.0, -1e-3])
        s1 = engine.pool.stats()
        a.advance([0.0, 0.0, -1e-3])
        s2 = engine.pool.stats()
    assert s1["resident_reloads"] == s0["resident_reloads"] + 1 and s2["resident_runs"] == s1["resident_runs"] + 1
    da, db = (c.workdir / "runs" / "0001_advance" for c in (a, b))
    pa, pb = (deckmod.resident_plan((d / "in.lmp").read_text()) for d in (da, db))
    assert pa.signature != pb.signature and "coefficientFriction" in pb.signature


def test_resident_plan_of_decks():
    """Which decks may continue in memory: wall-cell decks from a restart; not read_data, not periodic."""
    wall = deckmod.cell_deck(title="t", start=deckmod.read_restart_cmd("/s/0001.restart"), skin=1e-4,
                             materials_block="fix m_mu all property/global coefficientFriction peratomtypepair 2 0.5 0 0 0",
                             dt=1e-6, walls_block=deckmod.walls(deckmod.WallPlan(lo=np.zeros(3), hi=np.ones(3),
                                                                                  servo=[1e5, None, None])),
                             measures_block="thermo 10", run_block="run 5")
    p = deckmod.resident_plan(wall)
    assert p.start == "/s/0001.restart" and p.refixed == ["sv_xhi", "walls", "integr"] and p.run.strip() == "run 5"
    assert "thermo 10" in p.carry and "reference_point" not in p.signature and "read_restart" not in p.signature
    q = deckmod.resident_plan(wall.replace("reference_point 0.0", "reference_point 0.25"))
    assert q.signature == p.signature
    assert "unfix integr\nunfix walls\nunfix sv_xhi\n" in q.continuation(p)
    assert deckmod.resident_plan(wall.replace("read_restart /s/0001.restart", "read_data data.txt")) is None
    assert deckmod.resident_plan(wall.replace("tangential history", "tangential history rolling_friction epsd2")) is None
    assert deckmod.resident_plan(deckmod.periodic_deck(
        title="t", start="read_restart /s/0.restart", skin=1e-4, materials_block="", dt=1e-6,
        box_block="", measures_block="", run_block="run 1")) is None


@needs_liggghts
def test_a_wasted_restore_backs_off(cell0, tmp_path, monkeypatch):
    """Two cells taking turns on one worker (the pool may not grow: resident_workers = 1): each restore
    is evicted by the other cell before its own next run, so it is counted wasted and the cell skips its
    next restores (engine.RESTORE_BACKOFF) instead of restoring for nothing."""
    with engine.using("library", resident=True):
        a, b = cell0.clone(tmp_path / "a"), cell0.clone(tmp_path / "b")
        engine.pool.shutdown()                       # no idle worker: both cells share the next one
        monkeypatch.setattr(engine.settings, "resident_workers", 1)
        s0 = engine.pool.stats()
        for c in (a, b, a, b):
            c.advance_and_probe([0.0, 0.0, -1e-3], [0.0, 0.0, -1e-3], MIXED)
        s1 = engine.pool.stats()
    got = {k: s1[k] - s0[k] for k in ("resident_restores", "resident_restores_wasted", "resident_restores_skipped",
                                      "resident_runs", "workers_started")}
    assert got == {"resident_restores": 2, "resident_restores_wasted": 2, "resident_restores_skipped": 2,
                   "resident_runs": 0, "workers_started": 1}, got
    assert a.runner.restore_skip == engine.RESTORE_BACKOFF - 1 and a.runner.worker is None


@needs_liggghts
def test_a_cell_opened_for_one_run_sends_no_restore(cell0, tmp_path):
    """A farm job whose cell object is opened from its folder (another rank's cell, ``run_jobs`` with no
    cell) sends no restore after its probe: the object is dropped, and the next opening's fresh runner has no
    affinity, so the restore could only be wasted, uncounted (review s5). The same probe on a cell run in
    place (the owner's object) does restore."""
    from multiscale.coupling.farm import run_jobs
    with engine.using("library", resident=True):
        a, b = cell0.clone(tmp_path / "a"), cell0.clone(tmp_path / "b")
        desc = lambda c: (str(c.workdir), "probe", ([0.0, 0.0, -1e-3], MIXED), 1.0, 1, "x")
        s0 = engine.pool.stats()
        out = run_jobs([(0, desc(a), None)], 1, 0, 0)
        s1 = engine.pool.stats()
        assert out[0][0], out
        assert s1["resident_restores"] == s0["resident_restores"]        # opened: nothing sent
        out = run_jobs([(0, desc(b), b)], 1, 0, 0)
        s2 = engine.pool.stats()
        assert out[0][0], out
        assert s2["resident_restores"] == s1["resident_restores"] + 1    # in place: the commit restored


def _uncommitted_fused(cell):
    """A fused advance+probe that runs and restores, but is not committed: its advance's end state is
    refused by the wall check (any wall below 1e12 Pa: CellCollapseError after the run)."""
    from multiscale.errors import CellCollapseError
    before = cell.digest()
    with pytest.raises(CellCollapseError):
        cell.advance_and_probe([0.0, 0.0, -1e-3], [0.0, 0.0, -1e-3], MIXED, min_wall_stress=1e12)
    assert cell.digest() == before


@needs_liggghts
def test_a_commit_leaves_another_cells_kept_state(cell0, tmp_path, monkeypatch):
    """Cell a's commit confirmation on a worker that cell b has used since leaves what b's run kept there
    (review s5: ``committed`` cleared any kept state, so b would have reloaded). One worker shared: b's
    fused run leaves its restore kept until b's commit (here never: the run is refused after it)."""
    with engine.using("library", resident=True):
        a, b = cell0.clone(tmp_path / "a"), cell0.clone(tmp_path / "b")
        engine.pool.shutdown()
        monkeypatch.setattr(engine.settings, "resident_workers", 1)
        a.advance([0.0, 0.0, -1e-3])
        w = a.runner.worker
        assert w.held is not None and w.held["restart"] == str(a.restart_path.resolve())
        _uncommitted_fused(b)
        assert b.runner.worker is w and w.kept is not None and w.kept[0].startswith(str(b.workdir.resolve()))
        kept = w.kept
        a.runner.committed(a.workdir / "runs" / "0000_advance", a.restart_path)   # a late confirmation of a's
        assert w.kept is kept and w.held is None
        b.runner.committed(b.workdir / "runs" / "0007_advance", b.restart_path)   # another run of b's: dropped
        assert w.kept is None and w.held is None


@needs_liggghts
def test_an_uncommitted_fused_run_does_not_back_off(cell0, tmp_path):
    """A fused run refused after it ran (nothing committed; the wall check, as a held cell's) has already
    sent the restore of its own end state, which never becomes the committed one. The cell's next run
    reloads the committed restart (exact: the records and committed grains of the restart path), and that
    restore is neither counted wasted nor makes the cell skip its next restores (review s5: it did, so
    after a hold the cell reloaded for RESTORE_BACKOFF more runs)."""
    runs = {}
    for resident in (False, True):
        s0 = engine.pool.stats()
        with engine.using("library", resident=resident):
            c = cell0.clone(tmp_path / f"u{int(resident)}")
            out = list(c.advance_and_probe([0.0, 0.0, -1e-3], [0.0, 0.0, -1e-3], MIXED))
            _uncommitted_fused(c)
            for _ in range(2):
                out += list(c.advance_and_probe([0.0, 0.0, -1e-3], [0.0, 0.0, -1e-3], MIXED))
        s1 = engine.pool.stats()
        runs[resident] = (out, c)
        got = {k: s1[k] - s0[k] for k in ("resident_runs", "resident_reloads", "resident_restores",
                                          "resident_restores_wasted", "resident_restores_skipped")}
        # resident: the 1st run follows a clone (reload), the refused one continues from the restored commit,
        # the 3rd reloads (the restore held the refused state), the 4th continues; 4 restores, none wasted
        want = (dict(resident_runs=2, resident_reloads=2, resident_restores=4) if resident else
                dict(resident_runs=0, resident_reloads=0, resident_restores=0))
        assert got == dict(want, resident_restores_wasted=0, resident_restores_skipped=0), (resident, got)
        assert c.runner.restore_skip == 0
    (a, ca), (b, cb) = runs[False], runs[True]
    _same(a, b)
    for k in range(1, 4):
        _same_grains(ca, cb, k)


@needs_liggghts
def test_no_restore_link_is_left_behind(cell0, tmp_path):
    """The hard link ``restore.restart`` through which a fused run's restore reads its restart is removed
    once the restore ran, also when the worker is closed with the restore still pending (the last step of
    a run: the pool's shutdown at exit; review s5: the links stayed in the run folders). The committed
    state itself stays, and the cell opened again continues from it."""
    with engine.using("library", resident=True):
        c = cell0.clone(tmp_path / "c")
        c.advance_and_probe([0.0, 0.0, -1e-3], [0.0, 0.0, -1e-3], MIXED)
        w = c.runner.worker
        assert w is not None and w.pending is not None and w.pending[1].name == "restore.restart"
        engine.pool.shutdown()          # as at the end of a run, the restore still pending
        assert not w.alive() and not list((c.workdir / "runs").glob("*/restore.restart"))
        again = DEMCell.load(c.workdir)
        assert again.meta["state"] == c.meta["state"] and again.restart_path.exists()
        again.advance([0.0, 0.0, -1e-3])
    assert again.meta["state"] == c.meta["state"] + 1
