"""Prediction of a drained triaxial test with calibrated constants.

The material point is driven along the test's own path (compression or extension, read from the file)
to its final axial strain, radial stress held at the confining stress. The dilatancy evolves from the
test's own measured volumetric strain (:mod:`multiscale.lab.dilatancy`, tabulated against the axial
strain) and the friction follows from stress-dilatancy with the calibrated critical-state friction:
Matsuoka-Nakai eq. 2.14 (``tan phi = tan phi_cv + tan psi``) or Drucker-Prager eq. 2.9
(``eta = eta_cv + beta``). Parameters are frozen within a step and updated after it (semi-implicit).

The errors are measured at the test's own points: the prediction is interpolated to each measured
axial strain, and

    rms_stress_ratio_error       = sqrt(mean((sr_pred - sr_meas)^2)),  sr = sigma1'/sigma3'
    rms_volumetric_strain_error  = sqrt(mean((eps_v_pred - eps_v_meas)^2))   [m/m]

A predicted state whose minor principal stress is not compressive (sigma3 >= 0: Drucker-Prager with a
compression friction in extension can drive the axial stress to zero) has no finite sigma1/sigma3; its
stress ratio is capped at ``SR_CAP`` = 100 for the error and the capped points are counted in the
summary.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ..errors import ConvergenceError, ParameterError
from ..output import HISTORY_HEADER, pyplot, write_csv, write_summary
from . import dilatancy as dil
from .calibrate import load_calibration
from .data import LabTest, read_test

MODELS = ("matsuoka_nakai", "drucker_prager")
SR_CAP = 100.0
#: default axial strain per load step
STEP = 5e-4


def make_model(model: str, E: float, nu: float):
    if model == "drucker_prager":
        from ..constitutive.drucker_prager import DruckerPrager
        return DruckerPrager(E, nu)
    if model == "matsuoka_nakai":
        from ..constitutive.matsuoka_nakai import MatsuokaNakai
        return MatsuokaNakai(E, nu)
    raise ParameterError(f"unknown model {model!r}; choose one of {', '.join(MODELS)}")


def principal_ratio(sig_xx, sig_zz):
    """sigma1/sigma3 of axisymmetric states (tension-positive input); capped at SR_CAP."""
    a = -np.asarray(sig_xx, float)
    z = -np.asarray(sig_zz, float)
    hi, lo = np.maximum(a, z), np.minimum(a, z)
    out = np.full(hi.shape, SR_CAP)
    ok = lo > hi / SR_CAP
    out[ok] = hi[ok] / lo[ok]
    return out, ~ok


def rms(a):
    a = np.asarray(a, float)
    return float(np.sqrt(np.mean(a * a))) if a.size else float("nan")


def law_record(calib: dict, law: str, source="the calibration") -> dict:
    """The constants of stress-dilatancy ``law`` in a calibration record (``paper``: phi_cv_deg)."""
    from .laws import CONSTANTS
    if law == "paper":
        return {"phi_cv_deg": float(calib["phi_cv_deg"])}
    rec = (calib.get("laws") or {}).get(law) if isinstance(calib.get("laws"), dict) else None
    if not isinstance(rec, dict):
        why = (calib.get("laws") or {}).get(f"{law}_missing") if isinstance(calib.get("laws"), dict) else None
        raise ParameterError(f"{source} has no constants of dilatancy law {law!r}" +
                             (f": it {why}" if why else "; it was written before the laws were added: "
                              "calibrate again with multiscale lab-calibrate"))
    for k in CONSTANTS[law]:
        if not isinstance(rec.get(k), (int, float)) or not math.isfinite(rec[k]):
            raise ParameterError(f"{source}: constant {k!r} of dilatancy law {law!r} missing or not a number")
    return dict(rec)


def predict(test: LabTest, calib: dict, model: str, *, critical_friction: float | None = None,
            steps: int | None = None, homogeneous_limit: float | None = None, progress: str | None = None,
            law: str = "paper", void_ratio: float | None = None):
    """Run the prediction; returns (history dict, comparison dict, summary dict).

    ``law``: the stress-dilatancy law (:mod:`multiscale.lab.laws`; ``paper`` = eq. 2.14 for MN, eq. 2.9
    for DP, the only one for DP); its constants come from ``calib["laws"]``. ``void_ratio``: the test's
    initial void ratio (the state-dependent law ``li_dafalias`` only).
    ``critical_friction`` overrides the calibrated one (eta_cv, or phi_cv in **degrees** for MN).
    ``homogeneous_limit``: axial strain beyond which the specimen is known not to deform homogeneously;
    errors are reported over all points and, separately, over the points up to this limit.
    ``progress``: a label under which the load steps print progress lines (None: quiet).
    """
    from ..material_point import drive
    from .laws import check_law
    if model not in MODELS:
        raise ParameterError(f"unknown model {model!r}; choose one of {', '.join(MODELS)}")
    check_law(law, model)
    consts = law_record(calib, law) if law != "paper" else None
    if consts is not None and critical_friction is not None:
        consts["phi_cv_deg"] = float(critical_friction)
    E, nu = float(calib["E"]), float(calib["nu"])
    settings = calib.get("settings", {})
    smooth, min_plastic = int(settings.get("smooth", 2)), float(settings.get("min_plastic", 0.2))
    cf, cf_model = _critical_friction(model, calib, consts, critical_friction)
    table = dil.extract(test, model, E, nu, cf_model, smooth, min_plastic)
    law_name = law
    if consts is None:
        law = dil.axial_law(table, cf_model)
    else:
        law = dil.LawTable(table, law_name, consts, test.is_extension, void_ratio, test.confining)
    mat = make_model(model, E, nu)
    final = float(test.eps_zz[-1])
    nsteps = int(steps) if steps else max(50, int(math.ceil(abs(final) / STEP)))
    t0 = time.perf_counter()
    try:
        pl = None
        if progress:
            from ..progress import ProgressLine
            pl = ProgressLine(nsteps, progress)
        h = drive(mat, law, test.path_kind, test.confining, final, nsteps, progress=pl)
    except ConvergenceError as e:
        raise ConvergenceError(f"{test.path}: {model} ({law_name}) prediction did not converge: {e}") from None
    wall = time.perf_counter() - t0
    h = {k: np.asarray(v) for k, v in h.items()}
    comp, capped = _comparison(test, h, table, law, consts, model)
    ax, sr_p, ev_p = comp["axial_strain"], comp["sr_predicted"], comp["eps_v_predicted"]
    d_sr = sr_p - test.sr
    d_ev = ev_p - test.eps_v
    summary = {
        "test": str(test.path), "path": test.path_kind, "confining_Pa": test.confining,
        "model": model, "dilatancy_law": law_name, "E": E, "nu": nu,
        ("eta_cv" if model == "drucker_prager" else "phi_cv_deg"): cf,
        "rms_stress_ratio_error": rms(d_sr),
        "rms_volumetric_strain_error": rms(d_ev),
        "max_abs_stress_ratio_error": float(np.max(np.abs(d_sr))),
        "points": int(len(test)),
        "capped_points": int(capped.sum()),
        "peak_sr_measured": float(test.sr.max()),
        "peak_sr_predicted": float(sr_p.max()),
        "final_eps_v_measured": float(test.eps_v[-1]),
        "final_eps_v_predicted": float(ev_p[-1]),
        "steps": nsteps, "drive_wall_time_s": wall,
    }
    if consts is not None:
        summary["law_constants"] = consts
        if void_ratio is not None:
            summary["void_ratio"] = float(void_ratio)
    if homogeneous_limit is not None:
        w = ax <= float(homogeneous_limit) + 1e-12
        summary["homogeneous_limit"] = float(homogeneous_limit)
        summary["rms_stress_ratio_error_homogeneous"] = rms(d_sr[w])
        summary["rms_volumetric_strain_error_homogeneous"] = rms(d_ev[w])
    return h, comp, summary


def _critical_friction(model: str, calib: dict, consts: dict | None, critical_friction) -> tuple[float, float]:
    """(the critical friction as reported: eta_cv for DP, phi_cv in degrees for MN; the same in the
    model's units: eta_cv, or phi_cv in radians), from the override, the law's constants or the calibration."""
    if model == "drucker_prager":
        cf = float(calib["eta_cv"] if critical_friction is None else critical_friction)
        return cf, cf
    if consts is not None:
        cf = consts["phi_cv_deg"]
    else:
        cf = float(calib["phi_cv_deg"] if critical_friction is None else critical_friction)
    return cf, math.radians(cf)


def _comparison(test: LabTest, h: dict, table, law, consts, model: str) -> tuple[dict, np.ndarray]:
    """The prediction ``h`` (whose ``sr`` column this adds) interpolated at the test's axial strains
    (|eps_zz| increases along both paths) beside the measurements, and which points were capped."""
    sr_h, capped_h = principal_ratio(h["sig_xx"], h["sig_zz"])
    h["sr"] = sr_h
    ax_h = np.abs(h["eps_zz"])
    ax = test.axial
    sr_p = np.interp(ax, ax_h, sr_h)
    ev_p = np.interp(ax, ax_h, h["eps_v"])
    capped = np.interp(ax, ax_h, capped_h.astype(float)) > 0
    comp = {"axial_strain": ax, "eps_zz": test.eps_zz, "sr_measured": test.sr, "sr_predicted": sr_p,
            "eps_v_measured": test.eps_v, "eps_v_predicted": ev_p,
            "dilatancy_ratio_measured": table.ratio}
    comp.update({k: v for k, v in table.columns().items() if k in ("beta", "psi_deg")})
    fname = "eta" if model == "drucker_prager" else "phi_deg"
    if consts is None:
        fr = law._at(ax)[0]
        comp[f"friction_{fname}"] = fr if model == "drucker_prager" else np.degrees(fr)
    else:   # the law's friction along the driven path (it depends on the predicted state)
        comp[f"friction_{fname}"] = np.interp(ax, ax_h, h["phi_deg"])
    return comp, capped


#: stress ratios above this are drawn at it (with markers and a note) in prediction.png
PLOT_CAP = 12.0


def plot_prediction(path: Path, comps: list[tuple[str, dict, dict]], title: str = ""):
    """Measured against predicted stress ratio (top) and volumetric strain (bottom)."""
    plt = pyplot()
    fig, ax = plt.subplots(2, 1, figsize=(6, 7), sharex=True)
    first = comps[0][1]
    x = 100 * np.abs(first["eps_zz"])
    ax[0].plot(x, first["sr_measured"], "ko", ms=3, label="measured")
    ax[1].plot(x, 100 * first["eps_v_measured"], "ko", ms=3, label="measured")
    notes = []
    for label, c, s in comps:
        xx = 100 * np.abs(c["eps_zz"])
        sr = np.asarray(c["sr_predicted"], float)
        over = sr > PLOT_CAP
        line, = ax[0].plot(xx, np.minimum(sr, PLOT_CAP), "-",
                           label=f"{label} (RMS {s['rms_stress_ratio_error']:.3f})")
        if np.any(over):   # off the scale: drawn at the plot's cap with markers, and said so
            ax[0].plot(xx[over], np.full(int(over.sum()), PLOT_CAP), "^", ms=4, color=line.get_color(),
                       label=f"{label}: {int(over.sum())} points above {PLOT_CAP:g}, drawn at {PLOT_CAP:g}")
            notes.append(f"{label}: {int(over.sum())} of {len(sr)} predicted points above {PLOT_CAP:g} "
                         f"(drawn at {PLOT_CAP:g}, max {sr.max():.3g})" +
                         (f";\n{s['capped_points']} of them at the cap {SR_CAP:g} (sigma3' near 0) used in the RMS"
                          if s.get("capped_points") else ""))
        ax[1].plot(xx, 100 * c["eps_v_predicted"], "-",
                   label=f"{label} (RMS {100 * s['rms_volumetric_strain_error']:.3f} %)")
    if notes:
        ax[0].set_ylim(top=PLOT_CAP * 1.3)
        ax[0].text(0.02, 0.97, "\n".join(notes), transform=ax[0].transAxes, va="top", fontsize=7,
                   bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "0.7"})
    ax[0].set_ylabel(f"sigma1'/sigma3' (plot capped at {PLOT_CAP:g})" if notes else "sigma1'/sigma3'")
    ax[1].set_ylabel("eps_v [%] (dilation positive)")
    ax[1].set_xlabel("axial strain |eps_zz| [%]\n(shortening in compression, lengthening in extension)")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8, loc="center right" if (notes and a is ax[0]) else "best")
    if title:
        ax[0].set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_prediction(out_dir: Path, h: dict, comp: dict, summary: dict, label: str):
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_csv(out_dir / "history.csv", h, comments=HISTORY_HEADER + [
        "sr = sigma1'/sigma3' of the compressive principal stresses (capped at 100)",
        f"prediction of {summary['test']} with {summary['model']}, dilatancy law {summary.get('dilatancy_law', 'paper')}"])
    write_csv(out_dir / "comparison.csv", comp, comments=[
        "at the measured points; strains tension positive (eps_v > 0 is dilation), m/m",
        "axial_strain = |eps_zz|; sr = sigma1'/sigma3'"])
    plot_prediction(out_dir / "prediction.png", [(label, comp, summary)],
                    title=f"{Path(summary['test']).name}: {summary['model']}, law {summary.get('dilatancy_law', 'paper')}")
    summary = dict(summary)
    summary["files"] = {"history": "history.csv", "comparison": "comparison.csv",
                        "plot": "prediction.png"}
    write_summary(out_dir / "summary.json", summary)
    return summary


def check_request(calib: dict, model: str, law: str, void_ratio, source="the calibration"):
    """Every check of a prediction request that needs no test run (law known and fitting the model, its
    constants present, the void ratio where the law needs one), so bad input fails before any work."""
    from .laws import check_law
    check_law(law, model)
    if law != "paper":
        law_record(calib, law, source)
    if law == "li_dafalias":
        if void_ratio is None:
            raise ParameterError("dilatancy law 'li_dafalias' needs the predicted test's initial void ratio: "
                                 "give --void-ratio E0 (e.g. 0.604 for the Ottawa F65 files)")
    check_void_ratio(void_ratio)


def check_void_ratio(void_ratio):
    """None, or a void ratio in (0, 5); else a ParameterError."""
    if void_ratio is not None and not (isinstance(void_ratio, (int, float)) and math.isfinite(void_ratio)
                                       and 0 < void_ratio < 5):
        raise ParameterError(f"void ratio must be a number in (0, 5), got {void_ratio!r}")


def predict_file(test, confining, calibration_json, model, out_dir, *, critical_friction=None,
                 steps=None, homogeneous_limit=None, law="paper", void_ratio=None) -> dict:
    """CLI entry: predict ``test`` with the constants of ``calibration_json``; writes ``out_dir``
    (history.csv, comparison.csv, prediction.png, summary.json) and returns the summary."""
    t0 = time.perf_counter()
    calib = load_calibration(calibration_json)
    check_request(calib, model, law, void_ratio, str(calibration_json))
    t = read_test(test, confining)
    label = model if law == "paper" else f"{model} {law}"
    h, comp, s = predict(t, calib, model, critical_friction=critical_friction, steps=steps,
                         homogeneous_limit=homogeneous_limit, progress=f"lab-predict {label}",
                         law=law, void_ratio=void_ratio)
    s["calibration"] = str(calibration_json)
    s["wall_time_s"] = time.perf_counter() - t0
    return write_prediction(Path(out_dir), h, comp, s, label)
