"""The spin increment at the quadrature points (``QuadratureMap.track_spin``), against closed forms.

An affine displacement ``u = G x`` has ``grad u = G`` everywhere, on any mesh of P1/Q1 (or P2) elements,
so every Gauss point's spin must be ``skew(G)`` (plane strain: the x-y block's ``W_xy`` alone; the
out-of-plane entries are zero) to round-off. The meshes' interior nodes are moved randomly, so a wrong
map from reference to physical gradients would show. Tolerance 1e-14 absolute on entries of size ~1e-2
(measured: at most 2e-17 here; the gradient is a sum of a few nodal terms of size |G| x, so the
round-off is a few eps x |G|). The FE problem binds the spin source of a law that asks for it
(``wants_spin``/``bind_spin``): the law below records what its points get at every commit (a real
parameter law, Constant friction and dilatancy; no DEM).
"""
import numpy as np
import pytest

pytest.importorskip("dolfinx")
from mpi4py import MPI

from multiscale import parameters as par
from multiscale.constitutive.drucker_prager import DruckerPrager
from multiscale.fem import compat
from multiscale.fem.mesh import box, rectangle
from multiscale.fem.problem import MechanicsProblem
from multiscale.fem.quadrature import Region, skew_matrices

TOL = 1e-14


class SpinRecordingLaw(par.Constant):
    """Constant parameters; records the spin its points get at every update (``wants_spin``)."""

    wants_spin = True

    def __init__(self):
        super().__init__(2.5, 0.0)
        self.seen, self.source = [], None

    def bind_spin(self, source):
        self.source = source

    def update(self, strain, stress, gamma_p, friction, dilatancy):
        W = np.asarray(self.source())
        assert W.shape == (len(strain), 3, 3)
        self.seen.append(W.copy())
        return friction, dilatancy


def _distort(mesh, amp=0.12, seed=3):
    x = mesh.geometry.x
    gd = compat.gdim(mesh)
    inner = np.all((x[:, :gd] > 1e-9) & (x[:, :gd] < 1 - 1e-9), axis=1)
    rng = np.random.default_rng(seed)
    x[inner, :gd] += amp * (rng.random((inner.sum(), gd)) - 0.5) / 2


def _problem(mesh, degree=1):
    nc = compat.num_owned_cells(mesh)
    law = SpinRecordingLaw()
    pb = MechanicsProblem(mesh, [Region("all", np.arange(nc), DruckerPrager(40e6, 0.25), law)], degree=degree)
    return pb, law


def _set_affine(pb, G):
    gd = pb.gdim
    pb.u.interpolate(lambda x: np.asarray(G, float)[:gd, :gd] @ x[:gd])
    pb.u.x.scatter_forward()


def _commit(pb, G):
    _set_affine(pb, G)
    pb.qmap.update(pb.u)
    pb.commit()


def _skew(G):
    G = np.asarray(G, float)
    return 0.5 * (G - G.T)


G1 = np.array([[1.0e-3, 4.0e-3, -2.0e-3], [-1.0e-3, -3.0e-3, 5.0e-3], [7.0e-3, 2.0e-3, 1.5e-3]])
G2 = np.array([[-2.0e-3, 1.0e-2, 3.0e-3], [6.0e-3, 2.0e-3, -1.0e-3], [-4.0e-3, 8.0e-3, 0.0]])


@pytest.mark.parametrize("dim, cell, degree", [(2, "quadrilateral", 1), (2, "triangle", 1), (2, "quadrilateral", 2),
                                               (3, "hexahedron", 1), (3, "tetrahedron", 1)])
def test_affine_displacement_gives_skew_of_its_gradient(dim, cell, degree):
    """u = G1 x, then u = G2 x: the two commits give skew(G1) and skew(G2 - G1) at every point (2D: the
    x-y block of G, so W_xy only; 3D: all three components)."""
    if dim == 2:
        mesh = rectangle(MPI.COMM_WORLD, [0, 0], [1, 1], [3, 2], cell)
    else:
        mesh = box(MPI.COMM_WORLD, [0, 0, 0], [1, 1, 1], [2, 2, 2], cell)
    _distort(mesh)
    pb, law = _problem(mesh, degree)
    _commit(pb, G1)
    _commit(pb, G2)
    for W, G in zip(law.seen, (G1, G2 - G1)):
        expect = _skew(G)
        if dim == 2:   # plane strain: the displacement has no z component, no z dependence
            expect[2, :] = expect[:, 2] = 0.0
            assert np.count_nonzero(expect) == 2
        assert W.shape[0] == pb.qmap.n and pb.qmap.n > 0
        assert np.max(np.abs(W - expect)) < TOL, np.max(np.abs(W - expect))
        assert np.max(np.abs(W + np.transpose(W, (0, 2, 1)))) == 0.0   # exactly skew


def test_restore_measures_the_next_spin_from_the_checkpoint():
    """Commit G1, checkpoint, commit G2, restore the checkpoint, commit G2 again: the last spin is skew(G2 - G1)
    (from the checkpoint's displacement), not 0 (from the discarded G2 state)."""
    mesh = rectangle(MPI.COMM_WORLD, [0, 0], [1, 1], [2, 2], "quadrilateral")
    pb, law = _problem(mesh)
    _commit(pb, G1)
    ck = pb.checkpoint()
    _commit(pb, G2)
    pb.restore(ck)
    _commit(pb, G2)
    expect = _skew(G2 - G1)
    expect[2, :] = expect[:, 2] = 0.0
    assert np.max(np.abs(law.seen[-1] - expect)) < TOL
    assert np.max(np.abs(law.seen[-1])) > 4e-4   # |W_xy| = 5e-4; the check can fail: the discarded state would give 0


def test_no_spin_is_tracked_without_a_law_that_asks():
    """The default path: no law wants the spin, nothing is compiled or evaluated."""
    mesh = rectangle(MPI.COMM_WORLD, [0, 0], [1, 1], [2, 2], "quadrilateral")
    nc = compat.num_owned_cells(mesh)
    pb = MechanicsProblem(mesh, [Region("all", np.arange(nc), DruckerPrager(40e6, 0.25), par.Constant(2.5, 0.0))])
    _commit(pb, G1)
    assert pb.qmap.spin_increment is None and pb.qmap._spin_expr is None


def test_skew_matrices_layout():
    """(W_yz, W_xz, W_xy) rows -> skew 3x3 matrices."""
    W = skew_matrices([[1.0, 2.0, 3.0]])[0]
    assert np.array_equal(W, np.array([[0.0, 3.0, 2.0], [-3.0, 0.0, 1.0], [-2.0, -1.0, 0.0]]))
