"""Stress-dilatancy laws for Matsuoka-Nakai: the friction angle from the dilatancy (and the state).

Pure numpy, no I/O. Angles in **radians**; ``psi`` is the Matsuoka-Nakai dilatancy angle whose flow rule
gives the measured plastic dilatancy ratio ``r = d eps_v^p / d eps_s^p`` (dilation positive,
:func:`multiscale.constitutive.matsuoka_nakai.psi_from_ratio`; in triaxial compression ``r = 6 sin psi/(3 - sin psi)``,
in extension ``6 sin psi/(3 + sin psi)``). The friction angle ``phi`` is the Matsuoka-Nakai one, which
equals the Mohr-Coulomb angle in triaxial compression and extension: ``sigma1/sigma3 = (1 + sin phi)/(1 - sin phi)``.

Laws (``LAWS``), with their constants:

``paper``        eq. 2.14 of Andrade & Tu (2009): ``tan phi = tan phi_cv + tan psi``. Constant: phi_cv.
``linear``       fitted slope: ``tan phi = tan phi_cv + k tan psi``. Constants: phi_cv, k.
``rowe``         Rowe (1962), triaxial forms, plastic strain rates, compression positive inside the
                 bracket: compression ``R = K D`` with ``D = 1 - d eps_v/d eps_1 = (3 + 2r)/(3 - r)``,
                 extension (sigma1 = sigma2 radial) ``R = K D`` with ``D = -d eps_3/(2 d eps_1)
                 = (3 + r)/(3 - 2r)``; ``R = sigma1/sigma3``, ``K = (1 + sin phi_cv)/(1 - sin phi_cv)``
                 (Rowe's phi_f taken at its critical-state bound phi_cv). Constant: phi_cv.
``li_dafalias``  state-dependent, after Li & Dafalias (2000), ``d = d0 (M exp(m psi_s) - eta)``, written in
                 the angles of this model: ``tan phi = tan phi_cv exp(m psi_s) + k tan psi`` with the state
                 parameter ``psi_s = e - e_c(p)``, ``e = e0 + (1 + e0) eps_v`` (eps_v tension positive) and
                 the critical-state line ``e_c(p) = e_c_ref - lam ln(p/p_ref)``. Constants: phi_cv, m, k
                 (k = 1/d0 in Li & Dafalias' notation), e_c_ref, p_ref, lam; a test's initial void ratio e0.
                 A dense state (psi_s < 0) lowers the friction at a given dilatancy; at the critical state
                 (psi_s = 0, psi = 0) phi = phi_cv.

The compression and extension forms of Rowe's relation are derived in docs/lab.md; the law needs the
path, so :func:`friction` takes ``extension`` (True for triaxial extension).
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import ParameterError

LAWS = ("paper", "linear", "rowe", "li_dafalias")
#: constants of each law (keys of its calibration record), for messages and docs
CONSTANTS = {"paper": ("phi_cv_deg",), "linear": ("phi_cv_deg", "k"), "rowe": ("phi_cv_deg",),
             "li_dafalias": ("phi_cv_deg", "m", "k", "e_c_ref", "p_ref_Pa", "lam")}
#: bounds of the friction angle a law may return [rad] (the model needs 0 < phi < pi/2)
PHI_MIN, PHI_MAX = math.radians(1.0), math.radians(80.0)
#: exponent bound of the state factor (keeps exp finite for extreme states)
_STATE_EXP_MAX = 5.0


def check_law(law: str, model: str = "matsuoka_nakai") -> str:
    """``law`` if it is known and fits ``model``; else a ParameterError naming the choices."""
    if law not in LAWS:
        raise ParameterError(f"unknown dilatancy law {law!r}; choose one of {', '.join(LAWS)}")
    if model == "drucker_prager" and law != "paper":
        raise ParameterError(f"dilatancy law {law!r} is written for matsuoka_nakai; drucker_prager uses "
                             "eq. 2.9 only (dilatancy law 'paper'): give --model matsuoka_nakai or "
                             "--dilatancy-law paper")
    return law


def rowe_D(ratio, extension: bool):
    """Rowe's dilatancy factor D of the plastic dilatancy ratio r (dilation positive): compression
    (3 + 2r)/(3 - r), extension (3 + r)/(3 - 2r); the critical state r = 0 gives D = 1."""
    r = np.asarray(ratio, float)
    if extension:
        return (3.0 + r) / (3.0 - 2.0 * r)
    return (3.0 + 2.0 * r) / (3.0 - r)


def phi_from_sr(sr):
    """Mohr-Coulomb (= Matsuoka-Nakai in triaxial states) angle of sigma1/sigma3 = sr [rad]."""
    sr = np.asarray(sr, float)
    return np.arcsin((sr - 1.0) / (sr + 1.0))


def sr_from_phi(phi):
    s = np.sin(np.asarray(phi, float))
    return (1.0 + s) / (1.0 - s)


def state_parameter(c: dict, e, p):
    """psi_s = e - e_c(p) with e_c(p) = e_c_ref - lam ln(p/p_ref); p compression positive [Pa]."""
    p = np.maximum(np.asarray(p, float), 1.0)
    return np.asarray(e, float) - (c["e_c_ref"] - c["lam"] * np.log(p / c["p_ref_Pa"]))


def void_ratio(e0: float, eps_v):
    """e = e0 + (1 + e0) eps_v (small strains, eps_v tension = dilation positive)."""
    return e0 + (1.0 + e0) * np.asarray(eps_v, float)


def friction(law: str, c: dict, psi, ratio, extension: bool, e=None, p=None):
    """Friction angle phi [rad] of ``law`` with constants ``c`` (its calibration record) at dilatancy angle
    ``psi`` [rad] / plastic dilatancy ratio ``ratio``; ``e`` (void ratio) and ``p`` [Pa, compression
    positive] only for ``li_dafalias``. Clipped to [PHI_MIN, PHI_MAX]."""
    psi = np.asarray(psi, float)
    tcv = math.tan(math.radians(c["phi_cv_deg"]))
    if law == "paper":
        phi = np.arctan(tcv + np.tan(psi))
    elif law == "linear":
        phi = np.arctan(tcv + c["k"] * np.tan(psi))
    elif law == "rowe":
        K = float(sr_from_phi(math.radians(c["phi_cv_deg"])))
        sr = np.maximum(K * rowe_D(ratio, extension), 1.0 + 1e-9)
        phi = phi_from_sr(sr)
    elif law == "li_dafalias":
        if e is None or p is None:
            raise ParameterError("dilatancy law 'li_dafalias' needs the void ratio and the mean stress")
        x = np.clip(c["m"] * state_parameter(c, e, p), -_STATE_EXP_MAX, _STATE_EXP_MAX)
        phi = np.arctan(tcv * np.exp(x) + c["k"] * np.tan(psi))
    else:
        raise ParameterError(f"unknown dilatancy law {law!r}; choose one of {', '.join(LAWS)}")
    phi = np.where(np.isfinite(phi), phi, PHI_MIN)
    return np.clip(phi, PHI_MIN, PHI_MAX)


# -- calibration on one test --------------------------------------------------------------------

def fit(law: str, phi, psi, ratio, extension: bool, window, plastic, e=None, p=None, lam: float = 0.0,
        m_max: float = 60.0) -> dict:
    """Constants of ``law`` from one test's measured mobilised friction ``phi`` and dilatancy ``psi``
    (rad) / ``ratio`` at its points; ``window``: mask of the late-test (critical-state) points,
    ``plastic``: mask of the points where the dilatancy was measured. Procedures (docs/lab.md):

    * paper:  tan phi_cv = mean over the window of (tan phi - tan psi) (the calibration's existing rule);
    * rowe:   K = mean over the window of sigma1/sigma3 / D(r), phi_cv from K;
    * linear: k by least squares over all plastic points with the intercept tied to the window,
      ``tan phi - mean_w(tan phi) = k (tan psi - mean_w(tan psi))``, closed form
      ``k = (u . v)/(v . v)``; then tan phi_cv = mean_w(tan phi) - k mean_w(tan psi). Phi_cv is thus the
      window's friction corrected to zero dilatancy by the law itself, as for eq. 2.14;
    * li_dafalias: e_c_ref = the void ratio at the end of the test and p_ref its mean stress (the test's
      end is the nearest it comes to the critical state), lam given (one test cannot see the slope of the
      critical-state line); for each m the model is linear in (tan phi_cv, k), solved by least squares over
      the plastic points; m minimises the residual (golden section on [0, m_max] after a grid).
    """
    tf, tp = np.tan(np.asarray(phi, float)), np.tan(np.asarray(psi, float))
    w, pl = np.asarray(window, bool), np.asarray(plastic, bool)
    if w.sum() < 3 or pl.sum() < 3:
        raise ParameterError(f"dilatancy law {law!r}: need at least 3 critical-state and 3 plastic points "
                             f"(have {int(w.sum())} and {int(pl.sum())})")
    if law == "paper":
        return {"phi_cv_deg": math.degrees(math.atan(float(np.mean(tf[w] - tp[w]))))}
    if law == "rowe":
        sr = sr_from_phi(phi)
        K = float(np.mean(sr[w] / rowe_D(np.asarray(ratio)[w], extension)))
        return {"phi_cv_deg": math.degrees(float(phi_from_sr(K)))}
    if law == "linear":
        u = tf[pl] - tf[w].mean()
        v = tp[pl] - tp[w].mean()
        if v @ v <= 0:
            raise ParameterError("dilatancy law 'linear': the dilatancy does not vary over the test; k "
                                 "cannot be fitted")
        k = float(u @ v / (v @ v))
        a = float(tf[w].mean() - k * tp[w].mean())
        res = tf[pl] - a - k * tp[pl]
        return {"phi_cv_deg": math.degrees(math.atan(a)), "k": k,
                "rms_tan_phi_residual": float(np.sqrt(np.mean(res ** 2)))}
    if law == "li_dafalias":
        if e is None or p is None:
            raise ParameterError("dilatancy law 'li_dafalias' needs the test's void ratio (void_ratio = e0)")
        e, p = np.asarray(e, float), np.asarray(p, float)
        c = {"e_c_ref": float(e[-1]), "p_ref_Pa": float(p[-1]), "lam": float(lam)}
        ps = state_parameter(c, e, p)[pl]
        y, t2 = tf[pl], tp[pl]

        def solve(m):
            A = np.column_stack([np.exp(np.clip(m * ps, -_STATE_EXP_MAX, _STATE_EXP_MAX)), t2])
            sol, *_ = np.linalg.lstsq(A, y, rcond=None)
            r = y - A @ sol
            return float(r @ r), sol

        grid = np.linspace(0.0, m_max, 121)
        vals = [solve(m)[0] for m in grid]
        i = int(np.argmin(vals))
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
        g = (math.sqrt(5) - 1) / 2
        for _ in range(60):
            a1, a2 = hi - g * (hi - lo), lo + g * (hi - lo)
            if solve(a1)[0] < solve(a2)[0]:
                hi = a2
            else:
                lo = a1
        m = 0.5 * (lo + hi)
        ss, (tcv, k) = solve(m)
        if not tcv > 0:
            raise ParameterError("dilatancy law 'li_dafalias': the fit gives tan phi_cv <= 0; the test does "
                                 "not determine the state dependence")
        c.update({"phi_cv_deg": math.degrees(math.atan(tcv)), "m": float(m), "k": float(k),
                  "rms_tan_phi_residual": math.sqrt(ss / y.size)})
        return c
    raise ParameterError(f"unknown dilatancy law {law!r}; choose one of {', '.join(LAWS)}")
