"""The plastic dilatancy of a DEM probe, with an error bar from the uncertainty of the elastic moduli
(pure numpy; tension positive, stresses in Pa, principal/cell axes, only the diagonals are used).

A probe gives a principal strain increment ``deps`` (3,) and its stress increment ``dsigma`` (3, 3). Its
plastic part is what remains after an isotropic elastic part ``dsig_m/(3K) + dev(dsig)/(2G)`` is removed
(:func:`multiscale.dem.measures.plastic_increments`), and ``beta = d eps_v^p / d eps_s^p``. Where the probe is
mostly elastic, both parts of the ratio are differences of nearly equal numbers: a modulus error of a few
per cent turns into any beta (a Drucker-Prager stand-in cell with beta = 0.2, plastic fraction 0.19,
moduli 20 % too stiff: beta = -0.14; docs/coupling.md).

This module makes that error explicit:

* :func:`path_moduli`: moduli that follow the probe's pressure, ``K = K0 (p/p0)^n``, ``G = G0 (p/p0)^n``
  with the Hertzian ``n = 1/3`` (``scaling = "hertz"``; ``"fixed"`` keeps K0, G0), ``p`` the probe's
  mean pressure (compression positive) and ``p0`` the pressure at which K0, G0 were measured;
* :func:`estimate`: beta at the nominal moduli and its range ``[lo, hi]`` when K and G are each
  uncertain by a factor ``1 + delta`` either way (the box of K, G in ``[K/(1+delta), K(1+delta)]``,
  sampled on a 3 x 3 grid; infinite when the plastic shear vanishes somewhere in it);
* :func:`accept`: a probe's beta is used when the half width of its range is at most a tolerance (and the
  plastic part goes the way of the stress deviator, :func:`multiscale.coupling.upscaling.plastic_alignment`).

To first order in ``delta`` the half width is ``delta (|d eps_v^e| + |beta| d eps_s^e) / d eps_s^p``
(:func:`linear_half_width`): the modulus uncertainty over the plastic fraction. Unlike a fixed gate on the
plastic fraction (``min_plastic_fraction``), it rejects a mostly elastic probe when the moduli are poorly
known and accepts it when they are well known.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..dem.measures import vol_dev

SCALINGS = ("unloading", "hertz", "fixed")
HERTZ_EXPONENT = 1.0 / 3.0


def mean_pressure(sig33) -> float:
    """Mean pressure [Pa], compression positive, of a (3, 3) stress (tension positive)."""
    return float(-np.trace(np.asarray(sig33, float)) / 3.0)


def path_moduli(K0: float, G0: float, p0: float | None, stress0, stress, scaling: str = "hertz",
                exponent: float = HERTZ_EXPONENT) -> tuple[float, float]:
    """(K, G) [Pa] for a probe from ``stress0`` to ``stress`` ((3, 3), Pa): K0, G0 measured at pressure
    ``p0`` [Pa, compression positive], scaled by ``(p/p0)^exponent`` at the probe's mean pressure
    ``p = (p(stress0) + p(stress))/2`` (``scaling = "hertz"``), or K0, G0 (``"fixed"``, or p0 None).
    A pressure that is not compressive falls back to K0, G0 (no scaling can be inferred)."""
    if scaling not in ("hertz", "fixed"):
        raise ValueError(f"scaling must be 'hertz' or 'fixed', got {scaling!r}")
    if scaling == "fixed" or p0 is None or not p0 > 0:
        return float(K0), float(G0)
    p = 0.5 * (mean_pressure(stress0) + mean_pressure(stress))
    if not p > 0:
        return float(K0), float(G0)
    f = (p / p0) ** exponent
    return float(K0 * f), float(G0 * f)


def elastic_strain(dsig33, K: float | None = None, G: float | None = None, compliance=None) -> np.ndarray:
    """Principal elastic strain (3,) of a stress increment (3, 3) [Pa]: isotropic
    ``dsig_m/(3K) + dev(dsig)/(2G)``, or ``compliance @ diag(dsig)`` with a measured (3, 3) compliance of
    the normal components [1/Pa] (:func:`compliance_from_probes`)."""
    ds = np.diag(np.asarray(dsig33, float))
    if compliance is not None:
        return np.asarray(compliance, float) @ ds
    m = ds.mean()
    return m / (3.0 * K) + (ds - m) / (2.0 * G)


def compliance_from_probes(deps, dsigma) -> np.ndarray:
    """Compliance (3, 3) [1/Pa] of the normal components from three all-strain-controlled probes, probe k
    straining axis k only: ``deps[k]`` (3,) its strain increment, ``dsigma[k]`` (3, 3) its stress increment.
    Column k of the stiffness is ``diag(dsigma[k]) / deps[k][k]``; the stiffness is symmetrised (an
    elastic stiffness is) and inverted. Orthotropic in the cell's axes, as a sheared fabric is."""
    C = np.empty((3, 3))
    for k in range(3):
        d = float(np.asarray(deps[k], float)[k])
        if d == 0:
            raise ValueError(f"probe {k} does not strain axis {k}")
        C[:, k] = np.diag(np.asarray(dsigma[k], float)) / d
    C = 0.5 * (C + C.T)
    return np.linalg.inv(C)


