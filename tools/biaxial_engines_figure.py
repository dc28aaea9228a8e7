"""The biaxial DEM scene (demos/biaxial_dem.toml or a benchmarks/biaxial_ensemble.py variant) run with
different cells, side by side: e.g. LIGGGHTS' principal-axis cells against YADE's sheared cells (issue 16,
``biaxial_ensemble.py adaptive ... --cell-engine yade``).

    .venv/bin/python tools/biaxial_engines_figure.py LABEL=RUN_DIR LABEL=RUN_DIR ... --out docs/figures/NAME

Each RUN_DIR is a run folder or its digest (tools/run_digest.py); a run still going is read from its
checkpoint's history. Writes ``NAME.png`` (top reaction -Fy_ymax [N/m] and volume change eps_v [%] against
the nominal axial strain [%]; the onset of localization marked) and ``NAME.csv`` (one row a run: the peak
reaction and its axial strain, the last record, the onset's step, axial strain and place, the band's
measured angle against the Coulomb, Roscoe and Arthur angles of its cells at the onset (band.json, when the
run wrote one), wall and CPU seconds of the load stepping, cell runs and their wall seconds). SI units,
tension positive inside; forces and strains reported as named (reaction compression positive, axial strain
shortening positive, eps_v dilation positive).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from multiscale.output import pyplot, read_csv


def history(run: Path) -> dict:
    """history.csv, else the checkpoint's rows (a run still going), as float arrays."""
    if (run / "history.csv").exists():
        h = read_csv(run / "history.csv")
        return {k: np.asarray(v, float) for k, v in h.items() if np.asarray(v).dtype.kind in "fi"}
    f = run / "checkpoint_history.json"
    if not f.exists():
        sys.exit(f"biaxial_engines_figure: {run} has neither history.csv nor checkpoint_history.json")
    rows = json.loads(f.read_text())
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0] if isinstance(rows[0][k], (int, float))}


def _json(path: Path) -> dict:
    return json.loads(path.read_text()) if path.exists() else {}


def cell_cost(run: Path) -> tuple[float, float]:
    """Cell runs and their wall seconds, summed over the regions and updates (cells/*/cells.csv)."""
    runs = secs = 0.0
    for f in sorted((run / "cells").glob("*/cells.csv")):
        c = read_csv(f)
        runs += float(np.sum(c["cells_run"]))
        secs += float(np.sum(c["advance_s"]) + np.sum(c["advance_probe_s"]))
    return runs, secs


def row(label: str, run: Path) -> tuple[dict, dict]:
    h = history(run)
    ax = 100.0 * np.abs(h["axial_strain"])
    F = -h["Fy_ymax"]
    k = int(np.argmax(F))
    s, band = _json(run / "summary.json"), _json(run / "band.json")
    onset = s.get("localization_onset") or band.get("onset") or {}
    if not onset and "localized_points" in h:
        j = np.flatnonzero(h["localized_points"] > 0)
        if j.size:
            onset = {"step": int(h["step"][j[0]]), "axial_strain": float(h["axial_strain"][j[0]])}
    ref = band.get("band_elements_at_reference", {})
    inc = band.get("band_increment_since_reference", {})
    runs, secs = cell_cost(run)
    r = {"run": label, "folder": str(run), "steps": int(h["step"][-1]), "completed": s.get("completed", "running"),
         "peak_reaction_N_per_m": float(F[k]), "peak_axial_strain_pct": float(ax[k]),
         "last_axial_strain_pct": float(ax[-1]), "last_reaction_N_per_m": float(F[-1]),
         "last_eps_v_pct": float(100.0 * h["eps_v"][-1]),
         "onset_step": onset.get("step", ""), "onset_axial_strain_pct": (100.0 * abs(onset["axial_strain"])
                                                                          if "axial_strain" in onset else ""),
         "onset_where_m": onset.get("where_m", ""),
         "band_angle_deg": inc.get("folded_deg", ""), "coulomb_deg": ref.get("coulomb_deg", ""),
         "roscoe_deg": ref.get("roscoe_deg", ""), "arthur_deg": ref.get("arthur_deg", ""),
         "cells_eta_at_onset": ref.get("cells_eta", ""), "cells_beta_at_onset": ref.get("cells_beta", ""),
         "wall_s": s.get("wall_time_s", ""), "cpu_s": s.get("cpu_time_s", ""),
         "cell_runs": runs, "cell_run_wall_s": secs}
    return r, {"axial": ax, "F": F, "eps_v": 100.0 * h["eps_v"], "onset": r["onset_axial_strain_pct"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="LABEL=RUN_DIR")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    pairs = []
    for item in a.runs:
        label, sep, d = item.partition("=")
        if not sep or not Path(d).is_dir():
            sys.exit(f"biaxial_engines_figure: {item!r}: give LABEL=RUN_DIR with an existing folder")
        pairs.append((label, Path(d)))
    rows, curves = zip(*(row(lb, d) for lb, d in pairs))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    keys = list(rows[0])
    with open(a.out.with_suffix(".csv"), "w") as f:
        f.write("# biaxial DEM scene, runs side by side (tools/biaxial_engines_figure.py); SI units; reaction = "
                "-Fy_ymax [N/m] (compression positive), axial strain shortening positive [%], eps_v dilation "
                "positive [%]; angles in degrees (band: folded into [0, 90]); times in s\n")
        f.write(",".join(keys) + "\n")
        for r in rows:
            f.write(",".join(str(r[k]).replace(",", ";") for k in keys) + "\n")
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for r, c in zip(rows, curves):
        line, = ax[0].plot(c["axial"], c["F"] / 1e3, "-o", ms=3, label=r["run"])
        ax[1].plot(c["axial"], c["eps_v"], "-o", ms=3, color=line.get_color(), label=r["run"])
        if c["onset"] != "":
            for x in ax:
                x.axvline(c["onset"], ls=":", color=line.get_color())
    ax[0].set_ylabel("top reaction [kN/m]")
    ax[1].set_ylabel("eps_v [%] (dilation +)")
    for x in ax:
        x.set_xlabel("nominal axial strain [%]")
        x.grid(alpha=0.3)
    ax[0].legend(fontsize=8)
    ax[0].set_title("dotted: onset of localization (det A <= 0)", fontsize=9)
    fig.tight_layout()
    fig.savefig(a.out.with_suffix(".png"), dpi=120)
    for r in rows:
        print(", ".join(f"{k} {r[k]:.4g}" if isinstance(r[k], float) else f"{k} {r[k]}" for k in keys if k != "folder"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
