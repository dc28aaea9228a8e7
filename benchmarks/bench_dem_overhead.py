"""Driver overhead: DEMCell runs vs the same decks run by hand with ``liggghts -in``.

Prepares one cell, then times (a) a triaxial DNS segment and (b) a short probe through the Python
driver (deck rendering, STL writing, process start, restart I/O, parsing), and re-runs the very same
``in.lmp`` by hand in a copy of its run directory (same Open MPI settings). Prints the wall times
and the overhead fraction (driver - raw) / driver. Then, for sequences of committed increments, the
share of wall time not spent time-stepping (process start, deck, restart I/O, LIGGGHTS setup,
parsing), for both engines (``process``: one ``liggghts`` process per increment; ``library``, the
default: decks run in a long-lived worker, :mod:`multiscale.dem.engine`, whose cells stay resident
between runs; ``library/restart``: the same with ``resident=False``, every deck from the committed
restart); the last line is that share for 5 committed advances of 1e-3 on the default engine, after one
untimed advance per chain (the clone's first run, a reload, and the worker's first deck are one-time
costs; printed as "first advance"). Usage: python benchmarks/bench_dem_overhead.py [N] [workdir]

Coupled steps, separate vs fused: ``python benchmarks/bench_dem_overhead.py coupled [N ...] [--steps K]``
(default N = 300 500, K = 6) prepares one cell per N and runs K coupled steps of 0.2 % (the advance
all strain-controlled, then a mixed probe of the same increment with x, y holding the committed
stress, as multiscale.coupling does) four times from the same state, in lockstep: ``advance`` +
``probe`` (two LIGGGHTS processes) vs ``advance_and_probe`` (one process), each with the advance's
relaxation always run (the code before) or skipped when the motion already ends in equilibrium
(``DEMParams.advance_skip_relax``). Prints the wall time per coupled step, LIGGGHTS loop time and
DEM steps per coupled step. The main benchmark ends with this comparison at its N.

Fused coupled steps on the three engine paths: ``python benchmarks/bench_dem_overhead.py fused [N]
[--steps K] [--rounds R]`` (default N = 500, K = 8, R = 2) runs, from one prepared cell, chains of K
fused coupled steps of 0.2 % (``advance_and_probe``, as the coupling runs them) on the library engine
with resident cells (after each fused run its worker restores the committed state in memory while the
parent parses and commits, so the next step continues there), the same with ``resident=False`` (every
deck from the committed restart) and the process engine; each chain on a fresh clone after one untimed
step, the three in turn, R rounds in alternating order. Each step waits for its restore (``settle``), so
that its CPU is the step's: in this benchmark the restore is on the critical path (a coupled run does other
work meanwhile). Prints per coupled step the wall time, CPU time (this process and its children, the live
library workers included: ``multiscale.clock.cpu_s``), the LIGGGHTS loop time and the wall time outside it,
medians over the steps of all rounds, and their ratios to the process engine and to the restart path; and
the library workers' CPU in the deck outside its ``run`` commands (the critical path) and in the restore.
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

import numpy as np

from multiscale.dem import DEMCell, DEMParams, engine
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


#: one coupled step of 0.2 % axial compression (principal log strains, tension positive)
COUPLED_DEPS = (6e-4, 6e-4, -2e-3)
COUPLED_SC = (True, True, False)


def _loop_time(rundirs) -> float:
    return sum(float(m.group(1)) for d in rundirs for m in
               re.finditer(r"Loop time of ([0-9.eE+-]+)", (d / "log.lammps").read_text()))


VARIANTS = (("separate, full relaxation (before)", False, False), ("separate, skip relaxation", False, True),
            ("fused, full relaxation", True, False), ("fused, skip relaxation (after)", True, True))


def coupled_steps(cell: DEMCell, steps: int = 6) -> dict:
    """Wall time per coupled step (advance + probe) for the four VARIANTS (separate processes or
    fused, with or without ``advance_skip_relax``), each a chain of ``steps`` coupled steps from
    ``cell``'s state, run in lockstep so that machine noise hits all alike. Chains with the same
    relaxation setting carry the same committed states (the fused advance is bit-identical), so their
    probes are compared: max |beta_fused / beta_separate - 1|."""
    chains = []
    for k, (label, fused, skip) in enumerate(VARIANTS):
        c = cell.clone(cell.workdir.parent / f"{cell.workdir.name}_v{k}")
        c.update_params(advance_skip_relax=skip)
        chains.append({"label": label, "fused": fused, "cell": c, "t": [], "beta": []})
    for _ in range(steps):
        for ch in chains:
            c = ch["cell"]
            t0 = time.perf_counter()
            if ch["fused"]:
                _, r = c.advance_and_probe(COUPLED_DEPS, COUPLED_DEPS, COUPLED_SC)
            else:
                c.advance(COUPLED_DEPS)
                r = c.probe(COUPLED_DEPS, COUPLED_SC)
            ch["t"].append(time.perf_counter() - t0)
            ch["beta"].append(r["beta"])
    for ch in chains:
        runs = sorted((ch["cell"].workdir / "runs").iterdir())
        ch["loop"] = _loop_time(runs) / steps
        ch["dem_steps"] = sum(int(m.group(1)) for d in runs for m in
                              re.finditer(r"Loop time of [0-9.eE+-]+ on \d+ procs for (\d+) steps",
                                          (d / "log.lammps").read_text())) / steps
    for i in (0, 1):
        sep, fus = chains[i], chains[i + 2]
        fus["dbeta"] = float(np.max(np.abs(np.array(fus["beta"]) / np.array(sep["beta"]) - 1.0)))
    return {"n": cell.params.n_particles, "chains": chains}


def print_coupled(rows):
    import statistics as st
    print(f"coupled step = advance {COUPLED_DEPS} + mixed probe (x, y stress controlled), medians:")
    print(f"{'N':>5s}  {'variant':36s} {'wall/step [s]':>13s} {'vs before':>9s} {'stepping [s]':>12s} "
          f"{'DEM steps':>9s} {'max|dbeta|/beta':>15s}")
    for r in rows:
        t_before = st.median(r["chains"][0]["t"])
        for ch in r["chains"]:
            t = st.median(ch["t"])
            db = f"{ch['dbeta']:15.2e}" if "dbeta" in ch else " " * 15
            print(f"{r['n']:5d}  {ch['label']:36s} {t:13.3f} {t_before / t:8.2f}x {ch['loop']:12.3f} "
                  f"{ch['dem_steps']:9.0f} {db}")
    print("(stepping = LIGGGHTS loop time per coupled step; dbeta: fused vs separate probe from the same state)")


def main_coupled(argv):
    steps = 6
    if "--steps" in argv:
        k = argv.index("--steps")
        steps = int(argv[k + 1])
        argv = argv[:k] + argv[k + 2:]
    ns = [int(a) for a in argv] or [300, 500]
    root = Path(tempfile.mkdtemp(prefix="bench_dem_coupled_"))
    rows = []
    for n in ns:
        t0 = time.perf_counter()
        cell = DEMCell.prepare(root / f"cell{n}", DEMParams(n_particles=n), seed=1)
        print(f"prepare N={n}: {time.perf_counter() - t0:.2f} s", flush=True)
        rows.append(coupled_steps(cell, steps))
    print_coupled(rows)


FUSED_VARIANTS = (("library", True), ("library/restart", False), ("process", None))


def fused_chain(cell: DEMCell, name: str, eng: str, resident, steps: int) -> dict:
    """One chain of ``steps`` fused coupled steps on a fresh clone of ``cell`` after one untimed step:
    per step wall [s], CPU [s] (``clock.cpu_s``, the pending restore settled at the end) and loop [s]."""
    from multiscale.clock import cpu_s, self_cpu_s
    keys = ("worker_cpu_decks_s", "worker_cpu_run_s", "worker_cpu_restores_s")
    with engine.using(eng.split("/")[0], resident=resident):
        c = cell.clone(cell.workdir.parent / name)
        c.advance_and_probe(COUPLED_DEPS, COUPLED_DEPS, COUPLED_SC)
        if getattr(c.runner, "worker", None) is not None:
            c.runner.worker.settle()
        s0 = engine.pool.stats()
        out = {k: [] for k in ("wall", "cpu", "parent", "deck_outside", "restore", "in_run")}
        for _ in range(steps):
            t0, c0, p0, w0 = time.perf_counter(), cpu_s(), self_cpu_s(), engine.pool.stats()
            c.advance_and_probe(COUPLED_DEPS, COUPLED_DEPS, COUPLED_SC)
            if getattr(c.runner, "worker", None) is not None:
                c.runner.worker.settle()   # (its restore's CPU belongs to this step; waits for it: in the wall)
            w1 = engine.pool.stats()
            out["wall"].append(time.perf_counter() - t0)
            out["cpu"].append(cpu_s() - c0)
            out["parent"].append(self_cpu_s() - p0)
            d = {k: w1[k] - w0[k] for k in keys}
            out["deck_outside"].append(d["worker_cpu_decks_s"] - d["worker_cpu_run_s"])
            out["restore"].append(d["worker_cpu_restores_s"])
            out["in_run"].append(d["worker_cpu_run_s"])
        s1 = engine.pool.stats()
    runs = sorted((c.workdir / "runs").iterdir())[1:]
    out["loop"] = [_loop_time([d]) for d in runs]
    out["resident_runs"] = s1["resident_runs"] - s0["resident_runs"]
    out["restores"] = s1["resident_restores"] - s0["resident_restores"]
    return out


def main_fused(argv):
    import statistics as st
    opt = {"--steps": 8, "--rounds": 2}
    for k in list(opt):
        if k in argv:
            i = argv.index(k)
            opt[k] = int(argv[i + 1])
            argv = argv[:i] + argv[i + 2:]
    n = int(argv[0]) if argv else 500
    root = Path(tempfile.mkdtemp(prefix="bench_dem_fused_"))
    t0 = time.perf_counter()
    cell = DEMCell.prepare(root / "cell", DEMParams(n_particles=n), seed=1)
    print(f"prepare N={n}: {time.perf_counter() - t0:.2f} s; load {os.getloadavg()[0]:.1f}", flush=True)
    engine.pool.start(2)
    series = ("wall", "cpu", "loop", "parent", "deck_outside", "restore", "in_run")
    got = {eng: dict({k: [] for k in series}, resident_runs=0, restores=0) for eng, _ in FUSED_VARIANTS}
    for r in range(opt["--rounds"]):
        order = FUSED_VARIANTS if r % 2 == 0 else FUSED_VARIANTS[::-1]
        for eng, resident in order:
            ch = fused_chain(cell, f"r{r}_{eng.replace('/', '-')}", eng, resident, opt["--steps"])
            for k in series:
                got[eng][k] += ch[k]
            got[eng]["resident_runs"] += ch["resident_runs"]
            got[eng]["restores"] += ch["restores"]
        print(f"round {r + 1}/{opt['--rounds']} done; load {os.getloadavg()[0]:.1f}", flush=True)
    med = {eng: {k: st.median(g[k]) for k in series} for eng, g in got.items()}
    for eng, g in got.items():
        med[eng]["outside"] = st.median([w - lp for w, lp in zip(g["wall"], g["loop"])])
    print(f"fused coupled step {COUPLED_DEPS} + mixed probe, N = {n}, {opt['--steps']} steps x {opt['--rounds']} "
          f"rounds per path, medians per step:")
    print(f"{'path':16s} {'wall [s]':>9s} {'CPU [s]':>9s} {'loop [s]':>9s} {'outside loop [ms]':>17s} "
          f"{'process/path (wall, CPU)':>25s} {'restart/path (wall, CPU)':>25s} {'resident runs':>13s} {'restores':>8s}")
    P, R = med["process"], med["library/restart"]
    for eng, m in med.items():
        print(f"{eng:16s} {m['wall']:9.3f} {m['cpu']:9.3f} {m['loop']:9.3f} {1e3 * m['outside']:17.1f} "
              f"{P['wall'] / m['wall']:12.3f} {P['cpu'] / m['cpu']:12.3f} {R['wall'] / m['wall']:12.3f} "
              f"{R['cpu'] / m['cpu']:12.3f} {got[eng]['resident_runs']:13d} {got[eng]['restores']:8d}")
    print("library workers' CPU per step [ms] (medians; process engine: not measured): in the deck outside its `run` "
          "commands (on the critical path), in the restore (off it); the parent's own CPU")
    for eng in ("library", "library/restart"):
        m = med[eng]
        print(f"{eng:16s} in run {1e3 * m['in_run']:7.1f}   deck outside run {1e3 * m['deck_outside']:7.2f}   "
              f"restore {1e3 * m['restore']:7.2f}   together {1e3 * (m['deck_outside'] + m['restore']):7.2f}   "
              f"parent {1e3 * m['parent']:7.2f}   share of the step's CPU in run "
              f"{m['in_run'] / m['cpu']:.1%}")
    print(f"load at the end {os.getloadavg()[0]:.1f}")


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "coupled":
        return main_coupled(sys.argv[2:])
    if len(sys.argv) > 1 and sys.argv[1] == "fused":
        return main_fused(sys.argv[2:])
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
    # in a sequence of committed increments, from LIGGGHTS' own loop times; both engines, each on its
    # own clone of the same state, their advances interleaved so that machine noise hits both alike
    shares = {}
    # the library engine with resident cells (the default) and with every run from the restart
    variants = (("library", True), ("library/restart", False), ("process", None))
    # one idle worker per library chain, as a run's pool has after its first steps (else the two chains,
    # run in turn, would take each other's worker and the resident cell would be evicted every time)
    engine.pool.start(2)
    for inc in (1e-3, 5e-3):
        chains = {}
        for eng, resident in variants:
            with engine.using(eng.split("/")[0], resident=resident):
                chains[eng] = {"cell": cell.clone(cell.workdir.parent / f"{cell.workdir.name}_{eng.replace('/', '-')}_{inc:g}"),
                               "wall": 0.0, "resident": resident}
        # one untimed advance per chain first: the cell's first run after its clone (a reload from the
        # restart) and the worker's first deck (page faults of a new instance) are one-time costs of a
        # run, not of its committed advances; they are printed too ("first advance")
        for k in range(6):
            for eng, ch in chains.items():
                t0 = time.perf_counter()
                with engine.using(eng.split("/")[0], resident=ch["resident"]):
                    ch["cell"].advance([0, 0, -inc])
                dt = time.perf_counter() - t0
                if k:
                    ch["wall"] += dt
                else:
                    ch["first"] = dt
        for eng, ch in chains.items():
            runs = sorted((ch["cell"].workdir / "runs").iterdir())
            loop, loop0 = _loop_time(runs[1:]), _loop_time(runs[:1])
            wall = ch["wall"]
            shares[(eng, inc)] = (wall - loop) / wall
            print(f"5 advances of {inc:g}, engine {eng:8s}: wall {wall:.2f} s, time stepping {loop:.2f} s, "
                  f"everything else {(wall - loop) / wall:.1%} ({(wall - loop) / 5 * 1e3:.0f} ms per advance); "
                  f"first advance: {(ch['first'] - loop0) * 1e3:.0f} ms outside {loop0 * 1e3:.0f} ms of stepping")
    print(engine.memory_summary())
    print_coupled([coupled_steps(cell)])
    for eng, _ in variants:
        print(f"engine {eng}: non-stepping share of wall time: {100 * shares[(eng, 1e-3)]:.1f} %")
    print(f"non-stepping share of wall time: {100 * shares[(engine.DEFAULT_ENGINE, 1e-3)]:.1f} %")

if __name__ == "__main__":
    main()
