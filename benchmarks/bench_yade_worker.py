"""The YADE worker (``engine = "library"``, multiscale.yade.engine) against one ``yade`` process per run
(``engine = "process"``): CPU and wall time per cell operation, measured side by side in one run.

    .venv/bin/python benchmarks/bench_yade_worker.py [--n 400] [--reps 3] [--out DIR]
    .venv/bin/python benchmarks/bench_yade_worker.py band [--steps 3] [--out DIR]

``cell`` (the default): one cell of ``n`` grains is prepared on each engine (the same seed: the same
packing and, bit for bit, the same states); then, ``reps`` times, the engines in alternating order,
each from a fresh clone of its prepared cell: an advance of 1e-3 (all nine components), a mixed probe
(xx, yy held), a coupled step (``advance_and_probe``: two YADE runs, one commit) and a 0.5 %
triaxial DNS. CPU is this process's and its children's, the live workers included
(:func:`multiscale.clock.cpu_s`; the machine's other jobs do not count), wall is wall (it does).
Printed per operation: medians of both engines and their ratio process / library; the start of one
worker (once per worker and run: not in the operations) is printed apart.

``band``: the prescribed DEM shear band (demos/shear_band_dem.toml) with YADE cells (docs/yade.md: its
``[dem.grains]`` and ``[tables]`` removed, no XDMF, steps of 2e-3) for ``steps`` load steps, on both
engines one after the other. Printed: the DEM CPU per load step (history ``dem_cpu_s``), the runs' totals
(summary.json: the base cell's preparation and consolidation included), the ratios, and whether the two
histories are equal in every column but the times. SI units; times in s.
"""
from __future__ import annotations

import argparse
import csv
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from multiscale.clock import cpu_s
from multiscale.dem import engine
from multiscale.yade import YadeCell, YadeParams
from multiscale.yade import engine as yengine

ROOT = Path(__file__).resolve().parents[1]
ENGINES = ("process", "library")
H = np.array([[-1.0e-3, 4.0e-4, -2.0e-4], [1.0e-4, 5.0e-4, 3.0e-4], [-3.0e-4, 2.0e-4, 2.0e-4]])


def timed(fn):
    t, c = time.perf_counter(), cpu_s()
    fn()
    return time.perf_counter() - t, cpu_s() - c


#: the timed operations, each on a fresh clone of the prepared cell
OPERATIONS = {"advance": lambda c: c.advance(H),
              "probe": lambda c: c.probe(H, (True, True, False)),
              "advance_and_probe": lambda c: c.advance_and_probe(H, H, (True, True, False)),
              "triaxial 0.5 %": lambda c: c.triaxial(0.005, n_records=20)}


def bench_cell(n: int, reps: int, out: Path) -> None:
    yengine.pool.shutdown()
    w_start, c_start = timed(lambda: yengine.pool.start(1))
    cells, times = {}, {}
    for name in ENGINES:
        with engine.using(name):
            box = {}
            wall, cpu = timed(lambda: box.setdefault("c", YadeCell.prepare(out / name / "base",
                                                                         YadeParams(n_particles=n), seed=1)))
            cells[name] = box["c"]
            times[("prepare", name)] = [(wall, cpu)]
            print(f"[{name}] prepare: {wall:.2f} s wall, {cpu:.2f} s CPU", flush=True)
    for r in range(reps):
        for name in (ENGINES if r % 2 == 0 else ENGINES[::-1]):
            with engine.using(name):
                for k, (op, fn) in enumerate(OPERATIONS.items()):
                    cell = cells[name].clone(out / name / f"rep{r}_{k}")
                    times.setdefault((op, name), []).append(timed(lambda: fn(cell)))
        print(f"round {r + 1}/{reps} done", flush=True)
    print(f"\n{n}-grain YADE cell, medians of {reps} (prepare: 1); CPU = this process + children + live workers")
    print(f"one YADE worker's start: {w_start:.2f} s wall, {c_start:.2f} s CPU (once per worker)")
    print(f"{'operation':<20} {'process wall':>12} {'library wall':>12} {'ratio':>6} "
          f"{'process CPU':>12} {'library CPU':>12} {'ratio':>6}")
    for op in ["prepare"] + list(OPERATIONS):
        pw, pc = np.median(np.array(times[(op, "process")]), axis=0)
        lw, lc = np.median(np.array(times[(op, "library")]), axis=0)
        print(f"{op:<20} {pw:12.2f} {lw:12.2f} {pw / lw:6.2f} {pc:12.2f} {lc:12.2f} {pc / lc:6.2f}")
    print(yengine.pool.stats())


