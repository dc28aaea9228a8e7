"""How well does a DEM cell's strain history determine its stress past the peak? (issue 7: the floor under
any comparison of the shear band's cell mappings)

Every cell mapping (``gauss``, ``element``, ``adaptive``, ``region``) rests on one assumption: points whose
strain histories agree share a response, so one cell can stand for them. This script measures how far that
holds for the cells of a finished shear-band run (``benchmarks/study_band.py``, reference ``gauss``):

1. **Sensitivity of one cell** (LIGGGHTS): copies of one band cell's committed state some steps before its
   peak are driven with the *same* principal increments the cell received in the run (read back from its
   committed box lengths), one copy exactly and the others with the increments multiplied by
   ``1 + eps * (1, -1, 0.5)`` for relative perturbations ``eps`` = 1e-9, 1e-6, 1e-3 (1e-9 is far above
   floating-point round-off and far below any physical difference between two points' increments).
   Printed: the stress ratio q/p of every copy per step, the step's largest increment, the spread between
   the copies, and the step from which they differ by more than 1e-3 of the peak.
2. **Spread over the run's cells** (no LIGGGHTS): q/p of all the band's cells per step (their histories
   differ by the few per cent of strain the FE gives them), mean, standard deviation, and the standard
   error of a mean over n cells, ``std / sqrt(n)``, for the cell counts the mappings use (1, 3, 4, 16).

Measured (``docs/performance.md``, section 2): while the increments are those of a load step (about 1e-3),
hardening, the peak and gradual softening included (increments up to 2.3 %), the copies agree to 1.5e-4 in
q/p even at eps = 1e-3; from the band's drop on, where one step's increment reaches 8-12 %, eps = 1e-9
already moves q/p by up to 7-22 % of the peak (seed 1, seed 2). There the stress of a cell is a random variable of its history, and a cheaper
mapping's error against one realisation of the per-Gauss-point reference cannot fall below the sampling
error in (2).

    .venv/bin/python benchmarks/cell_sensitivity.py --run results/study_band/runs/gauss/run --out results/cell_sensitivity

Writes ``cell_sensitivity.csv`` (per step: q/p of every copy), ``band_spread.csv`` (per step: mean, std of the
band cells' q/p), ``cell_sensitivity.png`` and prints the tables. q/p with p = -tr(sigma)/3 (compression
positive), q = sqrt(3/2 s:s); SI units, tension positive stresses; strains are natural (log) strains of the
cell box.
"""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from multiscale.dem.cell import DEMCell  # noqa: E402
from multiscale.clock import children_cpu_s  # noqa: E402

PERTURBATIONS = (0.0, 1e-9, 1e-6, 1e-3)
DIRECTION = np.array([1.0, -1.0, 0.5])


def q_over_p(S) -> float:
    S = np.asarray(S, float)
    p = -np.trace(S) / 3.0
    s = S + p * np.eye(3)
    return float(np.sqrt(1.5 * np.sum(s * s)) / p)


def committed(cell_dir: Path) -> list[dict]:
    """The cell's committed states (advances and the state it was cloned with), in order."""
    out = []
    for st in DEMCell.load(cell_dir).committed_states():
        if st.get("op") != "probe":
            out.append({"index": st["index"], "lengths": np.array(st["hi"]) - np.array(st["lo"]),
                        "q_p": q_over_p(st["stress"])})
    return out


def copy_at(cell_dir: Path, index: int, dest: Path) -> DEMCell:
    """A cell in ``dest`` (replaced) whose committed state is ``cell_dir``'s state ``index``."""
    if dest.exists():
        shutil.rmtree(dest)
    return DEMCell.load(cell_dir).clone(dest, state=index)


def sensitivity(cell_dir: Path, before_peak: int, steps: int, out: Path) -> dict:
    st = committed(cell_dir)
    qp = np.array([s["q_p"] for s in st])
    k_peak = int(np.argmax(qp))
    k0 = max(0, k_peak - before_peak)
    k1 = min(len(st) - 1, k0 + steps)
    incs = [np.log(st[k + 1]["lengths"] / st[k]["lengths"]) for k in range(k0, k1)]
    cols = {"step": np.arange(k0, k1 + 1, dtype=float), "run": qp[k0:k1 + 1],
            "max_abs_increment": np.array([0.0] + [float(np.max(np.abs(d))) for d in incs])}
    cpu0 = children_cpu_s()
    for eps in PERTURBATIONS:
        c = copy_at(cell_dir, st[k0]["index"], out / "copies" / f"eps_{eps:g}")
        v = [q_over_p(c.stress)]
        for d in incs:
            c.advance(d * (1.0 + eps * DIRECTION))
            v.append(q_over_p(c.stress))
        cols[f"eps_{eps:g}"] = np.array(v)
        print(f"[cell_sensitivity] eps = {eps:g}: q/p " + " ".join(f"{x:.4f}" for x in v), flush=True)
    cols["spread"] = np.ptp(np.stack([cols[f"eps_{e:g}"] for e in PERTURBATIONS]), axis=0)
    return {"cols": cols, "k_peak": k_peak, "k0": k0, "cpu_s": children_cpu_s() - cpu0}


