"""The stress servo against the inertial number: chatter index and stress error, old and rate-scaled gains.

One prepared wall cell (``--n`` grains, 100 kPa, seed 1, or ``--cell``: a prepared cell folder, e.g. the
1000-grain cell of ``benchmarks/study_speed_accuracy.py``, ``<out>/ref_walls_n1000_p100kPa/prepared``) is
probed from its committed state as the triaxial element's first probe is: x and y servo-controlled at their
committed wall stresses, z shortened by ``--deps`` (log strain, 2e-3 = 10 % / 50 steps), then relaxed until
the equilibrium checks hold. For each inertial number I (the motion's strain rate) and each gain rule:

* ``old``: the gain tuned at I = 2.5e-4, ``kp = 10``, at every I (the behaviour before the rate scaling);
* ``scaled``: :func:`multiscale.dem.measures.servo_gain`, ``kp 2.5e-4 / I`` above 2.5e-4 (the default now).

Each row: the servo's chatter index (``kp * RMS(e)``, chatter above 0.5, :func:`measures.servo_chatter`),
the RMS relative stress error over the probe's thermo rows (motion and relaxation), the relative stress
error at the end (the cell's tolerance ``stress_tol`` 0.5 % for equilibrium; the probe is refused above
max(5 stress_tol, 2 %)), the steps run and the CPU seconds of the probe (LIGGGHTS children included),
all in one run of this script. A chattering probe is refused by the cell (DEMError): its index and RMS
error are then taken from the refusal's message. The cell is cloned per row; no committed state changes.

    .venv/bin/python benchmarks/bench_servo_rate.py --n 200
    .venv/bin/python benchmarks/bench_servo_rate.py --cell results/speed_accuracy/ref_walls_n1000_p100kPa/prepared

Writes ``servo_rate.csv`` and ``servo_rate.md`` into ``--out``. SI units, tension positive inside.
"""
from __future__ import annotations

import argparse
import re
import shutil
import sys
from pathlib import Path

import numpy as np

INERTIAL = (2.5e-4, 5e-4, 1e-3)


def probe_row(base, work: Path, inertial: float, rule: str, deps: float) -> dict:
    from multiscale.clock import cpu_s
    from multiscale.dem import measures as M
    from multiscale.errors import DEMError
    d = work / f"I{inertial:g}_{rule}"
    if d.exists():
        shutil.rmtree(d)
    c = base.clone(d)
    kp0 = c.params.kp
    # "old": a kp that servo_gain maps back to the tuned kp at this I (the gain before the scaling)
    kp_set = kp0 * max(inertial / M.SERVO_I_REF, 1.0) if rule == "old" else kp0
    c.update_params(inertial_target=inertial, kp=kp_set)
    kp_run = M.servo_gain(kp_set, inertial)
    row = {"inertial": inertial, "rule": rule, "kp_run": kp_run}
    c0 = cpu_s()
    try:
        rec = c.probe([0.0, 0.0, -deps], stress_controlled=(True, True, False))
    except DEMError as e:
        msg = str(e)
        m = re.search(r"chatter index ([0-9.eE+-]+) > .*?relative stress error ([0-9.]+)% RMS", msg)
        row.update(cpu_s=cpu_s() - c0, refused=msg.splitlines()[0][:120])
        if m:
            row.update(chatter_index=float(m.group(1)), rms_error=float(m.group(2)) / 100)
        return row
    row["cpu_s"] = cpu_s() - c0
    ch = rec["servo_chatter"][:2]
    row.update(chatter_index=float(max(ch)), rms_error=float(max(ch)) / kp_run,
               end_error=float(max(rec["servo_error"][:2])), steps=int(rec["series"]["step"][-1] - rec["series"]["step"][0]),
               n_move=int(rec["n_move"]), inertial_measured=float(rec["inertial_number"]), refused="")
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=200, help="grains of the prepared cell (without --cell)")
    ap.add_argument("--cell", type=Path, default=None, help="a prepared wall cell folder to probe instead")
    ap.add_argument("--deps", type=float, default=2e-3, help="axial shortening of the probe (log strain)")
    ap.add_argument("--out", type=Path, default=Path("results/servo_rate"))
    a = ap.parse_args(argv)
    from multiscale.dem.cell import DEMCell
    from multiscale.dem.params import DEMParams
    from multiscale.output import write_csv
    a.out.mkdir(parents=True, exist_ok=True)
    base = DEMCell.load(a.cell) if a.cell else DEMCell.open(a.out / f"cell_n{a.n}", DEMParams(n_particles=a.n), seed=1)
    n = int(base.state["record"]["n_particles"])
    rows = []
    for inertial in INERTIAL:
        for rule in (("scaled",) if inertial <= 2.5e-4 else ("old", "scaled")):
            r = probe_row(base, a.out / f"probes_n{n}", inertial, rule, a.deps)
            rows.append(r)
            print(f"I = {inertial:g} {rule:6s} kp {r['kp_run']:6.3g}: chatter index {r.get('chatter_index', np.nan):.3g}, "
                  f"RMS error {100 * r.get('rms_error', np.nan):.2f} %, end error {100 * r.get('end_error', np.nan):.3f} %, "
                  f"steps {r.get('steps', 0)}, CPU {r['cpu_s']:.2f} s {r['refused']}", flush=True)
    keys = ["inertial", "kp_run", "chatter_index", "rms_error", "end_error", "steps", "n_move", "cpu_s"]
    cols = {k: np.array([r.get(k, np.nan) for r in rows], float) for k in keys}
    cols["rule"] = [r["rule"] for r in rows]
    cols["refused"] = [r["refused"] or "-" for r in rows]
    write_csv(a.out / f"servo_rate_n{n}.csv", cols,
              [f"stress servo against inertial number: {n}-grain wall cell, probe x,y servo-controlled, "
               f"z -{a.deps:g} log strain; SI, tension positive",
               "rms_error, end_error: relative stress error of the servo axes (max of x, y); "
               "chatter_index = kp_run * rms_error (chatter above 0.5); cpu_s incl. LIGGGHTS"])
    lines = [f"| I | gains | kp run | chatter index | RMS stress error | end error | steps | CPU s |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ci = r.get("chatter_index", float("nan"))
        lines.append(f"| {r['inertial']:g} | {r['rule']} | {r['kp_run']:.3g} | {ci:.3g} | "
                     f"{100 * r.get('rms_error', float('nan')):.2f} % | "
                     + (f"{100 * r['end_error']:.3f} % | {r['steps']} | " if not r["refused"] else "refused (chatter) | – | ")
                     + f"{r['cpu_s']:.1f} |")
    (a.out / f"servo_rate_n{n}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
