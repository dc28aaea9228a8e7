"""Error against DEM cost of the biaxial DEM scene's mappings, measured against its reference ensemble
(issue 15, "adaptive cells, with a target that can be measured").

    .venv/bin/python benchmarks/biaxial_error_cost.py --reference results/biaxial_ensemble/reference_k0 \\
        [results/biaxial_ensemble/reference_k1 ...] --mapping adaptive=/work/runs/biaxial_dem_adaptive \\
        [--mapping NAME=DIR ...] --out docs/figures/biaxial_error_cost

Every argument is a run folder of ``multiscale run`` on ``demos/biaxial_dem.toml`` or a variant of it
(``benchmarks/biaxial_ensemble.py`` writes them), or a digest of one (``tools/run_digest.py``: the run's
records without its cells and checkpoints, e.g. ``docs/data/biaxial_ensemble/adaptive``; checked: a digest
and its run folder are 0 apart on both curves with the same costs); a run that stopped early (its ``summary.json`` says
``completed: false``) or is still running (only its checkpoint) is read up to its last committed step.

Two curves per run, each compared with ``multiscale.curves.compare_curves`` (every record of both
runs, the other interpolated there; beyond the shorter curve its last value held; differences relative to
the reference mean's peak), up to the reference mean's peak and to the common end separately:

* ``reaction``: the top platen's vertical force per unit thickness ``-Fy_ymax`` [N/m] (compression
  positive) against the axial strain (top displacement over height);
* ``band``: the mean over the band's elements of the stress ratio q/p (q = sqrt(3/2)|s|, p = -tr(sigma)/3)
  against the axial strain. The band's elements are the reference member 0's strip of largest final
  deviatoric strain (``multiscale.band_angle.find_band``, two elements wide, as ``band.json`` finds it),
  the same elements for every run.

The reference mean is the members' mean at member 0's records (the others interpolated in axial strain);
its spread is the largest member-to-mean distance (0 with one member: then the spread is not known, and
the script says so). Pass: distance <= max(2 %, spread) at <= 1/4 of the reference's mean DEM cost.

DEM cost (over the updates all runs reached), two measures: ``cell_runs`` (cell runs summed over updates, from ``cells/REGION/cells.csv``:
load-independent on a shared machine, each run being one increment of one cell of the same size) and
``cell_seconds`` (the measured wall seconds of those runs, which a loaded machine inflates). Writes
``OUT.csv``, ``OUT.json`` and ``OUT.png`` (distance against the cost fraction, the spread as a band).
SI units, tension positive inside (forces and ratios reported compression positive as named).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import h5py
import numpy as np

from multiscale.band_angle import find_band
from multiscale.constitutive import invariants as inv
from multiscale.constitutive.tensors import to_mandel
from multiscale.output import pyplot, read_csv
from multiscale.curves import compare_curves

PASS_DISTANCE = 0.02
PASS_COST = 0.25


def history(run: Path) -> dict:
    """The run's history columns (history.csv, else the checkpoint's rows) as float arrays."""
    if (run / "history.csv").exists():
        h = read_csv(run / "history.csv")
        return {k: np.asarray(v, float) for k, v in h.items() if np.asarray(v).dtype.kind in "fi"}
    rows = json.loads((run / "checkpoint_history.json").read_text())
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0] if isinstance(rows[0][k], (int, float))}


def fields(run: Path) -> dict:
    """``results.h5``: element centroids ``xy`` (k, 2) [m], record times ``t`` (n,), stresses ``stress``
    (n, k, 6) Mandel [Pa] and the last record's strains ``strain_end`` (k, 6) Mandel."""
    with h5py.File(run / "results.h5", "r") as f:
        x = f["mesh/geometry"][()][:, :2]
        xy = x[f["mesh/topology"][()]].mean(axis=1)
        names = sorted(f["steps"], key=int)
        t = np.array([float(f["steps"][n].attrs["time"]) for n in names])
        s = np.array([f["steps"][n]["stress"][()] for n in names]).reshape(len(names), -1, 3, 3)
        e = f["steps"][names[-1]]["strain"][()].reshape(-1, 3, 3)
    return {"xy": xy, "t": t, "stress": to_mandel(s), "strain_end": to_mandel(e)}