def band_toml(name: str, steps: int, out: Path) -> Path:
    text = (ROOT / "demos" / "shear_band_dem.toml").read_text()
    for head in ("dem.grains", "tables"):      # the table's header line and its lines up to the next table
        text = re.sub(rf"^\[{re.escape(head)}\][^\n]*\n(?:(?!\[).*\n)*", "", text, count=1, flags=re.M)
    text = text.replace("[dem]\n", f"[dem]\nengine = \"{name}\"\ncell_engine = \"yade\"\n", 1)
    text = text.replace("axial_strain = 0.07", f"axial_strain = {2e-3 * steps!r}")
    text = text.replace("steps = 70", f"steps = {steps}") + "\n[output]\nxdmf = false\n"
    f = out / f"band_{name}.toml"
    f.write_text(text.replace('"data/', f'"{ROOT / "demos" / "data"}/'))
    return f


def bench_band(steps: int, out: Path) -> None:
    res = {}
    for name in ENGINES:
        dest = out / f"band_{name}"
        if not (dest / "summary.json").exists():
            cmd = [sys.executable, "-m", "multiscale", "run", str(band_toml(name, steps, out)), "--out", str(dest)]
            print(" ".join(cmd), flush=True)
            subprocess.run(cmd, check=True)
        s = json.loads((dest / "summary.json").read_text())
        hist = next(dest.glob("history_*_elements.csv"))
        rows = list(csv.DictReader(ln for ln in hist.open() if not ln.startswith("#")))
        per_step = {int(r["step"]): float(r["dem_cpu_s"]) for r in rows if int(r["step"]) >= 1}
        res[name] = (s, per_step, rows)
    print(f"\nYADE shear band, {steps} steps of 2e-3 (DEM CPU s: history dem_cpu_s per step, summary.json totals)")
    for name in ENGINES:
        s, ps, _ = res[name]
        print(f"[{name}] per step: {[round(v, 2) for k, v in sorted(ps.items())]}; dem_cpu_time_s "
              f"{s['dem_cpu_time_s']:.1f}, cpu_time_s {s['cpu_time_s']:.1f}, wall_time_s {s['wall_time_s']:.1f}")
    (sp, pp, rp), (sl, pl, rl) = res["process"], res["library"]
    times = ("dem_wall_s", "dem_cpu_s")
    same = len(rp) == len(rl) and all({k: v for k, v in a.items() if k not in times} ==
                                      {k: v for k, v in b.items() if k not in times} for a, b in zip(rp, rl))
    print(f"histories equal, every column but {times}, as written in the CSV: {same}")
    mp, ml = np.mean(list(pp.values())), np.mean(list(pl.values()))
    print(f"mean DEM CPU per step: process {mp:.2f}, library {ml:.2f}, ratio {mp / ml:.2f}; whole run CPU ratio "
          f"{sp['cpu_time_s'] / sl['cpu_time_s']:.2f}, wall ratio {sp['wall_time_s'] / sl['wall_time_s']:.2f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", nargs="?", default="cell", choices=("cell", "band"))
    ap.add_argument("--n", type=int, default=400)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("/tmp/bench_yade_worker"))
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    if a.what == "cell":
        if any((a.out / name).exists() for name in ENGINES):
            sys.exit(f"{a.out} holds an earlier run; choose another --out")
        bench_cell(a.n, a.reps, a.out)
    else:
        bench_band(a.steps, a.out)


if __name__ == "__main__":
    main()
