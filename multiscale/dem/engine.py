"""The engine under :class:`multiscale.dem.cell.DEMCell`: how a cell's decks are run.

Two engines run the very same deck (the text :mod:`multiscale.dem.deck` writes to ``in.lmp`` in the
run directory, which can still be run by hand with ``liggghts -in in.lmp``) and leave the same files
(``log.lammps``, ``screen.txt``, the restart) for the cell to read:

* ``"process"``: one ``liggghts`` process per run (:class:`multiscale.dem.runner.LiggghtsRunner`);
* ``"library"`` (the default): the deck runs command by command in a LIGGGHTS instance held by a
  long-lived worker process (:mod:`multiscale.dem.worker`, :mod:`multiscale.dem.library`). This saves
  the process start, the Open MPI singleton start and the library loading of every run.

**Resident cells** (:attr:`Settings.resident`, on by default): after a committed advance the worker
keeps its instance as the deck left it, which *is* the committed state (the restart is still written
and committed as before). The cell's next deck is asked of that worker (affinity: the cell's runner
remembers it, :meth:`WorkerPool.acquire` hands it out when idle); if the instance still holds the
committed state (the parent confirmed the commit: :meth:`LibraryRunner.committed`; the restart file is
the very one, by inode, size and time) and the new deck keeps the same set-up
(:func:`multiscale.dem.deck.resident_plan`: materials, pair style, meshes, walls, integration,
computes), only the continuation runs (``resume.lmp``: the servo fixes removed and re-issued, every
variable re-issued, ``thermo N``, the run block); otherwise the worker ``clear``-s and runs the whole
deck from the committed restart, as before. Skipped: ``clear``, ``read_restart``, the six STL meshes
and the rest of the set-up. **Exact**: records equal to the last bit and the committed grain states
equal (tests/test_dem_resident.py; the restarts differ only in the order of the fixes' sections when
the continuation re-creates a servo fix). A probe and a fused advance+probe (the coupling's step) end
away from the committed state: after replying, their worker is sent a **restore**
(:meth:`LibraryRunner._restore`, :func:`multiscale.dem.deck.restore_deck`: ``clear`` and the deck's
set-up from the committed restart, no run; for the fused deck the restart it wrote, through a hard link
so that the commit's rename cannot race it) and runs it while the parent parses, commits and goes on;
the reply is taken (:meth:`Worker.settle`) before the worker's next run, and the cell's next deck then
continues from the restored state as after a committed advance (exact: the same records and committed
grain states as the restart path, tests/test_dem_resident.py). A restore whose cell could not use it
(another cell took the worker first) makes that cell skip its next :data:`RESTORE_BACKOFF` restores,
so that a farm with more cells in turn than workers does not restore for nothing. A triaxial DNS and
every failed or uncommitted run leave nothing held: the next run reloads the restart. Only wall cells
without rolling resistance are continued (periodic decks and rolling models always reload).
A worker closed for memory (the budget below), killed or dead takes its held cell with it: the next
run reloads it from its committed restart (an eviction costs one reload, ~10 ms of LIGGGHTS on 500
grains).

Workers isolate crashes: a LIGGGHTS ``ERROR`` inside the library ends the worker process (and so would
a segfault or a kill). The run then raises :class:`multiscale.errors.DEMError` naming the command
that was executing (its index is kept in a shared slot, written before each command), with the log
tail; the dead worker is dropped and a new one is started for the next run. Nothing is committed
by a failed run (cells commit in Python after success), so the retry of the coupling layer simply
runs the deck again from the committed restart.

Workers are started from one long-lived thread (so that their parent-death signal, which fires when
the *thread* that started a child ends, fires only with this process), lead sessions of their own,
and are registered with :mod:`multiscale.interrupt` for their whole life: Ctrl-C kills them with the
run. The pool grows to the number of cells running at once (the threads of
:meth:`multiscale.coupling.law.DEMCellLaw._map`) and, with resident cells, to the number of cells
held within the memory budget (:meth:`WorkerPool.acquire` starts a worker for a cell that was
resident before rather than evict another held cell, while the budget allows one more); after each run, while the workers' resident memory exceeds
:data:`Settings.memory_budget_mb`, idle workers are closed, the largest first (a new one costs
~0.3 s).

The engine is a run-level setting, not a property of a packing: :func:`configure` (the scenario kinds
call it with their ``engine`` key), read when a cell is constructed (:func:`multiscale.dem.runner.
make_runner`).
"""
from __future__ import annotations

