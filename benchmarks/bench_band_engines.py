"""The DEM shear band (demos/shear_band_dem.toml) with today's defaults against the process engine, and
against the tree before the engine and kernel work (one ``liggghts`` process per deck run, the model
string ``hertz tangential history rolling_friction epsd2``), measured side by side in one run.

    .venv/bin/python benchmarks/bench_band_engines.py --legacy-tree /tmp/legacy [--out results/bench_band_engines]

``--legacy-tree``: a checkout of the tree before (e.g. ``git worktree add /tmp/legacy 303e71b``); it is run
with ``PYTHONPATH`` pointing at it and this tree's interpreter. Without it only the two engines of this
tree are compared. Each variant is the full demo (about 6 min on an idle 2-core machine; the [tables]
reference included). Prints, per variant, the DEM CPU time (``summary.json`` ``dem_cpu_time_s``: this
process's and its LIGGGHTS children's CPU, which with the library engine includes the worker processes)
and the whole run's CPU, the ratio to the legacy (or process) run, and the distance of each history
from the first variant's along the band slip and the axial strain (``compare_curves``, relative to the
peak). SI units; stress ratio -I2/I1. Resumable: a variant whose summary.json exists is not rerun.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "demos" / "shear_band_dem.toml"


def variant_file(out: Path, name: str, engine: str | None, tree: Path | None = None) -> Path:
    """The demo of this tree (or of ``tree``: its own demo file, whose keys it knows) with ``engine``."""
    root = tree or ROOT
    text = (root / "demos" / DEMO.name).read_text()
    if engine is not None:
        text = text.replace("[dem]\n", f"[dem]\nengine = \"{engine}\"\n", 1)
    out.mkdir(parents=True, exist_ok=True)
    f = out / f"{name}.toml"
    f.write_text(text.replace('"data/', f'"{root / "demos" / "data"}/'))
    return f


def run(name: str, scenario: Path, out: Path, tree: Path | None):
    dest = out / name
    if (dest / "summary.json").exists():
        print(f"[{name}] done before: {dest}", flush=True)
        return json.loads((dest / "summary.json").read_text())
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
    cmd = [sys.executable, "-m", "multiscale", "run", str(scenario), "--out", str(dest)]
    if dest.exists():
        cmd[-2] = "--resume"
    print(f"[{name}] {' '.join(cmd)}", flush=True)
    subprocess.run(cmd, check=True, env=env, cwd=str(tree or ROOT), stdout=subprocess.DEVNULL)
    return json.loads((dest / "summary.json").read_text())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--legacy-tree", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "bench_band_engines")
    ap.add_argument("--variants", default="library,process,legacy",
                    help="comma-separated subset of library,process,legacy to run (default: all; the first is the "
                         "histories' reference)")
    a = ap.parse_args(argv)
    from multiscale.output import read_csv
    from multiscale.curves import compare_curves
    variants = [("library", "library", None), ("process", "process", None)]
    if a.legacy_tree is not None:
        variants.append(("legacy", None, a.legacy_tree.resolve()))
    wanted = a.variants.split(",")
    variants = sorted((v for v in variants if v[0] in wanted), key=lambda v: wanted.index(v[0]))
    res = {}
    for name, engine, tree in variants:
        res[name] = run(name, variant_file(a.out, name, engine, tree), a.out, tree)
    base = "legacy" if "legacy" in res else "process" if "process" in res else first
    first = variants[0][0]
    mesh = next(iter(sorted((a.out / first).glob("history_*elements.csv")))).name
    ref = read_csv(a.out / first / mesh)
    print(f"\nshear band with DEM cells ({mesh}); CPU ratios against '{base}'")
    print(f"{'variant':<9} {'DEM CPU [s]':>12} {'run CPU [s]':>12} {'DEM CPU / ' + base:>16} "
          f"{'slip dist':>10} {'axial dist':>10}")
    for name, s in res.items():
        h = read_csv(a.out / name / mesh)
        slip = compare_curves(ref, h, along="band_slip", relative_to="peak")["max_relative_difference"]
        axial = compare_curves(ref, h, along="axial_strain", relative_to="peak")["max_relative_difference"]
        print(f"{name:<9} {s['dem_cpu_time_s']:12.1f} {s['cpu_time_s']:12.1f} "
              f"{res[base]['dem_cpu_time_s'] / s['dem_cpu_time_s']:15.2f}x {slip:10.2e} {axial:10.2e}")
    print(f"(distances: compare_curves of each history against the {first} run, relative to the peak)")


if __name__ == "__main__":
    main()
