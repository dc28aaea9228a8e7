"""From a DEM probe to the continuum's plastic parameters (pure numpy).

A probe returns the cell's contact (Love-Weber) stress ``sigma`` (tension positive, Pa) and its
dilatancy ``beta = d eps_v / d eps_s`` (dilation positive; total, or with the elastic part removed).
Two modes (paper section 4):

* ``independent``: friction from the cell stress (DP: ``eta = q/p = -3 sqrt(3/2) I2/I1``; MN: the
  mobilised Matsuoka-Nakai angle ``phi``), dilatancy from the cell strains;
* ``stress_dilatancy``: dilatancy from the cell strains, friction from eq. 2.9 (DP, ``eta = eta_cv + beta``)
  or eq. 2.14 (MN, ``tan phi = tan phi_cv + tan psi``).

For Matsuoka-Nakai the dilatancy angle is the psi whose flow rule reproduces the measured ratio at the
cell stress (:func:`multiscale.constitutive.matsuoka_nakai.psi_from_ratio`, beside the flow rule); on the
compression meridian that is ``sin psi = 3 beta / (6 + beta)``.
"""
from __future__ import annotations

import numpy as np

from ..constitutive import invariants as inv
from ..constitutive.matsuoka_nakai import psi_from_ratio
from ..dem.measures import plastic_increments, plastic_strain_increment  # noqa: F401  (the split used with measurable)
from ..errors import ParameterError

COUPLING_MODES = ("independent", "stress_dilatancy")


def measurable(esp: float, es: float, min_fraction: float, alignment: float = 1.0) -> bool:
    """True when the plastic shear is at least ``min_fraction`` of the total shear of the increment and
    goes the way of the stress (``alignment`` > 0, :func:`plastic_alignment`; default: not checked)."""
    return es > 0 and esp >= min_fraction * es and alignment > 0.0


def plastic_alignment(deps3, dsig33, stress33, K: float, G: float) -> float:
    """Cosine of the angle between the deviator of a probe's plastic strain increment and the deviator of
    the cell stress (principal/cell axes, diagonals only; elastic split as
    :func:`multiscale.dem.measures.plastic_strain_increment`, K, G in Pa). About 1 for a loading probe
    (0.94-0.99 in the DEM band's 217 probes); negative when the probe *unloads* the cell and its
    "plastic" part is reverse flow or the error of the elastic split, whose d eps_v^p / d eps_s^p is no
    dilatancy of the cell's yield surface (the shared outside cell of the DEM band, when the outside
    region rebounds: -0.99, beta 1.44 > eta 0.89). 0 when either deviator vanishes."""
    dp = plastic_strain_increment(deps3, dsig33, K, G)
    dp = dp - dp.mean()
    s = np.diag(np.asarray(stress33, float))
    s = s - s.mean()
    n = np.linalg.norm(dp) * np.linalg.norm(s)
    return float(np.dot(dp, s) / n) if n > 0 else 0.0


def parameters_from_probe(model: str, stress, beta, mode: str = "independent", critical_friction=None):
    """(friction, dilatancy) in the model's units (DP: eta, beta; MN: phi, psi in rad) from cell
    stresses (n, 6) and dilatancies (n,)."""
    stress = np.atleast_2d(np.asarray(stress, float))
    beta = np.atleast_1d(np.asarray(beta, float))
    if mode not in COUPLING_MODES:
        raise ParameterError(f"coupling mode must be one of {COUPLING_MODES}, got {mode!r}")
    if mode == "stress_dilatancy" and critical_friction is None:
        raise ParameterError("stress_dilatancy mode needs the critical-state friction")
    if model == "drucker_prager":
        dil = beta.copy()
        fr = inv.eta(stress) if mode == "independent" else inv.eta_from_beta(dil, critical_friction)
    elif model == "matsuoka_nakai":
        dil = psi_from_ratio(stress, beta)
        fr = inv.mn_friction_angle(stress) if mode == "independent" else inv.phi_from_psi(dil, critical_friction)
    else:
        raise ParameterError(f"unknown model {model!r}")
    if np.any(~np.isfinite(fr)):
        raise ParameterError("a cell stress is not compressive in every direction: no friction can be "
                             "upscaled from it (the cell has lost contact; check the probe)")
    return np.asarray(fr, float), np.asarray(dil, float)
