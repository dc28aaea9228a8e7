"""The spin of sheared YADE cells in the DEM shear band: two runs of demos/shear_band_dem.toml with the same
YADE cells (same seed, same consolidated packing, ``cell_kinematics = "full"``), without and with
``[dem] cell_spin = true`` (docs/yade.md, "The spin"), side by side in one CSV and one PNG.

    python tools/shear_band_spin_figure.py OUT_FULL OUT_SPIN docs/figures/shear_band_yade_spin

Reads each run's ``history_20_elements.csv``, ``summary.json`` and the committed states of its cells
(``20_elements/cells/{band,outside}/rank0/g*/states/NNNN.json``: ``H``, the increment measured from the
cell matrices, ``h_new h_old^-1 - I``); writes ``PREFIX.csv`` (one row per step of each run) and
``PREFIX.png`` and prints the summary numbers (peak, its strain, the H = 0 onset, where a run stopped,
DEM CPU per step, the cells' rotation).

The cells' rotation per step: ``R`` of the polar decomposition ``I + H = R U``, its angle
``arccos((tr R - 1)/2)`` in degrees (0 for a symmetric H: the stretch-only cells), the largest over the
band cells and the outside cell's; ``band_rotation_sum_deg``: the band cells' mean signed in-plane angle
``atan2(R_yx, R_xx)`` summed over the steps (positive counter-clockwise about z), how far their fabric has
turned. ``stretch_vs_sym_max``: ``max |log_strain(H) - sym(H)| / max |sym(H)|`` over the band cells (how
far the small-strain ``H = e + W`` of a spin cell is, in its stretch, from the stretch-only cell's
``exp(e) - I``, whose log strain is ``e``: second order).

Units: SI, tension positive, except ``axial_strain`` (nominal, compression positive, as the history's);
``eps_v_estimate = -axial_strain + (lvdt_lower + lvdt_upper)/2`` (plane strain, the lateral strain taken
as the mean of the two LVDTs, dilation positive; not a volume integral); angles in degrees.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from multiscale.coupling.sheared_law import log_strain
from multiscale.output import read_csv, write_csv

MESH = "20_elements"
RUNS = (("stretch", 0), ("spin", 1))


def _rotation(H) -> tuple[float, float]:
    """(angle of R [deg], signed in-plane angle atan2(R_yx, R_xx) [deg]) of ``I + H = R U``."""
    u, _, vt = np.linalg.svd(np.eye(3) + np.asarray(H, float))
    R = u @ vt
    ang = float(np.degrees(np.arccos(np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0))))
    return ang, float(np.degrees(np.arctan2(R[1, 0], R[0, 0])))


def _cell_increments(out: Path, region: str) -> list[list[np.ndarray]]:
    """Per cell of the region, the committed H of every step (the base cell's copied state dropped)."""
    cells = []
    for wd in sorted((out / MESH / "cells" / region / "rank0").glob("g*")):
        sts = sorted((wd / "states").glob("[0-9][0-9][0-9][0-9].json"))
        cells.append([np.asarray(json.loads(f.read_text())["H"], float) for f in sts[1:]])
    return cells


def _rotations(out: Path, n: int) -> dict:
    cols = {k: np.full(n, np.nan) for k in ("band_rotation_max_deg", "band_rotation_sum_deg", "outside_rotation_deg",
                                             "stretch_vs_sym_max")}
    band, outside = _cell_increments(out, "band"), _cell_increments(out, "outside")
    total = 0.0
    for k in range(min(len(c) for c in band)):
        rots = [_rotation(c[k]) for c in band]
        total += float(np.mean([r[1] for r in rots]))
        cols["band_rotation_max_deg"][k + 1] = max(r[0] for r in rots)
        cols["band_rotation_sum_deg"][k + 1] = total
        cols["stretch_vs_sym_max"][k + 1] = max(
            np.abs(log_strain(c[k]) - 0.5 * (c[k] + c[k].T)).max() / np.abs(0.5 * (c[k] + c[k].T)).max() for c in band)
    for k, H in enumerate(outside[0][: n - 1]):
        cols["outside_rotation_deg"][k + 1] = _rotation(H)[0]
    return cols


def _run(out: Path) -> tuple[dict, dict]:
    h = read_csv(out / f"history_{MESH}.csv")
    n = h["step"].size
    cols = {"step": h["step"], "axial_strain": h["axial_strain"], "stress_ratio": h["stress_ratio"],
            "eps_v_estimate": -h["axial_strain"] + 0.5 * (h["lvdt_lower"] + h["lvdt_upper"]),
            "band_slip_m": h["band_slip"], "det_probe": h["det_probe"]}
    cols.update(_rotations(out, n))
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
        cpu = c["dem_cpu_s"][1:]
        print(f"{name}: peak {r['peak_stress_ratio']:.4f} at {r['peak_axial_strain']:.4g}; H = 0 onset step "
              f"{r.get('localization_onset_step')} ({r.get('localization_onset_axial_strain')}); final "
              f"{r['final_axial_strain']:.4g}; stopped: {r.get('stopped') or 'no'}")
        print(f"   DEM CPU {r['dem_cpu_time_s']:.0f} s (to the common end {float(np.sum(c['dem_cpu_s'][upto])):.0f} s; "
              f"per step median {np.median(cpu):.1f} s, to 6 % {np.mean(cpu[c['axial_strain'][1:] <= 0.06 + 1e-12]):.1f} s), "
              f"wall {r['wall_time_s']:.0f} s; rotation per step: band max {np.nanmax(c['band_rotation_max_deg']):.3f} deg, "
              f"summed {c['band_rotation_sum_deg'][-1]:+.3f} deg; stretch vs sym(H) up to "
              f"{np.nanmax(c['stretch_vs_sym_max']):.2e}")
        for e in (0.012, 0.024, 0.04, 0.052, 0.058, 0.062, 0.064, 0.066, 0.068, 0.07):
            print(f"   {100 * e:4.1f} %: ratio {_at(c, 'stress_ratio', e):.4f} eps_v {100 * _at(c, 'eps_v_estimate', e):+.3f} % "
                  f"slip {1e3 * _at(c, 'band_slip_m', e):.3f} mm det {_at(c, 'det_probe', e):+.3f} rot max "
                  f"{_at(c, 'band_rotation_max_deg', e):.3f} sum {_at(c, 'band_rotation_sum_deg', e):+.3f} outside "
                  f"{_at(c, 'outside_rotation_deg', e):.3f}  eta {_at(c, 'eta_band_mean', e):.3f} beta "
                  f"{_at(c, 'beta_band_mean', e):+.3f} cpu {_at(c, 'dem_cpu_s', e):.0f} s")


def _plot(runs: dict, png: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 4, figsize=(18, 4.2))
    style = {"stretch": dict(color="C0", label="YADE cells, stretch (no spin)"),
             "spin": dict(color="C2", ls="--", label="same YADE cells, with the spin")}
    for name, c in runs.items():
        e = 100 * c["axial_strain"]
        ax[0].plot(e, c["stress_ratio"], marker=".", **style[name])
        ax[1].plot(e, 100 * c["eps_v_estimate"], marker=".", **style[name])
        ax[2].plot(e, c["band_rotation_max_deg"], marker=".", **style[name])
        ax[2].plot(e, np.abs(c["band_rotation_sum_deg"]), marker="x", lw=0.8,
                   **dict(style[name], label=f"{name}: band, summed |mean|"))
        ax[3].plot(e, c["eta_band_mean"], marker=".", **style[name])
        ax[3].plot(e, c["beta_band_mean"], marker="+", lw=0.8, **dict(style[name], label=f"{name}: beta"))
    ax[0].set_ylabel("stress ratio -I2/I1 (global)")
    ax[1].set_ylabel("eps_v estimate [%] (dilation +)")
    ax[2].set_ylabel("cell rotation [deg]: per step (largest, band) / summed")
    ax[3].set_ylabel("band cells' mean DP eta (dots) and beta (+)")
    for a in ax:
        a.set_xlabel("nominal axial strain [%]")
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=8)
    ax[2].legend(fontsize=7)
    fig.suptitle("DEM shear band, 400-grain YADE cells (same packing): the cells given the spin skew(grad du)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(png, dpi=120)


def main(argv) -> int:
    if len(argv) != 3:
        print(__doc__)
        return 2
    outs = dict(zip(("stretch", "spin"), (Path(argv[0]), Path(argv[1]))))
    prefix = Path(argv[2])
    runs, summaries = {}, {}
    for name, out in outs.items():
        runs[name], summaries[name] = _run(out)
    table = {"spin": np.concatenate([np.full(runs[n]["step"].size, k) for n, k in RUNS])}
    for key in runs["stretch"]:
        table[key] = np.concatenate([runs[n][key] for n, _ in RUNS])
    write_csv(prefix.with_suffix(".csv"), table, [
        "demos/shear_band_dem.toml, cell_engine = \"yade\", cell_kinematics = \"full\", steps of 2e-3, no grains/tables "
        "(docs/yade.md): spin 0 = cell_spin false (H = exp(e) - I), 1 = cell_spin true (H = e + W, W = the points' "
        "mean skew(grad du)); same seed and consolidated packing",
        "SI, tension positive; axial_strain nominal (compression +); stress_ratio = -I2/I1 (global); eps_v_estimate = "
        "-axial_strain + mean of the two LVDT lateral strains (plane strain, dilation +; not a volume integral); "
        "band_slip_m [m]; det_probe = det A(n)/det A_el at the band point (H = 0; <= 0: loss of ellipticity); "
        "band_rotation_max_deg = largest angle of R (I + H = R U, H the committed cell increment) over the band cells; "
        "band_rotation_sum_deg = band cells' mean signed in-plane angle summed over the steps (+ counter-clockwise); "
        "outside_rotation_deg = the outside cell's; stretch_vs_sym_max = max |log_strain(H) - sym H| / max |sym H| "
        "(band); NaN at step 0; eta/beta = DP friction/dilatancy (band mean, outside cell); dem_cpu_s per step [s]"])
    _plot(runs, prefix.with_suffix(".png"))
    _report(runs, summaries)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
