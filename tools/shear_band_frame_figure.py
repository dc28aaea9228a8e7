"""The frame error of principal-only cells in the DEM shear band: two runs of demos/shear_band_dem.toml with
the same YADE cells (same seed, same consolidated packing), ``[dem] cell_kinematics = "full"`` and
``"principal"`` (docs/yade.md, "The frame error alone"), side by side in one CSV and one PNG.

    python tools/shear_band_frame_figure.py OUT_FULL OUT_PRINCIPAL docs/figures/shear_band_yade_frame

Reads each run's ``history_20_elements.csv``, ``20_elements/cells/{band,outside}/cells.csv`` and
``summary.json``; writes ``PREFIX.csv`` (one row per step of each run) and ``PREFIX.png`` (stress ratio,
volume-change estimate, frame angle against the nominal axial strain), and prints the summary numbers
(peak, its strain, the H = 0 onset, where a run stopped, DEM CPU, frame angles at chosen strains).

Units: SI, tension positive, except ``axial_strain`` (nominal, compression positive, as the history's);
``eps_v_estimate = -axial_strain + (lvdt_lower + lvdt_upper)/2`` (plane strain, the lateral strain taken
as the mean of the two LVDTs, dilation positive; not a volume integral); angles in degrees.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from multiscale.output import read_csv, write_csv

MESH = "20_elements"
RUNS = (("full", 0), ("principal", 1))


def _run(out: Path) -> tuple[dict, dict]:
    h = read_csv(out / f"history_{MESH}.csv")
    n = h["step"].size
    cols = {"step": h["step"], "axial_strain": h["axial_strain"], "stress_ratio": h["stress_ratio"],
            "eps_v_estimate": -h["axial_strain"] + 0.5 * (h["lvdt_lower"] + h["lvdt_upper"]),
            "band_slip_m": h["band_slip"], "det_probe": h["det_probe"]}
    for region in ("band", "outside"):
        c = read_csv(out / MESH / "cells" / region / "cells.csv")
        for stat in ("max", "mean"):
            v = np.full(n, np.nan)                  # step 0 has no increment: NaN
            v[1:1 + c["update"].size] = c[f"frame_angle_{stat}_deg"][: n - 1]
            cols[f"{region}_frame_angle_{stat}_deg"] = v
    for k in ("eta_band_mean", "beta_band_mean", "eta_outside", "beta_outside", "dem_cpu_s"):
        cols[k] = h[k]
    return cols, json.loads((out / "summary.json").read_text())


def _at(cols: dict, key: str, strain: float) -> float:
    i = np.flatnonzero(np.isclose(cols["axial_strain"], strain, atol=1e-9))
    return float(cols[key][i[0]]) if i.size else float("nan")


def _report(runs: dict, summaries: dict) -> None:
    common = min(float(c["axial_strain"][-1]) for c in runs.values())
    print(f"common end: axial strain {common:.4g}")
    for name, c in runs.items():
        r = summaries[name]["runs"][MESH]
        upto = c["axial_strain"] <= common + 1e-12
        i = int(np.argmax(np.where(upto, c["stress_ratio"], -np.inf)))
        print(f"{name}: peak {r['peak_stress_ratio']:.4f} at {r['peak_axial_strain']:.4g}; peak up to the common end "
              f"{c['stress_ratio'][i]:.4f} at {c['axial_strain'][i]:.4g}; H = 0 onset "
              f"{r.get('localization_onset_axial_strain')}; final {r['final_axial_strain']:.4g}; stopped: "
              f"{r.get('stopped') or 'no'}")
        print(f"   DEM CPU {r['dem_cpu_time_s']:.0f} s (to the common end "
              f"{float(np.sum(c['dem_cpu_s'][upto])):.0f} s), wall {r['wall_time_s']:.0f} s, "
              f"dem wall {r['dem_wall_time_s']:.0f} s")
        for e in (0.012, 0.024, 0.04, 0.052, 0.058, 0.064, 0.066, 0.068, 0.07):
            print(f"   {100 * e:4.1f} %: ratio {_at(c, 'stress_ratio', e):.4f} eps_v {100 * _at(c, 'eps_v_estimate', e):+.3f} % "
                  f"slip {1e3 * _at(c, 'band_slip_m', e):.3f} mm  band angle max {_at(c, 'band_frame_angle_max_deg', e):.2f}"
                  f" mean {_at(c, 'band_frame_angle_mean_deg', e):.2f}  outside {_at(c, 'outside_frame_angle_max_deg', e):.2f}"
                  f"  eta {_at(c, 'eta_band_mean', e):.3f} beta {_at(c, 'beta_band_mean', e):+.3f}")


def _plot(runs: dict, png: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 4, figsize=(18, 4.2))
    style = {"full": dict(color="C0", label="YADE cells, full increment"),
             "principal": dict(color="C3", ls="--", label="same YADE cells, principal values only")}
    for name, c in runs.items():
        e = 100 * c["axial_strain"]
        ax[0].plot(e, c["stress_ratio"], marker=".", **style[name])
        ax[1].plot(e, 100 * c["eps_v_estimate"], marker=".", **style[name])
        ax[2].plot(e, c["band_frame_angle_max_deg"], marker=".", **style[name])
        ax[2].plot(e, c["outside_frame_angle_max_deg"], marker="x", lw=0.8, alpha=0.6,
                   **dict(style[name], label=f"{name}: outside cell"))
        ax[3].plot(e, c["eta_band_mean"], marker=".", **style[name])
        ax[3].plot(e, c["beta_band_mean"], marker="+", lw=0.8, **dict(style[name], label=f"{name}: beta"))
    ax[0].set_ylabel("stress ratio -I2/I1 (global)")
    ax[1].set_ylabel("eps_v estimate [%] (dilation +)")
    ax[2].set_ylabel("frame angle [deg], largest over the cells")
    ax[3].set_ylabel("band cells' mean DP eta (dots) and beta (+)")
    for a in ax:
        a.set_xlabel("nominal axial strain [%]")
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=8)
    ax[2].legend(fontsize=7)
    fig.suptitle("DEM shear band, 400-grain YADE cells (same packing): the frame error of principal-only cells",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(png, dpi=120)


def main(argv) -> int:
    if len(argv) != 3:
        print(__doc__)
        return 2
    outs = dict(zip(("full", "principal"), (Path(argv[0]), Path(argv[1]))))
    prefix = Path(argv[2])
    runs, summaries = {}, {}
    for name, out in outs.items():
        runs[name], summaries[name] = _run(out)
    table = {"principal": np.concatenate([np.full(runs[n]["step"].size, k) for n, k in RUNS])}
    for key in runs["full"]:
        table[key] = np.concatenate([runs[n][key] for n, _ in RUNS])
    write_csv(prefix.with_suffix(".csv"), table, [
        "demos/shear_band_dem.toml, cell_engine = \"yade\", steps of 2e-3 (35 to 7 %), no grains/tables (docs/yade.md): "
        "principal 0 = cell_kinematics \"full\" (whole symmetric increment), 1 = \"principal\" (its principal values in "
        "the cell's fixed axes, as a LIGGGHTS cell); same seed and consolidated packing",
        "SI, tension positive; axial_strain nominal (compression +); stress_ratio = -I2/I1 (global); eps_v_estimate = "
        "-axial_strain + mean of the two LVDT lateral strains (plane strain, dilation +; not a volume integral); "
        "band_slip_m [m]; det_probe = det A(n)/det A_el at the band point (H = 0; <= 0: loss of ellipticity); "
        "*_frame_angle_{max,mean}_deg = angle between a cell's axes and its increment's principal axes over the "
        "region's cells (cells.csv; NaN at step 0); eta/beta = DP friction/dilatancy (band mean, outside cell); "
        "dem_cpu_s per step [s]"])
    _plot(runs, prefix.with_suffix(".png"))
    _report(runs, summaries)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
