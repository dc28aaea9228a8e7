"""Shear-band angle of a plane-strain field, and the classical band angles (pure numpy).

* :func:`find_band`: the straight strip that carries the most of a scalar field's excess over its median
  (the deviatoric strain of a biaxial specimen; a discrete Radon transform of ``max(v - median, 0)``):
  every inclination on a grid of ``step`` degrees and every offset on a grid of a quarter strip width is
  tried; a strip counts only if it holds at least ``min_count`` of the points. A strip across the band
  collects only the part of the excess it crosses, the strip along the band all of it; the mean over a
  strip would instead favour short strips inside the band at any angle.
* :func:`classical_angles`: Coulomb ``45 + phi/2``, Roscoe ``45 + psi/2`` and Arthur ``45 + (phi + psi)/4``
  [deg], the band's inclination from the direction of the minor principal compressive stress (the
  horizontal of a biaxial test loaded vertically), from a friction angle ``phi`` and a dilatancy angle
  ``psi``.
* :func:`mobilised_angles`: the plane-strain friction angle of in-plane stresses,
  ``sin phi = (s1 - s3) / (s1 + s3)``, and the dilatancy angle of in-plane plastic strain increments,
  ``sin psi = -(d1 + d3) / (d1 - d3)`` (compression-positive principal values, s1 >= s3, d1 >= d3; psi > 0
  dilatant).

Conventions: coordinates in metres; inclinations in degrees in [0, 180) from +x (a band rising to the
right: below 90); stresses and strains tension positive on input (Mandel or 3x3 in the x-y plane).
"""
from __future__ import annotations

import numpy as np


def find_band(xy: np.ndarray, value: np.ndarray, width: float, min_count: int, step: float = 0.5,
              inclinations: tuple[float, float] = (0.0, 180.0)) -> dict:
    """The strip of ``width`` [m] holding the largest sum of ``max(value - median, 0)`` over the points
    ``xy`` (k, 2) in it.

    Returns ``inclination_deg`` (refined: the principal axis of the strip's points weighted by their
    excess; the grid's best angle if that axis leaves the strip), ``inclination_grid_deg``, ``offset_m`` (signed distance of the strip's centre line from the origin,
    along the normal ``(-sin a, cos a)``), ``mean`` (the strip's mean), ``excess`` (its summed excess),
    ``count``, ``contrast`` (the strip's
    mean over the mean of the points outside it) and ``members`` (indices of the points in the strip).
    """
    xy = np.asarray(xy, float)
    v = np.asarray(value, float)
    if xy.ndim != 2 or xy.shape[1] != 2 or v.shape != (xy.shape[0],):
        raise ValueError("find_band: xy must be (k, 2) and value (k,)")
    if width <= 0 or min_count < 1 or min_count > len(v):
        raise ValueError(f"find_band: width > 0 and 1 <= min_count <= {len(v)} needed")
    best = None
    med = float(np.median(v))
    for a in np.arange(inclinations[0], inclinations[1], step):
        t = np.radians(a)
        s = -xy[:, 0] * np.sin(t) + xy[:, 1] * np.cos(t)
        order = np.argsort(s)
        ss, vs = s[order], v[order]
        cs = np.concatenate([[0.0], np.cumsum(vs)])
        cx = np.concatenate([[0.0], np.cumsum(np.maximum(vs - med, 0.0))])
        for c in np.arange(ss[0], ss[-1] + 1e-12, width / 4.0):
            lo, hi = np.searchsorted(ss, c - width / 2, "left"), np.searchsorted(ss, c + width / 2, "right")
            n = hi - lo
            if n < min_count:
                continue
            score = cx[hi] - cx[lo]
            if best is None or score > best[0] * (1 + 1e-12) + 1e-300:
                best = (score, a, c, lo, hi, order, (cs[hi] - cs[lo]) / n)
    if best is None:
        raise ValueError(f"find_band: no strip of width {width:g} m holds {min_count} points")
    score, a, c, lo, hi, order, m = best
    members = np.sort(order[lo:hi])
    # refined: the principal axis of the members' coordinates weighted by their excess (sub-grid angle)
    w = np.maximum(v[members] - med, 0.0)
    refined = float(a)
    if w.sum() > 0 and len(members) >= 3:
        p = xy[members]
        mu = (w[:, None] * p).sum(0) / w.sum()
        C = np.einsum("k,ki,kj->ij", w, p - mu, p - mu) / w.sum()
        ev, V = np.linalg.eigh(C)
        t = V[:, 1]
        refined = float(np.degrees(np.arctan2(t[1], t[0])) % 180.0)
        if abs((refined - a + 90.0) % 180.0 - 90.0) > 2 * step + np.degrees(width / max(np.ptp(p, 0).max(), 1e-300)):
            refined = float(a)   # the principal axis left the strip's direction: keep the grid angle
    rest = np.setdiff1d(np.arange(len(v)), members)
    outside = float(np.mean(v[rest])) if rest.size else np.nan
    return {"inclination_deg": refined, "inclination_grid_deg": float(a), "offset_m": float(c), "mean": float(m), "excess": float(score),
            "count": int(hi - lo),
            "contrast": float(m / outside) if rest.size and outside != 0 else np.inf, "members": members}


def classical_angles(phi_deg: float, psi_deg: float) -> dict:
    """Coulomb, Roscoe and Arthur band inclinations [deg] from the minor principal stress direction."""
    return {"coulomb_deg": 45.0 + phi_deg / 2.0, "roscoe_deg": 45.0 + psi_deg / 2.0,
            "arthur_deg": 45.0 + (phi_deg + psi_deg) / 4.0}


def _in_plane_principal(a: np.ndarray) -> np.ndarray:
    """Principal values (k, 2), largest first, of the x-y parts of 3x3 tensors (k, 3, 3)."""
    a = np.asarray(a, float).reshape(-1, 3, 3)[:, :2, :2]
    return np.linalg.eigvalsh(0.5 * (a + np.swapaxes(a, 1, 2)))[:, ::-1]


def mobilised_angles(stress33: np.ndarray, dstrain_p33: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(phi, psi) [deg] of tension-positive 3x3 stresses and plastic strain increments (k, 3, 3)."""
    s = -_in_plane_principal(stress33)[:, ::-1]          # compression positive, s1 >= s3
    d = -_in_plane_principal(dstrain_p33)[:, ::-1]
    phi = np.degrees(np.arcsin(np.clip((s[:, 0] - s[:, 1]) / (s[:, 0] + s[:, 1]), -1.0, 1.0)))
    den = d[:, 0] - d[:, 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        psi = np.degrees(np.arcsin(np.clip(-(d[:, 0] + d[:, 1]) / den, -1.0, 1.0)))
    psi[den <= 0] = np.nan
    return phi, psi


def fold(inclination_deg):
    """An inclination in [0, 180) folded to [0, 90] (a band and its mirror image)."""
    a = np.asarray(inclination_deg, float) % 180.0
    return np.where(a > 90.0, 180.0 - a, a)
