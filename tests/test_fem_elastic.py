"""Elastic checks of the FE discretisation: patch test and uniaxial closed forms (2D and 3D, P1/P2).

The material is Drucker-Prager with a friction far above the mobilised stress ratio, so every point
stays elastic (asserted). Exact answers of linear elasticity are reproduced to round-off: tolerances
1e-9 relative leave a margin of ~1e5 over the Newton tolerance (1e-10 relative residual, one
iteration for a linear problem) times the condition number of these tiny meshes.
"""
import numpy as np
import pytest

pytest.importorskip("dolfinx")
from mpi4py import MPI

from multiscale import parameters as par
from multiscale.constitutive.drucker_prager import DruckerPrager
from multiscale.fem import compat
from multiscale.fem.mesh import box, rectangle
from multiscale.fem.newton import LoadStepper, NewtonOptions, StepperOptions
from multiscale.fem.problem import Dirichlet, History, MechanicsProblem, Traction
from multiscale.fem.quadrature import Region

E, NU = 40e6, 0.25


def _problem(mesh, bcs, tractions, degree=1, s0=None):
    nc = compat.num_owned_cells(mesh)
    pb = MechanicsProblem(mesh, [Region("all", np.arange(nc), DruckerPrager(E, NU), par.Constant(2.5, 0.0))],
                          dirichlet=bcs, tractions=tractions, degree=degree)
    if s0 is not None:
        pb.qmap.set_initial_stress(s0)
    return pb


def _run(pb, steps=1):
    st = LoadStepper(pb, NewtonOptions(), StepperOptions(dt=1.0 / steps))
    st.run(1.0)
    assert not pb.qmap.plastic.any()
    return st


def _distort(mesh, amp=0.12, seed=1):
    """Move interior nodes randomly (the patch must still be passed exactly)."""
    x = mesh.geometry.x
    gd = compat.gdim(mesh)
    inner = np.all((x[:, :gd] > 1e-9) & (x[:, :gd] < 1 - 1e-9), axis=1)
    rng = np.random.default_rng(seed)
    x[inner, :gd] += amp * (rng.random((inner.sum(), gd)) - 0.5) / 2


@pytest.mark.parametrize("cell", ["hexahedron", "tetrahedron"])
def test_patch_3d_uniform_stress_exact_reactions(cell):
    """Normal tractions (t_x, t_y, t_z) on the max faces, rollers on the min faces, distorted interior
    nodes: stress uniform at every Gauss point and reactions = -t A exactly."""
    mesh = box(MPI.COMM_WORLD, [0, 0, 0], [1, 1, 1], [2, 2, 2], cell)
    _distort(mesh)
    t = np.array([-100e3, -120e3, -150e3])
    bcs = [Dirichlet(f"{a}min", i) for i, a in enumerate("xyz")]
    tr = [Traction(f"{a}max", pressure=History(-t[i])) for i, a in enumerate("xyz")]
    pb = _problem(mesh, bcs, tr)
    _run(pb)
    s = pb.qmap.committed["stress"]
    expect = np.array([t[0], t[1], t[2], 0, 0, 0])
    assert np.abs(s - expect).max() / 150e3 < 1e-9
    f = pb.boundary_forces()
    for i, a in enumerate("xyz"):
        assert abs(f[f"{a}min"][i] + t[i]) / 150e3 < 1e-9      # int sigma n ds, n = -e_i
        assert abs(f[f"{a}max"][i] - t[i]) / 150e3 < 1e-9
    # strain uniform too, equal to the compliance times the stress
    eps = pb.qmap.committed["strain"]
    assert np.abs(eps - DruckerPrager(E, NU).elastic.strain(expect[None])).max() < 1e-9 * 150e3 / E


@pytest.mark.parametrize("cell", ["quadrilateral", "triangle"])
def test_patch_plane_strain(cell):
    mesh = rectangle(MPI.COMM_WORLD, [0, 0], [1, 1], [3, 3], cell)
    _distort(mesh)
    bcs = [Dirichlet("xmin", 0), Dirichlet("ymin", 1)]
    tr = [Traction("xmax", pressure=History(80e3)), Traction("ymax", pressure=History(130e3))]
    pb = _problem(mesh, bcs, tr)
    _run(pb)
    s = pb.qmap.committed["stress"]
    szz = NU * (-80e3 - 130e3)      # plane strain: sigma_zz = nu (sigma_xx + sigma_yy)
    expect = np.array([-80e3, -130e3, szz, 0, 0, 0])
    assert np.abs(s - expect).max() / 130e3 < 1e-9
    f = pb.boundary_forces()
    assert abs(f["ymin"][1] - 130e3) / 130e3 < 1e-9    # force per unit thickness, n = -e_y
    assert abs(f["xmin"][0] - 80e3) / 130e3 < 1e-9


@pytest.mark.parametrize("cell,degree", [("hexahedron", 1), ("tetrahedron", 2), ("hexahedron", 2)])
def test_uniaxial_3d_closed_form(cell, degree):
    """Top face displaced by -d, rollers below, free flanks, on top of an isotropic prestress p0:
    Delta sigma_zz = E d/H, Delta eps_xx = nu d/H, reaction = sigma_zz A."""
    p0, H, d = 200e3, 2.0, 2e-4
    mesh = box(MPI.COMM_WORLD, [0, 0, 0], [1, 1, H], [2, 2, 3], cell)
    bcs = [Dirichlet("xmin", 0), Dirichlet("ymin", 1), Dirichlet("zmin", 2),
           Dirichlet("zmax", 2, History(-d, ramp=True))]
    tr = [Traction("xmax", pressure=History(p0)), Traction("ymax", pressure=History(p0))]
    pb = _problem(mesh, bcs, tr, degree=degree, s0=np.array([-p0, -p0, -p0, 0, 0, 0]))
    _run(pb, steps=2)
    szz = -p0 - E * d / H
    s = pb.qmap.committed["stress"]
    assert np.abs(s[:, 2] - szz).max() / abs(szz) < 1e-9
    assert np.abs(pb.qmap.committed["strain"][:, 0] - NU * d / H).max() / (NU * d / H) < 1e-9
    assert abs(pb.boundary_forces()["zmax"][2] - szz * 1.0) / abs(szz) < 1e-9


@pytest.mark.parametrize("cell,degree", [("quadrilateral", 1), ("triangle", 2)])
def test_uniaxial_plane_strain_closed_form(cell, degree):
    """eps_zz = 0: Delta sigma_yy = E/(1 - nu^2) d/H, Delta eps_xx = nu/(1 - nu) d/H."""
    p0, H, d = 100e3, 1.0, 1e-4
    mesh = rectangle(MPI.COMM_WORLD, [0, 0], [1, H], [2, 2], cell)
    bcs = [Dirichlet("xmin", 0), Dirichlet("ymin", 1), Dirichlet("ymax", 1, History(-d, ramp=True))]
    tr = [Traction("xmax", pressure=History(p0))]
    pb = _problem(mesh, bcs, tr, degree=degree, s0=np.array([-p0, -p0, -p0, 0, 0, 0]))
    _run(pb)
    syy = -p0 - E / (1 - NU ** 2) * d / H
    s = pb.qmap.committed["stress"]
    assert np.abs(s[:, 1] - syy).max() / abs(syy) < 1e-9
    assert np.abs(s[:, 2] - (-p0 - NU * E / (1 - NU ** 2) * d / H)).max() / abs(syy) < 1e-9
    exx = NU / (1 - NU) * d / H
    assert np.abs(pb.qmap.committed["strain"][:, 0] - exx).max() / exx < 1e-9
