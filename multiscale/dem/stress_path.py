"""Committed mixed stress/strain paths of a DEM cell: the one loop behind the shear band's consolidation
(:func:`multiscale.shear_band.dem_source.consolidate`) and the element tests of the benchmarks
(``benchmarks/band_fit.py``).

:func:`drive_path` commits one :meth:`multiscale.dem.cell.DEMCell.advance` per increment that its
``next_increment`` callable gives, with the axes named in ``stress_controlled`` holding their committed wall
stress, until the callable says stop. A failed advance raises (the cell keeps its last committed state, as
:mod:`multiscale.dem.runner` guarantees); the records of the advances before it are lost with the call, so
a caller that must keep them commits its own output per record.

SI units, tension positive; increments are principal logarithmic strains in the cell axes x, y, z.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ..clock import children_cpu_s


@dataclass
class PathStep:
    """One committed advance of a path: ``advance`` (1, 2, ...), the commanded increment ``deps`` (3,), the
    cell's record (``eps``, ``stress``, ``wall_stress``, ``solid_fraction``, ``converged``, ...), the wall time
    [s] of the advance and the CPU seconds [s] of the LIGGGHTS children it waited for."""

    advance: int
    deps: list
    record: dict
    wall_s: float
    cpu_s: float


def drive_path(cell, next_increment: Callable[[int, "PathStep | None"], Sequence[float] | None],
               stress_controlled: tuple[bool, bool, bool]) -> list[PathStep]:
    """Advance ``cell`` along a committed path; returns the :class:`PathStep` of every advance.

    ``next_increment(k, last)`` gives the principal log-strain increment (x, y, z) of advance ``k + 1``
    (``last`` the previous :class:`PathStep`, None before the first), or None to end the path; it may
    raise to refuse one (a path that does not converge). ``stress_controlled[i]``: axis i holds its
    committed wall stress (its increment is then ignored by the cell)."""
    path: list[PathStep] = []
    while True:
        deps = next_increment(len(path), path[-1] if path else None)
        if deps is None:
            return path
        c0, w0 = children_cpu_s(), time.perf_counter()
        rec = cell.advance(deps, stress_controlled=stress_controlled)
        path.append(PathStep(len(path) + 1, list(deps), rec, time.perf_counter() - w0, children_cpu_s() - c0))


def fixed_increments(deps: Sequence[float], steps: int):
    """``next_increment`` of :func:`drive_path` for ``steps`` equal increments ``deps`` (x, y, z)."""
    inc = [float(v) for v in deps]
    return lambda k, last: list(inc) if k < steps else None


def path_columns(path: list[PathStep], cell_state_before: dict) -> dict:
    """Per-record columns of a path, record 0 the state before it (``cell.state`` then): accumulated log
    strains ``eps`` (n + 1, 3), Love-Weber ``stress`` (n + 1, 3, 3) [Pa], ``wall_stress`` (n + 1, 3) [Pa],
    ``solid_fraction``, ``converged`` (1 for record 0), ``cpu_s`` and ``wall_s`` of each advance (0 for
    record 0)."""
    st = cell_state_before
    eps = [np.zeros(3)]
    for p in path:
        eps.append(eps[-1] + np.asarray(p.record["eps"], float))
    return {"eps": np.array(eps),
            "stress": np.array([np.asarray(st["stress"], float)] + [np.asarray(p.record["stress"], float) for p in path]),
            "wall_stress": np.array([np.asarray(st["wall_stress"], float)]
                                    + [np.asarray(p.record["wall_stress"], float) for p in path]),
            "solid_fraction": np.array([float(st["record"]["solid_fraction"])]
                                       + [float(p.record["solid_fraction"]) for p in path]),
            "converged": np.array([1] + [int(p.record["converged"]) for p in path]),
            "cpu_s": np.array([0.0] + [p.cpu_s for p in path]),
            "wall_s": np.array([0.0] + [p.wall_s for p in path])}
