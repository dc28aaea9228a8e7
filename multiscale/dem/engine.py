"""The engine under :class:`multiscale.dem.cell.DEMCell`: how a cell's decks are run.

Two engines run the very same deck (the text :mod:`multiscale.dem.deck` writes to ``in.lmp`` in the
run directory, which can still be run by hand with ``liggghts -in in.lmp``) and leave the same files
(``log.lammps``, ``screen.txt``, the restart) for the cell to read:

* ``"process"``: one ``liggghts`` process per run (:class:`multiscale.dem.runner.LiggghtsRunner`);
* ``"library"`` (the default): the deck runs command by command in a LIGGGHTS instance held by a
  long-lived worker process (:mod:`multiscale.dem.worker`, :mod:`multiscale.dem.library`). No cell
  lives in a worker between runs: each deck starts from the cell's committed restart (or its
  ``read_data`` file), as with a fresh process, and the worker ``clear``-s the instance afterwards.
  This saves the process start, the Open MPI singleton start and the library loading of every run.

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
:meth:`multiscale.coupling.law.DEMCellLaw._map`) and keeps its idle workers within the memory budget:
after each run, while the workers' resident memory exceeds :data:`Settings.memory_budget_mb`, idle
workers are closed (a new one costs ~0.3 s).

The engine is a run-level setting, not a property of a packing: :func:`configure` (the scenario kinds
call it with their ``engine`` key), read when a cell is constructed (:func:`multiscale.dem.runner.
make_runner`).
"""
from __future__ import annotations

import atexit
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
from .runner import LiggghtsRunner, LogWatch, child_env, die_with_parent, failure_report, log_tail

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

    def __post_init__(self):
        if not self.memory_budget_mb:
            self.memory_budget_mb = _default_budget_mb()


settings = Settings()


def configure(engine: str | None = None, *, memory_budget_mb: float | None = None) -> Settings:
    """Set the run-level engine (``"library"`` or ``"process"``) and/or the memory budget [MB]."""
    if engine is not None:
        if engine not in ENGINES:
            raise DEMError(f"DEM engine must be one of {ENGINES}, got {engine!r}")
        settings.engine = engine
    if memory_budget_mb is not None:
        if not memory_budget_mb > 0:
            raise DEMError(f"DEM memory budget must be > 0 MB, got {memory_budget_mb!r}")
        settings.memory_budget_mb = float(memory_budget_mb)
    return settings


@contextmanager
def using(engine: str):
    """``with using("process"): ...``: cells constructed inside run on that engine."""
    old = settings.engine
    configure(engine)
    try:
        yield settings
    finally:
        settings.engine = old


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

    def run(self, directory: Path, deck: str, log: str, screen: str, timeout: float | None) -> dict:
        self.seq += 1
        self.directory, self.deck = Path(directory), deck     # what it runs (for tests and messages)
        req = {"op": "run", "seq": self.seq, "dir": str(Path(directory).resolve()), "deck": deck, "log": log,
               "screen": screen}
        try:
            self.proc.stdin.write((json.dumps(req) + "\n").encode())
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            self.proc.wait()
            raise WorkerDied(self.proc.returncode, self.index()) from None
        rep = self._reply(timeout)
        self.runs += 1
        self.rss_kb, self.hwm_kb = int(rep.get("rss_kb", 0)), max(self.hwm_kb, int(rep.get("hwm_kb", 0)))
        self.rss_after_clear_kb = int(rep.get("rss_after_clear_kb", 0))
        return rep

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

    def acquire(self) -> Worker:
        with self.lock:
            while self.idle:
                w = self.idle.pop()
                if w.alive():
                    self.busy.add(w)
                    return w
                w.close()
                self.replaced += 1
        w = Worker(settings.library)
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
        for x in drop:
            x.close(kill=dead)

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
                    "workers_peak_total_rss_mb": self.peak_total_kb / 1024.0}


pool = WorkerPool()
atexit.register(pool.shutdown)
register_live_children(pool.live_cpu_s)


def memory_summary() -> dict:
    """Peak memory of this run so far, for the scenario summaries: the engine, this Python process's
    peak resident size, the largest waited-for child (``liggghts`` processes of the process engine,
    ended workers), and the library workers' peaks (MB)."""
    me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    ch = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    out = {"engine": settings.engine, "memory_budget_mb": settings.memory_budget_mb,
           "python_peak_rss_mb": me, "children_peak_rss_mb": ch}
    out.update(pool.stats())
    return out


# -- the runner ---------------------------------------------------------------------------------------
class LibraryRunner(LiggghtsRunner):
    """:class:`LiggghtsRunner` whose :meth:`run` hands the deck to a library worker."""

    engine = "library"

    def run(self, deck_path: Path, timeout: float | None = None, progress=None) -> tuple[Path, float]:
        deck_path = Path(deck_path)
        wd = deck_path.parent
        log, screen = wd / "log.lammps", wd / "screen.txt"
        if interrupt.stopping():
            raise interrupt.Interrupted(f"run interrupted: {deck_path} not started")
        # (the worker reads and checks the deck itself: the parent reads it only to name a failing command)
        t0 = time.perf_counter()
        w = pool.acquire()
        watch = LogWatch(log, progress) if progress is not None else None
        dead = False
        limit = timeout or self.timeout
        try:
            rep = w.run(wd, deck_path.name, log.name, screen.name, limit)
        except TimeoutError:
            dead = True
            w.close(kill=True)
            raise DEMError(f"LIGGGHTS timed out after {limit:g} s (library worker killed)\n"
                           f"deck: {deck_path}\nlog tail:\n{log_tail(log)}") from None
        except WorkerDied as e:
            dead = True
            if interrupt.stopping():
                raise interrupt.Interrupted(f"run interrupted: {deck_path} killed") from None
            raise self._died(deck_path, library.deck_commands(deck_path.read_text()), e, log, screen) from None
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
            where = f"command {k + 1} of {len(commands)} (in.lmp line {line}): {cmd.strip()}"
        elif k == -1:
            where = "before the first command"
        else:
            where = "after the last command"
        _, what, tail = failure_report(log, screen, f"the library worker {how}")
        return DEMError(f"LIGGGHTS failed: {what}\nthe library worker {how} during {where}\n"
                        f"deck: {deck_path}\nlog tail:\n{tail}")
