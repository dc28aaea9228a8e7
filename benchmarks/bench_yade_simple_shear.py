"""Simple-shear DNS at constant normal stress in YADE's periodic cell: the reference for the simple-shear
element test (issue 16).

Prepares a YADE cell (the LIGGGHTS cell's grains and contact law, ``YadeParams.from_dem``), or copies a
prepared one (``--cell``), and shears it: ``velGrad[x, y] = rate`` (the x displacement grows with y),
``sigma_yy`` held at ``--normal`` by the servo, the x and z lengths fixed, to ``--gamma``. Prints
tau/sigma_n and the volume change at a few shear strains, the peak and the CPU seconds; writes
``yade_simple_shear.csv`` (every record) and ``yade_simple_shear.png`` into ``--out``.

    python benchmarks/bench_yade_simple_shear.py --n 300 --seeds 1 --gamma 0.3 --out docs/figures
    python benchmarks/bench_yade_simple_shear.py --n 300 --seeds 1 --gamma 0.3 --shear-servo   # isotropic start

Conventions: SI, tension positive inside; gamma = F_xy (F = h h0^-1), tau = sigma_xy (symmetrised),
sigma_n = -sigma_yy (compression positive), eps_v = ln det F (dilation positive).
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from multiscale.clock import cpu_s
from multiscale.dem import DEMParams
from multiscale.output import long_columns, two_panel_plot, write_csv
from multiscale.yade import YadeCell, YadeParams

LEVELS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.3)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1])
    ap.add_argument("--gamma", type=float, default=0.3)
    ap.add_argument("--normal", type=float, default=1.0e5)
    ap.add_argument("--records", type=int, default=150)
    ap.add_argument("--shear-servo", action="store_true",
                    help="prepare with the shear stresses servo-controlled to 0 (YadeParams.prep_shear_servo)")
    ap.add_argument("--cell", type=Path, default=None, help="a prepared YADE cell folder to copy (one seed)")
    ap.add_argument("--out", type=Path, default=Path("bench_out"))
    ap.add_argument("--work", type=Path, default=None)
    a = ap.parse_args(argv)
    work = a.work or Path(tempfile.mkdtemp(prefix="yade_ss_"))
    curves = {}
    for seed in a.seeds:
        w0, c0 = time.perf_counter(), cpu_s()
        d = work / f"ss_{seed}"
        if a.cell is not None:
            shutil.copytree(a.cell, d)
            cell = YadeCell.load(d)
        else:
            cell = YadeCell.prepare(d, YadeParams.from_dem(DEMParams(n_particles=a.n, confining=a.normal),
                                                          prep_shear_servo=a.shear_servo), seed=seed)
        h = cell.simple_shear(a.gamma, normal_stress=a.normal, n_records=a.records)
        cpu = cpu_s() - c0   # includes the waited-for YADE children (multiscale.clock.cpu_s)
        g, r, v = np.asarray(h["gamma"]), np.asarray(h["stress_ratio"]), np.asarray(h["eps_v"])
        curves[seed] = h
        k = int(np.argmax(r))
        print(f"seed {seed}: initial tau/sigma_n = {r[0]:+.4f}, N = {cell.state['record']['n_particles']}, phi0 = {cell.state['record']['solid_fraction']:.4f}, "
              f"peak tau/sigma_n = {r[k]:.3f} at gamma = {g[k]:.3f}; "
              + ", ".join(f"gamma {lv:g}: {np.interp(lv, g, r):.3f} / {100 * np.interp(lv, g, v):+.2f} %"
                          for lv in LEVELS if lv <= g[-1] + 1e-12)
              + f"; sigma_n error max {np.max(np.abs(h['sigma_n'] / a.normal - 1)):.2%}, "
              f"I = {h['_meta']['inertial_number']:.2g}, {h['_meta']['steps']} steps, CPU {cpu:.1f} s, "
              f"wall {time.perf_counter() - w0:.0f} s", flush=True)
    a.out.mkdir(parents=True, exist_ok=True)
    names = ("gamma", "tau", "sigma_n", "stress_ratio", "eps_v", "eps_yy", "p", "q", "coordination",
             "solid_fraction", "ufr", "step")
    cols = long_columns((({"seed": seed}, h) for seed, h in curves.items()), names)
    write_csv(a.out / "yade_simple_shear.csv", cols, [
        "simple shear at constant normal stress, YADE periodic cell (benchmarks/bench_yade_simple_shear.py)",
        f"sigma_n = {a.normal!r} Pa held on yy; SI units; gamma = F_xy; tau = sigma_xy (tension positive "
        "convention, positive for positive gamma); sigma_n = -sigma_yy; eps_v = ln det F (dilation positive)"])
    two_panel_plot(a.out / "yade_simple_shear.png",
                   ((h["gamma"], h["stress_ratio"], 100 * np.asarray(h["eps_v"]), "-", f"seed {seed}")
                    for seed, h in curves.items()),
                   "shear strain gamma", ("tau / sigma_n", "volumetric strain [%] (dilation +)"),
                   f"YADE simple shear, {a.normal / 1e3:g} kPa")
    print(f"wrote {a.out / 'yade_simple_shear.csv'} and {a.out / 'yade_simple_shear.png'}")


if __name__ == "__main__":
    main()
