"""Memory of the DEM engines against the grain count, and the cost of reloading a cell per run.

For each N: prepare a wall cell on the library engine, then 3 committed advances of 1e-3 on each
engine (interleaved). Prints the library worker's resident size at the end of a deck (the instance
holding the cell), after ``clear`` (what an idle worker keeps), its peak; the peak resident size of a
``liggghts`` process (process engine, from ``getrusage(RUSAGE_CHILDREN)``, N ascending so the maximum
is this N's); and the per-run cost that is not time stepping (``read_restart``, setup,
``write_restart``, Python), which is what reloading a cell from its committed restart costs: the library
engine holds no cell between runs, so that cost is its "eviction" cost, paid by every run.
Usage: python benchmarks/bench_dem_memory.py [N ...]   (default 300 1000 4000)
"""
from __future__ import annotations

import re
import resource
import sys
import tempfile
import time
from pathlib import Path

from multiscale.dem import DEMCell, DEMParams, engine


def loop_time(rundir: Path) -> float:
    return sum(float(m.group(1)) for m in re.finditer(r"Loop time of ([0-9.eE+-]+)", (rundir / "log.lammps").read_text()))


def main():
    ns = [int(a) for a in sys.argv[1:]] or [300, 1000, 4000]
    root = Path(tempfile.mkdtemp(prefix="bench_dem_memory_"))
    rows = []
    for n in ns:
        t0 = time.perf_counter()
        with engine.using("library"):
            cell = DEMCell.prepare(root / f"c{n}", DEMParams(n_particles=n), seed=1)
        print(f"prepare N={n}: {time.perf_counter() - t0:.1f} s", flush=True)
        w = max(engine.pool.idle, key=lambda x: x.runs)
        prep_rss = w.rss_kb / 1024
        chains = {}
        for eng in engine.ENGINES:
            with engine.using(eng):
                chains[eng] = {"cell": cell.clone(root / f"c{n}_{eng}"), "other": []}
        for _ in range(3):
            for eng, ch in chains.items():
                t0 = time.perf_counter()
                rec = ch["cell"].advance([0, 0, -1e-3])
                wall = time.perf_counter() - t0
                ch["other"].append(wall - loop_time(rec["rundir"]))
        w = max(engine.pool.idle, key=lambda x: x.runs)
        proc_peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        rows.append((n, prep_rss, w.rss_kb / 1024, w.rss_after_clear_kb / 1024, w.hwm_kb / 1024, proc_peak,
                     1e3 * min(chains["library"]["other"]), 1e3 * min(chains["process"]["other"])))
    print(f"{'N':>5s} {'lib RSS prepare':>15s} {'lib RSS advance':>15s} {'lib RSS cleared':>15s} "
          f"{'lib peak':>9s} {'process peak':>12s} {'reload lib [ms]':>15s} {'reload proc [ms]':>16s}")
    for r in rows:
        print(f"{r[0]:5d} {r[1]:15.1f} {r[2]:15.1f} {r[3]:15.1f} {r[4]:9.1f} {r[5]:12.1f} {r[6]:15.1f} {r[7]:16.1f}")
    print("(MB; RSS at the end of a deck, before clear; 'cleared' = what an idle worker keeps; reload = wall "
          "time of an advance not spent time stepping, fastest of 3)")
    print(engine.memory_summary())


if __name__ == "__main__":
    main()
