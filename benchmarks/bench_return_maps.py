"""Return-map throughput on 1e5 points, stress and consistent tangent together, one core.

Targets (issue 2): Drucker-Prager >= 3e6 points/s, Matsuoka-Nakai >= 2e5 points/s.

The batch is what an FE Newton iteration hands the return map: points already on the yield cone (a
previous plastic step), each given a load-step strain increment of 1e-4 in a random direction, so that
about half are plastic and half unload elastically. A second, all-plastic batch (monotonic shear
continuation) is also timed. Figures are printed; nothing is asserted. Throughput is given per CPU second of this process
(multiscale.clock.self_cpu_s) as well as wall time, so that a loaded machine inflates it less.

Each batch is timed ``--repeat`` times and the best CPU and the best wall time are reported (the first
call pays for page faults and caches; on a shared machine the best is the least perturbed figure). The
target column compares the CPU throughput with the issue's target for the model.

Run: .venv/bin/python benchmarks/bench_return_maps.py [--n 100000] [--repeat 5] [--model dp|mn|both]
"""
import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from multiscale.clock import self_cpu_s  # noqa: E402
from multiscale.constitutive.drucker_prager import DruckerPrager  # noqa: E402
from multiscale.constitutive.matsuoka_nakai import MatsuokaNakai  # noqa: E402


def batches(model, n, fr, di, rng):
    sig = np.zeros((n, 6)); sig[:, :3] = -100e3
    d0 = rng.normal(size=(n, 6)); d0[:, :3] -= d0[:, :3].mean(1, keepdims=True)
    d0 *= 3e-3 / np.linalg.norm(d0, axis=1)[:, None]
    on_cone = model.integrate(sig, d0, fr, di, tangent=False).stress
    mixed = rng.normal(size=(n, 6)) * 1e-4
    monotonic = d0 / 30.0  # 1e-4 along the same shear direction: all plastic
    return on_cone, {"mixed (about half plastic)": mixed, "monotonic (all plastic)": monotonic}


TARGETS = {"drucker_prager": 3e6, "matsuoka_nakai": 2e5}


def bench(name, model, fr, di, n, repeat, rng):
    on_cone, incs = batches(model, n, fr, di, rng)
    for label, de in incs.items():
        ts, cs, r = [], [], None
        for _ in range(repeat):
            t, c = time.perf_counter(), self_cpu_s()
            r = model.integrate(on_cone, de, fr, di, tangent=True)
            ts.append(time.perf_counter() - t)
            cs.append(self_cpu_s() - c)
        t, c = min(ts), min(cs)
        line = (f"{name:16s} {label:28s} plastic {r.plastic.mean():5.1%}  wall {t * 1e3:7.1f} ms  "
                f"cpu {c * 1e3:7.1f} ms  {n / c:9.3g} points/s (cpu) "
                f"[{'meets' if n / c >= TARGETS[name] else 'BELOW'} {TARGETS[name]:.0e}]")
        if r.iterations:
            line += f"  local Newton {r.iterations} it, {t / r.iterations * 1e3:.1f} ms/it"
        print(line, flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--model", choices=("dp", "mn", "both"), default="both")
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    n = a.n
    print(f"return-map throughput, {n} points, stress + tangent, best of {a.repeat}, 1 thread")
    if a.model in ("dp", "both"):
        bench("drucker_prager", DruckerPrager(100e6, 0.25), np.full(n, 1.2), np.full(n, 0.3), n, a.repeat, rng)
    if a.model in ("mn", "both"):  # (with --model mn alone the random sample differs from the default run)
        fr = np.radians(rng.uniform(25, 40, n))
        bench("matsuoka_nakai", MatsuokaNakai(100e6, 0.25), fr, fr * rng.uniform(0, 0.5, n), n, a.repeat, rng)
    print("targets: drucker_prager >= 3e6 points/s, matsuoka_nakai >= 2e5 points/s (one core)")


if __name__ == "__main__":
    main()
