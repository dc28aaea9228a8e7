"""How a YADE cell's scripts run: one ``yade`` process per run, or long-lived YADE workers.

The engine is the run-level setting of the LIGGGHTS cells, :mod:`multiscale.dem.engine`
(``[dem] engine`` / ``[cell] engine`` / ``[material.R.dem] engine``, :func:`multiscale.dem.engine.configure`),
read when a cell is constructed (:func:`make_runner`):

* ``"process"``: :class:`multiscale.yade.runner.YadeRunner`, ``yade -n -x -j1 script.py`` per run;
* ``"library"`` (the default): :class:`WorkerRunner`, the same ``script.py`` (written to the run folder
  as before, still runnable by hand) run by a long-lived ``yade -n -x -j1 worker.py`` process
  (:mod:`multiscale.yade.worker`), which saves YADE's start (the Python and YADE import: 1.6-1.8 CPU s
  and 250 MB measured per process, docs/yade.md). Per request the worker changes into the run folder,
  sends fds 1 and 2 to its ``log.txt``, resets the scene (``O.reset()``) and ``__main__``'s namespace,
  and executes the script; the parent then decides success exactly as for a process
  (:func:`multiscale.yade.runner.failure`: traceback, ``MultiscaleFailure``, exit code, no
  ``result.json``). The cells' committed states are bit for bit those of the process engine
  (tests/test_yade_worker.py).

A worker that dies during a run (a crash in YADE's C++ code, a kill) or overruns the timeout (it is
killed) raises :class:`multiscale.errors.DEMError` naming how it ended, the script and the log tail; it
is dropped from the pool and the next run starts a new one. A failed run commits nothing (the cell
commits after success, :mod:`multiscale.yade.cell`), so a retry reruns from the committed state.

Pool: the coupled farm runs cells on threads (:mod:`multiscale.coupling.farm`); each run takes an idle
worker or starts one, so the pool grows to the number of runs at once and no further. Workers are
started from the LIGGGHTS engine's spawner thread (their parent-death signal fires with this process
only), lead sessions of their own, are registered with :mod:`multiscale.interrupt` for their life
(Ctrl-C kills them) and are shut down at exit. Their CPU seconds reach :func:`multiscale.clock.cpu_s`
while they live (:func:`multiscale.clock.register_live_children`); :meth:`WorkerPool.stats` gives the
counts, the CPU of the scripts and the peak resident size, also in
:func:`multiscale.dem.engine.memory_summary` (``yade_*`` keys).
"""
from __future__ import annotations

import atexit
import json
import os
import select
import subprocess
import tempfile
import threading
import time
from pathlib import Path

from .. import interrupt
from ..clock import process_cpu_s, register_live_children
from ..dem import engine as dem_engine
from ..dem.runner import child_env, die_with_parent, log_tail
from ..errors import DEMError
from .runner import YadeRunner, failure

WORKER_SCRIPT = Path(__file__).with_name("worker.py")
#: s, a worker's start (YADE's import: 1.6-1.8 CPU s measured, more wall on a loaded machine)
START_TIMEOUT = 120.0


class WorkerDied(Exception):
    def __init__(self, returncode):
        super().__init__(returncode)
        self.returncode = returncode


