"""Plane-strain specimen meshed with bilinear quadrilaterals and a prescribed inclined band (paper section 5.3).

The rectangle ``[0, W] x [0, H]`` (x lateral, y axial, z out of plane) is a logical ``nx x ny`` grid: column
lines are vertical (``x_i = W i / nx``), row lines are straight segments. Row ``band_row`` is the band: it is
bounded by two parallel lines inclined at ``angle`` from the horizontal, ``y = c + x tan(angle)`` and the same
shifted up by ``thickness / cos(angle)`` (``thickness`` measured normal to the band); the band's midline passes
through the specimen's centre. Rows below (above) the band interpolate linearly between the bottom edge (top
edge) and the band, so every cell is a convex quadrilateral with two vertical edges.

The row-line ordinate is bilinear in (x, logical row index) inside every coarse cell, so ``refine = r`` gives
the consistent refinement: every coarse quadrilateral split into r x r (nested: the fine nodes are the coarse
bilinear map of the sub-grid). The band keeps its physical thickness (``r`` element rows wide).

Cell tags: 1 = band, 0 = outside.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BAND, OUTSIDE = 1, 0


@dataclass
class BandGeometry:
    width: float = 0.04
    height: float = 0.14
    angle_deg: float = 63.0
    thickness: float = 0.005
    nx: int = 4
    ny: int = 5
    band_row: int = 2

    def __post_init__(self):
        if self.width <= 0 or self.height <= 0 or self.thickness <= 0:
            raise ValueError("width, height and thickness must be positive")
        if not 0.0 < self.angle_deg < 90.0:
            raise ValueError(f"band angle must lie in (0, 90) degrees, got {self.angle_deg}")
        if self.nx < 1 or self.ny < 3 or not 1 <= self.band_row <= self.ny - 2:
            raise ValueError("need nx >= 1, ny >= 3 and 1 <= band_row <= ny - 2 (rows below and above the band)")
        lo_min, hi_max = self.band_lower(0.0), self.band_upper(self.width)
        if lo_min <= 0 or hi_max >= self.height:
            raise ValueError(f"the band (angle {self.angle_deg} deg, thickness {self.thickness} m) does not fit "
                             f"between the bottom and top of a {self.width} x {self.height} m specimen: it must "
                             "cross both lateral faces; use a taller specimen or a smaller angle")

    @property
    def tan(self):
        return np.tan(np.radians(self.angle_deg))

    @property
    def vertical_thickness(self):
        return self.thickness / np.cos(np.radians(self.angle_deg))

    @property
    def offset(self):
        return 0.5 * self.height - 0.5 * self.vertical_thickness - 0.5 * self.width * self.tan

    def band_lower(self, x):
        return self.offset + np.asarray(x, float) * self.tan

    def band_upper(self, x):
        return self.band_lower(x) + self.vertical_thickness

    def row_line(self, J, x):
        """Ordinate of logical row line ``J`` (real, 0..ny) at abscissa ``x``."""
        J = np.asarray(J, float)
        x = np.asarray(x, float)
        jb, ny, H = self.band_row, self.ny, self.height
        lo, hi = self.band_lower(x), self.band_upper(x)
        below = (J / jb) * lo
        inside = lo + (J - jb) * self.vertical_thickness
        above = hi + (J - jb - 1) / (ny - jb - 1) * (H - hi)
        return np.where(J <= jb, below, np.where(J <= jb + 1, inside, above))

    def lvdt_heights(self):
        """Default LVDT heights: mid-way between the band and the bottom (lower block) and top (upper block),
        taken where the band is closest to that end, so both ends of each pair lie in one block."""
        return 0.5 * self.band_lower(0.0), 0.5 * (self.band_upper(self.width) + self.height)


def band_arrays(g: BandGeometry, refine: int = 1):
    """Points (N, 2), quadrilateral cells (M, 4) in dolfinx vertex order (v0=(0,0), v1=(1,0), v2=(0,1),
    v3=(1,1) of the reference square) and cell tags (M,) of the band mesh refined ``refine`` times per
    direction."""
    r = int(refine)
    if r < 1:
        raise ValueError("refine must be >= 1")
    nx, ny = g.nx * r, g.ny * r
    xs = g.width * np.arange(nx + 1) / nx
    J = np.arange(ny + 1) / r
    X = np.repeat(xs[None, :], ny + 1, axis=0)
    Y = g.row_line(J[:, None], X)
    Y[0] = 0.0
    Y[-1] = g.height
    pts = np.stack([X.ravel(), Y.ravel()], axis=1)
    nid = np.arange((ny + 1) * (nx + 1)).reshape(ny + 1, nx + 1)
    cells, tags = [], []
    for j in range(ny):
        for i in range(nx):
            cells.append([nid[j, i], nid[j, i + 1], nid[j + 1, i], nid[j + 1, i + 1]])
            tags.append(BAND if g.band_row * r <= j < (g.band_row + 1) * r else OUTSIDE)
    return pts, np.asarray(cells, np.int64), np.asarray(tags, np.int64)


def band_mesh(comm, g: BandGeometry, refine: int = 1):
    """dolfinx mesh of :func:`band_arrays` and the cell tags of the local cells (owned first)."""
    from ..fem import compat
    pts, cells, tags = band_arrays(g, refine)
    if comm.rank != 0:
        pts, cells = np.zeros((0, 2)), np.zeros((0, 4), np.int64)
    mesh = compat.create_mesh_from_arrays(comm, cells, pts, "quadrilateral")
    alltags = comm.bcast(tags if comm.rank == 0 else None, root=0)
    return mesh, alltags[compat.original_cell_index(mesh)]


def rectangle_mesh(comm, width, height, nx, ny, box=None):
    """Homogeneous ``nx x ny`` quadrilateral mesh; tags 1 for cells whose midpoint lies in ``box``
    ([[x0, y0], [x1, y1]], the imperfection), else 0."""
    from ..fem import compat
    from ..fem.mesh import cells_in_box, local_cell_count, rectangle
    mesh = rectangle(comm, [0.0, 0.0], [width, height], [nx, ny], "quadrilateral")
    tags = np.zeros(local_cell_count(mesh), np.int64)
    if box is not None:
        tags[cells_in_box(mesh, box[0], box[1])] = BAND
    return mesh, tags
