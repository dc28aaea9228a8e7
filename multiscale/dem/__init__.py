"""DEM unit cells on LIGGGHTS (grain scale of the semi-concurrent FEM-DEM method).

SI units, tension-positive stresses and strains; cell tensors are 3x3 in the cell (principal) axes,
Mandel 6-vectors ``(xx, yy, zz, sqrt2 yz, sqrt2 xz, sqrt2 xy)`` where batched invariants are taken.

Public API: :class:`DEMCell` (open / prepare / load / clone / advance / probe / triaxial,
committed_states, update_params) and :class:`DEMParams`. Deck syntax lives only in :mod:`multiscale.dem.deck`.
"""
from .cell import DEMCell, make_packing
from .params import DEMParams

__all__ = ["DEMCell", "DEMParams", "make_packing"]
