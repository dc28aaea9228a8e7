"""Memory of the DEM engines against the grain count, and the cost of reloading a cell per run.

For each N: prepare a wall cell on the library engine, then 3 committed advances of 1e-3 on each
engine (interleaved). Prints the library worker's resident size at the end of a deck (the instance
holding the cell), after ``clear`` (what an idle worker keeps), its peak; the peak resident size of a
``liggghts`` process (process engine, from ``getrusage(RUSAGE_CHILDREN)``, N ascending so the maximum
is this N's); and the per-run cost that is not time stepping (``read_restart``, setup,
``write_restart``, Python), which is what reloading a cell from its committed restart costs: the library
engine holds no cell between runs, so that cost is its "eviction" cost, paid by every run.
Usage: python benchmarks/bench_dem_memory.py [N ...]   (default 300 1000 4000)
       python benchmarks/bench_dem_memory.py --cells K [--grains N] [--workers W]
The second form holds K cells of N grains (default 512 of 400): clones of one prepared cell, each taken
through one coupled step (a committed advance and a mixed probe) on W threads (default 2) of the default
engine; it prints the run's peak memory (engine.memory_summary) against the budget, the cells' disk
footprint, and the per-run cost that is not time stepping.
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


def many_cells(k: int, n: int, workers: int):
    from concurrent.futures import ThreadPoolExecutor
    root = Path(tempfile.mkdtemp(prefix="bench_dem_cells_"))
    t0 = time.perf_counter()
    base = DEMCell.prepare(root / "base", DEMParams(n_particles=n), seed=1)
    print(f"prepare N={n}: {time.perf_counter() - t0:.1f} s; engine {engine.settings.engine}", flush=True)
    t0 = time.perf_counter()
    cells = [base.clone(root / f"c{i:04d}") for i in range(k)]
    print(f"{k} clones: {time.perf_counter() - t0:.1f} s", flush=True)
    other = []

    def step(c):
        ta = time.perf_counter()
        rec, probe = c.advance_and_probe([2e-4, 2e-4, -1e-3], [2e-4, 2e-4, -1e-3], (True, True, False))
        other.append(time.perf_counter() - ta - loop_time(rec["rundir"]))
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=workers) as ex:
        for i, _ in enumerate(ex.map(step, cells)):
            if (i + 1) % 64 == 0:
                print(f"  {i + 1}/{k} cells stepped, {time.perf_counter() - t0:.0f} s", flush=True)
    wall = time.perf_counter() - t0
    disk = sum(f.stat().st_size for f in root.rglob("*") if f.is_file()) / 2 ** 20
    m = engine.memory_summary()
    peak = m["python_peak_rss_mb"] + m.get("workers_peak_total_rss_mb", 0.0) + m["children_peak_rss_mb"]
    print(f"{k} cells of {n} grains, one coupled step each on {workers} threads: {wall:.1f} s "
          f"({wall / k * 1e3:.0f} ms per cell), non-stepping {1e3 * sorted(other)[len(other) // 2]:.0f} ms per run "
          f"(median: the reload of a cell from its committed restart, setup, write_restart, Python)")
    print(f"peak memory {peak:.0f} MB (Python {m['python_peak_rss_mb']:.0f}, workers "
          f"{m.get('workers_peak_total_rss_mb', 0.0):.0f} in {m.get('workers_peak', 0)} workers, largest child "
          f"{m['children_peak_rss_mb']:.0f}) against the budget {m['memory_budget_mb']:.0f} MB; "
          f"cells on disk {disk:.0f} MB")
    print(m)


def main():
    if "--cells" in sys.argv:
        a = sys.argv
        opt = {k: int(a[a.index(k) + 1]) for k in ("--cells", "--grains", "--workers") if k in a}
        return many_cells(opt["--cells"], opt.get("--grains", 400), opt.get("--workers", 2))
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
