"""Interrupting a run: child processes that end with it, and where it stood.

* **Children.** Every LIGGGHTS process is started by :mod:`multiscale.dem.runner` in a session of its
  own (a terminal's Ctrl-C reaches only this Python process, which then decides) and registered here.
  On Linux it also gets a parent-death signal (``prctl(PR_SET_PDEATHSIG, SIGKILL)``), so that it dies
  with the thread that started it even when this process is killed with SIGKILL.
* **Ctrl-C.** :func:`install` replaces the SIGINT handler of the main thread: it first sets the
  *stopping* flag and kills every registered child, then raises :class:`KeyboardInterrupt` as usual.
  Once stopping, :mod:`multiscale.dem.runner` starts no new child (it raises :class:`Interrupted`, so
  worker threads end at once instead of retrying a killed cell run).
* **Where it stood.** The run loops call :func:`committed` after every committed step (and
  :func:`phase` when a phase starts); :func:`message` turns that into the one line the command line
  prints: ``interrupted at step k ...; continue with: multiscale run S --resume DIR``.
"""
from __future__ import annotations

import os
import signal
import threading

_children: set = set()          # live child processes (subprocess.Popen)
_stopping = threading.Event()
#: the run being made (``scenario``, ``out``) and the last committed step (``phase``, ``step``, ``steps``)
record: dict = {"scenario": None, "out": None, "phase": None, "step": None, "steps": None, "resumable": True}


class Interrupted(KeyboardInterrupt):
    """A child process was not started (or was killed) because the run is being interrupted."""


# -- children -----------------------------------------------------------------------------------------
def register(proc) -> None:
    """Track a child; if the run is already stopping, the child is killed at once."""
    _children.add(proc)
    if _stopping.is_set():
        kill_child(proc)


def unregister(proc) -> None:
    _children.discard(proc)


def stopping() -> bool:
    return _stopping.is_set()


def stop_children() -> int:
    """Set the stopping flag and kill every registered child (and its process group); returns how many."""
    _stopping.set()
    procs = list(_children)
    for p in procs:
        kill_child(p)
    return len(procs)


def kill_child(proc) -> None:
    """SIGKILL a child process and its process group (no-op when it has ended)."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGKILL)     # the child leads its own session (start_new_session)
    except (ProcessLookupError, PermissionError, OSError):
        try:
            proc.kill()
        except ProcessLookupError:
            pass


def reset() -> None:
    """Clear the stopping flag and the record (for a new run in the same process, e.g. tests)."""
    _stopping.clear()
    record.update(scenario=None, out=None, phase=None, step=None, steps=None, resumable=True)


# -- SIGINT -------------------------------------------------------------------------------------------
def _on_sigint(signum, frame):
    stop_children()
    raise KeyboardInterrupt


def install() -> None:
    """Use :func:`_on_sigint` for SIGINT (only from the main thread; elsewhere nothing changes)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _on_sigint)


# -- where the run stood ------------------------------------------------------------------------------
def started(scenario, out) -> None:
    """The command line's run: scenario file and output folder (for the resume hint)."""
    record.update(scenario=str(scenario), out=str(out))


def rerun_only() -> None:
    """The running kind has no ``--resume``: the hint says to rerun instead."""
    record["resumable"] = False


def phase(name: str, steps: int | None = None) -> None:
    """A phase started (nothing of it committed yet in this segment)."""
    record.update(phase=name, step=None, steps=steps)


def committed(name: str, step: int, steps: int | None = None) -> None:
    """Step ``step`` (of ``steps``) of phase ``name`` is committed (kept on disk)."""
    record.update(phase=name, step=int(step), steps=steps)


def message() -> str:
    """The one line printed on Ctrl-C."""
    r = record
    if r["step"] is not None:
        total = f"/{r['steps']}" if r["steps"] else ""
        kept = f"steps up to {r['step']} are kept" if r["step"] else "none of its steps committed yet"
        where = f"interrupted at step {r['step'] + 1}{total} of {r['phase']} ({kept})"
    elif r["phase"] is not None:
        where = f"interrupted in {r['phase']}"
    else:
        where = "interrupted"
    if r["scenario"] is None:
        return f"multiscale: {where}"
    if not r["resumable"]:
        return (f"multiscale: {where}; this kind keeps no checkpoints, rerun from the start with: "
                f"multiscale run {r['scenario']} --resume {r['out']}")
    return f"multiscale: {where}; continue with: multiscale run {r['scenario']} --resume {r['out']}"
