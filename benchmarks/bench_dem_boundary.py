"""Wall vs periodic DEM cell: drained triaxial DNS to 10 % axial strain at the same N and 100 kPa.

For each boundary (``DEMParams.boundary`` "walls" / "periodic"), size and seed: prepare the cell
(isotropic consolidation to ``--confining``), run ``DEMCell.triaxial`` to ``--strain`` axial strain,
and record q/p, the stress ratio -I2/I1 and eps_v against the axial strain, plus wall and CPU time
(CPU = this process + its LIGGGHTS children, ``resource.getrusage``; wall times are inflated when the
machine is shared, CPU times much less). Prints one row per run and the seed mean +- standard deviation
of q/p and eps_v at 2, 5 and 10 % per (boundary, N); writes ``boundary.csv`` (every record of every run,
long format) and ``boundary.png`` (q/p and eps_v vs axial strain, largest N) into ``--out``.

    python benchmarks/bench_dem_boundary.py                       # N = 500, 1 seed (~35 s CPU)
    python benchmarks/bench_dem_boundary.py --sizes 250 500 --seeds 3   # docs/dem.md table (~3 min CPU)

Conventions: tension positive inside; printed/plotted axial strain eps_a = -eps_zz (compression
positive) and eps_v = tr(eps) (dilation positive), q/p with p compression positive.
"""
from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from multiscale.dem import DEMCell, DEMParams
from multiscale.output import pyplot, write_csv

LEVELS = (0.02, 0.05, 0.10)


from multiscale.clock import cpu_s as cpu_seconds  # noqa: E402  (this process + its LIGGGHTS children and workers)


def timed(fn, *args, **kw):
    w, c = time.perf_counter(), cpu_seconds()
    out = fn(*args, **kw)
    return out, time.perf_counter() - w, cpu_seconds() - c


def at(h, level):
    i = int(np.argmin(np.abs(-h["eps_zz"] - level)))
    return float(h["mu"][i]), float(h["eps_v"][i])


