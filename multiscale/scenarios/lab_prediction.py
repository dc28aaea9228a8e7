"""Scenario kind ``lab_prediction``: the paper's section 5.1 end to end on drained triaxial tests.

1. Calibrate E, nu and the critical-state friction from one test (``[calibration]``, see
   :mod:`multiscale.lab.calibrate` for the procedure and windows).
2. Predict every ``[[tests]]`` entry with Matsuoka-Nakai + stress-dilatancy (eq. 2.14), dilatancy from
   the test's own volumetric strain, the same three constants (E, nu, phi_cv) for all tests.
   With ``dilatancy_laws`` in ``[prediction]`` also with the other stress-dilatancy laws of
   :mod:`multiscale.lab.laws` (folders ``matsuoka_nakai_<law>``), each calibrated on the same one test.
3. The same with Drucker-Prager + eq. 2.9 and the calibration test's eta_cv; then the triaxiality
   point: eta_cv (and phi_cv) fitted separately to every test by the same late-test procedure, and
   both models re-run with each test's own critical friction (the folders ``*_own_*``).

Writes ``calibration.json``, per test and model a folder with history.csv / comparison.csv /
prediction.png / summary.json, the combined figure ``lab_prediction.png`` and ``summary.json``.

Scenario file::

    kind = "lab_prediction"
    [calibration]
    test = "data/ottawa_f65/TC_e604_s100.csv"   # relative to the scenario file
    confining = 100e3                           # Pa
    q_fraction = 0.5        # optional: E, nu from points with q <= q_fraction q_max
    cv_fraction = 0.6667    # optional: critical state from the last (1 - cv_fraction) of the test
    void_ratio = 0.604      # optional: initial void ratio (the state-dependent law li_dafalias only)
    csl_slope = 0.0         # optional: lam of e_c = e_c_ref - lam ln(p/p_ref) (li_dafalias; default 0)
    [prediction]
    step = 5e-4             # optional: axial strain per load step
    dilatancy_laws = ["paper", "linear", "rowe", "li_dafalias"]   # optional, default ["paper"]
    [[tests]]
    file = "data/ottawa_f65/TE_e604_s200.csv"
    confining = 200e3
    label = "TE 200 kPa"    # optional
    homogeneous_limit = 0.08  # optional: necking beyond; errors also reported up to it, and the
                              # test's own critical-state window ends there
    void_ratio = 0.604        # optional (required by li_dafalias): the test's initial void ratio
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ..constitutive import invariants as inv
from ..errors import ScenarioError
from ..output import pyplot, write_summary
from ..scenario import MAX_STEPS, Table
from ..lab import calibrate as cal
from ..lab import laws as sd
from ..lab import predict as pr
from ..lab.data import LabDataError, read_test

MN, DP = "matsuoka_nakai", "drucker_prager"


def _read(root: Table):
    base = Path(root.source).parent
    c = root.table("calibration")
    calib = {
        "test": c.path_value("test", base),
        "confining": c.number("confining", positive=True),
        "q_fraction": c.number("q_fraction", cal.DEFAULTS["q_fraction"], lo=0.05, hi=1.0),
        "cv_fraction": c.number("cv_fraction", cal.DEFAULTS["cv_fraction"], lo=0.0, hi=0.95),
        "smooth": c.integer("smooth", cal.DEFAULTS["smooth"], lo=1, hi=20),
        "min_plastic": c.number("min_plastic", cal.DEFAULTS["min_plastic"], lo=0.0, hi=1.0),
        "limit": c.number("limit", None, positive=True),
        "void_ratio": c.number("void_ratio", None, positive=True, hi=5.0),
        "csl_slope": c.number("csl_slope", 0.0, lo=-1.0, hi=1.0),
    }
    c.finish()
    p = root.table("prediction", {})
    # at least 1e-6: a test to 100 % axial strain is then MAX_STEPS (1e6) load steps
    step = p.number("step", pr.STEP, lo=1.0 / MAX_STEPS, hi=0.01)
    laws = p.raw("dilatancy_laws", ["paper"], kind=list)
    for law in laws:
        if law not in sd.LAWS:
            raise p.error("dilatancy_laws", f"unknown dilatancy law {law!r}; choose from {', '.join(sd.LAWS)}")
    if not laws or len(set(laws)) != len(laws):
        raise p.error("dilatancy_laws", f"must name at least one law, each once; got {laws}")
    if "paper" not in laws:
        raise p.error("dilatancy_laws", "must include 'paper' (eq. 2.14 and 2.9: the reference predictions "
                                        "and the triaxiality point are built on it)")
    p.finish()
    raw = root.raw("tests", kind=list)
    if not raw:
        raise root.error("tests", "needs at least one [[tests]] entry")
    tests = []
    for i, entry in enumerate(raw):
        if not isinstance(entry, dict):
            raise root.error("tests", f"entry {i + 1} must be a table ([[tests]])")
        t = Table(entry, f"tests.{i + 1}", root.source)
        f = t.path_value("file", base)
        tests.append({"file": f, "confining": t.number("confining", positive=True),
                      "label": t.string("label", f.stem),
                      "homogeneous_limit": t.number("homogeneous_limit", None, positive=True),
                      "void_ratio": t.number("void_ratio", None, positive=True, hi=5.0)})
        t.finish()
        if "li_dafalias" in laws and tests[-1]["void_ratio"] is None:
            raise t.error("void_ratio", "required by the dilatancy law li_dafalias (the test's initial void "
                                        "ratio), missing")
    if "li_dafalias" in laws and calib["void_ratio"] is None:
        raise c.error("void_ratio", "required by the dilatancy law li_dafalias (the calibration test's "
                                    "initial void ratio), missing")
    labels = [t["label"] for t in tests]
    if len(set(labels)) != len(labels):
        raise root.error("tests", f"labels must be distinct, got {labels}")
    root.raw("title", None)
    root.finish()
    return calib, step, tests, list(laws)


def _folder(label: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in label)


def run_scenario(root: Table, out: Path, *, resume=None, check_only=False) -> dict | None:
    """Kind ``lab_prediction`` (see module doc). ``resume`` is accepted and simply re-runs: the whole
    scenario takes seconds. ``check_only``: read and validate the scenario and every test file, then
    return None (nothing calibrated, run or written)."""
    from ..progress import ProgressLine
    calib_cfg, step, tests, laws = _read(root)
    extra = [law for law in laws if law != "paper"]
    if check_only:
        try:
            read_test(calib_cfg["test"], calib_cfg["confining"])
            for t in tests:
                read_test(t["file"], t["confining"])
        except LabDataError as e:
            raise ScenarioError(f"{root.source}: {e}") from None
        return None
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    settings = {k: calib_cfg[k] for k in ("q_fraction", "cv_fraction", "smooth", "min_plastic", "limit",
                                          "void_ratio", "csl_slope")}
    try:
        loaded = [(t, read_test(t["file"], t["confining"])) for t in tests]     # every file read first
        calib = cal.calibrate_file(calib_cfg["test"], calib_cfg["confining"], out / "calibration.json",
                                   **settings)
    except LabDataError as e:
        raise ScenarioError(f"{root.source}: {e}") from None
    E, nu = calib["E"], calib["nu"]

    results = {}
    curves = {}
    for law in extra:    # every law asked for must have its constants before any prediction runs
        try:
            pr.law_record(calib, law, f"{root.source}: the calibration")
        except Exception as e:
            raise ScenarioError(str(e)) from None
    progress = ProgressLine((4 + len(extra)) * len(loaded), "lab_prediction", min_interval=0.0,
                            unit="prediction")
    for cfg, test in loaded:
        results[cfg["label"]] = _predict_test(cfg, test, calib, settings, extra, step, out, curves, progress)
    triax = _triaxiality(loaded, results, calib, calib_cfg)
    progress.close()
    png = out / "lab_prediction.png"
    plot_combined(png, loaded, results, curves, calib, extra)
    wall = time.perf_counter() - t0
    summary = {
        "kind": "lab_prediction",
        "calibration_test": str(calib_cfg["test"]),
        "E": E, "nu": nu, "phi_cv_deg": calib["phi_cv_deg"], "eta_cv": calib["eta_cv"],
        "calibration": calib,
        "dilatancy_laws": laws,
        "tests": results,
        "triaxiality": triax,
        "figure": png.name,
        "wall_time_s": wall,
    }
    for lab in results:
        key = _folder(lab)
        summary[f"rms_stress_ratio_error_mn_{key}"] = results[lab]["matsuoka_nakai"]["rms_stress_ratio_error"]
        summary[f"rms_stress_ratio_error_dp_{key}"] = \
            results[lab]["drucker_prager_calibration_eta_cv"]["rms_stress_ratio_error"]
        for law in extra:
            summary[f"rms_stress_ratio_error_mn_{law}_{key}"] = \
                results[lab]["dilatancy_laws"][law]["rms_stress_ratio_error"]
    write_summary(out / "summary.json", summary)
    return summary


def _predict_test(cfg: dict, test, calib: dict, settings: dict, extra: list, step: float, out: Path,
                  curves: dict, progress) -> dict:
    """The predictions of one ``[[tests]]`` entry (both models with the calibration's and the test's own
    critical state, and the extra dilatancy laws), written under ``out/LABEL``; returns its summary entry
    and adds its comparison curves to ``curves``."""
    E, nu = calib["E"], calib["nu"]
    lab = cfg["label"]
    hl = cfg["homogeneous_limit"]
    folder = out / _folder(lab)
    steps = max(50, int(math.ceil(test.axial[-1] / step)))
    # this test's own critical-state friction, by the calibration's late-test procedure
    win = cal.cv_window(test, settings["cv_fraction"], hl)
    own_eta, dd = cal.critical_friction(test, DP, E, nu, win, settings["smooth"], settings["min_plastic"])
    own_phi, dm = cal.critical_friction(test, MN, E, nu, win, settings["smooth"], settings["min_plastic"])
    runs = {}
    for key, model, cf in ((MN, MN, None), (DP, DP, None), (DP + "_own_eta_cv", DP, own_eta),
                           (MN + "_own_phi_cv", MN, math.degrees(own_phi))):
        h, comp, s = pr.predict(test, calib, model, critical_friction=cf, steps=steps,
                                homogeneous_limit=hl)
        s = pr.write_prediction(folder / key, h, comp, s, key)
        runs[key] = s
        curves[(lab, key)] = comp
        progress.step(len(curves), f"{lab}: {key}, rms stress ratio error {s['rms_stress_ratio_error']:.3f}")
    for law in extra:
        key = f"{MN}_{law}"
        h, comp, s = pr.predict(test, calib, MN, steps=steps, homogeneous_limit=hl, law=law,
                                void_ratio=cfg["void_ratio"])
        s = pr.write_prediction(folder / key, h, comp, s, key)
        runs[key] = s
        curves[(lab, key)] = comp
        progress.step(len(curves), f"{lab}: {key}, rms stress ratio error {s['rms_stress_ratio_error']:.3f}")
    meridian = "extension" if test.is_extension else "compression"
    return {
        "file": str(cfg["file"]), "path": test.path_kind, "confining_Pa": test.confining,
        "points": len(test),
        "own_critical_state": {
            "window_axial_strain": [float(test.axial[win].min()), float(test.axial[win].max())],
            "eta_cv": own_eta,
            "phi_from_eta_cv_deg": math.degrees(float(inv.phi_from_eta(own_eta, meridian))),
            "phi_cv_deg": math.degrees(own_phi),
        },
        "matsuoka_nakai": _brief(runs[MN]),
        "drucker_prager_calibration_eta_cv": _brief(runs[DP]),
        "drucker_prager_own_eta_cv": _brief(runs[DP + "_own_eta_cv"]),
        "matsuoka_nakai_own_phi_cv": _brief(runs[MN + "_own_phi_cv"]),
        "dilatancy_laws": {"paper": _brief(runs[MN]),
                           **{law: _brief(runs[f"{MN}_{law}"]) for law in extra}},
    }


def _triaxiality(loaded, results: dict, calib: dict, calib_cfg: dict) -> dict:
    """The triaxiality point: DP friction fitted to compression vs extension (the calibration test counts
    too, under its file name, when it is not among [[tests]]); {} without both kinds of test."""
    phi_cv = math.radians(calib["phi_cv_deg"])
    fits = {lab: (t.is_extension, results[lab]["own_critical_state"]["eta_cv"],
                  results[lab]["own_critical_state"]["phi_cv_deg"]) for (c, t), lab in zip(loaded, results)}
    if not any(Path(c["file"]).resolve() == Path(calib_cfg["test"]).resolve() for c, _ in loaded):
        fits[Path(calib_cfg["test"]).stem] = (calib["path"] == "triaxial_extension", calib["eta_cv"],
                                             calib["phi_cv_deg"])
    comp_labels = [lab for lab, f in fits.items() if not f[0]]
    ext_labels = [lab for (c, t), lab in zip(loaded, results) if t.is_extension]
    triax = {}
    if comp_labels and ext_labels:
        ec = [fits[lab][1] for lab in comp_labels]
        ee = [fits[lab][1] for lab in ext_labels]
        pc = [fits[lab][2] for lab in comp_labels]
        pe = [fits[lab][2] for lab in ext_labels]
        eta = calib["eta_cv"]
        triax = {
            "eta_cv_calibration_test": eta,
            # limit sigma1/sigma3 of the DP cone q = eta p at zero dilatancy, radial stress held:
            # compression (3 + 2 eta)/(3 - eta); extension (3 + eta)/(3 - 2 eta), none if eta >= 1.5
            # (the axial stress reaches zero first). MN gives (1 + sin phi)/(1 - sin phi) in both.
            "dp_limit_sr_compression_at_eta_cv": (3 + 2 * eta) / (3 - eta),
            "dp_limit_sr_extension_at_eta_cv": (3 + eta) / (3 - 2 * eta) if eta < 1.5 else None,
            "mn_limit_sr_at_phi_cv": (1 + math.sin(phi_cv)) / (1 - math.sin(phi_cv)),
            "eta_cv_compression_tests": dict(zip(comp_labels, ec)),
            "eta_cv_extension_tests": dict(zip(ext_labels, ee)),
            "eta_cv_extension_over_compression": float(np.mean(ee) / np.mean(ec)),
            "phi_cv_deg_compression_tests": dict(zip(comp_labels, pc)),
            "phi_cv_deg_extension_tests": dict(zip(ext_labels, pe)),
            "extension_rms_stress_ratio_error": {
                lab: {"matsuoka_nakai": results[lab]["matsuoka_nakai"]["rms_stress_ratio_error"],
                      "drucker_prager_calibration_eta_cv":
                          results[lab]["drucker_prager_calibration_eta_cv"]["rms_stress_ratio_error"],
                      "drucker_prager_calibration_eta_cv_capped_points":
                          results[lab]["drucker_prager_calibration_eta_cv"]["capped_points"],
                      "drucker_prager_own_eta_cv":
                          results[lab]["drucker_prager_own_eta_cv"]["rms_stress_ratio_error"],
                      "matsuoka_nakai_own_phi_cv":
                          results[lab]["matsuoka_nakai_own_phi_cv"]["rms_stress_ratio_error"]}
                for lab in ext_labels},
        }
    return triax


def _brief(s: dict) -> dict:
    keys = ("rms_stress_ratio_error", "rms_volumetric_strain_error", "rms_stress_ratio_error_homogeneous",
            "rms_volumetric_strain_error_homogeneous", "max_abs_stress_ratio_error", "peak_sr_measured",
            "peak_sr_predicted", "capped_points", "eta_cv", "phi_cv_deg", "steps", "dilatancy_law",
            "law_constants")
    return {k: s[k] for k in keys if k in s}


def plot_combined(path: Path, loaded, results, curves, calib, extra=()):
    """Stress ratio (top row) and volumetric strain (bottom row) of every test: measured points,
    MN prediction, DP with the calibration test's eta_cv and DP with the test's own eta_cv, and MN with
    each further dilatancy law of ``extra``."""
    plt = pyplot()
    n = len(loaded)
    fig, ax = plt.subplots(2, n, figsize=(4.6 * n, 7.5), squeeze=False)
    styles = {MN: ("C0", "-", "MN, eq. 2.14"), DP: ("C3", "--", "DP, calibration eta_cv"),
              DP + "_own_eta_cv": ("C2", ":", "DP, own eta_cv")}
    for i, law in enumerate(extra):
        styles[f"{MN}_{law}"] = (f"C{4 + i}", "-.", f"MN, {law}")
    for j, (cfg, test) in enumerate(loaded):
        lab = cfg["label"]
        x = 100 * test.axial
        ax[0, j].plot(x, test.sr, "ko", ms=2.5, label="measured")
        ax[1, j].plot(x, 100 * test.eps_v, "ko", ms=2.5, label="measured")
        for key, (c, ls, name) in styles.items():
            comp = curves[(lab, key)]
            if key.startswith(MN + "_"):
                r = results[lab]["dilatancy_laws"][key[len(MN) + 1:]]
            else:
                r = results[lab]["matsuoka_nakai" if key == MN else
                                 ("drucker_prager_calibration_eta_cv" if key == DP else "drucker_prager_own_eta_cv")]
            ax[0, j].plot(x, np.minimum(comp["sr_predicted"], 8.0), color=c, ls=ls,
                          label=f"{name} (RMS {r['rms_stress_ratio_error']:.2f})")
            ax[1, j].plot(x, 100 * comp["eps_v_predicted"], color=c, ls=ls,
                          label=f"{name} (RMS {100 * r['rms_volumetric_strain_error']:.2f} %)")
        hl = cfg["homogeneous_limit"]
        if hl:
            for a in ax[:, j]:
                a.axvline(100 * hl, color="0.5", lw=0.8, ls="-.")
        ax[0, j].set_ylim(0.8, 8.2)
        ax[0, j].set_title(f"{lab} ({'extension' if test.is_extension else 'compression'})", fontsize=10)
        ax[1, j].set_xlabel("axial strain |eps_zz| [%]")
        for a in ax[:, j]:
            a.grid(alpha=0.3)
            a.legend(fontsize=7)
    ax[0, 0].set_ylabel("sigma1'/sigma3' (capped at 8 on the plot)")
    ax[1, 0].set_ylabel("volumetric strain eps_v [%] (dilation +)")
    fig.suptitle(f"Calibrated on {Path(calib['source']).name}: E = {calib['E'] / 1e6:.1f} MPa, "
                 f"nu = {calib['nu']:.3f}, phi_cv = {calib['phi_cv_deg']:.2f} deg, "
                 f"eta_cv = {calib['eta_cv']:.3f}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