import atexit
import dataclasses
import json
import os
import queue
import resource
import select
import struct
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from .. import interrupt
from ..clock import process_cpu_s, register_live_children
from ..errors import DEMError
from . import library
from .deck import first_row_as_from_restart, resident_plan, restore_deck
from .runner import LiggghtsRunner, LogWatch, RunResult, child_env, die_with_parent, failure_report, log_tail

ENGINES = ("library", "process")
DEFAULT_ENGINE = "library"


def _default_budget_mb() -> float:
    """A third of the machine's memory, at most 8 GiB (8 GiB on a 24 GB machine)."""
    try:
        with open("/proc/meminfo") as f:
            total = int(next(ln for ln in f if ln.startswith("MemTotal:")).split()[1]) / 1024.0
    except (OSError, StopIteration, ValueError):
        total = 24000.0
    return min(8192.0, total / 3.0)


@dataclass
class Settings:
    engine: str = DEFAULT_ENGINE
    #: resident memory [MB] the idle library workers may keep; beyond it idle workers are closed
    memory_budget_mb: float = 0.0
    library: str = library.LIBRARY
    #: keep a cell in the instance of the worker that committed its last advance, and continue its
    #: next deck there instead of reloading the committed restart (exact: see the module docstring)
    resident: bool = True
    #: at most this many workers are started to keep cells resident (beyond it a cell without an idle
    #: worker of its own evicts the least recently used one): a farm of many cells advancing in turn
    #: would otherwise grow the pool to the memory budget and still evict every run
    resident_workers: int = 16

    def __post_init__(self):
        if not self.memory_budget_mb:
            self.memory_budget_mb = _default_budget_mb()


settings = Settings()


def configure(engine: str | None = None, *, memory_budget_mb: float | None = None,
              resident: bool | None = None) -> Settings:
    """Set the run-level engine (``"library"`` or ``"process"``), the memory budget [MB] and/or whether
    library workers keep cells resident between runs (:attr:`Settings.resident`)."""
    if engine is not None:
        if engine not in ENGINES:
            raise DEMError(f"DEM engine must be one of {ENGINES}, got {engine!r}")
        settings.engine = engine
    if memory_budget_mb is not None:
        if not memory_budget_mb > 0:
            raise DEMError(f"DEM memory budget must be > 0 MB, got {memory_budget_mb!r}")
        settings.memory_budget_mb = float(memory_budget_mb)
    if resident is not None:
        settings.resident = bool(resident)
    return settings


@contextmanager
def using(engine: str, resident: bool | None = None):
    """``with using("process"): ...``: cells constructed inside run on that engine (and, with
    ``resident``, library runs inside keep cells resident or not)."""
    old = settings.engine, settings.resident
    configure(engine, resident=resident)
    try:
        yield settings
    finally:
        settings.engine, settings.resident = old


def read_table(t, default: str = DEFAULT_ENGINE) -> str:
    """The ``engine`` key of a scenario's DEM table (``[cell]``, ``[dem]``, ``[material.R.dem]``)."""
    return t.string("engine", default, choices=ENGINES) if t is not None else default


# -- workers ------------------------------------------------------------------------------------------
class WorkerDied(Exception):
    def __init__(self, returncode, index):
        super().__init__(returncode, index)
        self.returncode, self.index = returncode, index


def _slot_dir() -> str:
    return "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else tempfile.gettempdir()


class _Spawner:
    """Starts every worker from one daemon thread that lives as long as this process."""

    def __init__(self):
        self.q: queue.Queue = queue.Queue()
        self.t = None
        self.lock = threading.Lock()

    def popen(self, *args, **kw) -> subprocess.Popen:
        with self.lock:
            if self.t is None or not self.t.is_alive():
                self.t = threading.Thread(target=self._loop, daemon=True, name="dem-worker-spawner")
                self.t.start()
        box: queue.Queue = queue.Queue()
        self.q.put((args, kw, box))
        ok, val = box.get()
        if not ok:
            raise val
        return val

    def _loop(self):
        while True:
            args, kw, box = self.q.get()
            try:
                box.put((True, subprocess.Popen(*args, **kw)))
            except BaseException as e:   # noqa: BLE001 - handed back to the caller
                box.put((False, e))


_spawner = _Spawner()