class Worker:
    """Parent side of one ``yade -n -x -j1 worker.py`` process."""

    def __init__(self, exe: str, threads: int = 1, start_timeout: float = START_TIMEOUT):
        r, w = os.pipe()
        # without the variables of an MPI job this process may be a rank of (YADE's launcher would run in
        # its MPI mode), one OpenMP thread, no display
        env = dict(child_env(os.environ), OMP_NUM_THREADS=str(threads), MPLBACKEND="Agg")
        env.pop("DISPLAY", None)
        # the launcher's banner and anything printed before the worker redirects its output
        self.start_log = tempfile.NamedTemporaryFile(prefix="multiscale_yade_worker_", suffix=".log", delete=False)
        try:
            self.proc = dem_engine.spawn(
                [exe, "-n", "-x", f"-j{threads}", str(WORKER_SCRIPT), str(w)], stdin=subprocess.PIPE,
                stdout=self.start_log, stderr=subprocess.STDOUT, pass_fds=(w,), env=env, cwd=tempfile.gettempdir(),
                start_new_session=True, preexec_fn=die_with_parent())
        finally:
            os.close(w)
            self.start_log.close()
        self._r, self._buf, self.seq, self.runs = r, b"", 0, 0
        self.rss_kb = self.hwm_kb = 0
        interrupt.register(self.proc)
        try:
            hello = self._reply(start_timeout)
        except (WorkerDied, TimeoutError):
            tail = log_tail(Path(self.start_log.name))
            self.close(kill=True)
            raise DEMError(f"the YADE worker did not start (exit code {self.proc.returncode}); "
                           f"`{exe} -n -x {WORKER_SCRIPT}` printed:\n{tail}") from None
        self.pid = int(hello["pid"])
        self.rss_kb = self.hwm_kb = int(hello.get("rss_kb", 0))

    def alive(self) -> bool:
        return self.proc.poll() is None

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
                raise WorkerDied(self.proc.returncode)
            self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        return json.loads(line)

    def run(self, script: Path, timeout: float | None) -> dict:
        """Run ``script`` (in its folder, output to its ``log.txt``): the worker's reply."""
        self.seq += 1
        req = {"op": "run", "seq": self.seq, "dir": str(script.parent.resolve()), "script": script.name,
               "log": "log.txt"}
        try:
            self.proc.stdin.write((json.dumps(req) + "\n").encode())
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            self.proc.wait()
            raise WorkerDied(self.proc.returncode) from None
        rep = self._reply(timeout)
        self.runs += 1
        self.rss_kb, self.hwm_kb = int(rep.get("rss_kb", 0)), max(self.hwm_kb, int(rep.get("hwm_kb", 0)))
        return rep

    def close(self, kill: bool = False) -> None:
        if getattr(self, "_closed", False):
            return
        self._closed = True
        if self.alive():
            try:
                if kill:
                    raise OSError
                self.proc.stdin.write(b'{"op": "quit"}\n')
                self.proc.stdin.flush()
                self.proc.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired):
                interrupt.kill_child(self.proc)
                self.proc.wait()
        interrupt.unregister(self.proc)
        for f in (lambda: self.proc.stdin.close(), lambda: os.close(self._r), lambda: os.unlink(self.start_log.name)):
            try:
                f()
            except OSError:
                pass


class WorkerPool:
    """Idle YADE workers, one handed out per run; grows with the runs at once."""

    def __init__(self):
        self.lock = threading.Lock()
        self.idle: list[Worker] = []
        self.busy: set = set()
        self.started = self.replaced = self.peak_workers = self.runs = 0
        self.peak_rss_kb = 0
        self.cpu_scripts_s = 0.0     # the workers' CPU seconds in the scripts they ran (replies' cpu_s)

    def acquire(self, exe: str, threads: int = 1) -> Worker:
        with self.lock:
            for w in [x for x in self.idle if not x.alive()]:
                self.idle.remove(w)
                w.close()
                self.replaced += 1
            if self.idle:
                w = self.idle.pop()
                self.busy.add(w)
                return w
        w = Worker(exe, threads)
        with self.lock:
            self.started += 1
            self.busy.add(w)
            self.peak_workers = max(self.peak_workers, len(self.busy) + len(self.idle))
        return w

    def release(self, w: Worker, dead: bool = False, rep: dict | None = None) -> None:
        with self.lock:
            self.busy.discard(w)
            if rep is not None:
                self.runs += 1
                self.cpu_scripts_s += float(rep.get("cpu_s", 0.0))
                self.peak_rss_kb = max(self.peak_rss_kb, w.rss_kb)
            if dead or not w.alive():
                self.replaced += 1
            else:
                self.idle.append(w)
                return
        w.close(kill=True)

    def start(self, n: int, exe: str = "yade") -> None:
        """Start workers until at least ``n`` are idle (a warm pool, e.g. for a benchmark)."""
        exe = YadeRunner(exe).executable()
        with self.lock:
            k = n - len(self.idle)
        for _ in range(max(k, 0)):
            w = Worker(exe)
            with self.lock:
                self.started += 1
                self.idle.append(w)
                self.peak_workers = max(self.peak_workers, len(self.busy) + len(self.idle))

    def shutdown(self) -> None:
        with self.lock:
            ws, self.idle = self.idle, []
        for w in ws:
            w.close()

    def live_cpu_s(self) -> float:
        """CPU seconds [s] so far of the live workers (not yet in ``os.times()``: see multiscale.clock)."""
        with self.lock:
            ws = list(self.idle) + list(self.busy)
        return sum(process_cpu_s(w.proc.pid) for w in ws if w.proc.returncode is None)

    def stats(self) -> dict:
        with self.lock:
            return {"yade_workers_started": self.started, "yade_workers_replaced": self.replaced,
                    "yade_workers_peak": self.peak_workers, "yade_worker_runs": self.runs,
                    "yade_worker_cpu_scripts_s": self.cpu_scripts_s,
                    "yade_worker_peak_rss_mb": self.peak_rss_kb / 1024.0}


