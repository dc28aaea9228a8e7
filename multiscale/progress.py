"""Progress lines for long phases: step count, elapsed time and a remaining-time estimate.

``ProgressLine(total, label)`` keeps the interface of the coupled loop's original helper
(``step(k, text)``, ``close()``), so :mod:`multiscale.coupling.run` can import it from here. It writes
to stdout on MPI rank 0 only, and at most one line per step: a line when the step count has moved by at
least ``every`` of the total (default 2 %) *and* at least ``min_interval`` seconds have passed since
the last line, and always for the first and the last step. A run of a few hundred fast steps thus
prints two lines, one of a million steps a line every second or so. On a terminal a bar is redrawn in
place below the lines.

The estimate is linear: remaining = (elapsed since the helper was made) / (steps done since) x
(steps left), so a resumed run estimates from its own steps. Make the helper just before the loop.
"""
from __future__ import annotations

import os
import sys
import time


def rank() -> int:
    """MPI rank of this process without importing mpi4py (0 when serial)."""
    mpi = sys.modules.get("mpi4py.MPI")
    if mpi is not None:
        return mpi.COMM_WORLD.rank
    for var in ("OMPI_COMM_WORLD_RANK", "PMI_RANK", "PMIX_RANK"):
        if var in os.environ:
            try:
                return int(os.environ[var])
            except ValueError:
                pass
    return 0


def duration(s: float) -> str:
    """A duration for people: '0.4 s', '12 s', '3 min 05 s', '2 h 10 min'."""
    if s != s or s < 0:
        return "?"
    if s < 10:
        return f"{s:.1f} s"
    if s < 60:
        return f"{s:.0f} s"
    if s < 3600:
        return f"{int(s // 60)} min {int(s % 60):02d} s"
    return f"{int(s // 3600)} h {int(s % 3600 // 60):02d} min"


class ProgressLine:
    """Progress of ``total`` steps under ``[label]`` (see the module doc for when a line is printed);
    ``unit`` names what is counted (``step``, ``prediction``); ``clock`` is injectable for tests."""

    def __init__(self, total: int, label: str, stream=None, enabled=True, *, every: float = 0.02,
                 min_interval: float = 1.0, unit: str = "step", clock=time.perf_counter):
        self.total, self.label, self.unit = int(total), label, unit
        self.enabled = bool(enabled) and rank() == 0
        self.stream = stream or sys.stdout
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.every, self.min_interval, self.clock = float(every), float(min_interval), clock
        self._t0, self._k0 = clock(), None      # timing starts when the helper is made
        self._last_k = self._last_t = None
        self.lines = 0

    def eta(self, k: int) -> float:
        """Estimated seconds left after step k (nan before two steps have been seen)."""
        if self._k0 is None or k <= self._k0:
            return float("nan")
        return (self.clock() - self._t0) / (k - self._k0) * max(self.total - k, 0)

    def step(self, k: int, text: str = ""):
        """Step ``k`` of ``total`` is done; ``text``: what to add to the line (current values)."""
        if not self.enabled:
            return
        now = self.clock()
        if self._k0 is None:          # the first step seen (k > 1 on a resumed run)
            self._k0 = k - 1
        due = (self._last_k is None or (k >= self.total and self._last_k < self.total)
               or (k - self._last_k >= self.every * self.total and now - self._last_t >= self.min_interval))
        if not due:
            return
        self._last_k, self._last_t = k, now
        if self.tty:
            self.stream.write("\r\033[K")
        elapsed = now - self._t0
        left = "" if k >= self.total else f", about {duration(self.eta(k))} left"
        pct = 100.0 * k / max(self.total, 1)
        self.stream.write(f"[{self.label}] {self.unit} {k}/{self.total} ({pct:.0f} %, {duration(elapsed)}{left})"
                          f"{' ' + text if text else ''}\n")
        self.lines += 1
        if self.tty and k < self.total:
            n = int(30 * k / max(self.total, 1))
            self.stream.write(f"[{'#' * n}{'.' * (30 - n)}] {k}/{self.total}")
        self.stream.flush()

    def close(self):
        if self.enabled and self.tty and self._last_k is not None and self._last_k < self.total:
            self.stream.write("\n")
            self.stream.flush()
