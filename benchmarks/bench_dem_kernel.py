"""The optimised contact kernel: the model string without ``rolling_friction`` against the former one.

    python benchmarks/bench_dem_kernel.py --legacy-tree /tmp/base [--n-speed 1000] [--n-dns 300]

``--legacy-tree``: a checkout of a commit before the kernel change (``git worktree add /tmp/base
87827bd``), whose decks carry ``hertz tangential history rolling_friction epsd2`` (rolling coefficient
0). Each side runs in its own process with its own code on ``sys.path`` (a cell must be prepared with
the model string it runs with):

1. speed: a ``--n-speed``-grain wall cell (seed 1) is prepared, then the same advance (axial log strain
   ``--strain``, 4e-3 by default) is run ``--repeat`` times as a probe (all axes strain controlled, not
   committed), the two sides alternating; LIGGGHTS' ``Loop time`` of each run is read from its log and
   the CPU time of the LIGGGHTS process measured. Prints the best of each side and their ratios, and
   whether the log holds the "whitelist" warning.
2. physics: a ``--n-dns``-grain cell (seed 3) is prepared and a drained triaxial DNS run to
   ``--axial`` (10 %) at 100 kPa; prints the peak stress ratio q/p, eps_v at the end and the
   preparation's solid fraction of each side, and their differences. With a rolling coefficient of 0
   both kernels compute the same forces; the two packings are prepared independently, so the
   difference is round-off amplified by the granular dynamics (compare the seed-to-seed spread).

Wall and loop times depend on the load of the machine (two cores shared here): read them side by side.
SI units; stresses tension positive (q/p, eps_v dilation positive as in the history columns).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

WORKER = r'''
import json, re, sys, time
from pathlib import Path
import numpy as np
import multiscale
from multiscale.dem import DEMCell, DEMParams
a = json.loads(sys.argv[1])
out = Path(a["out"])
res = {"code": str(Path(multiscale.__file__).parent)}
if a["part"] == "speed":
    import os
    d = out / "speed"     # (DEMCell.open is newer than the legacy tree)
    cell = DEMCell.load(d) if (d / "cell.json").exists() else \
        DEMCell.prepare(d, DEMParams(n_particles=a["n"], max_chunks=400), seed=1)
    t0 = os.times()
    rec = cell.probe([0.0, 0.0, -a["strain"]])
    t1 = os.times()
    log = (Path(rec["rundir"]) / "log.lammps").read_text()
    res.update(loop=sum(float(x) for x in re.findall(r"^Loop time of ([0-9.eE+-]+)", log, re.M)),
               cpu=(t1.children_user + t1.children_system) - (t0.children_user + t0.children_system),
               steps=int(rec["steps"]), whitelist="whitelist" in log,
               model=re.search(r"^pair_style\s+gran model (.*)$", (Path(rec["rundir"]) / "in.lmp").read_text(), re.M).group(1))
else:
    cell = DEMCell.prepare(out / "dns", DEMParams(n_particles=a["n"]), seed=3)
    h = cell.triaxial(a["axial"], n_records=200, history=out / "dns.csv")
    res.update(peak_stress_ratio=float(np.max(h["stress_ratio"])), eps_v_end=float(h["eps_v"][-1]),
               solid_fraction=float(cell.state["record"]["solid_fraction"]),
               q_p_end=float(h["stress_ratio"][-1]), steps=int(h["_meta"]["steps"]))
print("RESULT " + json.dumps(res))
'''


def side(tree: Path | None, part: str, out: Path, **kw) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree if tree is not None else ROOT)
    arg = json.dumps(dict(kw, part=part, out=str(out)))
    p = subprocess.run([sys.executable, "-c", WORKER, arg], env=env, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"{part} run with {tree or ROOT} failed:\n{p.stdout[-2000:]}\n{p.stderr[-4000:]}")
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--legacy-tree", type=Path, required=True)
    ap.add_argument("--n-speed", type=int, default=1000)
    ap.add_argument("--strain", type=float, default=4e-3)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--n-dns", type=int, default=300)
    ap.add_argument("--axial", type=float, default=0.1)
    ap.add_argument("--parts", default="speed,dns")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    out = a.out or Path(tempfile.mkdtemp(prefix="bench_kernel_"))
    sides = {"legacy": a.legacy_tree.resolve(), "optimised": None}
    report = {}
    if "speed" in a.parts:
        r = {k: {"loops": [], "cpus": []} for k in sides}
        for _ in range(a.repeat):          # the two sides alternate, so that machine load hits both alike
            for k, t in sides.items():
                v = side(t, "speed", out / k, n=a.n_speed, strain=a.strain)
                r[k]["loops"].append(v.pop("loop"))
                r[k]["cpus"].append(v.pop("cpu"))
                r[k].update(v)
        for k, v in r.items():
            print(f"[speed] {k:9s} model '{v['model']}': {v['steps']} steps, loop times "
                  f"{', '.join(f'{x:.3f}' for x in v['loops'])} s, LIGGGHTS process CPU "
                  f"{', '.join(f'{x:.3f}' for x in v['cpus'])} s, whitelist warning in log: {v['whitelist']}")
        ratio = min(r["legacy"]["loops"]) / min(r["optimised"]["loops"])
        ratio_cpu = min(r["legacy"]["cpus"]) / min(r["optimised"]["cpus"])
        print(f"[speed] best loop time legacy / optimised = {ratio:.3f}; best process CPU = {ratio_cpu:.3f}")
        report["speed"] = dict(r, ratio=ratio, ratio_cpu=ratio_cpu)
    if "dns" in a.parts:
        r = {k: side(t, "dns", out / k, n=a.n_dns, axial=a.axial) for k, t in sides.items()}
        for k, v in r.items():
            print(f"[dns] {k:9s}: solid fraction {v['solid_fraction']:.5f}, peak q/p {v['peak_stress_ratio']:.5f}, "
                  f"q/p at the end {v['q_p_end']:.5f}, eps_v at the end {v['eps_v_end']:.6f} ({v['steps']} steps)")
        d = {k: r["optimised"][k] - r["legacy"][k] for k in ("solid_fraction", "peak_stress_ratio", "eps_v_end", "q_p_end")}
        print("[dns] optimised - legacy: " + ", ".join(f"{k} {v:+.3g}" for k, v in d.items()))
        report["dns"] = dict(r, difference=d)
    (out / "report.json").write_text(json.dumps(report, indent=1))
    print(f"report: {out / 'report.json'}")


if __name__ == "__main__":
    main()
