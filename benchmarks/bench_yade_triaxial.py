"""Cross-check of the DEM physics: the same drained triaxial DNS in LIGGGHTS and in YADE.

For each seed both engines start from the same seeded loose packing (``multiscale.dem.cell.make_packing``:
same grains, same positions), the same Hertz-Mindlin material (E, nu, restitution, friction, density),
the same time step (``dt_factor`` x Rayleigh time), the same compaction (isotropic servo to
``--confining`` with friction ``mu_prep``, then ``mu``) and the same strain rate (``inertial_target``):
LIGGGHTS' periodic cell (``DEMParams(boundary="periodic")``) and YADE's periodic cell
(:class:`multiscale.yade.YadeCell`). Then both are compressed along z at constant lateral stress to
``--strain``. Prints the preparation (solid fraction, coordination) and q/p, eps_v at 1, 2, 5, 10 %
for both, their differences and CPU seconds; writes ``yade_triaxial.csv`` (every record, long format)
and ``yade_triaxial.png`` (q/p and eps_v against axial strain) into ``--out``.

    python benchmarks/bench_yade_triaxial.py --n 300 --seeds 1 2 --out docs/figures

Conventions: SI, tension positive inside; printed and plotted: axial strain eps_a = -eps_zz
(compression positive), eps_v = tr(log strain) (dilation positive), q/p with p compression positive.
The contact stiffnesses and the damping ratios are the same in both (multiscale/yade/script.py).
Differences between the engines that remain: YADE's tangential force is incremental, LIGGGHTS' total
(tests/test_yade_contact.py); YADE's stress servo acts on the velocity gradient every 10 steps with gain 1,
LIGGGHTS' on the box length rate every step with gain 10 (docs/dem.md).
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from multiscale.clock import cpu_s
from multiscale.dem import DEMCell, DEMParams
from multiscale.output import long_columns, two_panel_plot, write_csv
from multiscale.yade import YadeCell, YadeParams

LEVELS = (0.01, 0.02, 0.05, 0.10)


def at(x, y, level):
    return float(np.interp(level, x, y)) if x[-1] >= level - 1e-12 else float("nan")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1])
    ap.add_argument("--strain", type=float, default=0.10)
    ap.add_argument("--confining", type=float, default=1.0e5)
    ap.add_argument("--records", type=int, default=100)
    ap.add_argument("--out", type=Path, default=Path("bench_out"))
    ap.add_argument("--work", type=Path, default=None)
    a = ap.parse_args(argv)
    work = a.work or Path(tempfile.mkdtemp(prefix="yade_triax_"))
    dem = DEMParams(n_particles=a.n, confining=a.confining, boundary="periodic")
    rows, curves = [], {}
    for seed in a.seeds:
        for engine in ("liggghts", "yade"):
            w0, c0 = time.perf_counter(), cpu_s()
            if engine == "liggghts":
                cell = DEMCell.prepare(work / f"lig_{seed}", dem, seed=seed)
                prep = cell.state["record"]
                h = cell.triaxial(a.strain, confining=a.confining, n_records=a.records)
                cpu = cpu_s() - c0
                eps_a, eta, ev = -np.asarray(h["eps_zz"]), np.asarray(h["mu"]), np.asarray(h["eps_v"])
            else:
                cell = YadeCell.prepare(work / f"yade_{seed}", YadeParams.from_dem(dem), seed=seed)
                prep = cell.state["record"]
                h = cell.triaxial(a.strain, confining=a.confining, n_records=a.records)
                cpu = cpu_s() - c0   # includes the waited-for YADE children (multiscale.clock.cpu_s)
                eps_a, eta, ev = np.asarray(h["eps_a"]), np.asarray(h["eta"]), np.asarray(h["eps_v"])
            wall = time.perf_counter() - w0
            curves[(engine, seed)] = (eps_a, eta, ev)
            row = {"engine": engine, "seed": seed, "solid_fraction": prep["solid_fraction"],
                   "coordination": prep["coordination"], "cpu_s": cpu, "wall_s": wall}
            for lv in LEVELS:
                row[f"eta@{lv:g}"] = at(eps_a, eta, lv)
                row[f"eps_v@{lv:g}"] = at(eps_a, ev, lv)
            rows.append(row)
            print(f"{engine:8s} seed {seed}: phi0 = {row['solid_fraction']:.4f}, Z0 = {row['coordination']:.2f}, "
                  + ", ".join(f"q/p@{lv:.0%} = {row[f'eta@{lv:g}']:.3f}" for lv in LEVELS) + ", "
                  + ", ".join(f"eps_v@{lv:.0%} = {100 * row[f'eps_v@{lv:g}']:+.2f} %" for lv in LEVELS)
                  + f", CPU {cpu:.1f} s, wall {wall:.0f} s", flush=True)
    print("\ndifference YADE - LIGGGHTS (same seed):")
    for seed in a.seeds:
        L = next(r for r in rows if r["engine"] == "liggghts" and r["seed"] == seed)
        Y = next(r for r in rows if r["engine"] == "yade" and r["seed"] == seed)
        print(f"  seed {seed}: d phi0 = {Y['solid_fraction'] - L['solid_fraction']:+.4f}, "
              + ", ".join(f"d q/p@{lv:.0%} = {Y[f'eta@{lv:g}'] - L[f'eta@{lv:g}']:+.3f}" for lv in LEVELS) + ", "
              + ", ".join(f"d eps_v@{lv:.0%} = {100 * (Y[f'eps_v@{lv:g}'] - L[f'eps_v@{lv:g}']):+.2f} %"
                          for lv in LEVELS)
              + f", CPU ratio YADE/LIGGGHTS {Y['cpu_s'] / L['cpu_s']:.2f}")
    a.out.mkdir(parents=True, exist_ok=True)
    cols = long_columns((({"engine": engine, "seed": seed}, {"eps_a": x, "q_over_p": e, "eps_v": v})
                         for (engine, seed), (x, e, v) in curves.items()), ("eps_a", "q_over_p", "eps_v"))
    write_csv(a.out / "yade_triaxial.csv", cols, [
        "drained triaxial DNS, LIGGGHTS vs YADE periodic cells from the same packing (benchmarks/bench_yade_triaxial.py)",
        f"N = {a.n}, confining = {a.confining!r} Pa; SI units; eps_a = -eps_zz (compression positive), "
        "eps_v = tr(log strain) (dilation positive), q/p with p compression positive"])
    two_panel_plot(a.out / "yade_triaxial.png",
                   ((100 * x, e, 100 * v, "-" if engine == "liggghts" else "--", f"{engine} seed {seed}")
                    for (engine, seed), (x, e, v) in curves.items()),
                   "axial strain [%]", ("q/p", "volumetric strain [%] (dilation +)"),
                   f"drained triaxial, N = {a.n}, {a.confining / 1e3:g} kPa")
    print(f"wrote {a.out / 'yade_triaxial.csv'} and {a.out / 'yade_triaxial.png'}")


if __name__ == "__main__":
    main()
