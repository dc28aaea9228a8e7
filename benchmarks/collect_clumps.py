"""Collect the runs of ``study_clumps.py`` (folders given on the command line, each with ``summary.csv`` and
``TC/history.csv``, ``TE/history.csv``) into one CSV and one figure.

    python benchmarks/collect_clumps.py --out docs/figures/clumps_te_tc /tmp/clumps/r500_*
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True, help="path stem: writes STEM.csv and STEM.png")
    a = ap.parse_args(argv)
    rows = []
    for r in a.runs:
        f = r / "summary.csv"
        if not f.exists():
            continue
        with open(f) as fh:
            for row in csv.DictReader(fh):
                row["run"] = r.name
                row.setdefault("seed", "0")
                row.setdefault("orientation", "random")
                row.setdefault("dt_factor", "0.15")
                cs = r / row["path"] / "clump_stress.csv"
                if cs.exists():
                    c = np.genfromtxt(cs, delimiter=",", names=True)
                    row["peak_sr_lw_clumps_dumps"] = f"{float(np.max(c['sr_lw_clumps'])):.4f}"
                    row["nzz_first_frame"] = f"{float(c['nzz'][0]):.3f}" if "nzz" in c.dtype.names else ""
                rows.append(row)
    keys = ["run", "shape", "aspect", "orientation", "dt_factor", "seed", "rolling", "path", "n_grains", "n_spheres", "solid_fraction_prep",
            "peak_sr_wall", "axial_at_peak", "eps_v_at_peak", "end_sr_wall", "eps_v_end", "peak_sr_lw_spheres",
            "peak_sr_lw_clumps_dumps", "nzz_first_frame", "te_over_tc_wall", "contacts_per_grain_end", "ke_ratio_max", "steps", "dt",
            "wall_s", "cpu_s", "us_per_step", "prep_steps", "prep_wall_s"]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    with open(a.out.with_suffix(".csv"), "w") as fh:
        fh.write("# study_clumps.py runs: drained TC/TE at 200 kPa, 500 grains, E 1e8 Pa, nu 0.3, e 0.3, mu 0.5; "
                 "sr = sigma1/sigma3 from the wall stresses (peak over 0-10 % axial strain); eps_v tension positive "
                 "(dilation +); peak_sr_lw_spheres: the deck's sphere-level Love-Weber (not the clumps' stress); "
                 "peak_sr_lw_clumps_dumps: clump-level Love-Weber at 20 dump frames (clump_stress.py); nzz_first_frame: <n_z^2> of the clumps' long axes at the first dump frame (1/3 isotropic); us_per_step: "
                 "LIGGGHTS loop CPU per step on a shared 2-core machine (load 2-4)\n")
        fh.write(",".join(keys) + "\n")
        for row in rows:
            fh.write(",".join(str(row.get(k, "")) for k in keys) + "\n")
    from multiscale.output import pyplot
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    colors = {}
    labelled = set()
    for row in rows:
        h = np.genfromtxt(a.runs[[r.name for r in a.runs].index(row["run"])] / row["path"] / "history.csv",
                          delimiter=",", names=True)
        lab = f"{row['shape']}" + (f" AR {float(row['aspect']):g}" if row["shape"].startswith("clump") else "") \
            + (f" rolling {float(row['rolling']):g}" if float(row["rolling"]) > 0 else "") \
            + (" horizontal" if row["orientation"] == "horizontal" else "") \
            + (f" dt {float(row['dt_factor']):g}" if row["shape"] != "sphere" else "")
        key = lab
        if key not in colors:
            colors[key] = f"C{len(colors)}"
        ls = "-" if row["path"] == "TC" else "--"
        first = row["path"] == "TC" and key not in labelled
        labelled.add(key)
        ax[0].plot(100 * np.abs(h["eps_zz"]), h["sr_wall"], ls, color=colors[key], lw=1, label=lab if first else None)
        ax[1].plot(100 * np.abs(h["eps_zz"]), 100 * h["eps_v"], ls, color=colors[key], lw=1)
    ax[0].set_ylabel(r"$\sigma_1/\sigma_3$ (walls)")
    ax[1].set_ylabel(r"$\varepsilon_v$ [%] (dilation +)")
    for x in ax:
        x.set_xlabel("axial strain |eps_zz| [%]  (TC solid, TE dashed)")
        x.grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(a.out.with_suffix(".png"), dpi=110)
    print(f"{len(rows)} rows -> {a.out.with_suffix('.csv')}, {a.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
