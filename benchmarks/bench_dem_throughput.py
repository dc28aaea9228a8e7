"""Throughput (particle-steps per second) of the cell decks at several sizes.

For each N: prepare a cell (consolidation, reported separately) and run a 2 % triaxial segment;
particle-steps/s come from LIGGGHTS' own 'Loop time' lines of the triaxial log (dense, sheared
packing). Usage: python benchmarks/bench_dem_throughput.py [N ...]   (default 500 2000 8000)
"""
from __future__ import annotations

import re
import sys
import tempfile
import time
from pathlib import Path

from multiscale.dem import DEMCell, DEMParams


def loop_rate(log: Path) -> tuple[float, int, float]:
    t = steps = 0
    n = 0
    for m in re.finditer(r"Loop time of ([0-9.eE+-]+) on \d+ procs for (\d+) steps with (\d+) atoms",
                         log.read_text()):
        t += float(m.group(1))
        steps += int(m.group(2))
        n = int(m.group(3))
    return n * steps / t, steps, t


def main():
    sizes = [int(a) for a in sys.argv[1:]] or [500, 2000, 8000]
    root = Path(tempfile.mkdtemp(prefix="bench_tp_"))
    print(f"{'N':>6s} {'prepare [s]':>11s} {'prep steps':>10s} {'prep p-steps/s':>14s} "
          f"{'shear p-steps/s':>15s} {'shear steps':>11s}")
    for n in sizes:
        t0 = time.perf_counter()
        cell = DEMCell.prepare(root / f"n{n}", DEMParams(n_particles=n, max_chunks=400), seed=1)
        tp = time.perf_counter() - t0
        r_prep, s_prep, _ = loop_rate(next((cell.workdir / "runs").glob("*_prepare")) / "log.lammps")
        h = cell.triaxial(0.02, n_records=10)
        r_tri, s_tri, _ = loop_rate(Path(h["_meta"]["rundir"]) / "log.lammps")
        print(f"{n:6d} {tp:11.1f} {s_prep:10d} {r_prep:14.3g} {r_tri:15.3g} {s_tri:11d}", flush=True)


if __name__ == "__main__":
    main()
