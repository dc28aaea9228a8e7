"""Cell-size study (Andrade & Tu 2009, Remark 7): spread of the triaxial response over seeds.

For each N and seed: prepare, run a drained triaxial DNS to 10 % axial strain, and read the stress
ratio eta = q/p and the dilatancy beta (d eps_v/d eps_s over a +-0.5 % window) at 2, 5 and 10 %.
Prints mean and standard deviation over seeds. Full study (long: about an hour on 2 cores):
    python benchmarks/bench_dem_cellsize.py 250 500 1000 2000 4000 --seeds 3
Reduced: python benchmarks/bench_dem_cellsize.py 250 500 --seeds 3
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from multiscale.dem import DEMCell, DEMParams

LEVELS = (0.02, 0.05, 0.10)


def at(h, level, win=0.005):
    ea = -h["eps_zz"]
    i = int(np.argmin(np.abs(ea - level)))
    lo, hi = np.argmin(np.abs(ea - level + win)), np.argmin(np.abs(ea - level - win))
    dv = h["eps_v"][hi] - h["eps_v"][lo]
    ds = h["eps_s"][hi] - h["eps_s"][lo]
    return h["mu"][i], dv / ds if ds > 0 else np.nan


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("sizes", nargs="*", type=int, default=[250, 500, 1000, 2000, 4000])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--strain", type=float, default=0.10)
    a = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench_size_"))
    print(f"{'N':>5s} " + " ".join(f"{'eta@' + str(int(l * 100)) + '%':>16s} {'beta@' + str(int(l * 100)) + '%':>16s}"
                                  for l in LEVELS) + "   time [s]")
    for n in a.sizes:
        t0 = time.perf_counter()
        res = []
        for s in range(a.seeds):
            cell = DEMCell.prepare(root / f"n{n}_s{s}", DEMParams(n_particles=n, max_chunks=400), seed=s)
            h = cell.triaxial(a.strain + 0.006, n_records=int(200 * a.strain / 0.1))
            res.append([v for l in LEVELS for v in at(h, l)])
        r = np.array(res)
        m, sd = np.nanmean(r, 0), np.nanstd(r, 0, ddof=1) if len(r) > 1 else np.zeros(r.shape[1])
        print(f"{n:5d} " + " ".join(f"{m[k]:8.3f}+-{sd[k]:6.3f}" for k in range(r.shape[1]))
              + f"   {time.perf_counter() - t0:.0f}", flush=True)


if __name__ == "__main__":
    main()
