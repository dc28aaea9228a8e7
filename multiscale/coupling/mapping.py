"""Which quadrature points a DEM cell serves ("model no more than a scene needs").

Points are numbered as in :class:`multiscale.fem.quadrature.QuadratureMap`: point ``c * nq + k`` is
Gauss point k of owned cell c. A mapping turns the points of one region into groups, one cell each:

* ``"gauss"``: one cell per Gauss point;
* ``"element"``: one cell per element, driven by the element-average strain increment;
* ``"region"``: one cell shared by the whole region, the exact choice for a homogeneous test;
* ``"adaptive"``: starts as ``"region"`` (one group); the groups then split as the points' strain
  histories diverge beyond a tolerance (:mod:`multiscale.coupling.adaptive`).

The cell of a group receives the (unweighted) mean strain increment of its points; for the elements of
this package all Gauss weights of an element are equal, so this is the element average.
"""
from __future__ import annotations

import numpy as np

MAPPINGS = ("gauss", "element", "region", "adaptive")


def groups(points: np.ndarray, nq: int, mode: str) -> list[np.ndarray]:
    """Groups of point indices for the region made of ``points`` (sorted, whole elements); for
    ``"adaptive"`` the starting groups (one)."""
    points = np.asarray(points, int)
    if mode == "gauss":
        return [points[i:i + 1] for i in range(points.size)]
    if mode == "element":
        if points.size % nq:
            raise ValueError(f"a region holds whole elements: {points.size} points is not a multiple of {nq}")
        return list(points.reshape(-1, nq))
    if mode in ("region", "adaptive"):
        return [points] if points.size else []
    raise ValueError(f"cell mapping must be one of {MAPPINGS}, got {mode!r}")
