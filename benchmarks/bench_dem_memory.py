"""Memory of the DEM engines against the grain count, and the cost of reloading a cell per run.

For each N: prepare a wall cell on the library engine, then 1 + 3 committed advances of 1e-3 on each
path (interleaved): the library engine with resident cells (the default: the worker keeps the cell
between runs), the library engine with ``resident=False`` (every run reloads the committed restart) and
the process engine. Prints the resident size of the worker holding the resident cell at the end of a
deck, of an idle worker after ``clear``, the workers' peak; the peak resident size of a ``liggghts``
process (process engine, from ``getrusage(RUSAGE_CHILDREN)``, N ascending so the maximum is this N's);
and per path the wall time of an advance not spent time stepping (fastest of the 3 timed ones). The
difference reload - resident is what an **eviction** costs (a cell beyond the memory budget or the
pool's workers reloads from its committed restart: ``read_restart``, meshes, set-up).
Usage: python benchmarks/bench_dem_memory.py [N ...]   (default 300 1000 4000)
       python benchmarks/bench_dem_memory.py --cells K [--grains N] [--workers W] [--sweeps S]
The second form holds K cells of N grains (default 512 of 400): clones of one prepared cell, each taken
through S coupled steps (default 2; fused advance + mixed probe, as the coupling runs them), the cells
in turn per sweep on W threads (default 2) of the default engine; it prints the run's peak memory
(engine.memory_summary) against the budget, the cells' disk footprint, the pool's resident counters
(with K cells and at most ``resident_workers`` workers every cell is evicted between its steps) and,
per sweep, the median per-run cost that is not time stepping.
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


def many_cells(k: int, n: int, workers: int, sweeps: int = 2):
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
    per_sweep = []
    for sw in range(sweeps):
        other = []
        with ThreadPoolExecutor(max_workers=workers) as ex:
            for i, _ in enumerate(ex.map(step, cells)):
                if (i + 1) % 128 == 0:
                    print(f"  sweep {sw + 1}: {i + 1}/{k} cells stepped, {time.perf_counter() - t0:.0f} s", flush=True)
        per_sweep.append(1e3 * sorted(other)[len(other) // 2])
    wall = time.perf_counter() - t0
    disk = sum(f.stat().st_size for f in root.rglob("*") if f.is_file()) / 2 ** 20
    m = engine.memory_summary()
    peak = m["python_peak_rss_mb"] + m.get("workers_peak_total_rss_mb", 0.0) + m["children_peak_rss_mb"]
    print(f"{k} cells of {n} grains, {sweeps} coupled steps each on {workers} threads: {wall:.1f} s "
          f"({wall / k / sweeps * 1e3:.0f} ms per cell step), non-stepping per run (median, per sweep) "
          f"{', '.join(f'{x:.0f}' for x in per_sweep)} ms (the reload of a cell from its committed restart, "
          f"setup, write_restart, Python); load {__import__('os').getloadavg()[0]:.1f}")
    print(f"peak memory {peak:.0f} MB (Python {m['python_peak_rss_mb']:.0f}, workers "
          f"{m.get('workers_peak_total_rss_mb', 0.0):.0f} in {m.get('workers_peak', 0)} workers, largest child "
          f"{m['children_peak_rss_mb']:.0f}) against the budget {m['memory_budget_mb']:.0f} MB; "
          f"cells on disk {disk:.0f} MB")
    print(m)


def main():
    if "--cells" in sys.argv:
        a = sys.argv
        opt = {k: int(a[a.index(k) + 1]) for k in ("--cells", "--grains", "--workers", "--sweeps") if k in a}
        return many_cells(opt["--cells"], opt.get("--grains", 400), opt.get("--workers", 2), opt.get("--sweeps", 2))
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
        engine.pool.start(2)
        paths = (("resident", "library", True), ("reload", "library", False), ("process", "process", None))
        chains = {}
        for name, eng, resident in paths:
            with engine.using(eng, resident=resident):
                chains[name] = {"cell": cell.clone(root / f"c{n}_{name}"), "other": [], "eng": eng, "resident": resident}
        for k in range(4):          # the first advance of each (a clone's first run reloads) untimed
            for name, ch in chains.items():
                with engine.using(ch["eng"], resident=ch["resident"]):
                    t0 = time.perf_counter()
                    rec = ch["cell"].advance([0, 0, -1e-3])
                    wall = time.perf_counter() - t0
                if k:
                    ch["other"].append(wall - loop_time(rec["rundir"]))
        held = chains["resident"]["cell"].runner.worker
        idle = [x for x in engine.pool.idle if x is not held and x.runs]
        proc_peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        o = {name: 1e3 * min(ch["other"]) for name, ch in chains.items()}
        rows.append((n, prep_rss, held.rss_kb / 1024 if held is not None else float("nan"),
                     idle[0].rss_after_clear_kb / 1024 if idle else float("nan"),
                     max(x.hwm_kb for x in engine.pool.idle) / 1024, proc_peak,
                     o["resident"], o["reload"], o["reload"] - o["resident"], o["process"]))
    print(f"{'N':>5s} {'RSS prepare':>11s} {'RSS holding':>11s} {'RSS cleared':>11s} {'lib peak':>9s} "
          f"{'process peak':>12s} {'resident [ms]':>13s} {'reload [ms]':>11s} {'eviction [ms]':>13s} {'process [ms]':>12s}")
    for r in rows:
        print(f"{r[0]:5d} {r[1]:11.1f} {r[2]:11.1f} {r[3]:11.1f} {r[4]:9.1f} {r[5]:12.1f} {r[6]:13.1f} {r[7]:11.1f} "
              f"{r[8]:13.1f} {r[9]:12.1f}")
    print("(MB; RSS at the end of a deck of the worker holding the resident cell, 'cleared' = an idle worker after "
          "clear; ms = wall time of an advance of 1e-3 not spent time stepping, fastest of 3; eviction = reload - "
          f"resident); load {__import__('os').getloadavg()[0]:.1f}")
    print(engine.memory_summary())


if __name__ == "__main__":
    main()
