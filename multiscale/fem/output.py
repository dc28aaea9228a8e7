"""FE results: XDMF per step (displacement and DG0 cell averages), history rows of global quantities.

XDMF fields (platform notes: quadrature functions segfault the 0.5.2 writer and a 6-vector DG0 is
mis-written, so tensors are written as 3x3 DG0 and scalars as DG0):

* ``displacement`` (P1; a P2 solution is interpolated to P1 for output),
* ``stress`` and ``strain`` (3x3, Pa and m/m, tension positive), ``plastic_shear_strain`` (gamma_p),
* ``friction`` and ``dilatancy`` (the model's units: DP eta/beta; MN phi/psi in degrees).

Everything collective; only rank 0 writes the CSV/JSON files (see :mod:`multiscale.output`).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from dolfinx import fem

from ..constitutive.tensors import from_mandel
from . import compat
from .quadrature import mandel_invariants


class XDMFWriter:
    def __init__(self, problem, path: Path, angles_in_degrees: bool = False):
        self.pb = problem
        mesh = problem.mesh
        self.file = compat.xdmf_file(mesh.comm, Path(path), "w")
        self.file.write_mesh(mesh)
        self.T = compat.dg0_space(mesh, (3, 3))
        self.S = compat.dg0_space(mesh, ())
        self.f = {
            "stress": fem.Function(self.T, name="stress"),
            "strain": fem.Function(self.T, name="strain"),
            "plastic_shear_strain": fem.Function(self.S, name="plastic_shear_strain"),
            "friction": fem.Function(self.S, name="friction"),
            "dilatancy": fem.Function(self.S, name="dilatancy"),
        }
        self.deg = angles_in_degrees
        nc = problem.qmap.ncells
        self._dT = compat.cell_dofs(self.T)[:nc, 0]
        self._dS = compat.cell_dofs(self.S)[:nc, 0]
        if problem.degree == 1:
            self.u_out = problem.u
        else:
            self.V1 = compat.lagrange_vector_space(mesh, 1)
            self.u_out = fem.Function(self.V1, name="displacement")

    def write(self, t: float):
        pb, q = self.pb, self.pb.qmap
        c = q.committed
        for name, key in (("stress", "stress"), ("strain", "strain")):
            avg = from_mandel(q.cell_average(c[key])).reshape(-1, 9)
            a = self.f[name].x.array.reshape(-1, 9)
            a[self._dT] = avg
            self.f[name].x.scatter_forward()
        for name, key in (("plastic_shear_strain", "gamma_p"), ("friction", "friction"),
                          ("dilatancy", "dilatancy")):
            v = q.cell_average(c[key])
            if self.deg and key != "gamma_p":
                v = np.degrees(v)
            self.f[name].x.array[self._dS] = v
            self.f[name].x.scatter_forward()
        if self.u_out is not pb.u:
            self.u_out.interpolate(pb.u)
        self.file.write_function(self.u_out, t)
        for f in self.f.values():
            self.file.write_function(f, t)

    def close(self):
        self.file.close()


def history_row(problem, step: int, t: float, iterations: int, axis: int, model_names, dp_equiv) -> dict:
    """Global quantities of the committed state: volume averages (named as the material-point driver's
    columns), boundary force resultants ``F{x,y,z}_{boundary}`` [N] and Newton statistics."""
    q = problem.qmap
    sig = q.average("stress")
    eps = q.average("strain")
    row = {"step": step, "t": t}
    for i, a in enumerate("xyz"):
        row[f"eps_{a}{a}"] = float(eps[i])
    for i, a in enumerate("xyz"):
        row[f"sig_{a}{a}"] = float(sig[i])
    row.update(mandel_invariants(sig, eps))
    fr, di = q.average("friction"), q.average("dilatancy")
    mu, beta = dp_equiv(fr, di)
    row["mu"], row["beta"] = float(mu), float(beta)
    row["friction"], row["dilatancy"] = float(fr), float(di)
    row["gamma_p"] = float(q.average("gamma_p"))
    row["axial_strain"] = float(eps[axis])
    for name, f in problem.boundary_forces().items():
        for i in range(problem.gdim):
            row[f"F{'xyz'[i]}_{name}"] = float(f[i])
    row["plastic_points"] = q.global_counts()["plastic_points"]
    row["newton_iterations"] = iterations
    return row
