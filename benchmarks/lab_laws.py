"""Stress-dilatancy laws on the Ottawa F65 tests: RMS errors per law and per test (issue 17, section 1).

Every law of :mod:`multiscale.lab.laws` is calibrated on TC 100 kPa alone (E, nu and its own constants,
``multiscale.lab.calibrate``), then Matsuoka-Nakai with that law predicts every test of
``demos/data/ottawa_f65`` along its own path, the dilatancy taken from the test's own volumetric strain
(the paper's section 5.1 recipe). Reported per law and per test: RMS of sigma1/sigma3 and of eps_v over
all points and (extension) up to the homogeneous limit of 8 %.

Diagnostics (the same runs with other calibrations, to say *why* a target is missed):

* ``own``: each law calibrated on the predicted test itself (E, nu still from TC 100): the best that law
  can do on that test with the Matsuoka-Nakai surface, a lower bound of its error;
* the error of each TC 100 calibrated law split over axial-strain ranges of TE 200 (0-1 %, 1-8 %, > 8 %);
* the law-free comparison: the mobilised Matsuoka-Nakai friction of TC 200 and TE 200 at the same measured
  dilatancy angle (tan psi in [0.10, 0.14], both tests pass through it), and each test's own phi_cv;
* li_dafalias with a critical-state-line slope lam = 0.02 (typical of quartz sands; one test cannot
  measure it, the default is 0).

Writes docs/figures/lab_laws.csv (one row per law, calibration and test) and docs/figures/lab_laws.png
(bars of the two RMS errors, and the predicted curves of the TC 100 calibration), prints every figure.
Run: ``.venv/bin/python benchmarks/lab_laws.py [--out docs/figures] [--step 1e-3]`` (about 60 s CPU).
SI units and tension-positive mechanics inside; the CSV's strains are m/m, RMS of eps_v in m/m.
"""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from multiscale.constitutive.matsuoka_nakai import psi_from_ratio  # noqa: E402
from multiscale.lab import calibrate as cal  # noqa: E402
from multiscale.lab import dilatancy as dil  # noqa: E402
from multiscale.lab import laws as sd  # noqa: E402
from multiscale.lab import predict as pr  # noqa: E402
from multiscale.lab.data import read_test  # noqa: E402
from multiscale.output import pyplot, write_csv  # noqa: E402

DATA = ROOT / "demos" / "data" / "ottawa_f65"
E0 = 0.604            # void ratio of every file (data README)
TESTS = [("TC100", "TC_e604_s100.csv", 100e3, None), ("TC200", "TC_e604_s200.csv", 200e3, None),
         ("TE200", "TE_e604_s200.csv", 200e3, 0.08)]
TARGET = 0.3


def calibrate(path, confining, limit=None, csl_slope=0.0):
    return cal.calibrate(read_test(path, confining), limit=limit, void_ratio=E0, csl_slope=csl_slope)


