"""Laboratory paths on a (small) FE specimen, with the material-point driver's signature and columns.

:func:`element_drive` builds a box (default one 8-node brick) with rollers on ``xmin, ymin, zmin``,
prescribed axial displacement on ``zmax`` and confining pressure on the lateral faces, starting from the
isotropic stress ``-confining``; its history columns are those of
:func:`multiscale.material_point.drive` (volume averages), so the two can be compared column by column.

:func:`biaxial_weak_square` is the plane-strain biaxial specimen with a weak square used by the Newton
tests and the stability suite (a heterogeneous boundary value problem with real plastic zones).
"""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

from .. import parameters as par
from ..constitutive import invariants as inv
from ..constitutive.drucker_prager import DruckerPrager
from .mesh import box, cells_in_box, rectangle
from .newton import LoadStepper, NewtonOptions, StepperOptions
from .problem import Dirichlet, History, MechanicsProblem, Traction
from .quadrature import Region
from . import compat

PATHS = ("triaxial_compression", "triaxial_extension", "true_triaxial", "plane_strain")


def specimen(model, law, path: str, confining: float, axial_strain: float, b: float | None = None,
             cells=(1, 1, 1), cell="hexahedron", degree=1, dim=3, comm=MPI.COMM_WORLD, size=(1.0, 1.0, 1.0),
             **kw) -> MechanicsProblem:
    """A :class:`MechanicsProblem` for ``path``; the axial direction is the last coordinate. In 2D
    (``dim=2``) the specimen is in plane strain (out-of-plane z strain zero) and the path must be
    ``plane_strain`` or ``triaxial_compression`` (both then mean: lateral x confined, axial y)."""
    if path not in PATHS:
        raise ValueError(f"unknown path {path!r}; one of {PATHS}")
    if dim == 3:
        mesh = box(comm, [0, 0, 0], list(size), list(cells), cell)
        ax, lat = "z", ["x", "y"]
    else:
        mesh = rectangle(comm, [0, 0], list(size[:2]), list(cells[:2]), cell)
        ax, lat = "y", ["x"]
    H = size[dim - 1]
    idx = {"x": 0, "y": 1, "z": 2}
    bcs = [Dirichlet(f"{a}min", idx[a]) for a in lat + [ax]]
    bcs.append(Dirichlet(f"{ax}max", idx[ax], History(axial_strain * H, ramp=True)))
    pc = History(confining)
    tr, follow = [Traction("xmax", pressure=pc)], []
    if dim == 3:
        if path in ("triaxial_compression", "triaxial_extension"):
            tr.append(Traction("ymax", pressure=pc))
        elif path == "true_triaxial":
            follow.append(("ymax", float(b)))
        elif path == "plane_strain":
            bcs.append(Dirichlet("ymax", 1))
    nc = compat.num_owned_cells(mesh)
    pb = MechanicsProblem(mesh, [Region("all", np.arange(nc), model, law)], dirichlet=bcs, tractions=tr,
                          follow=follow, degree=degree, axis=dim - 1, **kw)
    s0 = np.zeros(6)
    s0[:3] = -confining
    pb.qmap.set_initial_stress(s0)
    return pb


