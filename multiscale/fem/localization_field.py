"""Acoustic-tensor localization at every Gauss point of an FE state (the field version of
:mod:`multiscale.localization`).

For every point: ``det = min_n det A(n) / det A_el(n)`` of the continuum tangent of the committed state
(stress, the friction and dilatancy the next step uses, the plastic flag of the last return map; H = 0,
the convention of ``multiscale.shear_band.run``), and the inclination of the band the minimising normal
``n`` defines. ``det = 1`` at an elastic point, ``det <= 0``: a band can form there (Rudnicki & Rice).

Plane strain (2D): normals in the x-y plane; the band inclination is the angle of the band's direction
(normal to n) from the +x axis, in degrees in [0, 180) (a band rising to the right: < 90). 3D: normals on
the sphere; only ``det`` is reported there (inclination NaN).
"""
from __future__ import annotations

import numpy as np

from ..localization import continuum_tangent, min_det


def point_localization(qmap) -> tuple[np.ndarray, np.ndarray]:
    """(det (n,), band inclination (n,) [deg]) at this rank's points of ``qmap``'s committed state."""
    c = qmap.committed
    n = qmap.n
    det = np.ones(n)
    incl = np.full(n, np.nan)
    dim = 2 if qmap.gdim == 2 else 3
    for r in qmap.regions:
        p = r.points
        if p.size == 0:
            continue
        pl = p[qmap.plastic[p]]
        if pl.size == 0:
            continue
        C = continuum_tangent(r.model, c["stress"][pl], c["friction"][pl], c["dilatancy"][pl], H=0.0)
        d, nrm = min_det(C, r.model.elastic, dim=dim)
        det[pl] = d
        if dim == 2:
            # to 1e-3 deg: min_det's search resolves the normal to ~1e-6 rad (6e-5 deg), so digits beyond
            # that depend on round-off (serial and MPI differed by 4e-7 deg)
            incl[pl] = np.round(band_inclination(nrm), 3) % 180.0
    return det, incl


def band_inclination(normals: np.ndarray) -> np.ndarray:
    """Inclination [deg, in [0, 180)] from +x of the band direction normal to the in-plane ``normals``
    (k, 3)."""
    nx, ny = normals[:, 0], normals[:, 1]
    # the band direction t = (-ny, nx)
    return np.degrees(np.arctan2(nx, -ny)) % 180.0


def cell_fields(qmap, det: np.ndarray, incl: np.ndarray) -> dict[str, np.ndarray]:
    """Per owned element: the smallest point determinant and the band inclination at that point."""
    d = det.reshape(qmap.ncells, qmap.nq)
    k = np.argmin(d, axis=1)
    r = np.arange(qmap.ncells)
    return {"acoustic_det_min": d[r, k], "band_inclination_deg": incl.reshape(qmap.ncells, qmap.nq)[r, k]}


def global_summary(qmap, det: np.ndarray, incl: np.ndarray, coords: np.ndarray) -> dict:
    """History columns (collective): the smallest determinant over all points, how many points have
    det <= 0, and where the smallest one is (``coords`` = ``qmap.coordinates()``, [m]; band inclination
    [deg]). Ties between ranks go to the lower rank."""
    comm = qmap.comm
    loc = (float(det.min()) if det.size else np.inf)
    k = int(np.argmin(det)) if det.size else -1
    x = coords[k] if k >= 0 else np.zeros(qmap.gdim)
    cand = comm.allgather((loc, comm.rank, [float(v) for v in x], float(incl[k]) if k >= 0 else np.nan))
    best = min(cand, key=lambda c: (c[0], c[1]))
    row = {"acoustic_det_min": best[0],
           "localized_points": int(comm.allreduce(int(np.sum(det <= 0.0))))}
    for i, a in enumerate("xyz"[:qmap.gdim]):
        row[f"det_min_{a}"] = best[2][i]
    row["det_min_band_inclination_deg"] = best[3]
    return row
