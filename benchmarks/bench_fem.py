"""Newton-iteration profile of the FE solver on a 3D hex mesh with ~1e5 Gauss points, and strong scaling
of one load step at 1 and 2 MPI ranks. Not a test: prints figures.

    .venv/bin/python benchmarks/bench_fem.py [--cells 25 25 20] [--solver gmres|direct|cg]

Default GMRES + GAMG: the tangent is non-symmetric (friction != dilatancy), so CG fails here, and a
sparse direct solve of 42k 3D dofs takes ~40 s per iteration on this machine.

The serial run launches the 2-rank run itself (mpirun). Each measured step is the same plastic step of a
triaxial compression (DP, a weak region so the plastic zone is heterogeneous), timed after a warm-up
step so JIT compilation and the symbolic factorisation are excluded.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np
from mpi4py import MPI


def run(cells, solver):
    from multiscale import parameters as par
    from multiscale.constitutive.drucker_prager import DruckerPrager
    from multiscale.fem import compat
    from multiscale.fem.mesh import box, cells_in_box
    from multiscale.fem.newton import NewtonOptions, newton_step
    from multiscale.fem.problem import Dirichlet, History, MechanicsProblem, Traction
    from multiscale.fem.quadrature import Region
    comm = MPI.COMM_WORLD
    t0 = time.perf_counter()
    mesh = box(comm, [0, 0, 0], [1, 1, 1], cells, "hexahedron")
    nc = compat.num_owned_cells(mesh)
    weak = cells_in_box(mesh, [0, 0, 0.4], [0.3, 0.3, 0.6])
    weak = weak[weak < nc]
    m = DruckerPrager(40e6, 0.2)
    regs = [Region("weak", weak, m, par.Constant(0.8, 0.2)),
            Region("sand", np.setdiff1d(np.arange(nc), weak), m, par.Constant(1.1, 0.3))]
    bcs = [Dirichlet("xmin", 0), Dirichlet("ymin", 1), Dirichlet("zmin", 2),
           Dirichlet("zmax", 2, History(-0.01, ramp=True))]
    tr = [Traction("xmax", pressure=History(1e5)), Traction("ymax", pressure=History(1e5))]
    pb = MechanicsProblem(mesh, regs, dirichlet=bcs, tractions=tr, linear_solver=solver, linear_rtol=1e-10)
    pb.qmap.set_initial_stress(np.array([-1e5, -1e5, -1e5, 0, 0, 0]))
    setup = time.perf_counter() - t0
    opts = NewtonOptions(rtol=1e-8)
    # warm-up: an elastic step (JIT, PETSc set-up)
    pb.set_time(0.02)
    r = newton_step(pb, opts)
    pb.commit()
    for d in (pb.qmap.timers, pb.timers):
        for k in d:
            d[k] = 0.0
    pb.set_time(0.5)
    comm.barrier()
    t1 = time.perf_counter()
    r = newton_step(pb, opts)
    comm.barrier()
    step = time.perf_counter() - t1
    assert r.converged, r.reason
    its = max(r.iterations, 1)
    tm = {"strain eval": pb.qmap.timers["strain"], "return map": pb.qmap.timers["return_map"],
          "state copy": pb.qmap.timers["copy"], "assemble vector": pb.timers["assemble_vector"],
          "assemble matrix": pb.timers["assemble_matrix"], "linear solve": pb.timers["solve"]}
    tm = {k: comm.allreduce(v, op=MPI.MAX) for k, v in tm.items()}
    out = {"ranks": comm.size, "cells": compat.num_global_cells(mesh), "points": pb.qmap.global_counts()["points"],
           "dofs": pb.V.dofmap.index_map.size_global * 3, "plastic": pb.qmap.global_counts()["plastic_points"],
           "iterations": r.iterations, "residuals": r.residuals, "step_s": step, "setup_s": setup,
           "per_iteration_s": {k: v / its for k, v in tm.items()}, "solver": solver}
    return out


def report(o):
    print(f"ranks {o['ranks']}: {o['cells']} hexahedra, {o['points']} Gauss points, {o['dofs']} dofs, "
          f"solver {o['solver']}; plastic points {o['plastic']}")
    print(f"  step: {o['step_s']:.2f} s for {o['iterations']} Newton iterations "
          f"(residuals {' '.join(f'{x:.1e}' for x in o['residuals'])}); set-up {o['setup_s']:.1f} s")
    tot = sum(o["per_iteration_s"].values())
    for k, v in o["per_iteration_s"].items():
        print(f"  {k:16s} {1e3 * v:8.1f} ms/iteration  {100 * v / tot:5.1f} %")
    sm = o["per_iteration_s"]["strain eval"] + o["per_iteration_s"]["return map"]
    print(f"  strain eval + return map: {100 * sm / tot:.1f} % of an iteration")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cells", type=int, nargs=3, default=[25, 25, 20])
    ap.add_argument("--solver", default="gmres", choices=["cg", "gmres", "direct"])
    ap.add_argument("--worker", action="store_true")
    a = ap.parse_args()
    o = run(a.cells, a.solver)
    if a.worker:
        if MPI.COMM_WORLD.rank == 0:
            print("JSON" + json.dumps(o))
        return
    report(o)
    if shutil.which("mpirun") and MPI.COMM_WORLD.size == 1:
        env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
        p = subprocess.run(["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", "2", sys.executable,
                            __file__, "--worker", "--solver", a.solver, "--cells", *map(str, a.cells)],
                           capture_output=True, text=True, env=env)
        line = [l for l in p.stdout.splitlines() if l.startswith("JSON")]
        if not line:
            print("2-rank run failed:\n", p.stdout[-1500:], p.stderr[-1500:])
            return
        o2 = json.loads(line[0][4:])
        report(o2)
        print(f"strong scaling of the step: 1 rank {o['step_s']:.2f} s, 2 ranks {o2['step_s']:.2f} s, "
              f"speed-up {o['step_s'] / o2['step_s']:.2f} (efficiency {50 * o['step_s'] / o2['step_s']:.0f} %)")


if __name__ == "__main__":
    main()
