"""Constitutive state at the quadrature points, in the style of bleyerj/dolfinx_materials.

:class:`QuadratureMap` owns, for every Gauss point of the **owned** cells of this rank (point
``i = c * nq + k`` for local cell ``c`` and rule point ``k``), the committed state of the last
converged step and the trial state of the current Newton iterate:

=============  =========  =================================================================
``strain``     (n, 6)     total strain from the reference configuration, Mandel, tension +
``stress``     (n, 6)     Cauchy stress [Pa], Mandel, tension positive (includes the initial stress)
``eps_p``      (n, 6)     plastic strain
``gamma_p``    (n,)       accumulated plastic deviatoric strain (sum of dgamma)
``friction``   (n,)       per-point friction (DP eta; MN phi [rad])
``dilatancy``  (n,)       per-point dilatancy (DP beta; MN psi [rad])
``tangent``    (n, 6, 6)  consistent tangent of the last return map [Pa]
=============  =========  =================================================================

The points are grouped into regions (cell tags), each with its own return map (``model``) and
parameter law. :meth:`update` evaluates the strain of a displacement field at all points with one
compiled ``fem.Expression`` and calls each region's return map **once** on all its points;
:meth:`advance` commits the trial state and calls the per-point parameter hook. Stress and tangent are
copied into quadrature-space functions (``sigma``, ``tangent_q``) used by the residual and Jacobian.

The spin (:meth:`track_spin`, asked for by a law with ``wants_spin``, e.g. sheared YADE cells given
``cell_spin = true``): at every commit the same points get ``spin_increment`` (n, 3, 3), the skew part
``W = (grad du - grad du^T)/2`` of the converged step's displacement increment, evaluated where the strain
is (one more compiled expression, evaluated once per commit). Plane strain: only ``W_xy = -W_yx``.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI

from ..constitutive.tensors import from_mandel
from . import compat

SQ2 = np.sqrt(2.0)
STATE = ("strain", "stress", "eps_p", "gamma_p", "friction", "dilatancy", "tangent")


def mandel_strain(u, gdim: int):
    """UFL Mandel 6-vector of the small strain of ``u``; plane strain (zz = yz = xz = 0) in 2D."""
    e = ufl.sym(ufl.grad(u))
    if gdim == 3:
        return ufl.as_vector([e[0, 0], e[1, 1], e[2, 2], SQ2 * e[1, 2], SQ2 * e[0, 2], SQ2 * e[0, 1]])
    return ufl.as_vector([e[0, 0], e[1, 1], 0.0, 0.0, 0.0, SQ2 * e[0, 1]])


def skew_vector(u, gdim: int):
    """UFL ``(W_yz, W_xz, W_xy)`` of the skew part ``W = (grad u - grad u^T)/2`` of ``u``'s gradient (the
    small-strain rotation); plane strain: ``(0, 0, W_xy)``."""
    g = ufl.grad(u)
    w = 0.5 * (g - ufl.transpose(g))
    if gdim == 3:
        return ufl.as_vector([w[1, 2], w[0, 2], w[0, 1]])
    return ufl.as_vector([0.0, 0.0, w[0, 1]])


def skew_matrices(w) -> np.ndarray:
    """The skew 3x3 matrices (n, 3, 3) of ``(W_yz, W_xz, W_xy)`` rows (n, 3): ``W[i, j] = -W[j, i]``."""
    w = np.asarray(w, float).reshape(-1, 3)
    W = np.zeros((w.shape[0], 3, 3))
    for k, (i, j) in enumerate(((1, 2), (0, 2), (0, 1))):
        W[:, i, j] = w[:, k]
        W[:, j, i] = -w[:, k]
    return W


@dataclass
class Region:
    """Cells of one material: ``points`` are indices into the point arrays of the map."""

    name: str
    cells: np.ndarray
    model: Any
    law: Any
    points: np.ndarray = field(default=None)


class QuadratureMap:
    def __init__(self, mesh, degree: int, regions: list[Region]):
        self.mesh = mesh
        self.gdim = compat.gdim(mesh)
        self.degree = degree
        self.X, self.w_ref = compat.quadrature_rule(mesh, degree)
        self.nq = len(self.w_ref)
        self.ncells = compat.num_owned_cells(mesh)
        self.n = self.ncells * self.nq
        self.comm = mesh.comm
        self.cells = np.arange(self.ncells, dtype=np.int32)

        self.Q6 = compat.quadrature_space(mesh, degree, 6)
        self.Q36 = compat.quadrature_space(mesh, degree, 36)
        self.sigma = fem.Function(self.Q6, name="stress_q")
        self.tangent_q = fem.Function(self.Q36, name="tangent_q")
        # point i -> block dof of the quadrature spaces (do not assume the identity layout)
        self._dof = compat.cell_dofs(self.Q6)[: self.ncells].reshape(-1).astype(np.int64)
        assert self._dof.size == self.n
        self._dof36 = compat.cell_dofs(self.Q36)[: self.ncells].reshape(-1).astype(np.int64)

        # integration weight of every point: w_k |det J|
        detJ = ufl.JacobianDeterminant(mesh)
        ex = compat.expression(abs(detJ), self.X)
        self.dV = compat.eval_expression(ex, mesh, self.cells).reshape(-1) * np.tile(self.w_ref, self.ncells)

        self.regions = regions
        covered = np.zeros(self.ncells, int)
        for r in regions:
            c = np.asarray(r.cells, np.int64)
            c = c[c < self.ncells]
            r.cells = c
            covered[c] += 1
            r.points = (c[:, None] * self.nq + np.arange(self.nq)[None, :]).reshape(-1)
        if np.any(covered != 1):
            bad = int(np.sum(covered != 1))
            raise ValueError(f"{bad} cells belong to no region or to more than one region")

        n = self.n
        self.committed = {
            "strain": np.zeros((n, 6)), "stress": np.zeros((n, 6)), "eps_p": np.zeros((n, 6)),
            "gamma_p": np.zeros(n), "friction": np.zeros(n), "dilatancy": np.zeros(n),
            "tangent": np.zeros((n, 6, 6)),
        }
        for r in regions:
            # a law whose calls are collective over MPI ranks (DEM cells shared by a region) is called
            # on every rank, also where the region has no points
            if r.points.size == 0 and not getattr(r.law, "collective", False):
                continue
            f, d = r.law.initial(r.points.size)
            self.committed["friction"][r.points] = f
            self.committed["dilatancy"][r.points] = d
            self.committed["tangent"][r.points] = r.model.elastic.C
        self.trial = {k: v.copy() for k, v in self.committed.items()}
        self.plastic = np.zeros(n, bool)
        self._strain_expr = None
        self._spin_expr = self._rotation = None   # track_spin
        self.spin_increment = None
        self.timers = {"strain": 0.0, "return_map": 0.0, "copy": 0.0}
        self._push(self.committed)

    # -- geometry --------------------------------------------------------------------------------
    def coordinates(self) -> np.ndarray:
        """Physical coordinates (n, gdim) of the points."""
        ex = compat.expression(ufl.SpatialCoordinate(self.mesh), self.X)
        return compat.eval_expression(ex, self.mesh, self.cells).reshape(self.n, -1)

    def global_point_ids(self) -> np.ndarray:
        """Global index (n,) of the local points: global cell index * nq + k. The cell numbering
        depends on the partition (use :meth:`coordinates` to match points across runs)."""
        start = self.mesh.topology.index_map(self.mesh.topology.dim).local_range[0]
        return ((start + np.arange(self.ncells))[:, None] * self.nq + np.arange(self.nq)).reshape(-1)

    # -- state -----------------------------------------------------------------------------------
    def set_initial_stress(self, stress: np.ndarray):
        """Initial (e.g. geostatic) stress (n, 6) or (6,): in equilibrium with the loads at t = 0."""
        s = np.broadcast_to(np.asarray(stress, float), (self.n, 6))
        self.committed["stress"][:] = s
        self.trial["stress"][:] = s
        self._push(self.committed)

    def set_parameters(self, friction=None, dilatancy=None, points=None):
        """Overwrite committed per-point friction/dilatancy (all points or ``points``)."""
        idx = slice(None) if points is None else points
        if friction is not None:
            self.committed["friction"][idx] = friction
        if dilatancy is not None:
            self.committed["dilatancy"][idx] = dilatancy
        for k in ("friction", "dilatancy"):
            self.trial[k][:] = self.committed[k]

    def compile_strain(self, u):
        self._strain_expr = compat.expression(mandel_strain(u, self.gdim), self.X)

    def track_spin(self, u):
        """From now on, every commit sets ``spin_increment`` (n, 3, 3): ``skew(grad du)`` of the step at
        the points (module docstring), ``du`` = ``u`` now minus ``u`` at the previous commit (or now)."""
        self._spin_expr = compat.expression(skew_vector(u, self.gdim), self.X)
        self._rotation = self._eval_rotation()
        self.spin_increment = np.zeros((self.n, 3, 3))

    def _eval_rotation(self) -> np.ndarray:
        return compat.eval_expression(self._spin_expr, self.mesh, self.cells).reshape(self.n, 3)

    def eval_strain(self) -> np.ndarray:
        return compat.eval_expression(self._strain_expr, self.mesh, self.cells).reshape(self.n, 6)

    def update(self, u=None, tangent=True):
        """Trial state for the current displacement: strain at all points, one return map per region."""
        import time
        if u is not None and self._strain_expr is None:
            self.compile_strain(u)
        t0 = time.perf_counter()
        eps = self.eval_strain()
        t1 = time.perf_counter()
        c, tr = self.committed, self.trial
        deps = eps - c["strain"]
        tr["strain"][:] = eps
        for r in self.regions:
            p = r.points
            if p.size == 0:      # a region with no cells on this rank
                continue
            res = r.model.integrate(c["stress"][p], deps[p], c["friction"][p], c["dilatancy"][p],
                                    tangent=tangent)
            tr["stress"][p] = res.stress
            tr["eps_p"][p] = c["eps_p"][p] + res.deps_p
            tr["gamma_p"][p] = c["gamma_p"][p] + res.dgamma
            if tangent:
                tr["tangent"][p] = res.tangent
            self.plastic[p] = res.plastic
        t2 = time.perf_counter()
        self._push(tr)
        t3 = time.perf_counter()
        self.timers["strain"] += t1 - t0
        self.timers["return_map"] += t2 - t1
        self.timers["copy"] += t3 - t2

    def _push(self, st):
        a = self.sigma.x.array.reshape(-1, 6)
        a[self._dof] = st["stress"]
        b = self.tangent_q.x.array.reshape(-1, 36)
        b[self._dof36] = st["tangent"].reshape(-1, 36)

    @contextlib.contextmanager
    def elastic_tangent(self):
        """Within the block the tangent field the forms read holds every region's elastic stiffness
        (the initial-stiffness iterations of :class:`multiscale.fem.newton.ElasticFallback`); the
        previous tangent is put back on exit."""
        b = self.tangent_q.x.array.reshape(-1, 36)
        saved = b.copy()
        for reg in self.regions:
            b[self._dof36[reg.points]] = reg.model.elastic.C.reshape(36)
        try:
            yield
        finally:
            b[:] = saved

    def advance(self, hook=True):
        """Commit the trial state of a converged step, then update friction and dilatancy per region."""
        for k in STATE:
            self.committed[k][:] = self.trial[k]
        if self._spin_expr is not None:   # the step's spin, from the converged u (the trial state's)
            rot = self._eval_rotation()
            self.spin_increment = skew_matrices(rot - self._rotation)
            self._rotation = rot
        if hook:
            c = self.committed
            for r in self.regions:
                p = r.points
                if p.size == 0 and not getattr(r.law, "collective", False):
                    continue
                f, d = r.law.update(c["strain"][p], c["stress"][p], c["gamma_p"][p],
                                    c["friction"][p], c["dilatancy"][p])
                c["friction"][p] = f
                c["dilatancy"][p] = d
            for k in ("friction", "dilatancy"):
                self.trial[k][:] = c[k]

    def checkpoint(self) -> dict:
        return {k: v.copy() for k, v in self.committed.items()}

    def restore(self, ck: dict):
        """Put back a :meth:`checkpoint`. With :meth:`track_spin` the displacement the spin expression reads
        must already hold the checkpoint's (as :meth:`multiscale.fem.problem.MechanicsProblem.restore`
        does): the next step's spin is measured from it."""
        for k in STATE:
            self.committed[k][:] = ck[k]
            self.trial[k][:] = ck[k]
        if self._spin_expr is not None:
            self._rotation = self._eval_rotation()
        self._push(self.committed)

    # -- reductions (global, deterministic order within a rank) -----------------------------------
    def volume(self) -> float:
        return self.comm.allreduce(float(self.dV.sum()))

    def average(self, name: str, state="committed") -> np.ndarray:
        """Volume average over the whole mesh (all ranks) of a state array."""
        a = getattr(self, state)[name]
        loc = np.tensordot(self.dV, a, axes=(0, 0))
        tot = np.asarray(self.comm.allreduce(np.asarray(loc, float)))
        return tot / self.volume()

    def cell_average(self, a: np.ndarray) -> np.ndarray:
        """Per owned cell average of a point array (n, ...) -> (ncells, ...)."""
        w = self.dV.reshape(self.ncells, self.nq)
        a = a.reshape((self.ncells, self.nq) + a.shape[1:])
        return np.einsum("cq,cq...->c...", w, a) / w.sum(1).reshape((-1,) + (1,) * (a.ndim - 2))

    def max_strain_increment(self) -> float:
        """The largest absolute principal value of the step's strain increment (trial - committed) over
        all points of all ranks [-]: what a DEM cell driven by a point would be strained in this step."""
        d = self.trial["strain"] - self.committed["strain"]
        loc = float(np.abs(np.linalg.eigvalsh(from_mandel(d))).max()) if self.n else 0.0
        return float(self.comm.allreduce(loc, op=MPI.MAX))

    def global_counts(self) -> dict:
        return {"points": self.comm.allreduce(self.n),
                "plastic_points": self.comm.allreduce(int(self.plastic.sum()))}
