"""Stress invariants, friction conversions and stress-dilatancy relations (pure numpy, batched).

Conventions (see :mod:`multiscale.constitutive.tensors`): tensors are (n, 6) Mandel vectors,
**tension positive**, SI units. The names follow Andrade & Tu (2009):

* ``I1 = tr(sigma)`` (negative in compression), ``I2 = |s|`` (norm of the deviator ``s``),
  ``I3 = det(sigma)``;
* ``mean_stress = tr(sigma)/3`` (tension positive) and ``pressure = -tr(sigma)/3`` (compression
  positive, the geotechnical p);
* ``q = sqrt(3/2) |s|``, stress ratio ``-I2/I1``, friction ``eta = q / pressure = -3 sqrt(3/2) I2/I1``;
* Lode angle ``theta`` measured from the compression meridian, in [0, pi/3]
  (0 in triaxial compression, pi/3 in extension), ``tan theta = sqrt(3) b / (2 - b)``;
* ``b = (s2 - s3)/(s1 - s3)`` with s1 >= s2 >= s3 the *compressive* principal stresses.

Dilatancy ``beta`` is positive for dilation. Angles are in radians.
"""
from __future__ import annotations

import numpy as np

from .tensors import dev, from_mandel, norm, trace

SQ32 = np.sqrt(1.5)


def _safe_div(a, b):
    a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
    out = np.zeros(a.shape)
    np.divide(a, b, out=out, where=b != 0)
    return out


def I1(sig):
    """First invariant tr(sigma) [Pa], negative in compression."""
    return trace(np.asarray(sig, float))


def I2(sig):
    """Norm of the deviatoric stress |s| [Pa] (the paper's I2)."""
    return norm(dev(np.asarray(sig, float)))


def I3(sig):
    """Third invariant det(sigma) [Pa^3]."""
    return np.linalg.det(from_mandel(sig))


def mean_stress(sig):
    """tr(sigma)/3 [Pa], tension positive."""
    return I1(sig) / 3.0


def pressure(sig):
    """Geotechnical pressure p = -tr(sigma)/3 [Pa], compression positive."""
    return -I1(sig) / 3.0


def q_invariant(sig):
    """Von Mises equivalent stress q = sqrt(3/2)|s| [Pa]."""
    return SQ32 * I2(sig)


def stress_ratio(sig):
    """-I2/I1 (dimensionless), the paper's stress ratio; 0 where I1 = 0."""
    return _safe_div(-I2(sig), I1(sig))


def eta(sig):
    """Friction eta = q/p = -3 sqrt(3/2) I2/I1 (the Drucker-Prager mu)."""
    return 3.0 * SQ32 * stress_ratio(sig)


def principal_compressive(sig):
    """Principal stresses as compressions, sorted s1 >= s2 >= s3, shape (n, 3) [Pa]."""
    w = np.linalg.eigvalsh(from_mandel(sig))  # ascending, tension positive
    return -w  # descending compressions: -w[0] is the most compressive


def b_value(sig):
    """Intermediate principal stress parameter b in [0, 1]; 0 for an isotropic state."""
    c = principal_compressive(sig)
    return _safe_div(c[..., 1] - c[..., 2], c[..., 0] - c[..., 2])


def lode_angle(sig):
    """Lode angle from the compression meridian, in [0, pi/3] (0 = compression, pi/3 = extension)."""
    b = b_value(sig)
    return np.arctan2(np.sqrt(3.0) * b, 2.0 - b)


def eta_from_phi(phi, meridian: str = "compression"):
    """Drucker-Prager eta matching Mohr-Coulomb friction angle ``phi`` [rad] on one meridian."""
    s = np.sin(phi)
    if meridian == "compression":
        return 6.0 * s / (3.0 - s)
    if meridian == "extension":
        return 6.0 * s / (3.0 + s)
    raise ValueError(f"meridian must be 'compression' or 'extension', not {meridian!r}")