def band_members(fl: dict) -> tuple[np.ndarray, dict]:
    """The strip of largest final deviatoric strain of a run's ``fields`` (two elements wide, at least
    a row of elements, as band.json finds it): its element indices and its description."""
    xy = fl["xy"]
    es = inv.deviatoric_strain(fl["strain_end"])
    span = xy.max(axis=0) - xy.min(axis=0)
    nx = max(1, int(round(np.sqrt(len(xy) * span[0] / span[1]))))
    ny = max(1, int(round(len(xy) / nx)))
    h = max(span[0] / max(nx - 1, 1), span[1] / max(ny - 1, 1))    # centroid spacing = element size
    b = find_band(xy, es, 2.0 * h, nx)
    return np.asarray(b["members"]), {k: v for k, v in b.items() if k != "members"}


def curves(run: Path, fl: dict, members: np.ndarray) -> dict:
    """``{"reaction": {...}, "band": {...}}``, each a compare_curves input (abscissa ``axial_strain``,
    ordinate under the key ``stress_ratio``)."""
    h = history(run)
    e = np.abs(h["axial_strain"])
    out = {"reaction": {"axial_strain": e, "stress_ratio": -h["Fy_ymax"]}}
    sb = fl["stress"][:, members].reshape(-1, 6)
    p, q = inv.pressure(sb), inv.q_invariant(sb)
    ratio = np.where(p > 0, q / np.where(p > 0, p, 1.0), 0.0).reshape(len(fl["t"]), -1).mean(axis=1)
    # results.h5 records the steps the history does (its rows after the initial state): match by time
    out["band"] = {"axial_strain": np.interp(fl["t"], h["t"], e), "stress_ratio": ratio}
    return out


def updates(run: Path) -> int:
    return min(len(read_csv(f)["update"]) for f in (run / "cells").glob("*/cells.csv"))


def cost(run: Path, upto: int | None = None) -> dict:
    """Cell runs and their wall seconds, summed over the regions and the first ``upto`` updates (all)."""
    runs, secs, n = 0.0, 0.0, []
    for f in sorted((run / "cells").glob("*/cells.csv")):
        c = read_csv(f)
        k = np.asarray(c["update"]) <= (upto if upto is not None else np.inf)
        runs += float(np.sum(np.asarray(c["cells_run"])[k]))
        secs += float(np.sum(np.asarray(c["advance_s"])[k]) + np.sum(np.asarray(c["advance_probe_s"])[k]))
        n.append(int(np.sum(k)))
    return {"cell_runs": runs, "cell_seconds": secs, "updates": min(n)}


def mean_curve(members: list[dict]) -> dict:
    x = members[0]["axial_strain"]
    ys = [np.interp(x, m["axial_strain"], m["stress_ratio"]) for m in members]
    n = min(len(m["axial_strain"]) for m in members)
    return {"axial_strain": x[:n], "stress_ratio": np.mean(ys, axis=0)[:n]}


