"""Running the LIGGGHTS binary, ASE-calculator style: write the input, run, read the results.

:class:`LiggghtsRunner` owns nothing but the binary path and a timeout; each step is its own method
so tests and benchmarks can time or replace them. Every failure raises
:class:`multiscale.errors.DEMError` with the deck path and the tail of the log: a missing binary
(with the install command), a non-zero exit, an ``ERROR`` line, lost atoms, or a timeout.

Children never outlive the run: each LIGGGHTS process leads a session of its own (a terminal's Ctrl-C
goes to the Python process only, which kills the children: :mod:`multiscale.interrupt`) and, on Linux,
gets the parent-death signal SIGKILL (:func:`die_with_parent`), so a SIGKILL of the Python process
ends it too. Once the run is being interrupted no new child is started (:class:`multiscale.interrupt.
Interrupted` instead of a :class:`DEMError`, so a killed cell run is not retried).
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from .. import interrupt
from ..errors import DEMError
from . import deck

#: Open MPI settings for a single-rank run; callers' environment wins. The default point-to-point layer
#: probing costs ~0.2 s of the ~0.4 s start-up of every LIGGGHTS process, and a singleton that is not
#: isolated forks the runtime daemon (with its host-name look-ups): with ``ess_singleton_isolated`` a
#: trivial deck starts in 0.055 s instead of 0.20 s (measured, Open MPI 4.1, Debian 12).
MPI_ENV = {"OMPI_MCA_pml": "ob1", "OMPI_MCA_btl": "self", "OMPI_MCA_ess_singleton_isolated": "1"}

_PARENT_MPI = ("OMPI_", "PMIX_", "PMI_", "ORTE_", "HYDRA_", "OPAL_")
_KEEP = ("OMPI_ALLOW_RUN_AS_ROOT", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM")


def child_env(environ) -> dict:
    """Environment of a LIGGGHTS process: ours plus :data:`MPI_ENV`. When this Python process is itself
    a rank of an MPI job (``mpirun ... multiscale run``), the job's own variables are removed, or the
    child ``liggghts`` (an Open MPI program) would try to join that job and hang."""
    env = dict(environ)
    if "OMPI_COMM_WORLD_SIZE" in env or "PMIX_RANK" in env or "PMI_RANK" in env:
        env = {k: v for k, v in env.items() if not k.startswith(_PARENT_MPI) or k in _KEEP}
    for k, v in MPI_ENV.items():
        env.setdefault(k, v)
    return env


_PR_SET_PDEATHSIG = 1


def _libc_prctl():
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_prctl = _libc_prctl()   # resolved before any fork: the child only calls it


def die_with_parent():
    """``preexec_fn`` of a child (Linux): SIGKILL when the thread that started it dies (also by SIGKILL).
    If the parent already died before the call, the child exits at once. Elsewhere: None."""
    if _prctl is None:
        return None
    parent = os.getpid()

    def preexec():
        _prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != parent:
            os._exit(1)
    return preexec


INSTALL_HINT = ("install it with: apt-get update && DEBIAN_FRONTEND=noninteractive "
                "apt-get install -y --no-install-recommends liggghts")


def log_tail(path: Path, n: int = 25) -> str:
    try:
        lines = Path(path).read_text(errors="replace").splitlines()
    except OSError:
        return "(no log)"
    return "\n".join(lines[-n:])


def failure_report(log: Path, screen: Path, otherwise: str) -> tuple[str | None, str, str]:
    """What a failed LIGGGHTS run says, for both engines: ``(error, what, tail)``. ``error`` is the first
    ``ERROR`` line of the log, else of the screen (None if neither has one); ``what`` is that line, or
    ``otherwise`` (e.g. the exit code), marked ``lost particles:`` for lost atoms; ``tail`` the end of
    the log, or of the screen when the log is empty."""
    text = log.read_text(errors="replace") if log.exists() else ""
    bad = [ln for ln in text.splitlines() if ln.startswith("ERROR")]
    if not bad and screen.exists():
        bad = [ln for ln in screen.read_text(errors="replace").splitlines() if "ERROR" in ln]
    what = bad[0] if bad else otherwise
    if "Lost atoms" in what:
        what = "lost particles: " + what
    return (bad[0] if bad else None), what, (log_tail(log) if text else log_tail(screen))


@dataclass
class RunResult:
    deck: Path
    log: Path
    thermo: dict
    converged: dict
    wall_time: float
    text: str
    #: the library engine continued the run in memory (a resident cell): the first thermo row's mesh
    #: forces are the last ones, not the zeros a run from a restart prints (deck.RESIDENT_FIRST_ROW_ZERO)
    resumed: bool = False


def _thermo_step(line: str) -> int | None:
    """The step of a thermo row (a line of at least 5 numbers, the first the step), else None."""
    tok = line.split()
    if len(tok) < 5 or not tok[0].isdigit():
        return None
    try:
        [float(t) for t in tok[1:]]
    except ValueError:
        return None
    return int(tok[0])


class LogWatch:
    """Calls ``progress(done)``, ``done`` = steps since the first thermo row of the run, with the latest
    thermo row LIGGGHTS has written to ``log`` (its log is written as it runs), polled every
    ``interval`` seconds in a thread, until :meth:`stop`."""

    def __init__(self, log: Path, progress, interval: float = 1.0):
        self.log, self.progress, self.interval = Path(log), progress, float(interval)
        self._stop = threading.Event()
        self._pos = 0
        self._first = None
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _poll(self):
        try:
            with open(self.log, "rb") as f:
                f.seek(self._pos)
                chunk = f.read()
        except OSError:
            return
        cut = chunk.rfind(b"\n") + 1           # whole lines only
        self._pos += cut
        step = None
        for ln in chunk[:cut].decode(errors="replace").splitlines():
            s = _thermo_step(ln)
            if s is not None:
                step = s
                if self._first is None:
                    self._first = s
        if step is not None:
            self.progress(step - self._first)

    def _loop(self):
        while not self._stop.wait(self.interval):
            self._poll()

    def stop(self):
        self._stop.set()
        self._thread.join()


def _rank0() -> bool:
    """True unless this process is a rank > 0 of an MPI job (then progress lines stay silent)."""
    for k in ("OMPI_COMM_WORLD_RANK", "PMIX_RANK", "PMI_RANK"):
        if k in os.environ:
            return os.environ[k] == "0"
    return True


class StepProgress:
    """A ``progress(done)`` callback (:class:`LogWatch`) printing ``[LABEL] step K/N (P %), T s, ~R s
    left`` (or, with no known total, ``step K (at most N), T s``), at most every ``every_s`` seconds or
    ``every_pct`` per cent, none in the first ``quiet_s`` seconds (short runs print nothing); rank 0
    only. The estimate assumes a constant step rate."""

    def __init__(self, label: str, total: int | None, *, at_most: int | None = None, every_s: float = 5.0,
                 every_pct: float = 10.0, quiet_s: float = 3.0, stream=None):
        self.label, self.total, self.at_most = label, total, at_most
        self.every_s, self.every_pct, self.quiet_s = every_s, every_pct, quiet_s
        self.stream = stream
        self.t0 = time.perf_counter()
        self.last_t, self.last_pct = self.t0, 0.0
        self.enabled = _rank0()

    def __call__(self, done: int):
        if not self.enabled:
            return
        import sys
        now = time.perf_counter()
        el = now - self.t0
        pct = 100.0 * done / self.total if self.total else 0.0
        if el < self.quiet_s or (now - self.last_t < self.every_s and pct - self.last_pct < self.every_pct):
            return
        self.last_t, self.last_pct = now, pct
        if self.total:
            left = el * (self.total - done) / done if done > 0 else float("nan")
            msg = f"[{self.label}] step {done}/{self.total} ({pct:.0f} %), {el:.0f} s, ~{left:.0f} s left"
        else:
            msg = f"[{self.label}] step {done}" + (f" (at most {self.at_most})" if self.at_most else "") + f", {el:.0f} s"
        print(msg, file=self.stream or sys.stdout, flush=True)


class BinaryRunner:
    """What the runners of the DEM engines share (:class:`LiggghtsRunner`, and YADE's
    :class:`multiscale.yade.runner.YadeRunner`): find the binary, write an input file into its directory.
    A subclass sets ``binary`` and the class attributes ``program``, ``install_hint`` and ``input_name``."""

    program = "LIGGGHTS"
    install_hint = INSTALL_HINT
    input_name = "in.lmp"

    def executable(self) -> str:
        exe = shutil.which(self.binary)
        if exe is None:
            raise DEMError(f"{self.program} binary {self.binary!r} not found; {self.install_hint}")
        return exe

    def write_input(self, directory: Path, text: str, name: str | None = None) -> Path:
        """Write ``text`` to ``directory/name`` (default :attr:`input_name`), making the directory."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        path = directory / (name or self.input_name)
        path.write_text(text)
        return path


