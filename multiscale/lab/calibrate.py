"""Calibration of E, nu and the critical-state friction from one drained triaxial test.

The exact procedure (every window is a parameter, stored in the calibration JSON):

* **E and nu**, from the initial part of the test: the points with deviator ``q <= q_fraction * q_max``
  (default 0.5, the E50 range), at least the first three after the origin. In a drained triaxial test
  with the radial stress held, linear elasticity gives ``q = E |eps_zz|`` and
  ``eps_v = (1 - 2 nu) eps_zz`` (tension positive, in compression and in extension). E is the
  least-squares slope *through the origin* of q against |eps_zz| over the window, and
  ``nu = (1 - s)/2`` with s the least-squares slope through the origin of eps_v against eps_zz.
  (Through the origin because the model starts elastically from the consolidated state; it is a
  secant-type modulus that absorbs the initial bedding of the specimen.)
* **Critical-state friction**, from the late test, where the dilatancy is smallest: the window is the
  last ``1 - cv_fraction`` of the axial strain range (default cv_fraction = 2/3: the last third, e.g.
  10-15 % in a compression test to 15 %), or of the range up to ``limit`` (an extension test necks
  beyond about 8 %). These tests still dilate a little there, so the mobilised friction is corrected to
  zero dilatancy with the model's own stress-dilatancy relation at each point of the window:
  Matsuoka-Nakai eq. 2.14 ``tan phi_cv = tan phi - tan psi`` (psi from the measured plastic dilatancy,
  :mod:`multiscale.lab.dilatancy`), Drucker-Prager eq. 2.9 ``eta_cv = eta - beta``; the critical
  value is the mean over the window. The uncorrected mobilised friction at the end of the test and the
  zero-dilatancy intercept of a straight-line fit of tan phi against tan psi over the window are stored
  as diagnostics.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..constitutive import invariants as inv
from ..errors import ParameterError
from . import dilatancy as dil
from ..constitutive.matsuoka_nakai import psi_from_ratio
from .data import LabTest, read_test

DEFAULTS = dict(q_fraction=0.5, cv_fraction=2.0 / 3.0, limit=None, smooth=2, min_plastic=0.2)
#: settings of the stress-dilatancy laws (not of E, nu, phi_cv): the test's initial void ratio (needed by
#: the state-dependent law only) and the slope of the critical-state line e_c = e_c_ref - lam ln(p/p_ref)
LAW_DEFAULTS = dict(void_ratio=None, csl_slope=0.0)


def law_constants(test: LabTest, E: float, nu: float, window, smooth: int = 2, min_plastic: float = 0.2,
                  void_ratio: float | None = None, csl_slope: float = 0.0, laws=None,
                  limit: float | None = None) -> dict:
    """Constants of every stress-dilatancy law of :mod:`multiscale.lab.laws` (or of ``laws``) from this
    one test: ``{law: record}``; the state-dependent law gets ``None`` and a reason when the test's void
    ratio is not given. ``limit``: only the points up to this axial strain are fitted (as for the
    critical-state window)."""
    from . import laws as sd
    if not (isinstance(csl_slope, (int, float)) and math.isfinite(csl_slope) and abs(csl_slope) < 1):
        raise ParameterError(f"csl_slope (lam of the critical-state line) must be a number in (-1, 1), got "
                             f"{csl_slope!r}; 0 unless known from other tests")
    if void_ratio is not None and not (isinstance(void_ratio, (int, float)) and 0 < void_ratio < 5):
        raise ParameterError(f"void ratio must be a number in (0, 5), got {void_ratio!r}")
    r, defined = dil.dilatancy_ratio(test, E, nu, smooth, min_plastic)
    psi = psi_from_ratio(test.stress(), r)
    phi = dil.mobilised_friction(test, "matsuoka_nakai")
    e = None if void_ratio is None else sd.void_ratio(void_ratio, test.eps_v)
    keep = np.ones(len(test), bool) if limit is None else test.axial <= float(limit) + 1e-12
    phi, psi, r, defined, window, p = phi[keep], psi[keep], r[keep], defined[keep], window[keep], test.p[keep]
    e = None if e is None else e[keep]
    out = {}
    for law in (laws or sd.LAWS):
        if law == "li_dafalias" and e is None:
            out[law] = None
            out["li_dafalias_missing"] = ("needs the test's initial void ratio: void_ratio in [calibration] "
                                          "or --void-ratio of lab-calibrate")
            continue
        rec = sd.fit(law, phi, psi, r, test.is_extension, window, defined, e=e, p=p, lam=csl_slope)
        if law == "li_dafalias":
            rec["void_ratio_calibration_test"] = float(void_ratio)
        out[law] = rec
    return out


def elastic_constants(test: LabTest, q_fraction: float = 0.5):
    """(E [Pa], nu, window mask) from the initial part of the test (see module doc)."""
    if not 0 < q_fraction <= 1:
        raise ParameterError(f"q_fraction must lie in (0, 1], got {q_fraction!r}")
    q = test.q - test.q[0]
    ax = test.axial
    w = q <= q_fraction * q.max()
    w[:4] = True                     # at least the origin and the first three points
    # only the initial monotone stretch: stop at the first point beyond the window
    first_out = np.nonzero(~w)[0]
    if first_out.size:
        w[first_out[0]:] = False
    E = float(ax[w] @ q[w] / (ax[w] @ ax[w]))
    ez, ev = test.eps_zz[w], test.eps_v[w]
    s = float(ez @ ev / (ez @ ez))
    nu = (1.0 - s) / 2.0
    if not (E > 0 and -1.0 < nu < 0.5):
        raise ParameterError(f"{test.path}: the initial part (q <= {q_fraction} q_max, "
                             f"{int(w.sum())} points) gives E = {E:g} Pa, nu = {nu:g}, not an elastic "
                             "response; change q_fraction")
    return E, nu, w


def cv_window(test: LabTest, cv_fraction: float = 2.0 / 3.0, limit: float | None = None):
    """Mask of the late-test points used for the critical state."""
    ax = test.axial
    top = ax.max() if limit is None else min(ax.max(), float(limit))
    w = (ax >= cv_fraction * top) & (ax <= top + 1e-12)
    if w.sum() < 3:
        raise ParameterError(f"{test.path}: the critical-state window [{cv_fraction * top:.4g}, {top:.4g}] "
                             f"of axial strain holds {int(w.sum())} points; need at least 3")
    return w


def critical_friction(test: LabTest, model: str, E: float, nu: float, window,
                      smooth: int = 2, min_plastic: float = 0.2):
    """Critical-state friction of ``model`` (eta_cv, or phi_cv in rad) and diagnostics."""
    r, _ = dil.dilatancy_ratio(test, E, nu, smooth, min_plastic)
    f = dil.mobilised_friction(test, model)
    if model == "drucker_prager":
        d = r
        cv = f - d
        value = float(np.mean(cv[window]))
        tf, td = f[window], d[window]
    else:
        d = psi_from_ratio(test.stress(), r)
        cv = np.arctan(np.tan(f) - np.tan(d))
        value = float(np.arctan(np.mean(np.tan(cv[window]))))
        tf, td = np.tan(f[window]), np.tan(d[window])
    slope, icpt = np.polyfit(td, tf, 1)
    if model == "matsuoka_nakai":
        icpt = math.atan(icpt)
    diag = {"end_of_test_mobilised": float(f[-1] if not window[-1] else f[window][-1]),
            "mean_dilatancy_in_window": float(np.mean(d[window])),
            "std_of_estimates_in_window": float(np.std(cv[window])),
            "linear_fit_intercept": float(icpt), "linear_fit_slope": float(slope),
            "peak_mobilised": float(np.max(f))}
    return value, diag


def calibrate(test: LabTest, q_fraction=0.5, cv_fraction=2.0 / 3.0, limit=None, smooth=2,
              min_plastic=0.2, void_ratio=None, csl_slope=0.0) -> dict:
    """E, nu, phi_cv (MN) and eta_cv (DP) from one test, and the constants of every stress-dilatancy law
    (key ``laws``, :func:`law_constants`); returns the calibration record."""
    E, nu, we = elastic_constants(test, q_fraction)
    wc = cv_window(test, cv_fraction, limit)
    phi_cv, dmn = critical_friction(test, "matsuoka_nakai", E, nu, wc, smooth, min_plastic)
    eta_cv, ddp = critical_friction(test, "drucker_prager", E, nu, wc, smooth, min_plastic)
    laws = law_constants(test, E, nu, wc, smooth, min_plastic, void_ratio, csl_slope, limit=limit)
    ax = test.axial
    deg = math.degrees
    return {
        "E": E, "nu": nu,
        "phi_cv_deg": deg(phi_cv),
        "eta_cv": eta_cv,
        "eta_cv_meridian": "compression" if not test.is_extension else "extension",
        "source": str(test.path), "path": test.path_kind, "confining": test.confining,
        "settings": {"q_fraction": q_fraction, "cv_fraction": cv_fraction, "limit": limit,
                     "smooth": smooth, "min_plastic": min_plastic, "void_ratio": void_ratio,
                     "csl_slope": csl_slope},
        "laws": laws,
        "elastic_window": {"points": int(we.sum()), "axial_strain_max": float(ax[we].max()),
                           "q_max_Pa": float(test.q[we].max())},
        "critical_window": {"points": int(wc.sum()), "axial_strain": [float(ax[wc].min()),
                                                                      float(ax[wc].max())]},
        "diagnostics": {
            "matsuoka_nakai": {
                "phi_end_of_test_deg": deg(dmn["end_of_test_mobilised"]),
                "phi_peak_deg": deg(dmn["peak_mobilised"]),
                "mean_psi_in_window_deg": deg(dmn["mean_dilatancy_in_window"]),
                "phi_cv_std_in_window_deg": deg(dmn["std_of_estimates_in_window"]),
                "phi_cv_linear_fit_intercept_deg": deg(dmn["linear_fit_intercept"]),
                "linear_fit_slope": dmn["linear_fit_slope"]},
            "drucker_prager": {
                "eta_end_of_test": ddp["end_of_test_mobilised"],
                "eta_peak": ddp["peak_mobilised"],
                "mean_beta_in_window": ddp["mean_dilatancy_in_window"],
                "eta_cv_std_in_window": ddp["std_of_estimates_in_window"],
                "eta_cv_linear_fit_intercept": ddp["linear_fit_intercept"],
                "linear_fit_slope": ddp["linear_fit_slope"],
                "phi_from_eta_cv_deg": deg(float(inv.phi_from_eta(
                    eta_cv, "extension" if test.is_extension else "compression")))},
        },
        "units": "E in Pa; friction angles in degrees; eta, k, m, void ratios, lam dimensionless; p_ref in Pa",
    }


def calibrate_file(test: str | Path, confining: float, out_json: str | Path | None = None,
                   **settings) -> dict:
    """Read ``test``, calibrate, write ``out_json`` (if given); returns the calibration record."""
    opts = {**DEFAULTS, **LAW_DEFAULTS, **settings}
    rec = calibrate(read_test(test, confining), **opts)
    if out_json is not None:
        from ..output import write_summary
        write_summary(Path(out_json), rec)
    return rec


def load_calibration(path: str | Path) -> dict:
    """Read a calibration JSON written by :func:`calibrate_file`, checking its keys."""
    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"{path}: calibration file not found (write one with multiscale lab-calibrate)")
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ParameterError(f"{path}: not valid JSON: {e}") from None
    except UnicodeDecodeError as e:
        raise ParameterError(f"{path}: not a text file (byte {e.start} is not UTF-8); give the calibration "
                             "JSON written by multiscale lab-calibrate") from None
    if not isinstance(rec, dict):
        raise ParameterError(f"{path}: not a calibration record (a JSON object written by lab-calibrate)")
    for k in ("E", "nu", "phi_cv_deg", "eta_cv"):
        if not isinstance(rec.get(k), (int, float)) or not math.isfinite(rec[k]):
            raise ParameterError(f"{path}: key {k!r} missing or not a number")
    return rec
