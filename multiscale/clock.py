"""Cost clocks that add up over the segments of an interrupted and resumed run.

A long run may be interrupted (Ctrl-C, SIGKILL, a reboot) and continued with ``--resume`` any number of
times; each invocation is a *segment*. A :class:`Clock` measures one phase (or the whole run) in the
current segment and carries the totals of the earlier segments, read from the phase's last checkpoint:

* ``wall_s``: wall-clock seconds [s], summed over segments;
* ``cpu_s``: CPU seconds [s] of this Python process and of its finished child processes (LIGGGHTS),
  user + system, summed over segments (``time.process_time`` and ``os.times``: process-wide, so phases
  that run concurrently in threads each see the others' CPU time too);
* ``segments``: the number of segments that worked on the phase (1 for an uninterrupted run).

What is counted: the totals are committed with the phase's committed steps, so work done after the last
commit of an interrupted segment (then done again by the next segment) is counted once, in the segment
that committed it; set-up that a resume repeats (loading cells, an initial probe) counts in every
segment that did it.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

ZERO = {"wall_s": 0.0, "cpu_s": 0.0, "segments": 0}


#: callables giving the CPU seconds [s] so far of child processes that are still running (the library
#: engine's long-lived LIGGGHTS workers, multiscale.dem.engine): a child's CPU time reaches
#: ``os.times()`` only once it has ended and been waited for, so without these a run on the library
#: engine would count none of its DEM work
_LIVE_CHILDREN: list = []


def register_live_children(fn) -> None:
    """Count ``fn()`` (CPU seconds of live children, which must leave the sum once they are waited for)."""
    _LIVE_CHILDREN.append(fn)


def children_cpu_s() -> float:
    """User + system CPU seconds [s] of this process's children: those waited for and the live ones."""
    t = os.times()
    return t.children_user + t.children_system + sum(f() for f in _LIVE_CHILDREN)


def self_cpu_s() -> float:
    """User + system CPU seconds [s] of this process alone (all its threads; no children).

    ``time.process_time`` (nanosecond clock) rather than ``os.times`` (clock ticks, 10 ms on Linux), so
    that benchmarks of millisecond kernels can use it too."""
    return time.process_time()


def cpu_s() -> float:
    """User + system CPU seconds [s] of this process and of its children (waited for, or still running
    and registered with :func:`register_live_children`)."""
    return self_cpu_s() + children_cpu_s()


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds [s] of a running process (Linux ``/proc/PID/stat``; 0 when it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")   # utime, stime


class Clock:
    """Wall and CPU time since construction, plus the totals of earlier segments (``prior``)."""

    def __init__(self, prior: dict | None = None):
        self.t0, self.c0 = time.perf_counter(), cpu_s()
        self.prior = dict(ZERO)
        if prior:
            self.resume_from(prior)

    def resume_from(self, prior: dict):
        """Continue from the totals of the earlier segments (a dict as :meth:`totals` returns)."""
        self.prior = {k: type(ZERO[k])(prior.get(k, ZERO[k])) for k in ZERO}

    def totals(self) -> dict:
        return {"wall_s": self.prior["wall_s"] + time.perf_counter() - self.t0,
                "cpu_s": self.prior["cpu_s"] + cpu_s() - self.c0,
                "segments": self.prior["segments"] + 1}

    def write(self, path: Path) -> dict:
        """Write :meth:`totals` to ``path`` (atomically) and return them."""
        tot = self.totals()
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(tot))
        os.replace(tmp, path)
        return tot

    @staticmethod
    def read(path: Path) -> dict:
        """Totals written by :meth:`write` (zeros when ``path`` does not exist)."""
        path = Path(path)
        if not path.exists():
            return dict(ZERO)
        d = json.loads(path.read_text())
        return {k: type(ZERO[k])(d.get(k, ZERO[k])) for k in ZERO}
