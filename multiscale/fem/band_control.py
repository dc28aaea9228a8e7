"""The slip across a band that *emerged* in a plane-strain FE state, as a displacement functional for path
following (:mod:`multiscale.fem.path_following`): the fem kind's ``[path_following]`` switch.

A run under displacement control that fails at a limit point (a snap-back: the band softens, the blocks
beside it must unload, so the prescribed top displacement would have to *decrease*) continues by indirect
displacement control on a quantity that keeps growing there: the relative displacement of the two sides
of the band. The band is found in the committed state at the moment of the switch:

1. **strip**: the elements whose deviatoric strain ``eps_s = sqrt(2/3)|dev eps|`` (mean over their Gauss
   points; of the last committed step's strain increment when the previous strain is given, the band
   active at that moment, else of the total strain) is at least ``lo + threshold (hi - lo)`` (``lo``,
   ``hi``: the smallest and largest element value);
2. **centre line**: through the ``eps_s``-weighted centroid of the strip, inclined by ``angle_deg`` if given,
   else by the principal axis of the strip's centroids when the strip is elongated (at least 3 elements,
   principal second moments in a ratio of at least 4), else by the mean band inclination of the
   localization analysis (:mod:`multiscale.fem.localization_field`) over the strip's points where the
   acoustic tensor lost positive definiteness (det <= 0; else over its plastic points: the point-wise
   direction is one of two conjugate ones, so the geometric axis comes first); angles from +x in
   [0, 180) deg, averaged on the doubled angle (an axial quantity);
3. **half width** ``w``: the largest distance of a strip centroid from the line plus ``h/2`` (``h`` the
   mean element size, the square root of the mesh's bounding area per element);
4. **sides**: the mesh nodes at signed distance ``s`` from the line with ``w <= s < w + h`` (side "+",
   the normal ``n = (-sin a, cos a)`` pointing there: above a band that is not vertical) and
   ``-w - h < s <= -w`` (side "-"), a tolerance of 1e-6 h on the inner bound;
5. **slip**: ``phi(u) = d . (mean_{+} u - mean_{-} u)`` [m], the jump of the mean nodal displacement across
   the band projected on ``d``: the band direction ``t = (cos a, sin a)`` (``direction = "band"``, the
   tangential slip) or the unit direction of the jump's increment over the last committed step
   (``direction = "increment"``, e.g. a band that compacts rather than slides). The sign of ``d`` makes
   the last step's increment of ``phi`` positive (``phi`` grows along the loading path).

The weights sit on owned dofs only, the node counts of each side are global: ``phi`` is the same sum
serially and on any number of MPI ranks (:class:`~multiscale.fem.path_following.DisplacementFunctional`).
The element selection is made on gathered, sorted arrays, so it does not depend on the partition.
SI units: coordinates and displacements in m, angles in degrees.
"""
from __future__ import annotations

import math

import numpy as np
from mpi4py import MPI

from ..constitutive import invariants as inv
from .path_following import DisplacementFunctional


class BandNotFound(ValueError):
    """No usable band in the state (no node on one side, a degenerate direction)."""


def displacement(pb) -> np.ndarray:
    """A copy of this rank's flat displacement array ``pb.u.x.array`` [m] (owned and ghost dofs)."""
    return pb.u.x.array.copy()


def _gather_sorted(comm, *arrays):
    """Concatenate per-rank arrays (same first dimension) over ranks, sorted by the first array's rows
    (lexicographically): a partition-independent order."""
    parts = comm.allgather([np.asarray(a) for a in arrays])
    cat = [np.concatenate([p[i] for p in parts]) for i in range(len(arrays))]
    key = cat[0].reshape(len(cat[0]), -1)
    order = np.lexsort(key.T[::-1])
    return [c[order] for c in cat]


def _axial_mean_deg(angles_deg, weights=None) -> float:
    """Mean of axial angles (period 180 deg) on the doubled angle, in [0, 180)."""
    a = np.radians(2.0 * np.asarray(angles_deg, float))
    w = np.ones_like(a) if weights is None else np.asarray(weights, float)
    c, s = float(np.sum(w * np.cos(a))), float(np.sum(w * np.sin(a)))
    if math.hypot(c, s) <= 1e-12 * float(np.sum(np.abs(w))):
        raise BandNotFound("the band inclinations cancel (no mean direction)")
    return float(np.degrees(0.5 * math.atan2(s, c)) % 180.0)