def biaxial_weak_square(n: int = 8, top: float = -0.02, law_weak=None, law_sand=None, model=None,
                        comm=MPI.COMM_WORLD) -> MechanicsProblem:
    """Plane-strain biaxial specimen 1 x 2 (x by y) with a weak square, as a :class:`MechanicsProblem`.

    Units SI (m, Pa), stresses and strains tension positive. The mesh is ``n x 2n`` quadrilaterals on
    ``[0, 1] x [0, 2]``; the cells inside the box ``[0, 0.75] - [0.25, 1.0]`` form region ``"weak"``
    (law ``law_weak``, default ``par.Constant(0.8, 0.2)``: friction eta 0.8, dilatancy beta 0.2), the
    rest region ``"sand"`` (``law_sand``, default ``par.Constant(1.1, 0.3)``), in that order, both with
    the one ``model`` (default ``DruckerPrager(E=40e6 Pa, nu=0.2)``). Rough platens: ``ymin`` fixed in
    x and y, ``ymax`` fixed in x and moved in y by ``top`` (m, negative = compression) ramped linearly
    over t in [0, 1]; 100 kPa pressure on ``xmin`` and ``xmax``; initial stress -100 kPa isotropic.
    Boundary conditions in the order ymin x, ymin y, ymax x, ymax y."""
    mesh = rectangle(comm, [0, 0], [1, 2], [n, 2 * n], "quadrilateral")
    nc = compat.num_owned_cells(mesh)
    weak = cells_in_box(mesh, [0, 0.75], [0.25, 1.0])
    weak = weak[weak < nc]
    m = model if model is not None else DruckerPrager(40e6, 0.2)
    law_weak = law_weak if law_weak is not None else par.Constant(0.8, 0.2)
    law_sand = law_sand if law_sand is not None else par.Constant(1.1, 0.3)
    regs = [Region("weak", weak, m, law_weak), Region("sand", np.setdiff1d(np.arange(nc), weak), m, law_sand)]
    bcs = [Dirichlet("ymin", 0), Dirichlet("ymin", 1), Dirichlet("ymax", 0),
           Dirichlet("ymax", 1, History(top, ramp=True))]
    tr = [Traction("xmin", pressure=History(100e3)), Traction("xmax", pressure=History(100e3))]
    pb = MechanicsProblem(mesh, regs, dirichlet=bcs, tractions=tr)
    pb.qmap.set_initial_stress(np.array([-1e5, -1e5, -1e5, 0, 0, 0]))
    return pb


def element_drive(model, law, path: str, confining: float, axial_strain: float, steps: int,
                  b: float | None = None, newton: NewtonOptions | None = None, **kw) -> dict:
    """Same arguments and columns as :func:`multiscale.material_point.drive`, on an FE specimen."""
    from ..materials import dp_equivalent
    from ..constitutive.matsuoka_nakai import MatsuokaNakai
    name = "matsuoka_nakai" if isinstance(model, MatsuokaNakai) else "drucker_prager"
    pb = specimen(model, law, path, confining, axial_strain, b, **kw)
    st = LoadStepper(pb, newton or NewtonOptions(), StepperOptions(dt=1.0 / steps))
    rows = []

    def record(step, its, res=None):
        q = pb.qmap
        rows.append((step, q.average("strain"), q.average("stress"), q.average("friction"),
                     q.average("dilatancy"), q.average("gamma_p"), its,
                     [] if res is None else list(res.residuals)))

    record(0, 0)
    st.on_step = lambda step, t, res: record(step, res.iterations, res)
    st.run(1.0)
    E = np.array([r[1] for r in rows])
    S = np.array([r[2] for r in rows])
    mu, beta = dp_equivalent(name, np.array([r[3] for r in rows]), np.array([r[4] for r in rows]))
    return {
        "step": np.array([r[0] for r in rows]),
        "eps_xx": E[:, 0], "eps_yy": E[:, 1], "eps_zz": E[:, 2],
        "sig_xx": S[:, 0], "sig_yy": S[:, 1], "sig_zz": S[:, 2],
        "p": inv.pressure(S), "q": inv.q_invariant(S), "eps_v": inv.volumetric_strain(E),
        "eps_s": inv.deviatoric_strain(E), "stress_ratio": inv.stress_ratio(S), "mu": mu, "beta": beta,
        "gamma_p": np.array([r[5] for r in rows]), "newton_iterations": np.array([r[6] for r in rows]),
        "residuals": [r[7] for r in rows], "cutbacks": st.cutbacks, "problem": pb,
        "stress_full": S, "strain_full": E,
    }
