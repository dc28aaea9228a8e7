"""Rolling-resistance laws on a small wall cell: stability, critical-state friction and cost.

    python benchmarks/bench_dem_rolling.py triaxial none,epsd2,epsd2_tor,epsd3 --out /tmp/rolling [--n 200]
    python benchmarks/bench_dem_rolling.py relax epsd2,epsd3,none --out /tmp/rolling --steps 100000
    python benchmarks/bench_dem_rolling.py cost none,epsd2_tor,epsd3 --out /tmp/rolling --rounds 6 --strain 5e-3

``triaxial`` prepares one cell per law (``OUT/<law>_<n>``, seed 1, 100 kPa, E = 1e8 Pa, mu = 0.5,
rolling = 0.1, dt = 0.15 dt_R) and runs a drained triaxial DNS to 15 %: peak and late (last 20 %) eta,
and E_rot/E_trans along the test. ``relax`` holds each prepared cell for ``--steps`` steps
(``DEMCell.relax``). ``cost`` clones the prepared cells and runs ``--rounds`` interleaved advances of
``--strain`` (lateral stress held) in one process: LIGGGHTS loop seconds per advance (ratios in one run;
the machine is shared). ``epsd2`` (torsionTorque off) is the law DEMParams refuses; it is prepared through
the constructor that skips the check, to measure it. Results: docs/lab.md, "Stable rolling resistance".
"""
from __future__ import annotations

import argparse
import json
import re
import time
from pathlib import Path

import numpy as np

from multiscale.dem.cell import DEMCell
from multiscale.dem.params import DEMParams

LAWS = {
    "none": dict(),
    "epsd2": dict(rolling=0.1, rolling_model="epsd2"),
    "epsd2_tor": dict(rolling=0.1, rolling_model="epsd2", rolling_torsion=True),
    "epsd3": dict(rolling=0.1, rolling_model="epsd3", rolling_damping=0.3),
    "epsd3_tor": dict(rolling=0.1, rolling_model="epsd3", rolling_damping=0.3, rolling_torsion=True),
}


def cell_of(out: Path, law: str, n: int) -> DEMCell:
    folder = out / f"{law}_{n}"
    if (folder / "cell.json").exists():
        return DEMCell.load(folder)
    p = DEMParams(n_particles=n, **LAWS[law])
    return DEMCell.prepare(folder, p, seed=1, check=False)   # the refused law is measured too


def phi(eta: float) -> float:
    return float(np.degrees(np.arcsin(3 * eta / (6 + eta))))


def triaxial(a):
    for law in a.laws:
        cell = cell_of(a.out, law, a.n)
        h = cell.triaxial(0.15, n_records=60)
        m = h["_meta"]
        ea = -h["eps_zz"]
        rot = m["ke_rot"] / np.maximum(m["ke_trans"], 1e-300)
        late = float(h["mu"][ea >= 0.8 * ea[-1]].mean())
        print(json.dumps({"law": law, "n": a.n, "cpu_s": m["cpu"], "steps": m["steps"],
                          "eta_peak": float(h["mu"].max()), "phi_peak": phi(float(h["mu"].max())),
                          "eta_late": late, "phi_late": phi(late), "ke_ratio_max": float(h["ke_ratio"][1:].max()),
                          "rot_over_trans": [round(float(x), 4) for x in rot[::6]]}), flush=True)


def relax(a):
    for law in a.laws:
        cell = cell_of(a.out, law, a.n)
        s = cell.relax(a.steps, n_records=40)
        print(json.dumps({"law": law, "steps": a.steps, "cpu_s": s["cpu"],
                          "ke_rot": [float(f"{x:.3g}") for x in s["ke_rot"][::4]],
                          "ke_ratio": [float(f"{x:.3g}") for x in s["ke_ratio"][::4]]}), flush=True)


def cost(a):
    cells = {law: DEMCell.open(a.out / f"cost{a.strain:g}_{law}_{a.n}_{int(time.time())}",
                               clone_of=cell_of(a.out, law, a.n)) for law in a.laws}
    res = {law: {"loop_s": [], "steps": []} for law in a.laws}
    for _ in range(a.rounds):
        for law, c in cells.items():
            rec = c.advance([0.0, 0.0, -a.strain], stress_controlled=(True, True, False))
            rd = sorted((c.workdir / "runs").iterdir())[-1]
            log = next(rd.glob("log*")).read_text()
            res[law]["loop_s"].append(sum(float(x) for x in re.findall(r"Loop time of ([0-9.eE+-]+)", log)))
            res[law]["steps"].append(rec["steps"])
    base = np.mean(res[a.laws[0]]["loop_s"])
    for law in a.laws:
        r = res[law]
        print(json.dumps({"law": law, "loop_s_per_advance": float(np.mean(r["loop_s"])),
                          "steps_per_advance": float(np.mean(r["steps"])),
                          "ms_per_step": 1e3 * float(np.sum(r["loop_s"]) / np.sum(r["steps"])),
                          f"ratio_to_{a.laws[0]}": float(np.mean(r["loop_s"]) / base)}), flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("what", choices=["triaxial", "relax", "cost"])
    ap.add_argument("laws", type=lambda s: s.split(","))
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--steps", type=int, default=100000)
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--strain", type=float, default=5e-3)
    a = ap.parse_args()
    unknown = [x for x in a.laws if x not in LAWS]
    if unknown:
        ap.error(f"unknown law(s) {unknown}; known: {', '.join(LAWS)}")
    {"triaxial": triaxial, "relax": relax, "cost": cost}[a.what](a)


if __name__ == "__main__":
    main()