def run(test, calib, law, hl, step):
    steps = max(50, int(math.ceil(test.axial[-1] / step)))
    _, comp, s = pr.predict(test, calib, "matsuoka_nakai", law=law, void_ratio=E0, steps=steps,
                            homogeneous_limit=hl)
    return comp, s


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "figures"))
    ap.add_argument("--step", type=float, default=1e-3, help="axial strain per load step")
    a = ap.parse_args(argv)
    out = Path(a.out)
    cpu0 = time.process_time()
    tests = {lab: (read_test(DATA / f, c), hl) for lab, f, c, hl in TESTS}
    cal100 = calibrate(DATA / "TC_e604_s100.csv", 100e3)
    print(f"calibration on TC100: E = {cal100['E'] / 1e6:.2f} MPa, nu = {cal100['nu']:.4f}")
    for law in sd.LAWS:
        c = cal100["laws"][law]
        print(f"  {law:12s} " + ", ".join(f"{k} = {c[k]:.4g}" for k in sd.CONSTANTS[law]))

    rows = {k: [] for k in ("law", "calibrated_on", "test", "rms_sr", "rms_eps_v", "rms_sr_homogeneous",
                            "rms_eps_v_homogeneous", "peak_sr_measured", "peak_sr_predicted", "phi_cv_deg")}
    curves = {}
    for lab, (t, hl) in tests.items():
        # own calibration: the same procedure on the predicted test (E, nu kept from TC 100)
        own = calibrate(t.path, t.confining, limit=hl)
        own["E"], own["nu"] = cal100["E"], cal100["nu"]
        own_laws = cal.law_constants(t, cal100["E"], cal100["nu"],
                                     cal.cv_window(t, cal.DEFAULTS["cv_fraction"], hl),
                                     void_ratio=E0, limit=hl)
        own["laws"] = own_laws
        own["phi_cv_deg"] = own_laws["paper"]["phi_cv_deg"]
        for which, calib in (("TC100", cal100), ("own", own)):
            for law in sd.LAWS:
                comp, s = run(t, calib, law, hl, a.step)
                if which == "TC100":
                    curves[(lab, law)] = comp
                rows["law"].append(law)
                rows["calibrated_on"].append(which)
                rows["test"].append(lab)
                rows["rms_sr"].append(s["rms_stress_ratio_error"])
                rows["rms_eps_v"].append(s["rms_volumetric_strain_error"])
                rows["rms_sr_homogeneous"].append(s.get("rms_stress_ratio_error_homogeneous",
                                                        s["rms_stress_ratio_error"]))
                rows["rms_eps_v_homogeneous"].append(s.get("rms_volumetric_strain_error_homogeneous",
                                                           s["rms_volumetric_strain_error"]))
                rows["peak_sr_measured"].append(s["peak_sr_measured"])
                rows["peak_sr_predicted"].append(s["peak_sr_predicted"])
                rows["phi_cv_deg"].append(calib["laws"][law]["phi_cv_deg"] if law != "paper"
                                          else calib["phi_cv_deg"])

    print("\nRMS error of sigma1/sigma3 | of eps_v [%], Matsuoka-Nakai, dilatancy from each test's own eps_v")
    print(f"{'law':12s} {'calibrated on':14s} " + " ".join(f"{lab:>15s}" for lab in tests) + "   TE200 (<= 8 %)")
    n = len(rows["law"])
    for which in ("TC100", "own"):
        for law in sd.LAWS:
            idx = {rows["test"][i]: i for i in range(n) if rows["law"][i] == law and rows["calibrated_on"][i] == which}
            cells = " ".join(f"{rows['rms_sr'][idx[lab]]:6.3f} | {100 * rows['rms_eps_v'][idx[lab]]:5.3f}"
                             for lab in tests)
            i = idx["TE200"]
            print(f"{law:12s} {which:14s} {cells}   {rows['rms_sr_homogeneous'][i]:6.3f} | "
                  f"{100 * rows['rms_eps_v_homogeneous'][i]:5.3f}")
    ok = [law for law in sd.LAWS
          if all(rows["rms_sr"][i] <= TARGET for i in range(n) if rows["law"][i] == law
                 and rows["calibrated_on"][i] == "TC100" and rows["test"][i] in ("TC200", "TE200"))]
    print(f"target RMS sigma1/sigma3 <= {TARGET} on TC200 and TE200 (calibrated on TC100): "
          f"{'met by ' + ', '.join(ok) if ok else 'met by no law'}")

    # -- where the TE 200 error sits -------------------------------------------------------------
    te, _ = tests["TE200"]
    ranges = [(0.0, 0.01), (0.01, 0.08), (0.08, 1.0)]
    print("\nTE200, TC100 calibration: mean of the squared sigma1/sigma3 error by axial-strain range "
          "(share of the total) and the mean signed error")
    split = {}
    for law in sd.LAWS:
        comp = curves[("TE200", law)]
        d = comp["sr_predicted"] - comp["sr_measured"]
        tot = float(np.sum(d * d))
        parts = []
        for lo, hi in ranges:
            w = (comp["axial_strain"] > lo - 1e-12) & (comp["axial_strain"] <= hi + 1e-12) if lo == 0 else \
                (comp["axial_strain"] > lo) & (comp["axial_strain"] <= hi + 1e-12)
            parts.append((int(w.sum()), float(np.sqrt(np.mean(d[w] ** 2))), float(np.sum(d[w] ** 2)) / tot,
                          float(np.mean(d[w]))))
        split[law] = parts
        print(f"  {law:12s} " + "   ".join(f"{100 * lo:g}-{100 * hi:g} %: RMS {r:.3f} ({100 * sh:.0f} %, "
                                           f"mean {m:+.3f}, {k} pts)"
                                           for (lo, hi), (k, r, sh, m) in zip(ranges, parts)))

    # -- law-free: friction at equal dilatancy in compression and extension -------------------------
    print("\nMobilised MN friction at equal measured dilatancy (tan psi in [0.10, 0.14]), E, nu of TC100:")
    equal = {}
    for lab in ("TC100", "TC200", "TE200"):
        t, hl = tests[lab]
        r, defined = dil.dilatancy_ratio(t, cal100["E"], cal100["nu"])
        tp = np.tan(psi_from_ratio(t.stress(), r))
        phi = np.degrees(dil.mobilised_friction(t, "matsuoka_nakai"))
        w = defined & (tp >= 0.10) & (tp <= 0.14) & (t.axial <= (hl or 1.0)) & (t.axial >= 0.01)
        equal[lab] = (float(phi[w].mean()), float(t.sr[w].mean()), int(w.sum()))
        print(f"  {lab}: phi = {equal[lab][0]:.2f} deg, sigma1/sigma3 = {equal[lab][1]:.3f} ({equal[lab][2]} points)")
    own_cv = {lab: rows["phi_cv_deg"][i] for i, lab in enumerate(rows["test"])
              if rows["law"][i] == "paper" and rows["calibrated_on"][i] == "own"}
    print("  own phi_cv (eq. 2.14, late window): " + ", ".join(f"{k} {v:.2f} deg" for k, v in own_cv.items()))
    print(f"  Matsuoka-Nakai: the same phi gives the same sigma1/sigma3 in compression and extension, so "
          f"phi_cv = {cal100['phi_cv_deg']:.2f} deg of TC100 implies sigma1/sigma3 = "
          f"{float(sd.sr_from_phi(math.radians(cal100['phi_cv_deg']))):.3f} at zero dilatancy in TE200; "
          f"its own phi_cv {own_cv['TE200']:.2f} deg gives "
          f"{float(sd.sr_from_phi(math.radians(own_cv['TE200']))):.3f}")

    # -- li_dafalias with a critical-state-line slope ----------------------------------------------
    lam = 0.02
    c_lam = calibrate(DATA / "TC_e604_s100.csv", 100e3, csl_slope=lam)
    print(f"\nli_dafalias with lam = {lam} (not measurable from one test): constants "
          + ", ".join(f"{k} = {c_lam['laws']['li_dafalias'][k]:.4g}" for k in sd.CONSTANTS["li_dafalias"]))
    for lab, (t, hl) in tests.items():
        _, s = run(t, c_lam, "li_dafalias", hl, a.step)
        print(f"  {lab}: RMS sigma1/sigma3 {s['rms_stress_ratio_error']:.3f}, eps_v "
              f"{100 * s['rms_volumetric_strain_error']:.3f} %")

    out.mkdir(parents=True, exist_ok=True)
    csv_path = write_csv(out / "lab_laws.csv", rows, comments=[
        "Ottawa F65 drained triaxial tests, Matsuoka-Nakai with each stress-dilatancy law "
        "(benchmarks/lab_laws.py, docs/lab.md)",
        "calibrated_on: TC100 = the one calibration test; own = the law's constants fitted to the predicted "
        "test itself (E, nu from TC100), a lower bound of the law's error",
        "rms_sr: RMS of sigma1'/sigma3' error over all points; rms_eps_v: RMS of the volumetric strain error "
        "[m/m, tension (dilation) positive]; *_homogeneous: up to 8 % axial strain (TE200; else all points)",
        f"load step {a.step} axial strain; SI units, tension positive inside"])
    png = plot(out / "lab_laws.png", rows, curves, tests, cal100)
    print(f"\nwrote {csv_path} and {png}; CPU {time.process_time() - cpu0:.1f} s")
    return rows


