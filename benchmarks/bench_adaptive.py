"""Adaptive DEM cells: error against DEM cost as the tolerance varies (prints figures, writes CSV + PNG).

A small heterogeneous plane-strain FE problem whose material is DEM cells: a specimen W x 2W of P1
triangles (one Gauss point each, so "gauss" = "element"), rough platens, 100 kPa on the sides, the top
pushed down and sideways (a shearing compression that makes the points' strain histories diverge).
The reference is the per-Gauss-point run (mapping "gauss": one cell per point); then mapping
"adaptive" for each tolerance of ``--tolerances``.

The continuum's E = 5.6 MPa, nu = 0.11 are the 300-grain cell's elastic constants (as in the coupling
tests); the initial friction comes from a probe of one step's increment. Per run it prints: cells at
the end, cell runs (sum over steps of the cells that ran) and probes, the cost as a ratio to the
gauss run -- ``cost_ratio`` from the CPU time of the whole run (FE, Python start-up and every LIGGGHTS
process: conservative, since the fixed start-up does not shrink), ``runs_ratio`` from the number of
cell runs, ``dem_wall_ratio`` from the wall seconds of the cell runs (inflated when other jobs share
the cores) -- and the error of the global response:

    error = max over the response r in (Fx_top - Fx_top(0), Fy_top - Fy_top(0), eps_v) of
            max_k |r_adaptive(k) - r_gauss(k)| / max_k |r_gauss(k)|

(top reaction forces and the volume-averaged volumetric strain; tension positive, forces in N per
unit thickness). The issue's target: error <= 2 % at a DEM cost <= 1/4 of the gauss run.

Written into ``--out``: ``bench_adaptive.csv`` (one row per run) and ``bench_adaptive.png`` (error
against DEM cost ratio, the tolerance beside each point), plus each run's folder.

Run: .venv/bin/python benchmarks/bench_adaptive.py [--out results/bench_adaptive] [--nx 2] [--steps 6]
     [--tolerances 0.02 0.05 0.1 0.2 0.5] [--n 300] [--workers 1]
The same DEM runs are deterministic, so the errors are reproducible; the times are wall-clock on this
machine and indicative only (other jobs may share the cores). CPU time (this process and its children,
LIGGGHTS included) is printed beside the wall time.
"""
import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from multiscale.loadings import biaxial_loading
from multiscale.output import read_csv, write_csv

ROOT = Path(__file__).resolve().parents[1]

SCENARIO = """kind = "fem"
title = "bench_adaptive: shearing compression of a plane-strain DEM specimen"
[mesh]
type = "rectangle"
lower = [0.0, 0.0]
upper = [{w}, {h}]
cells = [{nx}, {ny}]
cell = "triangle"
[material]
model = "drucker_prager"
E = 5.6e6
nu = 0.11
allow_dilatancy_above_friction = true
[material.dem]
{mapping}
prepared = "{prepared}"
initial_probe = [0.0, {probe}, 0.0]
stress_axes = ["x"]
workers = {workers}
{loading}[output]
xdmf = false
"""


from multiscale.clock import cpu_s  # noqa: E402  (this process + its LIGGGHTS children and workers)


def run(out: Path, name: str, mapping: str, a) -> dict:
    f = out / f"{name}.toml"
    h = 2.0
    f.write_text(SCENARIO.format(w=1.0, h=h, nx=a.nx, ny=2 * a.nx, mapping=mapping, prepared=a.cell,
                                 workers=a.workers, probe=-a.axial / a.steps,
                                 loading=biaxial_loading(-a.axial * h, a.steps, shear=a.shear * h)))
    shutil.rmtree(out / name, ignore_errors=True)      # a fresh run folder (cells are cloned into it)
    t0, c0 = time.perf_counter(), cpu_s()
    p = subprocess.run([sys.executable, "-m", "multiscale", "run", str(f), "--out", str(out / name)],
                       cwd=ROOT, capture_output=True, text=True)
    if p.returncode:
        raise SystemExit(f"run {name} failed:\n{p.stdout}\n{p.stderr}")
    hist = read_csv(out / name / "history.csv")
    log = read_csv(out / name / "cells" / "all" / "cells.csv")
    return {"hist": hist, "log": log, "wall_s": time.perf_counter() - t0, "cpu_s": cpu_s() - c0}


def response(hist) -> dict:
    return {"dFx_top": hist["Fx_ymax"] - hist["Fx_ymax"][0], "dFy_top": hist["Fy_ymax"] - hist["Fy_ymax"][0],
            "eps_v": hist["eps_v"]}