def spawn(*args, **kw) -> subprocess.Popen:
    """``subprocess.Popen(*args, **kw)`` from the spawner thread (its parent-death signal fires only with
    this process): for other engines' long-lived workers (multiscale.yade.engine)."""
    return _spawner.popen(*args, **kw)


class Worker:
    """Parent side of one worker process."""

    def __init__(self, libpath: str = library.LIBRARY, start_timeout: float = 60.0):
        fd, self.slot_path = tempfile.mkstemp(prefix="multiscale_dem_worker_", dir=_slot_dir())
        os.write(fd, b"\0" * 16)
        os.close(fd)
        self._slot = open(self.slot_path, "rb")
        r, w = os.pipe()
        env = child_env(os.environ)
        try:
            self.proc = _spawner.popen(
                [sys.executable, str(Path(__file__).with_name("worker.py")), self.slot_path, str(w), libpath],
                stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, pass_fds=(w,),
                env=env, start_new_session=True, preexec_fn=die_with_parent())
        finally:
            os.close(w)
        self._r = r
        self._buf = b""
        interrupt.register(self.proc)
        self.seq = 0
        #: the committed state this worker's instance holds (set by LibraryRunner.committed):
        #: {"token", "restart", "ident", "plan"}, or None
        self.held = None
        #: (token, ResidentPlan) of the last run the worker kept, until its commit confirms it
        self.kept = None
        #: a restore request sent without waiting for its reply (:meth:`submit`): (seq, link to
        #: remove once done or None), settled (:meth:`settle`) before the worker runs anything else
        self.pending = None
        self.rss_kb = 0
        self.hwm_kb = 0
        self.runs = 0
        try:
            hello = self._reply(start_timeout)
        except (WorkerDied, TimeoutError):
            self.close()
            raise DEMError(f"the LIGGGHTS library worker did not start (exit code {self.proc.returncode}); "
                           f"{library.INSTALL_HINT}") from None
        if not hello.get("ready"):
            self.close()
            raise DEMError(hello.get("error", "the LIGGGHTS library worker did not start"))
        self.pid = hello["pid"]
        self.malloc_tuned = bool(hello.get("malloc_tuned"))
        self.rss_kb = self.hwm_kb = int(hello.get("rss_kb", 0))

    def alive(self) -> bool:
        return self.proc.poll() is None

    def index(self) -> tuple[int, int]:
        """(run sequence, index of the command being executed) from the shared slot."""
        self._slot.seek(0)
        return struct.unpack("qq", self._slot.read(16))

    def _reply(self, timeout: float | None) -> dict:
        end = None if timeout is None else time.monotonic() + timeout
        while b"\n" not in self._buf:
            left = None if end is None else max(end - time.monotonic(), 0.0)
            ready, _, _ = select.select([self._r], [], [], left)
            if not ready:
                raise TimeoutError
            chunk = os.read(self._r, 65536)
            if not chunk:                              # the worker ended
                self.proc.wait()
                raise WorkerDied(self.proc.returncode, self.index())
            self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        return json.loads(line)

    def _send(self, directory: Path, deck: str, log: str, screen: str, resume: dict | None,
              keep: str | None) -> None:
        self.seq += 1
        req = {"op": "run", "seq": self.seq, "dir": str(Path(directory).resolve()), "deck": deck, "log": log,
               "screen": screen, "resume": resume, "keep": keep}
        try:
            self.proc.stdin.write((json.dumps(req) + "\n").encode())
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            self.proc.wait()
            raise WorkerDied(self.proc.returncode, self.index()) from None

    def _account(self, rep: dict, restore: bool = False) -> dict:
        with pool.lock:      # the workers' CPU [s]: decks (in their `run` commands) and restores
            if restore:
                pool.cpu_restores_s += float(rep.get("cpu_s", 0.0))
            else:
                pool.cpu_decks_s += float(rep.get("cpu_s", 0.0))
                pool.cpu_run_s += float(rep.get("cpu_run_s", 0.0))
        self.runs += 1
        self.rss_kb, self.hwm_kb = int(rep.get("rss_kb", 0)), max(self.hwm_kb, int(rep.get("hwm_kb", 0)))
        self.rss_after_clear_kb = int(rep.get("rss_after_clear_kb", 0))
        return rep

    def run(self, directory: Path, deck: str, log: str, screen: str, timeout: float | None,
            resume: dict | None = None, keep: str | None = None) -> dict:
        """Run ``deck`` (or, with ``resume`` = {"file", "token"}, the continuation ``file`` if the instance
        still holds the state kept under ``token``); ``keep``: a token under which the end state stays
        in the instance (worker.py). A restore still pending (:meth:`submit`) is settled first."""
        if self.pending is not None and not self.settle(timeout):
            raise WorkerDied(self.proc.returncode, self.index())
        # what it runs (for tests and messages): the continuation if it resumes a held cell
        self.directory, self.deck = Path(directory), (resume["file"] if resume else deck)
        self._send(directory, deck, log, screen, resume, keep)
        return self._account(self._reply(timeout))

    def submit(self, directory: Path, deck: str, log: str, screen: str, keep: str, link: Path | None = None):
        """Send the run of ``deck`` (a restore: :func:`multiscale.dem.deck.restore_deck`) with ``keep`` and
        return at once: the worker runs it while the parent goes on; :meth:`settle` takes its reply.
        ``link``: a file to remove once it ran (the hard link to the restart it reads)."""
        self._send(directory, deck, log, screen, None, keep)
        self.pending = (self.seq, link)

    def settle(self, timeout: float | None = None) -> bool:
        """Wait for the reply of a pending restore (:meth:`submit`), usually there already: on success
        the instance holds what :attr:`held` / :attr:`kept` say; otherwise they are cleared (the next
        run reloads). False if the worker died or timed out (then it is closed)."""
        if self.pending is None:
            return self.alive()
        _, link = self.pending
        self.pending = None
        try:
            rep = self._account(self._reply(timeout), restore=True)
        except (WorkerDied, TimeoutError):
            rep = None
        _unlink(link)
        if rep is None or not rep.get("ok") or not rep.get("held"):
            self.held = self.kept = None
            with pool.lock:
                pool.restores_failed += 1
        if rep is None:
            self.close(kill=True)
            return False
        return True

    def close(self, kill: bool = False):
        if getattr(self, "_closed", False):
            return
        self._closed = True
        if self.alive():
            try:
                if kill:
                    raise OSError
                self.proc.stdin.write(b'{"op": "quit"}\n')
                self.proc.stdin.flush()
                self.proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                interrupt.kill_child(self.proc)
                self.proc.wait()
        interrupt.unregister(self.proc)
        if self.pending is not None:   # a restore sent but not settled: its link is not needed any more
            _unlink(self.pending[1])    # (the process is gone: it ran the restore before the quit, or was killed)
            self.pending = None
        for f in (self.proc.stdin, self._slot):
            try:
                f.close()
            except OSError:
                pass
        try:
            os.close(self._r)
        except OSError:
            pass
        for p in (self.slot_path, self.slot_path + ".in"):
            try:
                os.unlink(p)
            except OSError:
                pass


