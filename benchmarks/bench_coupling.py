"""Coupled FEM-DEM step cost and the frozen-parameter scheme's step-size error (prints figures).

1. Wall time per coupled step split into continuum (FE brick), DEM advance + probe (one LIGGGHTS
   process, see DEMCell.advance_and_probe; the DEM-level split is in bench_dem_overhead.py) and the
   rest (checkpoint, history, upscaling), on the section 5.2 element in independent mode.
2. Cell pool speed-up: three updates of ``--cells`` cells (default 4; different strain histories, equally
   long motions; how long each cell relaxes afterwards varies, so with only one cell per worker the
   slowest cell sets the time), 1 worker against ``--workers`` (target >= 1.8 on 2 cores; LIGGGHTS runs are subprocesses, so threads suffice).
3. Error against load-step size: the same coupled test with 10, 20 and 40 steps to the same strain.
   The reference is the 80-step run (self-convergence: the scheme's own discretisation error) and the
   DNS (the modelling error, which does not vanish with the step).

Run: .venv/bin/python benchmarks/bench_coupling.py [--n 300] [--workers 2] [--quick]
All times are wall-clock on this machine and indicative only (other jobs may share the cores).
"""
import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from multiscale.constitutive import invariants as inv
from multiscale.constitutive.drucker_prager import DruckerPrager
from multiscale.constitutive.elasticity import Elasticity
from multiscale.coupling.law import CellLawConfig, DEMCellLaw
from multiscale.coupling.run import run_steps
from multiscale.coupling.steppers import triaxial_brick
from multiscale.coupling.triaxial import compare, elastic_probe
from multiscale.dem.cell import DEMCell
from multiscale.dem.params import DEMParams
from multiscale.output import read_csv


def row(k, st, fr, di):
    e, s = st.eps, st.sig
    return {"step": k, "eps_zz": e[0, 2], "eps_v": e[0, :3].sum(), "stress_ratio": inv.stress_ratio(s)[0]}


def coupled(base, wd, steps, axial, K, G, workers=1):
    cell = base.clone(wd / "cell")
    el = Elasticity.from_bulk_shear(K, G)
    model = DruckerPrager(el.E, el.nu, allow_dilatancy_above_friction=True)
    st = triaxial_brick(model, 1e5, -axial, steps)
    law = DEMCellLaw(CellLawConfig(model="drucker_prager", elastic=(K, G), workers=workers),
                     [cell], [np.arange(st.n_points)], st.n_points)
    law.initial_from_probe([0, 0, -axial / steps])
    t = time.perf_counter()
    h = run_steps(st, law, steps, wd, row, progress=False)
    return h, time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cells", type=int, default=4, help="cells of the pool test (default 4: two per worker)")
    ap.add_argument("--axial", type=float, default=0.04)
    ap.add_argument("--quick", action="store_true", help="skip the step-size study")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_coupling_"))
    try:
        base = DEMCell.prepare(tmp / "base", DEMParams(n_particles=a.n), seed=1)
        K, G = elastic_probe(base)
        t = time.perf_counter()
        dns = base.clone(tmp / "dns").triaxial(a.axial, confining=1e5, n_records=80)
        t_dns = time.perf_counter() - t
        print(f"cell N = {a.n}; DNS to {a.axial:.0%}: {t_dns:.1f} s")

        h, wall = coupled(base, tmp / "split", 20, a.axial, K, G)
        n = len(h["step"]) - 1
        fe, adv, fused = (float(np.nansum(h[k][1:])) for k in ("continuum_wall_s", "dem_advance_s",
                                                                 "dem_advance_probe_s"))
        rest = wall - fe - adv - fused
        print(f"1. per coupled step (20 steps, {wall:.1f} s in all, {wall / t_dns:.2f} x DNS): "
              f"FE {fe / n * 1e3:.0f} ms, DEM advance+probe (one process) {fused / n * 1e3:.0f} ms, "
              f"DEM advance only (unloading) {adv / n * 1e3:.0f} ms, other {rest / n * 1e3:.0f} ms")

        # the cells get different strain histories (lateral ratios) of the same largest component, so
        # that their motions are equally long
        ratio = 0.1 + 0.1 * np.arange(a.cells)
        times = {}
        for w in (1, a.workers):
            cells = [base.clone(tmp / f"pool{w}" / f"c{i}") for i in range(a.cells)]
            law = DEMCellLaw(CellLawConfig(model="drucker_prager", elastic=(K, G), workers=w), cells,
                             [np.array([i]) for i in range(a.cells)], a.cells, initial=(0.5, 0.0))
            stress = np.zeros((a.cells, 6)); stress[:, :3] = -1e5
            t = time.perf_counter()
            for k in range(1, 4):           # three updates: one is too short to time on 300 grains
                strain = np.zeros((a.cells, 6)); strain[:, 2] = -2e-3 * k
                strain[:, 0] = strain[:, 1] = -ratio * strain[:, 2]
                law.update(strain, stress, np.full(a.cells, 1e-4 * k), np.full(a.cells, 0.5),
                           np.zeros(a.cells))
            times[w] = time.perf_counter() - t
        print(f"2. pool: {a.cells} cells x 3 updates, 1 worker {times[1]:.2f} s, {a.workers} workers {times[a.workers]:.2f} s, "
              f"speed-up {times[1] / times[a.workers]:.2f} (target >= 1.8 on 2 cores)")

        if not a.quick:
            ref, _ = coupled(base, tmp / "s80", 80, a.axial, K, G)
            ea_r = -ref["eps_zz"]
            print("3. error against load-step size (max over the test of |stress ratio| difference)")
            for steps in (10, 20, 40):
                h, wall = coupled(base, tmp / f"s{steps}", steps, a.axial, K, G)
                ea = -h["eps_zz"]
                self_err = np.max(np.abs(h["stress_ratio"] - np.interp(ea, ea_r, ref["stress_ratio"])))
                e_sr, e_ev = compare(h, dns, limit=a.axial)
                print(f"   {steps:3d} steps (d eps = {a.axial / steps:.4f}): vs 80 steps {self_err:.4f}, "
                      f"vs DNS {e_sr:.4f} (eps_v {e_ev:.1%}), {wall:.1f} s")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