def run_one(root: Path, boundary: str, n: int, seed: int, strain: float, confining: float, records: int):
    params = DEMParams(n_particles=n, confining=confining, boundary=boundary, max_chunks=400)
    cell, w_prep, c_prep = timed(DEMCell.prepare, root / f"{boundary}_n{n}_s{seed}", params, seed=seed)
    st = cell.state["record"]
    h, w_tri, c_tri = timed(cell.triaxial, strain, confining=confining, n_records=records)
    steps = int(h["_meta"]["steps"])
    row = {"boundary": boundary, "n": n, "seed": seed, "solid_fraction": st["solid_fraction"],
           "L_over_d": float(np.mean(cell.lengths)) / params.d_mean, "prep_steps": st["steps"],
           "prep_wall": w_prep, "prep_cpu": c_prep, "tri_steps": steps, "tri_wall": w_tri, "tri_cpu": c_tri,
           "pps": n * steps / c_tri, "servo_max": float(max(h["servo_error_x"][1:].max(), h["servo_error_y"][1:].max())),
           "I_max": float(np.max(h["inertial_number"]))}
    for lv in LEVELS:
        row[f"eta{int(lv * 100)}"], row[f"ev{int(lv * 100)}"] = at(h, lv)
    return row, h


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", nargs="*", type=int, default=[500])
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--strain", type=float, default=0.10)
    ap.add_argument("--confining", type=float, default=1e5)
    ap.add_argument("--records", type=int, default=200)
    ap.add_argument("--boundaries", nargs="*", default=["walls", "periodic"])
    ap.add_argument("--out", type=Path, default=Path("results/dem_boundary"))
    a = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench_boundary_"))
    print(f"cells in {root}; strain {a.strain}, confining {a.confining:g} Pa")
    hdr = (f"{'boundary':>9s} {'N':>5s} {'seed':>4s} {'phi':>6s} {'L/d':>5s} {'prep s':>7s} {'prep cpu':>8s} "
           f"{'tri steps':>9s} {'tri s':>6s} {'tri cpu':>7s} {'p-steps/s':>9s} {'servo%':>6s} "
           + " ".join(f"{'q/p@' + str(int(l * 100)) + '%':>8s}" for l in LEVELS)
           + " " + " ".join(f"{'ev@' + str(int(l * 100)) + '%':>8s}" for l in LEVELS))
    print(hdr, flush=True)
    rows, curves = [], []
    for n in a.sizes:
        for b in a.boundaries:
            for s in range(a.seeds):
                r, h = run_one(root, b, n, s, a.strain, a.confining, a.records)
                rows.append(r)
                curves.append((b, n, s, h))
                print(f"{b:>9s} {n:5d} {s:4d} {r['solid_fraction']:6.3f} {r['L_over_d']:5.2f} {r['prep_wall']:7.1f} "
                      f"{r['prep_cpu']:8.1f} {r['tri_steps']:9d} {r['tri_wall']:6.1f} {r['tri_cpu']:7.1f} "
                      f"{r['pps']:9.3g} {100 * r['servo_max']:6.2f} "
                      + " ".join(f"{r[f'eta{int(l * 100)}']:8.3f}" for l in LEVELS) + " "
                      + " ".join(f"{r[f'ev{int(l * 100)}']:8.4f}" for l in LEVELS), flush=True)
    print("\nmean +- sd over seeds")
    for n in a.sizes:
        for b in a.boundaries:
            sel = [r for r in rows if r["n"] == n and r["boundary"] == b]
            def ms(k):
                v = np.array([r[k] for r in sel])
                return f"{v.mean():.3f}+-{(v.std(ddof=1) if len(v) > 1 else 0.0):.3f}"
            def msv(k):
                v = np.array([r[k] for r in sel])
                return f"{100 * v.mean():.2f}+-{100 * (v.std(ddof=1) if len(v) > 1 else 0.0):.2f}%"
            cpu = np.mean([r["prep_cpu"] + r["tri_cpu"] for r in sel])
            print(f"{b:>9s} N={n:5d}: " + " ".join(f"q/p@{int(l * 100)}% {ms(f'eta{int(l * 100)}')}" for l in LEVELS)
                  + " | " + " ".join(f"ev@{int(l * 100)}% {msv(f'ev{int(l * 100)}')}" for l in LEVELS)
                  + f" | phi {ms('solid_fraction')} | cpu/run {cpu:.1f} s")
    # CSV (long format) and the figure
    cols = {k: [] for k in ("boundary", "n", "seed", "eps_a", "q_over_p", "stress_ratio", "eps_v", "p", "q",
                            "servo_error_x", "servo_error_y")}
    for b, n, s, h in curves:
        m = len(h["eps_zz"])
        cols["boundary"] += [b] * m
        cols["n"] += [n] * m
        cols["seed"] += [s] * m
        cols["eps_a"] += list(-h["eps_zz"])
        cols["q_over_p"] += list(h["mu"])
        for k in ("stress_ratio", "eps_v", "p", "q", "servo_error_x", "servo_error_y"):
            cols[k] += list(h[k])
    a.out.mkdir(parents=True, exist_ok=True)
    write_csv(a.out / "boundary.csv", cols, [
        "DEM drained triaxial DNS, wall vs periodic cell (benchmarks/bench_dem_boundary.py)",
        f"confining = {a.confining!r} Pa; eps_a = -eps_zz (compression +), eps_v = tr eps (dilation +); "
        "q_over_p = q/p, stress_ratio = -I2/I1; servo_error = |sigma_lateral/confining - 1|"])
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    nmax = max(a.sizes)
    colors = {"walls": "tab:blue", "periodic": "tab:red"}
    for b, n, s, h in curves:
        if n != nmax:
            continue
        lab = f"{b} (N={n})" if s == 0 else None
        ax[0].plot(-h["eps_zz"] * 100, h["mu"], color=colors.get(b, "k"), alpha=0.8 if s == 0 else 0.4, label=lab)
        ax[1].plot(-h["eps_zz"] * 100, h["eps_v"] * 100, color=colors.get(b, "k"), alpha=0.8 if s == 0 else 0.4,
                   label=lab)
    ax[0].set_xlabel("axial strain [%]")
    ax[0].set_ylabel("stress ratio q/p")
    ax[1].set_xlabel("axial strain [%]")
    ax[1].set_ylabel("volumetric strain eps_v [%] (dilation +)")
    for x in ax:
        x.grid(alpha=0.3)
        x.legend()
    fig.suptitle(f"drained triaxial DNS, {a.confining / 1e3:g} kPa, {a.seeds} seed(s) per boundary")
    fig.tight_layout()
    fig.savefig(a.out / "boundary.png", dpi=120)
    print(f"\nwrote {a.out / 'boundary.csv'} and {a.out / 'boundary.png'}")


if __name__ == "__main__":
    main()