def _unlink(path: Path | None) -> None:
    """Remove a restore's hard link to its restart (None or already gone: nothing)."""
    if path is not None:
        try:
            os.unlink(path)
        except OSError:
            pass


class WorkerPool:
    """Idle workers, handed out one per running cell; grows with the cells that run at once."""

    def __init__(self):
        self.lock = threading.Lock()
        self.idle: list[Worker] = []
        self.busy: set = set()
        self.started = 0
        self.replaced = 0
        self.peak_workers = 0
        self.peak_rss_kb = 0          # the largest worker resident size seen at the end of a deck
        self.peak_total_kb = 0        # the largest sum of the workers' resident sizes
        self.evicted = 0
        self.evicted_resident = 0     # workers closed for memory while holding a resident cell
        self.resumed = 0              # runs continued in a worker that held their start state
        self.reloaded = 0             # runs that could have continued but reloaded the committed restart
        self.restores = 0             # committed states restored in a worker after a probe or a fused run
        self.restores_failed = 0      # ... of which the worker did not end holding the state
        self.restores_wasted = 0      # ... of which the cell's next run could not continue (worker taken)
        self.restores_skipped = 0     # restores not sent: the cell's last one was wasted (RESTORE_BACKOFF)
        self.cpu_decks_s = 0.0        # the workers' CPU seconds in decks (replies' cpu_s) ...
        self.cpu_run_s = 0.0          # ... of which in their `run` commands (time stepping, run set-up)
        self.cpu_restores_s = 0.0     # ... and in restores (off the critical path)

    def acquire(self, prefer: Worker | None = None, directory: Path | None = None, deck: str | None = None,
                grow: bool = False) -> Worker:
        """A worker for one run: ``prefer`` (the one holding the caller's cell) if it is idle and alive;
        else an idle one holding no cell; else, with ``grow`` (a cell that was resident before), a new
        one while there are fewer than :attr:`Settings.resident_workers` workers and their memory,
        with one more, stays within the budget (so that the cells held
        by idle workers stay resident); else the least recently used idle worker (its cell is evicted:
        it reloads from its committed restart when it next runs); a new one if none is idle.
        ``directory``/``deck``: what it is about to run (set before it counts as busy, for messages
        and tests)."""
        with self.lock:
            for w in [x for x in self.idle if not x.alive()]:
                self.idle.remove(w)
                w.close()
                self.replaced += 1
            w = None
            if prefer is not None and prefer in self.idle:
                w = prefer
            elif self.idle:
                w = next((x for x in self.idle if x.held is None and x.kept is None), None)
                if w is None and grow and len(self.idle) + len(self.busy) < settings.resident_workers:
                    total = sum(x.rss_kb for x in self.idle) + sum(x.rss_kb for x in self.busy)
                    one = max(self.peak_rss_kb, 128 * 1024)
                    if total + one > settings.memory_budget_mb * 1024.0:
                        w = self.idle[0]
                elif w is None:
                    w = self.idle[0]
            if w is not None:
                self.idle.remove(w)
                w.directory, w.deck = directory, deck
                self.busy.add(w)
                return w
        w = Worker(settings.library)
        w.directory, w.deck = directory, deck
        with self.lock:
            self.started += 1
            self.busy.add(w)
            self.peak_workers = max(self.peak_workers, len(self.busy) + len(self.idle))
        return w

    def release(self, w: Worker, dead: bool = False):
        with self.lock:
            self.busy.discard(w)
            if dead or not w.alive():
                self.replaced += 1
                drop = [w]
            else:
                self.peak_rss_kb = max(self.peak_rss_kb, w.rss_kb)
                self.idle.append(w)
                drop = []
                total = sum(x.rss_kb for x in self.idle) + sum(x.rss_kb for x in self.busy)
                self.peak_total_kb = max(self.peak_total_kb, total)
                # memory budget: close idle workers (largest first) while over it
                budget = settings.memory_budget_mb * 1024.0
                while total > budget and self.idle:
                    x = max(self.idle, key=lambda y: y.rss_kb)
                    self.idle.remove(x)
                    total -= x.rss_kb
                    drop.append(x)
                    self.evicted += 1
                    self.evicted_resident += x.held is not None or x.kept is not None
        for x in drop:
            x.close(kill=dead)

    def start(self, n: int) -> None:
        """Start workers until at least ``n`` are idle (each ~0.3 s, once): a warm pool, e.g. for a
        benchmark that runs cells of both library paths in turn."""
        with self.lock:
            k = n - len(self.idle)
        for _ in range(max(k, 0)):
            w = Worker(settings.library)
            with self.lock:
                self.started += 1
                self.idle.insert(0, w)
                self.peak_workers = max(self.peak_workers, len(self.busy) + len(self.idle))

    def shutdown(self):
        with self.lock:
            ws, self.idle = self.idle, []
        for w in ws:
            w.close()

    def live_cpu_s(self) -> float:
        """CPU seconds [s] so far of the workers still running: they are waited for only when closed, so
        until then their LIGGGHTS work is not in ``os.times()`` (:func:`multiscale.clock.cpu_s` adds it)."""
        with self.lock:
            ws = list(self.idle) + list(self.busy)
        return sum(process_cpu_s(w.proc.pid) for w in ws if w.proc.returncode is None)

    def stats(self) -> dict:
        with self.lock:
            return {"workers_started": self.started, "workers_replaced": self.replaced,
                    "workers_peak": self.peak_workers, "workers_closed_for_memory": self.evicted,
                    "worker_peak_rss_mb": self.peak_rss_kb / 1024.0,
                    "workers_peak_total_rss_mb": self.peak_total_kb / 1024.0,
                    "resident_runs": self.resumed, "resident_reloads": self.reloaded,
                    "resident_restores": self.restores, "resident_restores_failed": self.restores_failed,
                    "resident_restores_wasted": self.restores_wasted,
                    "resident_restores_skipped": self.restores_skipped,
                    "worker_cpu_decks_s": self.cpu_decks_s, "worker_cpu_run_s": self.cpu_run_s,
                    "worker_cpu_restores_s": self.cpu_restores_s,
                    "workers_closed_holding_a_cell": self.evicted_resident}