def plot(rows, path: Path, title: str):
    """Error against cost (cell runs relative to the gauss run; the CPU ratio beside each point)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ad = [r for r in rows if r["run"] == "adaptive"]
    x = [float(r["runs_ratio"]) for r in ad]
    y = [max(float(r["error"]), 1e-7) for r in ad]
    ax.semilogy(x, y, "o-", label="adaptive (errors below 1e-7 drawn at 1e-7)")
    for n, (r, xi, yi) in enumerate(zip(ad, x, y)):
        ax.annotate(f"tol {float(r['tolerance']):g}: {int(r['cells_final'])} cells\nCPU {float(r['cost_ratio']):.2f}",
                    (xi, yi), fontsize=7, textcoords="offset points", xytext=(5, 6 if n % 2 else -22))
    ax.axhline(0.02, color="gray", ls="--", lw=0.8, label="2 % error")
    ax.axvline(0.25, color="gray", ls=":", lw=0.8, label="1/4 of the gauss cost")
    ax.set_xlim(0, 1.05)
    ax.set_xlabel("DEM cost: cell runs / cell runs with one cell per Gauss point")
    ax.set_ylabel("max relative error of the global response")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="center right")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "bench_adaptive")
    ap.add_argument("--nx", type=int, default=2, help="elements across (2 nx along the height, 4 nx^2 triangles)")
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--axial", type=float, default=0.04, help="top displacement down / height")
    ap.add_argument("--shear", type=float, default=0.008, help="top displacement sideways / height")
    ap.add_argument("--tolerances", type=float, nargs="+", default=[0.02, 0.05, 0.1, 0.2, 0.5])
    ap.add_argument("--n", type=int, default=300, help="grains per cell")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--cell", type=Path, default=None, help="a prepared cell to use (else one is prepared)")
    ap.add_argument("--replot", type=Path, default=None, help="only redraw the PNG from this bench_adaptive.csv")
    a = ap.parse_args()
    if a.replot is not None:
        c = read_csv(a.replot)
        rows = [{k: c[k][i] for k in c} for i in range(len(c["run"]))]
        plot(rows, a.replot.with_suffix(".png"), f"adaptive cells ({a.replot.parent.name})")
        return
    out = a.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    if a.cell is None:
        from multiscale.dem.cell import DEMCell
        from multiscale.dem.params import DEMParams
        a.cell = out / "cell"
        DEMCell.open(a.cell, DEMParams(n_particles=a.n), seed=3)
    print(f"specimen {a.nx}x{2 * a.nx} (x2 triangles = {4 * a.nx * a.nx} Gauss points), {a.steps} steps, "
          f"top -{a.axial:g} H down, {a.shear:g} H sideways; {a.n}-grain cells")
    ref = run(out, "gauss", 'mapping = "gauss"', a)
    R = response(ref["hist"])
    ref_cost = float(ref["log"]["advance_s"].sum() + ref["log"]["advance_probe_s"].sum())
    ref_cpu = ref["cpu_s"]
    rows = []

    def record(name, tol, r):
        log = r["log"]
        cost = float(log["advance_s"].sum() + log["advance_probe_s"].sum())
        resp = response(r["hist"])
        errs = {k: float(np.max(np.abs(resp[k] - R[k])) / max(np.max(np.abs(R[k])), 1e-300)) for k in R}
        row = {"run": name, "tolerance": tol, "cells_final": int(log["cells"][-1]),
               "cell_runs": int(log["cells_run"].sum()), "probes": int(log["cells_probed"].sum()),
               "cpu_s": r["cpu_s"], "cost_ratio": r["cpu_s"] / ref_cpu, "dem_wall_s": cost,
               "dem_wall_ratio": cost / ref_cost,
               "runs_ratio": log["cells_run"].sum() / ref["log"]["cells_run"].sum(),
               "err_dFx_top": errs["dFx_top"], "err_dFy_top": errs["dFy_top"], "err_eps_v": errs["eps_v"],
               "error": max(errs.values()), "wall_s": r["wall_s"]}
        rows.append(row)
        print(f"{name:>10s} tol {tol:7.3g}: cells {row['cells_final']:3d}, cell runs {row['cell_runs']:4d} "
              f"({row['runs_ratio']:.3f}), probes {row['probes']:4d}, cost {row['cost_ratio']:.3f} of gauss "
              f"(CPU; DEM wall {row['dem_wall_ratio']:.3f}), error {row['error']:.2e} (Fx {errs['dFx_top']:.1e}, "
              f"Fy {errs['dFy_top']:.1e}, eps_v {errs['eps_v']:.1e}); "
              f"wall {r['wall_s']:.0f} s, CPU {r['cpu_s']:.0f} s", flush=True)

    record("gauss", float("nan"), ref)
    for tol in a.tolerances:
        record(f"adaptive", tol, run(out, f"adaptive_{tol:g}", f'mapping = "adaptive"\ntolerance = {tol!r}', a))
    cols = {k: [r[k] for r in rows] for k in rows[0]}
    write_csv(out / "bench_adaptive.csv", cols, [
        "bench_adaptive: adaptive DEM cells against one cell per Gauss point (run 'gauss')",
        "error = max over (dFx_top, dFy_top, eps_v) of max_k |r - r_gauss| / max_k |r_gauss|; "
        "cost_ratio = CPU seconds of the run (incl. LIGGGHTS) / gauss's; runs_ratio = cell runs / gauss's; "
        "dem_wall_s = wall seconds of the cell runs summed over cells"])
    plot(rows, out / "bench_adaptive.png", f"adaptive cells, {4 * a.nx * a.nx} Gauss points, {a.steps} steps")
    print(f"wrote {out / 'bench_adaptive.csv'} and {out / 'bench_adaptive.png'}")


if __name__ == "__main__":
    main()