def plot(path, rows, curves, tests, cal100):
    plt = pyplot()
    labs = list(tests)
    fig, ax = plt.subplots(2, 3, figsize=(15, 8.5))
    n = len(rows["law"])
    width = 0.2
    for j, (key, name, scale) in enumerate((("rms_sr", "RMS error of sigma1'/sigma3'", 1.0),
                                            ("rms_eps_v", "RMS error of eps_v [%]", 100.0))):
        a = ax[j, 0] if j == 0 else ax[1, 0]
        for i, law in enumerate(sd.LAWS):
            for which, hatch, alpha in (("TC100", None, 1.0), ("own", "//", 0.45)):
                vals = [scale * rows[key][k] for lab in labs for k in range(n)
                        if rows["law"][k] == law and rows["calibrated_on"][k] == which and rows["test"][k] == lab]
                a.bar(np.arange(len(labs)) + (i - 1.5) * width, vals, width * (0.9 if which == "TC100" else 0.5),
                      color=f"C{i}", alpha=alpha, hatch=hatch,
                      label=f"{law}" + (" (calibrated on TC100)" if which == "TC100" else " (own fit)"))
        if key == "rms_sr":
            a.axhline(TARGET, color="k", lw=0.8, ls="--", label=f"target {TARGET}")
        a.set_xticks(np.arange(len(labs)), labs)
        a.set_ylabel(name)
        a.grid(alpha=0.3, axis="y")
        a.legend(fontsize=6.5, ncol=2)
    for j, lab in enumerate(labs):
        t, hl = tests[lab]
        x = 100 * t.axial
        col = 1 + (j % 2) if j < 2 else 1
        row = 0 if j < 2 else 1
        a = ax[row, col]
        a.plot(x, t.sr, "ko", ms=2.5, label="measured")
        for i, law in enumerate(sd.LAWS):
            comp = curves[(lab, law)]
            a.plot(x, comp["sr_predicted"], color=f"C{i}", label=law)
        if hl:
            a.axvline(100 * hl, color="0.5", lw=0.8, ls="-.")
        a.set_title(f"{lab}: sigma1'/sigma3', calibrated on TC100", fontsize=9)
        a.set_xlabel("axial strain |eps_zz| [%]")
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    # TE volumetric strain in the last panel
    t, hl = tests["TE200"]
    a = ax[1, 2]
    a.plot(100 * t.axial, 100 * t.eps_v, "ko", ms=2.5, label="TE200 measured")
    for i, law in enumerate(sd.LAWS):
        a.plot(100 * t.axial, 100 * curves[("TE200", law)]["eps_v_predicted"], color=f"C{i}", label=law)
    t2, _ = tests["TC200"]
    a.plot(100 * t2.axial, 100 * t2.eps_v, "ks", ms=2, mfc="none", label="TC200 measured")
    for i, law in enumerate(sd.LAWS):
        a.plot(100 * t2.axial, 100 * curves[("TC200", law)]["eps_v_predicted"], color=f"C{i}", ls="--")
    a.set_title("eps_v (dilation +) of TE200 (lines) and TC200 (dashed)", fontsize=9)
    a.set_xlabel("axial strain |eps_zz| [%]")
    a.set_ylabel("eps_v [%]")
    a.grid(alpha=0.3)
    a.legend(fontsize=7)
    fig.suptitle(f"Ottawa F65, Matsuoka-Nakai with four stress-dilatancy laws, calibrated on TC100 "
                 f"(E = {cal100['E'] / 1e6:.1f} MPa, nu = {cal100['nu']:.3f})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


if __name__ == "__main__":
    main()
