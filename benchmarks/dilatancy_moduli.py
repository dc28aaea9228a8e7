"""Do a DEM cell's elastic moduli follow Hertzian p^(1/3) scaling along a drained triaxial path? (issue 16, 2)

From a consolidated cell (``--cell``: a prepared cell folder, e.g. ``OUT/prepared`` of
demos/dem_triaxial_multiscale.toml; the cell is cloned, never changed) the clone is advanced in committed
axial steps with the lateral walls holding their stress (a drained triaxial path), and at every state two
uncommitted all-strain-controlled axial probes of 1e-5 measure ``K = (ds_zz + 2 ds_xx)/(3 de)``,
``G = (ds_zz - ds_xx)/(2 de)`` (:func:`multiscale.coupling.triaxial.elastic_probe`): one *unloading*
(axial extension, the elastic branch of a loading cell) and one loading (compression, as the consolidated
cell's moduli are measured). Printed: p, the moduli over the consolidated cell's, and (p/p0)^(1/3); the
ratio of measured to Hertz-scaled moduli is the modulus uncertainty the robust estimator must cover
(``modulus_uncertainty``, multiscale.coupling.dilatancy_estimate).

Run: .venv/bin/python benchmarks/dilatancy_moduli.py --cell results/dem_multiscale/prepared --out /tmp/moduli
"""
from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

import numpy as np



def main(argv=None):
    from multiscale.clock import cpu_s
    from multiscale.coupling.triaxial import elastic_probe
    from multiscale.dem.cell import DEMCell
    from multiscale.output import write_csv
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cell", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--increment", type=float, default=5e-3, help="axial shortening per committed step")
    a = ap.parse_args(argv)
    cpu0, t0 = cpu_s(), time.perf_counter()
    work = a.out / "cell"
    shutil.rmtree(work, ignore_errors=True)
    cell = DEMCell.load(a.cell).clone(work)
    rows = {k: [] for k in ("axial_strain", "p", "q_over_p", "K_unload", "G_unload", "K_load", "G_load", "hertz")}
    p0 = K0 = G0 = None
    for k in range(a.steps + 1):
        if k:
            cell.advance([0.0, 0.0, -a.increment], stress_controlled=(True, True, False))
        Ku, Gu = elastic_probe(cell, -1e-5)
        Kl, Gl = elastic_probe(cell, 1e-5)
        s = np.diag(np.asarray(cell.state["stress"], float))
        p = float(-s.mean())
        q = float(abs(s[2] - 0.5 * (s[0] + s[1])))
        if k == 0:
            p0, K0, G0 = p, Kl, Gl
        h = (p / p0) ** (1.0 / 3.0)
        for key, v in zip(rows, (k * a.increment, p, q / p, Ku, Gu, Kl, Gl, h)):
            rows[key].append(v)
        print(f"eps_a {k * a.increment:.3f}  p {p:9.1f} Pa  q/p {q / p:.3f}  (p/p0)^1/3 {h:.3f}  "
              f"unload K/K0 {Ku / K0:.3f} G/G0 {Gu / G0:.3f}  load K/K0 {Kl / K0:.3f} G/G0 {Gl / G0:.3f}  "
              f"unload/hertz K {Ku / K0 / h:.3f} G {Gu / G0 / h:.3f}", flush=True)
    write_csv(a.out / "dilatancy_moduli.csv", {k: np.array(v) for k, v in rows.items()},
              [f"benchmarks/dilatancy_moduli.py --cell {a.cell}: moduli [Pa] of 1e-5 all-strain-controlled axial "
               "probes along a drained triaxial path; p [Pa] compression positive; hertz = (p/p0)^(1/3); SI"])
    print(f"cpu {cpu_s() - cpu0:.1f} s (self + children), wall {time.perf_counter() - t0:.1f} s")
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