def phi_from_eta(eta_, meridian: str = "compression"):
    """Inverse of :func:`eta_from_phi` [rad]."""
    eta_ = np.asarray(eta_, float)
    if meridian == "compression":
        return np.arcsin(3.0 * eta_ / (6.0 + eta_))
    if meridian == "extension":
        return np.arcsin(3.0 * eta_ / (6.0 - eta_))
    raise ValueError(f"meridian must be 'compression' or 'extension', not {meridian!r}")


def mn_alpha(phi):
    """Matsuoka-Nakai constant alpha = I1 I2'/I3 = 9 + 8 tan^2 phi for friction angle phi [rad]."""
    return 9.0 + 8.0 * np.tan(phi) ** 2


def mn_friction_angle(sig):
    """Mobilised Matsuoka-Nakai friction angle [rad] of compressive stress states.

    alpha = I1 I2'/I3 from the principal stresses (sign-invariant), tan^2 phi = (alpha - 9)/8.
    Returns nan where some principal stress is not compressive.
    """
    c = principal_compressive(sig)
    i1 = c.sum(-1)
    i2p = c[..., 0] * c[..., 1] + c[..., 1] * c[..., 2] + c[..., 2] * c[..., 0]
    i3 = c.prod(-1)
    ok = c[..., 2] > 0
    alpha = np.where(ok, _safe_div(i1 * i2p, np.where(ok, i3, 1.0)), np.nan)
    return np.arctan(np.sqrt(np.maximum(alpha - 9.0, 0.0) / 8.0))


# --- stress-dilatancy -------------------------------------------------------------------------

def beta_from_eta(eta_, eta_cv):
    """Paper eq. 2.9: beta = eta - eta_cv (Drucker-Prager friction and dilatancy)."""
    return np.asarray(eta_, float) - eta_cv


def eta_from_beta(beta, eta_cv):
    """Inverse of eq. 2.9: eta = eta_cv + beta."""
    return np.asarray(beta, float) + eta_cv


def psi_from_phi(phi, phi_cv):
    """Paper eq. 2.14: tan psi = tan phi - tan phi_cv [rad]."""
    return np.arctan(np.tan(phi) - np.tan(phi_cv))


def phi_from_psi(psi, phi_cv):
    """Inverse of eq. 2.14: tan phi = tan phi_cv + tan psi [rad]."""
    return np.arctan(np.tan(phi_cv) + np.tan(psi))


# --- strain measures --------------------------------------------------------------------------

def volumetric_strain(eps):
    """eps_v = tr(eps), tension (dilation) positive."""
    return trace(np.asarray(eps, float))


def deviatoric_strain(eps):
    """eps_s = sqrt(2/3) |dev(eps)| (non-negative)."""
    return np.sqrt(2.0 / 3.0) * norm(dev(np.asarray(eps, float)))


def state_columns(step, E, S, mu, beta) -> dict:
    """The history.csv contract columns (one builder for every kind: the material-point driver, the
    coupled triaxial element, the FE run's volume averages) of strains E and stresses S, (m, 6) Mandel
    each [-, Pa, tension positive], and DP-equivalent (mu, beta) (m,): step, the normal components,
    p (compression positive), q, eps_v, eps_s, stress_ratio, mu, beta."""
    E, S = np.asarray(E, float), np.asarray(S, float)
    return {
        "step": np.asarray(step),
        "eps_xx": E[:, 0], "eps_yy": E[:, 1], "eps_zz": E[:, 2],
        "sig_xx": S[:, 0], "sig_yy": S[:, 1], "sig_zz": S[:, 2],
        "p": pressure(S), "q": q_invariant(S),
        "eps_v": volumetric_strain(E), "eps_s": deviatoric_strain(E),
        "stress_ratio": stress_ratio(S),
        "mu": np.asarray(mu), "beta": np.asarray(beta),
    }