def find_band(pb, threshold: float = 0.5, angle_deg: float | None = None,
              strain_previous: np.ndarray | None = None) -> dict:
    """The band of the committed state of ``pb`` (plane strain, a
    :class:`~multiscale.fem.problem.MechanicsProblem`): strip, centre line, half width (module docstring).
    Collective. Returns a JSON-ready dict: ``elements`` (count), ``centroid_m``, ``inclination_deg``,
    ``angle_source``, ``half_width_m``, ``element_size_m``, ``eps_s_range``, ``threshold``."""
    from . import localization_field as LF
    q = pb.qmap
    if q.gdim != 2:
        raise BandNotFound("band-slip path following needs a plane-strain (2D) mesh")
    comm = q.comm
    X = q.coordinates()[:, :2].reshape(q.ncells, q.nq, 2)
    cen = X.mean(axis=1)
    eps = q.committed["strain"] if strain_previous is None else q.committed["strain"] - strain_previous
    es = inv.deviatoric_strain(eps).reshape(q.ncells, q.nq).mean(axis=1)
    det, incl = LF.point_localization(q)
    det, incl = det.reshape(q.ncells, q.nq), incl.reshape(q.ncells, q.nq)
    plastic = np.isfinite(incl)
    loc_ang = np.where(det <= 0.0, incl, np.nan)
    pl_ang = np.where(plastic, incl, np.nan)
    C, E, LA, PA = _gather_sorted(comm, cen, es, loc_ang, pl_ang)
    lo, hi = float(E.min()), float(E.max())
    if not hi > lo:
        raise BandNotFound(f"the deviatoric strain is uniform ({hi:.3g}): no band to follow")
    cut = lo + threshold * (hi - lo)
    sel = E >= cut
    cb, eb = C[sel], E[sel]
    centroid = (eb[:, None] * cb).sum(axis=0) / eb.sum()
    source = "given"
    if angle_deg is None and len(cb) >= 3:
        d = cb - centroid
        w, v = np.linalg.eigh((eb[:, None, None] * d[:, :, None] * d[:, None, :]).sum(axis=0))
        if w[1] >= 4.0 * max(w[0], 1e-300):
            angle_deg, source = float(np.degrees(math.atan2(v[1, 1], v[0, 1])) % 180.0), "strip's principal axis"
    if angle_deg is None:
        la, pa = LA[sel].ravel(), PA[sel].ravel()
        if np.isfinite(la).any():
            angle_deg, source = _axial_mean_deg(la[np.isfinite(la)]), "acoustic tensor (det <= 0 in the strip)"
        elif np.isfinite(pa).any():
            angle_deg, source = _axial_mean_deg(pa[np.isfinite(pa)]), "acoustic tensor (plastic points of the strip)"
        else:
            raise BandNotFound("no elongated strip and no plastic point in it: no band direction; give angle_deg")
    a = math.radians(angle_deg)
    t, n = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    lo_x = comm.allreduce(float(X[..., 0].min()) if q.ncells else np.inf, op=MPI.MIN)
    hi_x = comm.allreduce(float(X[..., 0].max()) if q.ncells else -np.inf, op=MPI.MAX)
    lo_y = comm.allreduce(float(X[..., 1].min()) if q.ncells else np.inf, op=MPI.MIN)
    hi_y = comm.allreduce(float(X[..., 1].max()) if q.ncells else -np.inf, op=MPI.MAX)
    V = pb.V
    nloc = V.dofmap.index_map.size_local
    Y = V.tabulate_dof_coordinates()[:nloc, :2]
    gl = lambda f, v, op: comm.allreduce(f(v) if len(v) else (np.inf if op is MPI.MIN else -np.inf), op=op)
    box = (gl(np.min, Y[:, 0], MPI.MIN), gl(np.max, Y[:, 0], MPI.MAX),
           gl(np.min, Y[:, 1], MPI.MIN), gl(np.max, Y[:, 1], MPI.MAX))
    ncg = comm.allreduce(q.ncells)
    h = math.sqrt((box[1] - box[0]) * (box[3] - box[2]) / ncg)
    half = float(np.abs((cb - centroid) @ n).max()) + 0.5 * h
    return {"elements": int(sel.sum()), "centroid_m": [float(v) for v in centroid],
            "inclination_deg": float(angle_deg), "angle_source": source, "half_width_m": half,
            "element_size_m": h, "eps_s_range": [lo, hi], "threshold": float(threshold),
            "eps_s_of": "total strain" if strain_previous is None else "last step's strain increment",
            "tangent": [float(v) for v in t], "normal": [float(v) for v in n]}