def unloading_probe(stress33, size: float, axis: int) -> np.ndarray:
    """Principal increment (3,) of an all-strain-controlled unloading probe of ``axis``: ``size`` (> 0)
    with the sign that shrinks the stress deviator (extension along an axis more compressive than the
    mean, compression along one less so; extension at an isotropic state)."""
    s = np.diag(np.asarray(stress33, float))
    dev = s[axis] - s.mean()
    d = np.zeros(3)
    d[axis] = size if dev <= 0 else -size
    return d


@dataclass
class Estimate:
    """Plastic dilatancy of one probe and its range over the modulus uncertainty."""

    beta: float               # d eps_v^p / d eps_s^p at the nominal moduli (nan if no plastic shear)
    lo: float                 # smallest and largest beta over the moduli box (-inf/inf: unbounded)
    hi: float
    plastic_fraction: float   # d eps_s^p / d eps_s at the nominal moduli
    linear_half_width: float  # first-order half width (see linear_half_width)
    evp: float = float("nan")  # d eps_v^p, d eps_s^p at the nominal moduli
    esp: float = float("nan")

    @property
    def half_width(self) -> float:
        return 0.5 * (self.hi - self.lo)


def _split(deps3, ee, fk=1.0, fg=1.0):
    """(d eps_v^p, d eps_s^p, d eps_s) with the elastic strain ``ee`` (3,) split into its volumetric part
    divided by ``fk`` and its deviatoric part divided by ``fg`` (moduli x fk, x fg)."""
    de = np.asarray(deps3, float)
    m = ee.mean()
    evp, esp = vol_dev(de - (m / fk + (ee - m) / fg))
    return float(evp), float(esp), float(vol_dev(de)[1])


def linear_half_width(deps3, ee, delta: float) -> float:
    """First-order half width of beta for relative modulus errors up to ``delta``, elastic strain ``ee``
    (3,): ``delta (|d eps_v^e| + |beta| d eps_s^e) / d eps_s^p`` (inf without plastic shear)."""
    ev_e, es_e = vol_dev(np.asarray(ee, float))
    evp, esp, _ = _split(deps3, np.asarray(ee, float))
    if not esp > 0:
        return float("inf")
    return float(delta * (abs(ev_e) + abs(evp / esp) * es_e) / esp)


def estimate(deps3, dsig33, K: float | None, G: float | None, delta: float, compliance=None) -> Estimate:
    """Beta of a probe (principal ``deps3`` (3,), ``dsig33`` (3, 3) [Pa]) with the elastic part of moduli
    K, G [Pa] (or of a measured ``compliance``, :func:`elastic_strain`), and its range when the bulk and
    the shear stiffness are each off by a factor up to ``1 + delta`` (``delta`` >= 0) either way (the
    volumetric and deviatoric parts of the elastic strain scaled independently)."""
    if delta < 0:
        raise ValueError(f"modulus uncertainty must be >= 0, got {delta}")
    ee = elastic_strain(dsig33, K, G, compliance)
    evp, esp, es = _split(deps3, ee)
    fs = (1.0 / (1.0 + delta), 1.0, 1.0 + delta)
    vals = []
    for fk in fs:
        for fg in fs:
            ev_i, es_i, _ = _split(deps3, ee, fk, fg)
            vals.append(ev_i / es_i if es_i > 1e-12 * max(es, 1e-300) else np.nan)
    vals = np.array(vals)
    if np.any(~np.isfinite(vals)):
        lo, hi = -np.inf, np.inf
    else:
        lo, hi = float(vals.min()), float(vals.max())
    return Estimate(beta=float(evp / esp) if esp > 0 else float("nan"), lo=lo, hi=hi,
                    plastic_fraction=float(esp / es) if es > 0 else 0.0,
                    linear_half_width=linear_half_width(deps3, ee, delta), evp=evp, esp=esp)


def alignment(deps3, dsig33, stress33, K=None, G=None, compliance=None) -> float:
    """Cosine between the deviator of the plastic strain increment and that of the stress (as
    :func:`multiscale.coupling.upscaling.plastic_alignment`, any elastic part of :func:`elastic_strain`)."""
    dp = np.asarray(deps3, float) - elastic_strain(dsig33, K, G, compliance)
    dp = dp - dp.mean()
    s = np.diag(np.asarray(stress33, float))
    s = s - s.mean()
    n = np.linalg.norm(dp) * np.linalg.norm(s)
    return float(np.dot(dp, s) / n) if n > 0 else 0.0


def accept(est: Estimate, tolerance: float, alignment: float = 1.0) -> bool:
    """True when the probe's beta is known to ``tolerance`` (half width of its range) and its plastic
    part goes the way of the stress (``alignment`` > 0)."""
    return bool(np.isfinite(est.beta) and est.half_width <= tolerance and alignment > 0.0)
