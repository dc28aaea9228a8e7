"""How strong is a calibrated DEM cell in triaxial extension against compression, and is it the grains or the
rate? (issue 17: the 1000-grain cell calibrated on TC 100 predicts TE 200 with an RMS sigma1/sigma3 error of
3.65.)

For a dem-calibrate output (``calibration.json``, ``cell.toml`` or the folder holding them;
:func:`multiscale.lab.dem_predict.read_cell`) or a prepared cell folder, prepared at ``--confining``, the script
runs drained triaxial DNS in compression and in extension (``DEMCell.triaxial``; radial stress held, z
shortened or stretched to ``--axial``) at the cell's own strain rate times each ``--rate-factors`` entry (the
rate is proportional to the inertial number, so 0.25 is a 4x slower, more quasi-static test), and prints, per
run, the peak and end sigma1/sigma3, the extension-to-compression ratio of the peaks, the inertial number
(recorded at the mean pressure, and scaled to the smallest principal stress, sqrt(p/sigma3) larger), the
kinetic-energy ratio and the coordination number, against:

- the lab: the peak sigma1/sigma3 ratio TE/TC of the tests given with ``--tests`` (same confining stress);
- Matsuoka-Nakai (and Mohr-Coulomb): exactly 1 (the cone passes through the Mohr-Coulomb vertices of both
  meridians: sigma1/sigma3 = (1 + sin phi)/(1 - sin phi) in compression and extension);
- Drucker-Prager matched in compression: q/p = M = 3 (R - 1)/(R + 2) in both, so sigma1/sigma3 in extension
  is (3 + M)/(3 - 2M), unbounded for M >= 1.5 (R >= 4): ``inf``.

Writes, in ``--out``: one folder per run (the cell's clone, ``history.csv``; a finished run is reused, so the
script resumes), ``extension_strength.csv`` and ``extension_strength.png`` beside it. SI units, tension
positive inside (the histories' headers say so); sigma1/sigma3 as lab magnitudes (>= 1; sigma1 radial in
extension).

    python benchmarks/study_extension_strength.py /work/runs/dem_predict_1000/TE_e604_s200/run/prepared \\
        --confining 2e5 --rate-factors 1,0.25 --out results/extension_strength_1000 \\
        --tests demos/data/ottawa_f65/TC_e604_s200.csv,demos/data/ottawa_f65/TE_e604_s200.csv
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np


def mn_ratio() -> float:
    """Matsuoka-Nakai's (and Mohr-Coulomb's) peak sigma1/sigma3 in extension over compression: 1."""
    return 1.0


def dp_ratio(r_compression: float) -> float:
    """Drucker-Prager matched at sigma1/sigma3 = R in compression: its extension sigma1/sigma3 over R
    (``inf`` where the cone never meets the extension meridian, M >= 1.5)."""
    m = 3.0 * (r_compression - 1.0) / (r_compression + 2.0)
    return (3.0 + m) / (3.0 - 2.0 * m) / r_compression if m < 1.5 else math.inf


def open_cell(source: Path, confining: float, workdir: Path, kp: float | None, overrides: dict):
    """A clone of a prepared cell folder, or a cell prepared from a calibration at ``confining`` (with the
    ``overrides`` of its settings: a variant of the calibrated grains)."""
    from multiscale.dem.cell import DEMCell
    from multiscale.dem.params import DEMParams
    from multiscale.lab.dem_predict import read_cell
    if (source / "cell.json").exists():
        if overrides:
            raise SystemExit("--set: a prepared cell keeps its grains; give a calibration to vary them")
        cell = DEMCell.load(workdir) if (workdir / "cell.json").exists() else DEMCell.load(source).clone(workdir, 0)
        if kp is not None:
            cell.update_params(kp=kp)      # the DNS's servo gain (the preparation is the source's)
        return cell, str(source) + (f" (kp {kp:g})" if kp is not None else "")
    cell, seed, what = read_cell(source)
    d = dict(cell, confining=confining, **overrides)
    if kp is not None:
        d["kp"] = kp
    return DEMCell.open(workdir, DEMParams.from_dict(d), seed=seed), what


def summarise(h: dict, confining: float, extension: bool) -> dict:
    from multiscale.lab.dem_calibrate import curve_of_history
    c = curve_of_history(h, confining, extension=extension)
    p = np.asarray(h["p"], float)
    s = -np.stack([np.asarray(h[f"sig_{k}"], float) for k in ("xx", "yy", "zz")], -1)   # compression > 0
    s3 = np.maximum(s.min(axis=1), 1.0)
    inert = np.asarray(h["inertial_number"], float)
    late = c.axial >= 0.5 * c.axial[-1]
    # the lateral walls' mean stress against the Love-Weber stress of the same rows: they differ when a
    # lateral servo chatters (the walls' snapshots swing, the grains' average does not)
    wl = -0.5 * (np.asarray(h["wall_xx"], float) + np.asarray(h["wall_yy"], float))
    sl = -0.5 * (np.asarray(h["sig_xx"], float) + np.asarray(h["sig_yy"], float))
    return {"peak_sr": float(c.sr.max()), "axial_at_peak": float(c.axial[int(np.argmax(c.sr))]),
            "end_sr": float(c.sr[-1]), "eps_v_end": float(c.eps_v[-1]),
            "inertial_max": float(np.nanmax(inert[1:])),
            "inertial_sigma3_max": float(np.nanmax((inert * np.sqrt(p / s3))[1:])),
            "ke_ratio_mean_late": float(np.nanmean(np.asarray(h["ke_ratio"], float)[late])),
            "coordination_late": float(np.nanmean(np.asarray(h["coordination"], float)[late])),
            "lateral_wall_vs_love_weber": float(np.nanmax(np.abs(wl - sl) / np.abs(sl))), "curve": c}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("source", type=Path, help="prepared cell folder, or a dem-calibrate output")
    ap.add_argument("--confining", type=float, required=True, help="confining stress magnitude [Pa]")
    ap.add_argument("--axial", type=float, default=0.1, help="axial strain magnitude (default 0.1)")
    ap.add_argument("--rate-factors", default="1,0.25", help="multiples of the cell's own strain rate")
    ap.add_argument("--kp", type=float, default=None, help="servo gain of the DNS (default: the cell's; 2.5 is "
                    "dem-predict's default for stiff calibrated grains, whose lateral servo chatters at 10)")
    ap.add_argument("--set", default="", help="cell settings overriding a calibration's, e.g. rolling=0.1,mu=0.5,boundary=periodic")
    ap.add_argument("--tests", default=None, help="TC.csv,TE.csv lab tests at --confining (peak ratio)")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    from multiscale.lab.data import read_test
    from multiscale.lab.dem_calibrate import curve_of_test
    from multiscale.output import pyplot, read_csv, write_csv
    factors = [float(x) for x in a.rate_factors.split(",")]
    if not factors or any(not (0 < f <= 4) for f in factors):
        raise SystemExit(f"--rate-factors: each in (0, 4], got {a.rate_factors!r}")
    lab = {}
    if a.tests:
        for f in a.tests.split(","):
            t = read_test(Path(f), a.confining)
            lab["extension" if t.is_extension else "compression"] = curve_of_test(t)
    overrides = {}
    for kv in filter(None, a.set.split(",")):
        k, _, v = kv.partition("=")
        if not v:
            raise SystemExit(f"--set: {kv!r} is not KEY=VALUE")
        try:
            overrides[k.strip()] = int(v) if v.strip().isdigit() else float(v)
        except ValueError:
            overrides[k.strip()] = v.strip()          # a word, e.g. boundary=periodic
    a.out.mkdir(parents=True, exist_ok=True)
    base, what = open_cell(a.source, a.confining, a.out / "prepared", a.kp, overrides)
    if overrides:
        what += " with " + ", ".join(f"{k} = {v}" for k, v in overrides.items())
    rate0 = base.strain_rate(a.confining)
    print(f"[extension-strength] cell {what}: {base.params.n_particles} grains, mu {base.params.mu:.4g}, "
          f"rolling {base.params.rolling:.4g}; own rate {rate0:.4g} 1/s (inertial target "
          f"{base.params.inertial_target:g} at {a.confining:g} Pa)", flush=True)
    rows = []
    for f in factors:
        for ext in (False, True):
            name = f"{'TE' if ext else 'TC'}_rate{f:g}"
            d = a.out / name
            hist = d / "history.csv"
            if not hist.exists():
                t0 = time.perf_counter()
                print(f"[extension-strength] {name}: rate {f * rate0:.4g} 1/s ...", flush=True)
                cell = base.clone(d / "cell", state=0)
                cell.triaxial(a.axial, confining=a.confining, rate=f * rate0, extension=ext, n_records=200,
                              history=d / "history.tmp.csv")
                (d / "history.tmp.csv").rename(hist)
                (d / "wall.json").write_text(json.dumps({"wall_s": time.perf_counter() - t0}))
            s = summarise(read_csv(hist), a.confining, ext)
            s.update(run=name, path="extension" if ext else "compression", rate_factor=f,
                     rate=f * rate0, wall_s=json.loads((d / "wall.json").read_text())["wall_s"])
            rows.append(s)
            print(f"[extension-strength] {name}: peak sr {s['peak_sr']:.3f} at {100 * s['axial_at_peak']:.2f} %, "
                  f"end {s['end_sr']:.3f}, I max {s['inertial_max']:.2g} (at sigma3 {s['inertial_sigma3_max']:.2g}), "
                  f"ke {s['ke_ratio_mean_late']:.2g}, Z {s['coordination_late']:.2f}, lateral walls vs Love-Weber "
                  f"{100 * s['lateral_wall_vs_love_weber']:.1f} %, {s['wall_s']:.0f} s", flush=True)
    lab_ratio = (lab["extension"].sr.max() / lab["compression"].sr.max()
                 if {"extension", "compression"} <= set(lab) else math.nan)
    by = {(r["path"], r["rate_factor"]): r for r in rows}
    for r in rows:
        tc = by[("compression", r["rate_factor"])]
        r["te_over_tc_peak"] = by[("extension", r["rate_factor"])]["peak_sr"] / tc["peak_sr"]
        r["dp_te_over_tc"] = dp_ratio(tc["peak_sr"])
    cols = {k: [r[k] for r in rows] for k in ("run", "path", "rate_factor", "rate", "peak_sr", "axial_at_peak",
                                               "end_sr", "eps_v_end", "te_over_tc_peak", "dp_te_over_tc",
                                               "inertial_max", "inertial_sigma3_max", "ke_ratio_mean_late",
                                               "coordination_late", "lateral_wall_vs_love_weber", "wall_s")}
    write_csv(a.out / "extension_strength.csv",
              {k: np.asarray(v, dtype=object if k in ("run", "path") else float) for k, v in cols.items()}, [
                  f"DEM cell {what}: drained triaxial compression and extension DNS at {a.confining:g} Pa",
                  "SI units (Pa, m/m, 1/s); sr = sigma1/sigma3 (>= 1, sigma1 radial in extension); eps_v tension "
                  "positive (dilation positive)",
                  f"te_over_tc_peak: the cell's extension/compression peak sr at the same rate; lab {lab_ratio:.4g}; "
                  f"Matsuoka-Nakai {mn_ratio():g}; dp_te_over_tc: Drucker-Prager matched in compression",
                  "inertial_sigma3_max: the recorded inertial number scaled by sqrt(p/sigma3); "
                  "lateral_wall_vs_love_weber: max relative difference of the lateral walls' mean stress and the "
                  "Love-Weber stress (large: the lateral servo chatters, the wall-based sr is not the grains')"])
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for r in rows:
        c = r["curve"]
        ls = "-" if r["path"] == "compression" else "--"
        ax[0].plot(100 * c.axial, c.sr, ls, label=f"{r['run']} (x{r['rate_factor']:g} rate)")
        ax[1].plot(100 * c.axial, 100 * c.eps_v, ls)
    for k, c in lab.items():
        ax[0].plot(100 * c.axial, c.sr, "ko" if k == "compression" else "ks", ms=2.5, mfc="none",
                   label=f"lab {'TC' if k == 'compression' else 'TE'}")
        ax[1].plot(100 * c.axial, 100 * c.eps_v, "ko" if k == "compression" else "ks", ms=2.5, mfc="none")
    ax[0].set_ylabel(r"$\sigma_1/\sigma_3$")
    ax[1].set_ylabel(r"$\varepsilon_v$ [%] (dilation +)")
    for x in ax:
        x.set_xlabel("axial strain |eps_zz| [%]")
        x.grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    ax[0].set_title(f"TE/TC peak: lab {lab_ratio:.2f}, MN 1, cell " + ", ".join(
        f"{by[('extension', f)]['te_over_tc_peak']:.2f} (x{f:g})" for f in factors), fontsize=8)
    fig.tight_layout()
    fig.savefig(a.out / "extension_strength.png", dpi=120)
    print(f"[extension-strength] TE/TC peak sr: lab {lab_ratio:.3f}, Matsuoka-Nakai 1, cell " + ", ".join(
        f"x{f:g} rate {by[('extension', f)]['te_over_tc_peak']:.3f}" for f in factors)
        + f"; written {a.out / 'extension_strength.csv'}", flush=True)


if __name__ == "__main__":
    main()