pool = WorkerPool()
atexit.register(pool.shutdown)
register_live_children(pool.live_cpu_s)


#: callables giving more engines' pool statistics for :func:`memory_summary` (the YADE workers,
#: multiscale.yade.engine, which this package does not import)
_EXTRA_STATS: list = []


def register_stats(fn) -> None:
    """Add ``fn()`` (a dict) to :func:`memory_summary`."""
    _EXTRA_STATS.append(fn)


def memory_summary() -> dict:
    """Peak memory of this run so far, for the scenario summaries: the engine, this Python process's
    peak resident size, the largest waited-for child (``liggghts`` processes of the process engine,
    ended workers), and the library workers' peaks (MB)."""
    me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    ch = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    out = {"engine": settings.engine, "memory_budget_mb": settings.memory_budget_mb,
           "python_peak_rss_mb": me, "children_peak_rss_mb": ch}
    out.update(pool.stats())
    for fn in _EXTRA_STATS:
        out.update(fn())
    return out


# -- the runner ---------------------------------------------------------------------------------------
def _identity(path) -> tuple | None:
    """(inode, size, mtime [ns]) of a committed restart: a held state is resumed only while its file is
    the very one committed (a folder re-created under the same name has other files)."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_ino, st.st_size, st.st_mtime_ns)


#: restore opportunities a cell skips after a wasted restore (:attr:`LibraryRunner.restore_skip`)
RESTORE_BACKOFF = 7


class LibraryRunner(LiggghtsRunner):
    """:class:`LiggghtsRunner` whose :meth:`run` hands the deck to a library worker.

    One runner per cell (:func:`multiscale.dem.runner.make_runner`), so it remembers the worker that
    ran the cell's last kept deck (:attr:`worker`): the cell's next run asks the pool for that worker
    (affinity) and, if its instance still holds the cell's committed state
    (:meth:`committed` confirmed it) and the new deck has the same set-up
    (:func:`multiscale.dem.deck.resident_plan`), runs only the continuation, written to
    ``resume.lmp`` beside the whole deck ``in.lmp``."""

    engine = "library"

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.worker: Worker | None = None
        self.last_resumed = False
        #: a restore was sent after this cell's last run (:meth:`_restore`): its next run tells whether
        #: it was used (continued) or wasted (the worker was taken by another cell meanwhile)
        self.restore_sent = False
        #: restore opportunities to skip: after a wasted restore, the next RESTORE_BACKOFF are skipped
        #: (a farm with more cells in turn than workers would otherwise restore every cell for nothing)
        self.restore_skip = 0
        #: the token of a restore of a fused run's end state still awaiting that run's commit
        #: (:meth:`committed` clears it); still set at the cell's next run: that run was not committed
        self.unconfirmed: str | None = None
        #: False: never restore after this runner's runs (its cell object serves one run only, e.g. a farm's
        #: cell opened on another rank: a fresh runner next time has no affinity, so a restore is wasted)
        self.restores = True

    def calculate(self, directory: Path, text: str, timeout: float | None = None, progress=None,
                  keep: bool = False, restore: str | None = None) -> RunResult:
        """write_input + run + read_results; ``keep``: the deck's end state is about to be committed
        (an advance), so its worker may keep it resident until :meth:`committed`. ``restore``: the deck
        ends away from the committed state; after it, the worker restores the committed state in
        memory while the parent goes on (:meth:`_restore`): ``"start"`` (a probe: the restart the deck
        read is still the committed state) or ``"commit"`` (a fused advance+probe: the ``out.restart``
        it wrote, once :meth:`committed` confirms it)."""
        p = self.write_input(directory, text)
        plan = resident_plan(text) if settings.resident else None
        log, dt = self.run(p, timeout, progress, plan=plan, keep=keep and plan is not None,
                           restore=restore if plan is not None else None, text=text)
        thermo, conv, txt = self.read_results(log)
        if len(thermo["step"]) == 0:
            raise DEMError(f"LIGGGHTS printed no thermo rows\ndeck: {p}\nlog tail:\n{log_tail(log)}")
        if self.last_resumed:
            first_row_as_from_restart(thermo)
        return RunResult(p, log, thermo, conv, dt, txt, resumed=self.last_resumed)

    def committed(self, rundir: Path, restart: Path) -> None:
        """The end state of the run in ``rundir`` is now the committed state ``restart``: if the worker
        kept it, it holds the cell from now on (its next run may continue in memory)."""
        mine = str((Path(rundir) / self.input_name).resolve()) + "#"
        if self.unconfirmed is not None and self.unconfirmed.startswith(mine):
            self.unconfirmed = None    # the run whose end state the restore holds is committed
        w = self.worker
        if w is None or w.kept is None or not w.alive():
            return
        cell = str(Path(rundir).resolve().parent) + os.sep      # this cell's runs/ (one folder per run)
        with pool.lock:      # not if another cell's run has taken the worker meanwhile (what it kept stays)
            if w not in pool.idle or w.kept is None or not w.kept[0].startswith(cell):
                return
            token, plan = w.kept
            w.kept = None    # (this cell's: this run's end state, held from now on, or an older run's, dropped)
            if token.startswith(mine):
                w.held = {"token": token, "restart": str(Path(restart).resolve()), "ident": _identity(restart),
                          "plan": plan}

    def _resume(self, w: Worker, plan, wd: Path) -> dict | None:
        """The ``resume`` request for ``w`` if it holds this deck's start state with the same set-up."""
        h = w.held
        if plan is None or h is None:
            return None
        start = str(Path(plan.start).resolve())
        if h["restart"] != start or h["ident"] != _identity(start) or h["plan"].signature != plan.signature:
            return None
        (wd / "resume.lmp").write_text(plan.continuation(h["plan"]))
        return {"file": "resume.lmp", "token": h["token"]}

    def _restore_used(self, prefer: Worker | None, resumed: bool) -> None:
        """At the cell's run after a restore: was the restore used? Not if the run it followed was never
        committed (a fused run refused after it ran: :attr:`unconfirmed`): it held that run's end state,
        dropped now from ``prefer`` (the worker) if still there; the run reloads, and nothing was wasted by
        another cell. Else, not continued (``resumed`` False): another cell took the worker first, so the
        restore was wasted and the cell skips its next :data:`RESTORE_BACKOFF` restores."""
        self.restore_sent = False
        stale, self.unconfirmed = self.unconfirmed, None
        with pool.lock:
            if stale is not None:
                if prefer is not None and prefer.kept is not None and prefer.kept[0] == stale:
                    prefer.kept = None
            elif not resumed:
                self.restore_skip = RESTORE_BACKOFF
                pool.restores_wasted += 1

    def _restore(self, w: Worker, plan, deck_path: Path, text: str, how: str) -> None:
        """Send ``w`` the restore of the committed state (:func:`multiscale.dem.deck.restore_deck` of the
        deck just run) without waiting: ``how`` = "start" (the deck's own start, still committed: held at
        once) or "commit" (its ``out.restart``, read through a hard link ``restore.restart`` so that the
        commit's rename cannot race the worker; held once :meth:`committed` confirms the commit)."""
        wd = deck_path.parent
        link = None
        if how == "commit":
            src, link = wd / "out.restart", wd / "restore.restart"
            try:
                if link.exists():
                    link.unlink()
                os.link(src, link)
            except OSError:
                return
            start = str(link.resolve())
        else:
            start = str(Path(plan.start).resolve())
        (wd / "restore.lmp").write_text(restore_deck(text, start))
        rplan = dataclasses.replace(plan, start=start, run="")   # the restored set-up: the deck's own
        token = f"{deck_path.resolve()}#r{w.seq + 1}"
        try:
            w.submit(wd, "restore.lmp", "restore.log", "restore_screen.txt", keep=token, link=link)
        except WorkerDied:
            _unlink(link)
            return
        if how == "commit":
            w.kept = (token, rplan)
            self.unconfirmed = token
        else:
            w.held = {"token": token, "restart": start, "ident": _identity(start), "plan": rplan}
        self.worker = w
        self.restore_sent = True
        with pool.lock:
            pool.restores += 1

    def run(self, deck_path: Path, timeout: float | None = None, progress=None, plan=None,
            keep: bool = False, restore: str | None = None, text: str | None = None) -> tuple[Path, float]:
        deck_path = Path(deck_path)
        wd = deck_path.parent
        log, screen = wd / "log.lammps", wd / "screen.txt"
        if interrupt.stopping():
            raise interrupt.Interrupted(f"run interrupted: {deck_path} not started")
        # (the worker reads and checks the deck itself: the parent reads it only to name a failing command)
        t0 = time.perf_counter()
        # affinity: the worker that holds this cell; a cell that was resident before may have a new
        # worker rather than evict another held cell (WorkerPool.acquire)
        prefer = self.worker
        h = prefer.held if prefer is not None else None
        mine = h is not None and plan is not None and h["restart"] == str(Path(plan.start).resolve())
        w = pool.acquire(prefer=prefer if mine else None, directory=wd, deck=deck_path.name,
                         grow=prefer is not None and plan is not None)
        if not w.settle(timeout or self.timeout):   # a restore it was still running (usually done)
            pool.release(w, dead=True)
            w = pool.acquire(directory=wd, deck=deck_path.name)
        resume = self._resume(w, plan, wd)
        if self.restore_sent and plan is not None:
            self._restore_used(prefer, resume is not None)
        w.held, w.kept = None, None            # whatever happens now, the instance's state is this run's
        token = f"{deck_path.resolve()}#{w.seq + 1}" if keep else None
        self.last_resumed = False
        if plan is not None:
            with pool.lock:
                if resume is not None:
                    pool.resumed += 1
                else:
                    pool.reloaded += 1
        watch = LogWatch(log, progress) if progress is not None else None
        dead = False
        limit = timeout or self.timeout
        try:
            rep = w.run(wd, deck_path.name, log.name, screen.name, limit, resume=resume, keep=token)
            if token is not None and rep.get("ok") and rep.get("held"):
                w.kept, self.worker = (token, plan), w       # (before the worker is handed back)
            elif (restore is not None and text is not None and rep.get("ok") and not rep.get("fatal")
                  and self.restores):
                if self.restore_skip > 0:
                    self.restore_skip -= 1
                    self.worker = None                       # nothing of this cell stays: no affinity
                    with pool.lock:
                        pool.restores_skipped += 1
                else:
                    self._restore(w, plan, deck_path, text, restore)   # (before the worker is handed back)
        except TimeoutError:
            dead = True
            w.close(kill=True)
            raise DEMError(f"LIGGGHTS timed out after {limit:g} s (library worker killed)\n"
                           f"deck: {deck_path}\nlog tail:\n{log_tail(log)}") from None
        except WorkerDied as e:
            dead = True
            if interrupt.stopping():
                raise interrupt.Interrupted(f"run interrupted: {deck_path} killed") from None
            ran = wd / resume["file"] if resume is not None else deck_path
            raise self._died(ran, library.deck_commands(ran.read_text()), e, log, screen) from None
        except BaseException:      # KeyboardInterrupt while waiting: the worker ends with us
            dead = True
            w.close(kill=True)
            raise
        finally:
            if watch is not None:
                watch.stop()
            pool.release(w, dead=dead)
        if not rep.get("ok"):
            raise DEMError(f"LIGGGHTS library run failed: {rep.get('error')}\ndeck: {deck_path}\n"
                           f"log tail:\n{log_tail(log)}")
        self.last_resumed = bool(rep.get("resumed"))
        dt = time.perf_counter() - t0
        text = log.read_text(errors="replace") if log.exists() else ""
        bad = [ln for ln in text.splitlines() if ln.startswith("ERROR")]
        if bad:
            raise DEMError(f"LIGGGHTS failed: {bad[0]}\ndeck: {deck_path}\nlog tail:\n{log_tail(log)}")
        return log, dt

    @staticmethod
    def _died(deck_path: Path, commands, e: WorkerDied, log: Path, screen: Path) -> DEMError:
        rc = e.returncode
        how = f"killed by signal {-rc}" if rc is not None and rc < 0 else f"exited with code {rc}"
        _, k = e.index
        if 0 <= k < len(commands):
            line, cmd = commands[k]
            where = f"command {k + 1} of {len(commands)} ({deck_path.name} line {line}): {cmd.strip()}"
        elif k == -1:
            where = "before the first command"
        else:
            where = "after the last command"
        _, what, tail = failure_report(log, screen, f"the library worker {how}")
        return DEMError(f"LIGGGHTS failed: {what}\nthe library worker {how} during {where}\n"
                        f"deck: {deck_path}\nlog tail:\n{tail}")