class LiggghtsRunner(BinaryRunner):
    """Runs one deck in its own directory: ``in.lmp`` -> ``log.lammps`` (+ ``screen.txt``)."""

    def __init__(self, binary: str | os.PathLike = "liggghts", timeout: float = 3600.0):
        self.binary = str(binary)
        self.timeout = float(timeout)


    def run(self, deck_path: Path, timeout: float | None = None, progress=None) -> tuple[Path, float]:
        """Run the binary on ``deck_path`` inside its directory; returns (log path, wall seconds).
        ``progress(step)``, if given, is called about once a second with the last thermo step logged."""
        exe = self.executable()
        deck_path = Path(deck_path)
        wd = deck_path.parent
        log = wd / "log.lammps"
        screen = wd / "screen.txt"
        t0 = time.perf_counter()
        # The Debian build crashes with '-screen none' (mesh reader prints to the screen), so the
        # screen goes to a file.
        env = child_env(os.environ)
        if interrupt.stopping():
            raise interrupt.Interrupted(f"run interrupted: {deck_path} not started")
        watch = LogWatch(log, progress) if progress is not None else None
        with open(screen, "w") as out:
            proc = subprocess.Popen([exe, "-in", deck_path.name, "-log", log.name, "-echo", "none"],
                                    cwd=wd, stdout=out, stderr=subprocess.STDOUT, env=env,
                                    start_new_session=True, preexec_fn=die_with_parent())
            interrupt.register(proc)
            try:
                proc.wait(timeout=timeout or self.timeout)
            except subprocess.TimeoutExpired:
                interrupt.kill_child(proc)
                proc.wait()
                raise DEMError(f"LIGGGHTS timed out after {timeout or self.timeout:g} s\n"
                               f"deck: {deck_path}\nlog tail:\n{log_tail(log)}") from None
            except BaseException:       # KeyboardInterrupt while waiting: the child ends with us
                interrupt.kill_child(proc)
                proc.wait()
                raise
            finally:
                interrupt.unregister(proc)
                if watch is not None:
                    watch.stop()
        if interrupt.stopping():
            raise interrupt.Interrupted(f"run interrupted: {deck_path} killed")
        dt = time.perf_counter() - t0
        error, what, tail = failure_report(log, screen, f"exit code {proc.returncode}")
        if proc.returncode != 0 or error:
            raise DEMError(f"LIGGGHTS failed: {what}\ndeck: {deck_path}\nlog tail:\n{tail}")
        return log, dt

    def read_results(self, log: Path) -> tuple[dict, dict, str]:
        text = Path(log).read_text(errors="replace")
        return deck.parse_thermo(text), deck.converged_flags(text), text

    def calculate(self, directory: Path, text: str, timeout: float | None = None, progress=None,
                  keep: bool = False, restore: str | None = None) -> RunResult:
        """write_input + run + read_results (``keep`` and ``restore`` are for the library engine's
        resident cells: a process keeps nothing)."""
        p = self.write_input(directory, text)
        log, dt = self.run(p, timeout, progress)
        thermo, conv, txt = self.read_results(log)
        if len(thermo["step"]) == 0:
            raise DEMError(f"LIGGGHTS printed no thermo rows\ndeck: {p}\nlog tail:\n{log_tail(log)}")
        return RunResult(p, log, thermo, conv, dt, txt)


def make_runner(binary: str | os.PathLike = "liggghts", timeout: float = 3600.0, engine: str | None = None):
    """The runner of a cell's decks on ``engine`` (default: the run-level setting of
    :mod:`multiscale.dem.engine`, ``"library"`` unless configured): :class:`LiggghtsRunner` for
    ``"process"``, :class:`multiscale.dem.engine.LibraryRunner` for ``"library"``."""
    from . import engine as _engine
    name = engine or _engine.settings.engine
    if name == "process":
        return LiggghtsRunner(binary, timeout)
    if name == "library":
        return _engine.LibraryRunner(binary, timeout)
    raise DEMError(f"DEM engine must be one of {_engine.ENGINES}, got {name!r}")