def side_nodes(pb, band: dict):
    """Owned node indices (of ``pb.V``'s dof coordinates) on the "+" and "-" sides of ``band`` and the
    global counts of each side."""
    V = pb.V
    nloc = V.dofmap.index_map.size_local
    Y = V.tabulate_dof_coordinates()[:nloc, :2]
    s = (Y - np.asarray(band["centroid_m"])[None, :]) @ np.asarray(band["normal"])
    w, h = band["half_width_m"], band["element_size_m"]
    tol = 1e-6 * h
    plus = np.nonzero((s >= w - tol) & (s < w + h - tol))[0]
    minus = np.nonzero((s <= -w + tol) & (s > -w - h + tol))[0]
    counts = (pb.comm.allreduce(int(plus.size)), pb.comm.allreduce(int(minus.size)))
    if min(counts) == 0:
        raise BandNotFound(f"no mesh node beside the band on its {'+' if counts[0] == 0 else '-'} side "
                           f"(half width {w:.3g} m, centroid {band['centroid_m']}): the band reaches the mesh's "
                           "edge there; lower [path_following] band_threshold or give angle_deg")
    return plus, minus, counts


def _jump(pb, u, plus, minus, counts) -> np.ndarray:
    """mean_{+} u - mean_{-} u (2-vector) of the flat displacement array ``u`` (collective)."""
    bs = pb.V.dofmap.index_map_bs
    up = u.reshape(-1, bs)[:, :2]
    loc = up[plus].sum(axis=0) / counts[0] - up[minus].sum(axis=0) / counts[1]
    return np.array(pb.comm.allreduce(loc))


def slip_functional(pb, band: dict, u_previous: np.ndarray, direction: str = "band"):
    """``(functional, info)``: the band's slip (module docstring) as a
    :class:`~multiscale.fem.path_following.DisplacementFunctional` [m], oriented so that it grew over the last
    committed step (from the flat displacement array ``u_previous`` to the current ``pb.u``). ``info``:
    the direction used (unit), its angle [deg] from the band's tangent, the side node counts and the slip
    increment of the last step [m]."""
    if direction not in ("band", "increment"):
        raise ValueError(f"direction must be 'band' or 'increment', got {direction!r}")
    plus, minus, counts = side_nodes(pb, band)
    u = pb.u.x.array
    dj = _jump(pb, u, plus, minus, counts) - _jump(pb, np.asarray(u_previous), plus, minus, counts)
    t = np.asarray(band["tangent"])
    if direction == "band":
        d = t.copy()
    else:
        nd = float(np.linalg.norm(dj))
        if nd == 0.0:
            raise BandNotFound("the jump across the band did not change over the last step (direction 'increment')")
        d = dj / nd
    if float(d @ dj) < 0.0:
        d = -d
    if float(d @ dj) == 0.0:
        raise BandNotFound("the last step did not move the band's sides along the control direction")
    bs = pb.V.dofmap.index_map_bs
    dofs = np.concatenate([plus * bs, plus * bs + 1, minus * bs, minus * bs + 1]).astype(np.int64)
    wts = np.concatenate([np.full(plus.size, d[0] / counts[0]), np.full(plus.size, d[1] / counts[0]),
                          np.full(minus.size, -d[0] / counts[1]), np.full(minus.size, -d[1] / counts[1])])
    phi = DisplacementFunctional(pb, dofs, wts, label="band slip")
    ang = math.degrees(math.atan2(t[0] * d[1] - t[1] * d[0], float(t @ d)))
    info = {"direction": direction, "control_direction": [float(v) for v in d],
            "angle_from_band_deg": float(ang), "side_nodes": [int(c) for c in counts],
            "last_step_slip_m": float(d @ dj)}
    return phi, info