def band_spread(run: Path) -> dict:
    cells = sorted((run / "20_elements" / "cells" / "band").glob("rank*/g*"))
    series = [np.array([s["q_p"] for s in committed(c)]) for c in cells]
    n = min(len(s) for s in series)       # a run that stopped may have committed one step more on some cells
    Q = np.stack([s[:n] for s in series])
    return {"step": np.arange(n, dtype=float), "mean": Q.mean(0), "std": Q.std(0, ddof=1), "n_cells": len(cells),
            "min": Q.min(0), "max": Q.max(0)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", type=Path, default=ROOT / "results" / "study_band" / "runs" / "gauss" / "run",
                    help="a finished shear-band run with one cell per band Gauss point")
    ap.add_argument("--cell", default="rank0/g00000", help="the band cell to copy (under 20_elements/cells/band)")
    ap.add_argument("--before-peak", type=int, default=10, help="start this many steps before the cell's peak q/p")
    ap.add_argument("--steps", type=int, default=16)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "cell_sensitivity")
    a = ap.parse_args(argv)
    from multiscale.output import pyplot, write_csv
    a.out.mkdir(parents=True, exist_ok=True)
    cell_dir = a.run / "20_elements" / "cells" / "band" / a.cell
    if not (cell_dir / "cell.json").exists():
        ap.error(f"{cell_dir}: not a DEM cell (give --run a finished study_band reference run)")
    sens = sensitivity(cell_dir, a.before_peak, a.steps, a.out)
    band = band_spread(a.run)
    c = sens["cols"]
    write_csv(a.out / "cell_sensitivity.csv", c,
              [f"copies of {cell_dir} from its committed step {sens['k0']} (its peak q/p at step {sens['k_peak']}) "
               "driven with the run's increments times 1 + eps (1, -1, 0.5); run = the cell in the run; "
               "max_abs_increment = the largest principal log-strain increment into the step",
               "q/p = sqrt(3/2 s:s) / p, p = -tr(sigma)/3; spread = max - min over the copies"])
    write_csv(a.out / "band_spread.csv", {k: band[k] for k in ("step", "mean", "std", "min", "max")},
              [f"q/p of the {band['n_cells']} band cells of {a.run} per committed step (step 0 = consolidated)"])
    print("\nstep  " + "  ".join(f"{k:>9s}" for k in c if k != "step"))
    for i in range(len(c["step"])):
        print(f"{int(c['step'][i]):4d}  " + "  ".join(f"{c[k][i]:9.4f}" for k in c if k != "step"))
    peak = float(np.max(c["run"]))
    apart = np.nonzero(c["spread"] > 1e-3 * peak)[0]
    if apart.size:
        j = int(apart[0])
        print(f"\ncopies agree to {np.max(c['spread'][:j]):.1e} (q/p) through step {int(c['step'][j - 1])}, with "
              f"increments up to {np.max(c['max_abs_increment'][:j]):.1e} (the cell's peak q/p {peak:.3f} at step "
              f"{sens['k_peak']}); from step {int(c['step'][j])} (increment {c['max_abs_increment'][j]:.2e}) they "
              f"differ by up to {np.max(c['spread'][j:]):.3f} = {100 * np.max(c['spread'][j:]) / peak:.1f} % "
              "of the peak; "
              f"LIGGGHTS CPU {sens['cpu_s']:.0f} s")
    else:
        print(f"\ncopies agree to {np.max(c['spread']):.1e} (q/p) over all {len(c['step'])} steps; LIGGGHTS CPU "
              f"{sens['cpu_s']:.0f} s")
    last = -1
    se = {n: band["std"][last] / np.sqrt(n) for n in (1, 3, 4, 16)}
    print(f"band cells at the last step: q/p mean {band['mean'][last]:.3f}, std {band['std'][last]:.3f} "
          f"({100 * band['std'][last] / band['mean'][last]:.1f} %), min {band['min'][last]:.3f}, "
          f"max {band['max'][last]:.3f}; standard error of a mean over n cells: "
          + ", ".join(f"n={n}: {100 * v / band['mean'][last]:.1f} %" for n, v in se.items()))
    k = int(np.argmax(band["mean"]))
    print(f"at the band's peak (step {k}): std {100 * band['std'][k] / band['mean'][k]:.2f} % of the mean")
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for e in PERTURBATIONS:
        ax1.plot(c["step"], c[f"eps_{e:g}"], "o-", ms=3, label=f"copy, eps = {e:g}")
    ax1.plot(c["step"], c["run"], "k--", lw=1, label="the cell in the run")
    ax1.axvline(sens["k_peak"], color="grey", ls=":", lw=0.8)
    ax1.set_xlabel("committed step")
    ax1.set_ylabel("q/p of the cell")
    ax1.set_title("one cell, same increments x (1 + eps)", fontsize=9)
    ax1.legend(fontsize=7)
    ax2.fill_between(band["step"], band["min"], band["max"], color="C0", alpha=0.25, label="min-max")
    ax2.plot(band["step"], band["mean"], "C0-", label=f"mean of {band['n_cells']} band cells")
    ax2.fill_between(band["step"], band["mean"] - band["std"], band["mean"] + band["std"], color="C1", alpha=0.3,
                     label="mean +- std")
    ax2.set_xlabel("committed step")
    ax2.set_ylabel("q/p")
    ax2.set_title("the band's cells in the run", fontsize=9)
    ax2.legend(fontsize=7)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(a.out / "cell_sensitivity.png", dpi=120)
    plt.close(fig)
    return 0


if __name__ == "__main__":
    sys.exit(main())
