"""Driver overhead: DEMCell runs vs the same decks run by hand with ``liggghts -in``.

Prepares one cell, then times (a) a triaxial DNS segment and (b) a short probe through the Python
driver (deck rendering, STL writing, process start, restart I/O, parsing), and re-runs the very same
``in.lmp`` by hand in a copy of its run directory (same Open MPI settings). Prints the wall times
and the overhead fraction (driver - raw) / driver. Then, for sequences of committed increments, the
share of wall time not spent time-stepping (process start, deck, restart I/O, LIGGGHTS setup,
parsing): the price of one process per increment. Usage: python benchmarks/bench_dem_overhead.py [N] [workdir]
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from multiscale.dem import DEMCell, DEMParams
from multiscale.dem.runner import MPI_ENV


def raw(rundir: Path, same_env: bool = True) -> float:
    tmp = Path(tempfile.mkdtemp(prefix="raw_"))
    for f in rundir.iterdir():
        if f.suffix in (".lmp", ".stl"):
            shutil.copy2(f, tmp / f.name)
    t0 = time.perf_counter()
    env = dict(os.environ, **MPI_ENV) if same_env else dict(os.environ)
    with open(tmp / "screen.txt", "w") as out:
        subprocess.run(["liggghts", "-in", "in.lmp", "-log", "log.lammps", "-echo", "none"], cwd=tmp,
                       stdout=out, stderr=subprocess.STDOUT, check=True, env=env)
    dt = time.perf_counter() - t0
    shutil.rmtree(tmp)
    return dt


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 500
    wd = Path(sys.argv[2]) if len(sys.argv) > 2 else Path(tempfile.mkdtemp(prefix="bench_dem_")) / "cell"
    t0 = time.perf_counter()
    cell = DEMCell.prepare(wd, DEMParams(n_particles=n), seed=1)
    print(f"prepare N={n}: {time.perf_counter() - t0:.2f} s")
    rows = []
    repeat = 3   # alternate driver and raw runs, keep the fastest of each (timer noise on 2 cores)
    for label, fn in (("triaxial 5%", lambda: cell.triaxial(0.05, n_records=50)),
                      ("probe 1e-3 mixed", lambda: cell.probe([0, 0, -1e-3], stress_controlled=(True, True, False))),
                      ("probe 1e-3 strain", lambda: cell.probe([0, 0, -1e-3]))):
        t_drv, t_raw = [], []
        for _ in range(repeat):
            runs_before = set((cell.workdir / "runs").iterdir())
            t0 = time.perf_counter()
            fn()
            t_drv.append(time.perf_counter() - t0)
            rundir = sorted(set((cell.workdir / "runs").iterdir()) - runs_before)[-1]
            t_raw.append(raw(rundir))
        a, b = min(t_drv), min(t_raw)
        rows.append((label, a, b, (a - b) / a))
    print(f"{'run':20s} {'driver [s]':>10s} {'raw [s]':>10s} {'overhead':>9s}")
    for label, a, b, o in rows:
        print(f"{label:20s} {a:10.3f} {b:10.3f} {o:9.1%}")
    # everything that is not time stepping (process start, deck, restart read/write, setup, parsing)
    # in a sequence of committed increments, from LIGGGHTS' own loop times
    for inc in (1e-3, 5e-3):
        runs_before = set((cell.workdir / "runs").iterdir())
        t0 = time.perf_counter()
        for _ in range(5):
            cell.advance([0, 0, -inc])
        wall = time.perf_counter() - t0
        loop = 0.0
        for d in sorted(set((cell.workdir / "runs").iterdir()) - runs_before):
            loop += sum(float(m.group(1)) for m in re.finditer(r"Loop time of ([0-9.eE+-]+)",
                                                               (d / "log.lammps").read_text()))
        print(f"5 advances of {inc:g}: wall {wall:.2f} s, time stepping {loop:.2f} s, "
              f"everything else {(wall - loop) / wall:.1%}")


if __name__ == "__main__":
    main()