pool = WorkerPool()
atexit.register(pool.shutdown)
register_live_children(pool.live_cpu_s)
dem_engine.register_stats(pool.stats)


class WorkerRunner(YadeRunner):
    """:class:`YadeRunner` whose :meth:`run` hands the script to a YADE worker of :data:`pool`."""

    engine = "library"

    def run(self, script: Path, timeout: float | None = None) -> tuple[Path, float, float]:
        """Run ``script`` in a worker: ``(log path, wall s, cpu s)``; DEMError on failure (as YadeRunner)."""
        exe = self.executable()
        script = Path(script)
        log, res = script.parent / "log.txt", script.parent / "result.json"
        if res.exists():
            res.unlink()
        if interrupt.stopping():
            raise interrupt.Interrupted(f"run interrupted: {script} not started")
        t0 = time.perf_counter()
        lim = timeout or self.timeout
        w = pool.acquire(exe, self.threads)
        dead, rep = True, None
        try:
            rep = w.run(script, lim)
            dead = False
        except TimeoutError:
            w.close(kill=True)
            raise DEMError(f"YADE timed out after {lim:g} s (the YADE worker was killed; raise the timeout "
                           f"parameter)\nscript: {script}\nlog tail:\n{log_tail(log)}") from None
        except WorkerDied as e:
            if interrupt.stopping():
                raise interrupt.Interrupted(f"run interrupted: {script} killed") from None
            rc = e.returncode
            how = f"was killed by signal {-rc}" if rc is not None and rc < 0 else f"exited with code {rc}"
            raise DEMError(f"YADE failed: the YADE worker (pid {w.pid}) {how} while running the script\n"
                           f"script: {script}\nlog tail:\n{log_tail(log)}") from None
        except BaseException:      # KeyboardInterrupt while waiting: the worker ends with us
            w.close(kill=True)
            raise
        finally:
            pool.release(w, dead=dead, rep=rep)
        wall, cpu = time.perf_counter() - t0, float(rep["cpu_s"])
        what = failure(log, int(rep["returncode"]), res.exists())
        if what:
            raise DEMError(f"YADE failed: {what}\nscript: {script}\nlog tail:\n{log_tail(log)}")
        return log, wall, cpu


def make_runner(binary: str = "yade", timeout: float = 3600.0, engine: str | None = None) -> YadeRunner:
    """The runner of a YADE cell's scripts on ``engine`` (default: the run-level setting of
    :mod:`multiscale.dem.engine`): :class:`WorkerRunner` for ``"library"``, :class:`YadeRunner` for
    ``"process"``."""
    name = engine or dem_engine.settings.engine
    if name == "library":
        return WorkerRunner(binary, timeout)
    if name == "process":
        return YadeRunner(binary, timeout)
    raise DEMError(f"DEM engine must be one of {dem_engine.ENGINES}, got {name!r}")
