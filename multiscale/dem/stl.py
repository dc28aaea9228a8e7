"""ASCII STL plates for the six rigid walls of the DEM cell.

A plate is a square of two triangles, normal along one axis, at a given coordinate. Side plates are
made larger than the cell (``half`` > half the cell size) so that neighbouring plates overlap at the
edges and no grain can escape through a corner; LIGGGHTS meshes do not interact with each other.
Units: metres.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

FACES = ("xlo", "xhi", "ylo", "yhi", "zlo", "zhi")


def plate_vertices(axis: int, pos: float, center, half: float) -> np.ndarray:
    """Four corners (4, 3) of a square plate normal to ``axis`` at ``pos``, centred on ``center``."""
    o = [i for i in range(3) if i != axis]
    out = np.zeros((4, 3))
    for k, (s, t) in enumerate([(-1, -1), (1, -1), (1, 1), (-1, 1)]):
        out[k, axis] = pos
        out[k, o[0]] = center[o[0]] + s * half
        out[k, o[1]] = center[o[1]] + t * half
    return out


def write_plate(path: Path, axis: int, pos: float, center, half: float) -> Path:
    """Write one plate as an ASCII STL file (two facets); returns the path."""
    v = plate_vertices(axis, pos, center, half)
    n = np.zeros(3)
    n[axis] = 1.0
    lines = ["solid plate"]
    for tri in ((0, 1, 2), (0, 2, 3)):
        lines.append(f" facet normal {n[0]:.1f} {n[1]:.1f} {n[2]:.1f}")
        lines.append("  outer loop")
        for i in tri:
            lines.append("   vertex {!r} {!r} {!r}".format(*map(float, v[i])))
        lines.append("  endloop")
        lines.append(" endfacet")
    lines.append("endsolid plate")
    path = Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path


def write_plates(directory: Path, lo, hi, oversize: float = 1.3) -> dict[str, Path]:
    """Write the six plates of the box [lo, hi] (each (3,)) into ``directory``.

    Every plate is a square of side ``oversize * max(hi - lo)`` centred on the cell centre.
    Returns ``{face: path}`` with faces ``xlo, xhi, ylo, yhi, zlo, zhi``.
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    center = 0.5 * (lo + hi)
    half = 0.5 * oversize * float(np.max(hi - lo))
    out = {}
    for axis in range(3):
        for side, pos in (("lo", lo[axis]), ("hi", hi[axis])):
            face = "xyz"[axis] + side
            out[face] = write_plate(Path(directory) / f"{face}.stl", axis, pos, center, half)
    return out