def distances(ref: dict, other: dict) -> dict:
    peak = float(ref["axial_strain"][int(np.argmax(ref["stress_ratio"]))])
    to_peak = compare_curves(ref, other, "axial_strain", relative_to="peak", upto=peak)
    to_end = compare_curves(ref, other, "axial_strain", relative_to="peak")
    return {"to_peak": to_peak["max_relative_difference"], "to_end": to_end["max_relative_difference"],
            "peak_axial_strain": peak, "common_axial_strain": to_end["common_axial_strain"],
            "coverage": to_end["coverage"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reference", nargs="+", type=Path, required=True)
    ap.add_argument("--mapping", action="append", default=[], help="NAME=RUN_DIR")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    for d in a.reference + [Path(m.split("=", 1)[-1]) for m in a.mapping]:
        if not (d / "results.h5").exists():
            sys.exit(f"biaxial_error_cost: {d} has no results.h5: give run folders of demos/biaxial_dem.toml")
    runs = [("reference_k%d" % k, d) for k, d in enumerate(a.reference)]
    runs += [(m.split("=", 1)[0], Path(m.split("=", 1)[1])) for m in a.mapping]
    fl0 = fields(a.reference[0])
    members, band = band_members(fl0)
    cv = {name: curves(d, fl0 if d == a.reference[0] else fields(d), members) for name, d in runs}
    refs = [cv[name] for name, _ in runs[:len(a.reference)]]
    # costs over the updates every run reached (a reference still running, or a run stopped early)
    common = min(updates(d) for _, d in runs)
    ref_cost = [cost(d, common) for d in a.reference]
    mean_cost = {k: float(np.mean([c[k] for c in ref_cost])) for k in ref_cost[0]}
    means = {c: mean_curve([r[c] for r in refs]) for c in ("reaction", "band")}
    spread = {c: {w: max(distances(means[c], r[c])[w] for r in refs) for w in ("to_peak", "to_end")}
              for c in means}
    rows = [{"run": name, "folder": str(d), **(ref_cost[k] if k < len(ref_cost) else cost(d, common))}
            for k, (name, d) in enumerate(runs)]
    for r in rows:
        for c in means:
            dist = distances(means[c], cv[r["run"]][c])
            r[f"{c}_to_peak"], r[f"{c}_to_end"] = dist["to_peak"], dist["to_end"]
            r[f"{c}_coverage"] = dist["coverage"]
        r["cost_fraction_runs"] = r["cell_runs"] / mean_cost["cell_runs"]
        r["cost_fraction_seconds"] = r["cell_seconds"] / mean_cost["cell_seconds"]
        bound = {c: max(PASS_DISTANCE, spread[c]["to_end"]) for c in means}
        r["passes"] = bool(all(r[f"{c}_to_end"] <= bound[c] and r[f"{c}_to_peak"] <= max(PASS_DISTANCE, spread[c]["to_peak"])
                               for c in means) and r["cost_fraction_runs"] <= PASS_COST)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    keys = list(rows[0])
    with open(a.out.with_suffix(".csv"), "w") as f:
        f.write("# biaxial DEM scene: distance of each run from the reference mean (compare_curves, relative to the "
                "mean's peak; reaction = -Fy_ymax [N/m], band = mean q/p of the band elements), to the mean's peak "
                "and to the common end; coverage = fraction of the reference's axial strain the run reached; "
                "cost = cell runs and wall seconds of the cell runs, fraction of the reference mean's; SI units\n")
        f.write(",".join(keys) + "\n")
        for r in rows:
            f.write(",".join(str(r[k]) for k in keys) + "\n")
    summary = {"members": len(a.reference), "spread": spread,
               "spread_known": len(a.reference) >= 2, "band": band, "reference_mean_cost": mean_cost,
               "pass_rule": f"distance <= max({PASS_DISTANCE}, spread) to the peak and to the end, on both curves, "
                            f"at cell-run cost fraction <= {PASS_COST}", "runs": rows}
    a.out.with_suffix(".json").write_text(json.dumps(summary, indent=1))
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for j, c in enumerate(means):
        for w, mk in (("to_peak", "o"), ("to_end", "s")):
            bound = max(PASS_DISTANCE, spread[c][w])
            ax[j].axhspan(0, bound, color="0.9" if w == "to_end" else "0.8", zorder=0)
            for r in rows:
                ax[j].plot(r["cost_fraction_runs"], r[f"{c}_{w}"], mk, label=f"{r['run']} ({w.replace('_', ' ')})")
        ax[j].axvline(PASS_COST, ls=":", color="k")
        ax[j].set_xlabel("DEM cost (cell runs) / reference mean")
        ax[j].set_ylabel(f"{c}: distance from the reference mean (of its peak)")
        ax[j].set_xscale("log")
        ax[j].set_title(f"{c} (spread {'known' if len(refs) > 1 else 'unknown: 1 member'})")
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(a.out.with_suffix(".png"), dpi=120)
    for r in rows:
        print(f"{r['run']}: cost {r['cost_fraction_runs']:.3f} (runs) {r['cost_fraction_seconds']:.3f} (s); "
              + "; ".join(f"{c} {r[f'{c}_to_peak']:.4f} to peak, {r[f'{c}_to_end']:.4f} to end "
                          f"(coverage {r[f'{c}_coverage']:.2f})" for c in means) + f"; passes {r['passes']}")
    print(f"spread over {len(refs)} member(s): {spread}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
