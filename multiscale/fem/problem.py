"""Small-strain quasi-static mechanics on dolfinx with the constitutive state at quadrature points.

3D (hexahedra, tetrahedra) and 2D plane strain (quadrilaterals, triangles), Lagrange P1/Q1 by default
or P2/Q2 (``degree=2``), quadrature degree consistent with the element (:func:`default_quadrature_degree`).

Loads are functions of a pseudo-time ``t`` (:class:`History`): prescribed displacement components on
named boundaries (``Dirichlet``; fixed and roller supports are the constant-zero case), pressures or
traction vectors on boundaries (``Traction``), a body force, and an initial stress in equilibrium with the
loads at ``t = 0`` (isotropic or geostatic). The residual is

    R(u; v) = int sigma(u) : eps(v) dx - int b . v dx - sum_k int t_k . v ds_k

with ``sigma`` the quadrature-space stress of :class:`~multiscale.fem.quadrature.QuadratureMap` and the
Jacobian uses its consistent tangent. Newton and load stepping live in :mod:`multiscale.fem.newton`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import ufl
import dolfinx
import dolfinx.fem.petsc
import dolfinx.mesh
from dolfinx import fem
from petsc4py import PETSc

from . import compat
from .mesh import AXES, boundary_facets
from .quadrature import QuadratureMap, Region, mandel_strain


def default_quadrature_degree(cell: str, degree: int) -> int:
    """Full integration of the stiffness: 2 per direction for Q1 (2x2x2 Gauss points), 4 for Q2 (3x3x3);
    simplices: 1 point for P1 (constant strain), degree 2 for P2."""
    if cell in ("hexahedron", "quadrilateral"):
        return 2 * degree
    return max(1, 2 * (degree - 1))


class History:
    """A scalar load factor of pseudo-time: constant, a linear ramp 0 -> ``value`` over t in [0, 1], or
    piecewise linear through ``(times, values)`` (constant beyond the ends)."""

    def __init__(self, value=None, times=None, values=None, ramp=False):
        if times is not None:
            self.times, self.values = np.asarray(times, float), np.asarray(values, float)
        elif ramp:
            self.times, self.values = np.array([0.0, 1.0]), np.array([0.0, float(value)])
        else:
            self.times, self.values = np.array([0.0]), np.array([float(value)])

    @classmethod
    def constant(cls, v):
        return cls(v)

    #: beyond the last time, continue the last segment linearly instead of holding its value (set by the
    #: fem kind's path following, whose load factor may pass t = 1 within a step's iterations; a held value
    #: would make the load rate dR/dt vanish there)
    extend: bool = False

    def __call__(self, t: float) -> float:
        if self.times.size == 1:
            return float(self.values[0])
        if self.extend and t > self.times[-1]:
            slope = (self.values[-1] - self.values[-2]) / (self.times[-1] - self.times[-2])
            return float(self.values[-1] + slope * (t - self.times[-1]))
        return float(np.interp(t, self.times, self.values))


@dataclass
class Dirichlet:
    """Prescribed displacement component ``component`` (0, 1, 2) on ``boundary``; value [m] of time."""

    boundary: str
    component: int
    value: History = field(default_factory=lambda: History(0.0))


@dataclass
class Traction:
    """Surface load on ``boundary``: a pressure [Pa] (compression positive, acting along -n) and/or a
    traction vector [Pa] (one History per component)."""

    boundary: str
    pressure: History | None = None
    vector: Sequence[History] | None = None


class MechanicsProblem:
    """Assembles residual and consistent tangent; owns ``u``, the quadrature map and the linear solver.

    ``set_time(t)`` sets every load to its value at ``t``; ``checkpoint()`` / ``restore()`` save and
    reset ``u`` and the committed point state; ``commit()`` accepts a converged step (and calls the
    per-point parameter hook of every region).
    """

    def __init__(self, mesh, regions: list[Region], *, degree: int = 1, quadrature_degree: int | None = None,
                 dirichlet: Sequence[Dirichlet] = (), tractions: Sequence[Traction] = (),
                 body_force: Sequence[History] | None = None, facet_tags=None,
                 linear_solver: str = "direct", linear_rtol: float = 1e-12, watch: Sequence[str] = (),
                 follow: Sequence[tuple[str, float]] = (), axis: int | None = None, minor: int = 0):
        self.mesh = mesh
        self.comm = mesh.comm
        self.gdim = gd = compat.gdim(mesh)
        self.fdim = compat.tdim(mesh) - 1
        self.cell = compat.cell_name(mesh)
        self.degree = degree
        self.qdeg = quadrature_degree or default_quadrature_degree(self.cell, degree)
        self.V = compat.lagrange_vector_space(mesh, degree)
        self.u = fem.Function(self.V, name="displacement")
        self.du = fem.Function(self.V, name="increment")
        self.qmap = QuadratureMap(mesh, self.qdeg, regions)
        self.qmap.compile_strain(self.u)
        self._bind_spin(regions)
        self.facet_tags = facet_tags
        self.t = 0.0

        self._setup_dirichlet(dirichlet)
        # tractions: facets of every loaded boundary get one tag id
        self.tractions = list(tractions)
        if len(follow) > 1:
            raise ValueError("at most one follower (true-triaxial) traction is supported")
        self.follow = list(follow)
        self.axis = gd - 1 if axis is None else axis
        names = [f[0] for f in self.follow]
        for tr in self.tractions:
            if tr.boundary not in names:
                names.append(tr.boundary)
        ds = self._traction_measure(names)
        v = ufl.TestFunction(self.V)
        w = ufl.TrialFunction(self.V)
        n = ufl.FacetNormal(mesh)
        dxq = compat.dx(mesh, self.qdeg)
        eps_v = mandel_strain(v, gd)
        Ct = self.qmap.tangent_q
        Cm = ufl.as_matrix([[Ct[6 * i + j] for j in range(6)] for i in range(6)])
        f_int = ufl.inner(self.qmap.sigma, eps_v) * dxq
        f_ext, f_int_body = self._external_forms(names, ds, v, n, f_int, body_force)
        self._g = self._h = None
        if self.follow:
            f_ext = self._follower(names, ds, v, n, eps_v, Cm, dxq, minor, f_ext)
        res = f_int - f_ext if f_ext is not None else f_int
        self.L = fem.form(res)
        self.L_int = fem.form(f_int_body)   # internal minus body forces: boundary force resultants
        self.a = fem.form(ufl.inner(ufl.dot(Cm, mandel_strain(w, gd)), eps_v) * dxq)

        self.A = fem.petsc.create_matrix(self.a)
        self.b = fem.petsc.create_vector(self.L)
        self.f_int = fem.petsc.create_vector(self.L_int)
        self.dx_vec = compat.petsc_vec(self.du)
        self._setup_solver(linear_solver, linear_rtol)

        # dofs for reactions/forces of every named boundary (owned dofs only, per component)
        self._watch = {}
        for name in list(dict.fromkeys([d.boundary for d in self.dirichlet] + names + list(watch))):
            facets = boundary_facets(mesh, name, facet_tags)
            nown = self.V.dofmap.index_map.size_local * self.V.dofmap.index_map_bs
            comp = []
            for i in range(gd):
                dofs = compat.locate_dofs_topological(self.V.sub(i), self.fdim, facets)
                comp.append(dofs[dofs < nown])
            self._watch[name] = comp
        self.timers = {"assemble_vector": 0.0, "assemble_matrix": 0.0, "solve": 0.0}

    def _setup_dirichlet(self, dirichlet):
        """One Constant per (boundary, component) of the prescribed displacements."""
        self.dirichlet = list(dirichlet)
        self._bc_consts, self.bcs = [], []
        for d in self.dirichlet:
            if d.component >= self.gdim:
                raise ValueError(f"boundary {d.boundary}: component {AXES[d.component]} on a {self.gdim}D mesh")
            facets = boundary_facets(self.mesh, d.boundary, self.facet_tags)
            dofs = compat.locate_dofs_topological(self.V.sub(d.component), self.fdim, facets)
            c = compat.constant(self.mesh, d.value(0.0))
            self._bc_consts.append(c)
            self.bcs.append(fem.dirichletbc(c, dofs, self.V.sub(d.component)))

    def _traction_measure(self, names):
        """The surface measure with the facets of loaded boundary ``names[k]`` tagged k + 1."""
        ids, vals = [], []
        for k, name in enumerate(names):
            f = boundary_facets(self.mesh, name, self.facet_tags)
            ids.append(f)
            vals.append(np.full(f.size, k + 1, np.int32))
        if names:
            idx = np.concatenate(ids).astype(np.int32)
            val = np.concatenate(vals)
            order = np.argsort(idx, kind="stable")
            idx, val = idx[order], val[order]
            if np.any(np.diff(idx) == 0):
                raise ValueError("a facet belongs to two traction boundaries; give each facet one boundary")
            self._ds_tags = dolfinx.mesh.meshtags(self.mesh, self.fdim, idx, val)
        return ufl.Measure("ds", domain=self.mesh, subdomain_data=self._ds_tags if names else None)

    def _external_forms(self, names, ds, v, n, f_int, body_force):
        """(external work of the tractions and body forces or None, internal minus body forces): the
        loads as Constants updated by :meth:`set_time` (pressure [Pa] along -n, traction vectors [Pa],
        body force [N/m^3])."""
        mesh, gd = self.mesh, self.gdim
        f_ext = None
        self._trac = []
        for tr in self.tractions:
            k = names.index(tr.boundary) + 1
            if tr.pressure is not None:
                c = compat.constant(mesh, tr.pressure(0.0))
                self._trac.append((c, tr.pressure))
                term = -c * ufl.inner(n, v) * ds(k)
                f_ext = term if f_ext is None else f_ext + term
            if tr.vector is not None:
                if len(tr.vector) != gd:
                    raise ValueError(f"traction on {tr.boundary}: needs {gd} components")
                cs = []
                for h in tr.vector:
                    c = compat.constant(mesh, h(0.0))
                    self._trac.append((c, h))
                    cs.append(c)
                term = ufl.inner(ufl.as_vector(cs), v) * ds(k)
                f_ext = term if f_ext is None else f_ext + term
        self._body = []
        f_int_body = f_int
        if body_force is not None:
            cs = []
            for h in body_force:
                c = compat.constant(mesh, h(0.0))
                self._body.append((c, h))
                cs.append(c)
            term = ufl.inner(ufl.as_vector(cs), v) * ufl.dx(domain=mesh)
            f_ext = term if f_ext is None else f_ext + term
            f_int_body = f_int - term
        return f_ext, f_int_body

    def _follower(self, names, ds, v, n, eps_v, Cm, dxq, minor, f_ext):
        """The true-triaxial intermediate face: pressure p_f = -w . <sigma>, w = (1-b) e_minor + b e_axis,
        so sigma_int = sigma_minor + b (sigma_axis - sigma_minor) in the volume average. Its derivative
        enters the Jacobian as a rank-one term (Sherman-Morrison in solve_increment). Returns f_ext with
        the face's term."""
        mesh = self.mesh
        bname, bval = self.follow[0]
        k = names.index(bname) + 1
        wv = np.zeros(6)
        wv[minor] += 1.0 - bval
        wv[self.axis] += bval
        self._w = wv
        self._pf = compat.constant(mesh, 0.0)
        term = -self._pf * ufl.inner(n, v) * ds(k)
        f_ext = term if f_ext is None else f_ext + term
        vol = mesh.comm.allreduce(float(fem.assemble_scalar(fem.form(1.0 * ufl.dx(domain=mesh)))))
        wc = ufl.as_vector([float(x) for x in wv])
        self._g_form = fem.form(-ufl.inner(n, v) * ds(k))
        self._h_form = fem.form(-(1.0 / vol) * ufl.inner(wc, ufl.dot(Cm, eps_v)) * dxq)
        self._g = fem.petsc.create_vector(self._g_form)
        self._h = fem.petsc.create_vector(self._h_form)
        return f_ext

    # -- loads -------------------------------------------------------------------------------------
    def _bind_spin(self, regions):
        """Laws that want the spin (``wants_spin``, e.g. sheared YADE cells with ``cell_spin``) get
        ``bind_spin(source)``: ``source()`` returns their points' ``skew(grad du)`` (k, 3, 3) of the last
        committed step (:meth:`multiscale.fem.quadrature.QuadratureMap.track_spin`)."""
        wanting = [r for r in regions if getattr(r.law, "wants_spin", False)]
        if not wanting:
            return
        self.qmap.track_spin(self.u)
        for r in wanting:
            r.law.bind_spin(lambda p=r.points: self.qmap.spin_increment[p])

    def set_time(self, t: float):
        self.t = float(t)
        for c, d in zip(self._bc_consts, self.dirichlet):
            c.value = d.value(t)
        for c, h in self._trac + self._body:
            c.value = h(t)

    def apply_dirichlet(self):
        """Put the prescribed values of the current time into ``u``."""
        uv = compat.petsc_vec(self.u)
        fem.petsc.set_bc(uv, self.bcs)
        self.u.x.scatter_forward()

    # -- state -------------------------------------------------------------------------------------
    def update_state(self) -> str | None:
        """Trial state of the current ``u``. A local return-map failure (e.g. the Matsuoka-Nakai local
        Newton) is made collective: every rank returns the same message (or None), so cut-back
        decisions agree across MPI ranks."""
        from ..errors import MultiscaleError
        msg = None
        try:
            self.qmap.update(self.u)
        except (MultiscaleError, FloatingPointError) as e:
            msg = str(e)
        msgs = [m for m in self.comm.allgather(msg) if m]
        if msgs:
            return msgs[0]
        if self.follow:
            self._pf.value = -float(self._w @ self.qmap.average("stress", "trial"))
        return None

    def checkpoint(self) -> dict:
        return {"u": self.u.x.array.copy(), "t": self.t, "q": self.qmap.checkpoint()}

    @property
    def num_global_dofs(self) -> int:
        """Displacement dofs over all ranks (components counted)."""
        return self.V.dofmap.index_map.size_global * self.V.dofmap.index_map_bs

    @property
    def local_u_shape(self) -> tuple:
        """Shape of this rank's displacement array (owned and ghost dofs), as a checkpoint holds it."""
        return self.u.x.array.shape

    def restore(self, ck: dict):
        self.u.x.array[:] = ck["u"]
        self.qmap.restore(ck["q"])
        self.set_time(ck["t"])

    def commit(self, hook=True):
        self.qmap.advance(hook=hook)

    # -- algebra -------------------------------------------------------------------------------------
    def assemble_residual(self) -> tuple[float, float]:
        """Assemble R into ``self.b`` (zero on Dirichlet rows); returns (|R_free|, |R_all|)."""
        import time
        t0 = time.perf_counter()
        b = self.b
        with b.localForm() as loc:
            loc.set(0.0)
        fem.petsc.assemble_vector(b, self.L)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        full = b.norm()
        fem.petsc.set_bc(b, self.bcs, compat.petsc_vec(self.u), -1.0)
        self.timers["assemble_vector"] += time.perf_counter() - t0
        return b.norm(), full

    def assemble_jacobian(self, elastic: bool = False):
        """Assemble the consistent tangent into ``self.A``; ``elastic``: the elastic stiffness of every
        region instead (:meth:`QuadratureMap.elastic_tangent`; the state's tangent is kept)."""
        import time
        t0 = time.perf_counter()
        self.A.zeroEntries()
        if elastic:
            with self.qmap.elastic_tangent():
                fem.petsc.assemble_matrix(self.A, self.a, self.bcs)
        else:
            fem.petsc.assemble_matrix(self.A, self.a, self.bcs)
        self.A.assemble()
        self.timers["assemble_matrix"] += time.perf_counter() - t0

    def ksp_solve(self, b, x):
        """``ksp.solve`` with PETSc errors (e.g. a MUMPS factorisation failing on a singular or
        indefinite tangent, PETSc error 76) reported as :class:`LinearSolveFailure`, so that Newton
        treats them as a failed iteration and the stepper cuts back instead of crashing. The solver is
        rebuilt after a failure (:meth:`rebuild_solver`)."""
        try:
            self.ksp.solve(b, x)
        except PETSc.Error as e:
            self.rebuild_solver()
            if b is self.b:
                # KSPSolve locks its right-hand side read-only and a PETSc error unwinds without the
                # unlock (PETSc 3.22: the next assembly into it fails with "Object is in wrong state");
                # the residual is reassembled from zero anyway, so a fresh vector takes its place
                self.b = b.duplicate()
            raise LinearSolveFailure(f"linear solver {self.linear_solver} failed inside PETSc (error "
                                     f"{getattr(e, 'ierr', e)}): the tangent is singular or indefinite, "
                                     "e.g. a softening or strongly non-associative state") from None

    def solve_increment(self) -> int:
        """Solve J du = -R; add du to u. Returns the KSP iteration count (raises on failure)."""
        import time
        t0 = time.perf_counter()
        self.b.scale(-1.0)
        self.ksp.setOperators(self.A)
        self.ksp_solve(self.b, self.dx_vec)
        reason = self.ksp.getConvergedReason()
        if self.follow and reason >= 0:
            # J = K + a h^T with a = -g: du = y - z (h.y) / (1 + h.z), K y = -R, K z = a
            for vec, form in ((self._g, self._g_form), (self._h, self._h_form)):
                with vec.localForm() as loc:
                    loc.set(0.0)
                fem.petsc.assemble_vector(vec, form)
                vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
                fem.petsc.set_bc(vec, self.bcs, None, 0.0)
            a = self._g.copy()
            a.scale(-1.0)
            z = a.duplicate()
            self.ksp_solve(a, z)
            hy, hz = self._h.dot(self.dx_vec), self._h.dot(z)
            self.dx_vec.axpy(-hy / (1.0 + hz), z)
            reason = min(reason, self.ksp.getConvergedReason())
        self.timers["solve"] += time.perf_counter() - t0
        if reason < 0:
            self.rebuild_solver()
            hint = (" (CG needs a symmetric tangent, i.e. friction = dilatancy; use [solver] linear = "
                    "'gmres' or 'direct')" if self.linear_solver == "cg" else "")
            raise LinearSolveFailure(f"linear solver {self.linear_solver} failed (PETSc reason {reason}){hint}")
        self.du.x.scatter_forward()
        self.u.x.array[:] += self.du.x.array
        return self.ksp.getIterationNumber()

    def _setup_solver(self, kind: str, rtol: float):
        ksp = PETSc.KSP().create(self.comm)
        ksp.setOptionsPrefix(f"ms_fem_{id(self)}_")
        pc = ksp.getPC()
        if kind == "direct":
            ksp.setType("preonly")
            pc.setType("lu")
            if PETSc.Sys.hasExternalPackage("mumps"):
                pc.setFactorSolverType("mumps")
            elif self.comm.size > 1:
                pc.setFactorSolverType("superlu_dist")
        elif kind in ("cg", "gmres"):
            ksp.setType(kind)
            pc.setType("gamg")
            ksp.setTolerances(rtol=rtol, atol=1e-300, max_it=2000)
            self.A.setNearNullSpace(self._rigid_modes())
        else:
            raise ValueError(f"linear solver must be direct, cg or gmres, got {kind!r}")
        ksp.setFromOptions()
        self.ksp = ksp
        self.linear_solver = kind
        self._solver_rtol = rtol

    def rebuild_solver(self):
        """A fresh KSP of the same kind in place of the current one: after a failed factorisation the
        PC holds a failed factor (the next solve, even with another matrix, fails with PETSc error 76),
        and ``KSPReset`` leaves a KSP whose next solve fails with error 56 (measured on the biaxial DEM
        scene past its limit point, PETSc 3.18): every cut-back step then failed too."""
        old = self.ksp
        self._setup_solver(self.linear_solver, self._solver_rtol)
        old.destroy()

    def _rigid_modes(self):
        V = self.V
        im = V.dofmap.index_map
        bs = V.dofmap.index_map_bs
        x = V.tabulate_dof_coordinates()[: im.size_local]
        nb = 6 if self.gdim == 3 else 3
        vecs = [compat.petsc_vec(fem.Function(V)).copy() for _ in range(nb)]
        arrs = [np.zeros(im.size_local * bs) for _ in range(nb)]
        for i in range(self.gdim):
            arrs[i][i::bs] = 1.0
        if self.gdim == 3:
            arrs[3][0::3], arrs[3][1::3] = -x[:, 1], x[:, 0]
            arrs[4][0::3], arrs[4][2::3] = x[:, 2], -x[:, 0]
            arrs[5][2::3], arrs[5][1::3] = x[:, 1], -x[:, 2]
        else:
            arrs[2][0::2], arrs[2][1::2] = -x[:, 1], x[:, 0]
        for v, a in zip(vecs, arrs):
            v.array[:] = a
        from dolfinx.la import orthonormalize
        try:
            orthonormalize(vecs)
        except Exception:
            pass
        return PETSc.NullSpace().create(vectors=vecs, comm=self.comm)

    # -- global quantities -----------------------------------------------------------------------------
    def boundary_forces(self) -> dict[str, np.ndarray]:
        """Boundary force resultant ``int sigma n ds`` (gdim,) [N, or N/m in plane strain] on every watched
        boundary, computed consistently as the nodal internal minus body forces summed over the
        boundary's dofs: the support reaction (force on the body) on supported boundaries, the applied
        load on loaded ones."""
        f = self.f_int
        with f.localForm() as loc:
            loc.set(0.0)
        fem.petsc.assemble_vector(f, self.L_int)
        f.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        arr = f.array_r
        out = {}
        for name, comps in self._watch.items():
            loc = np.array([arr[d].sum() for d in comps])
            out[name] = np.asarray(self.comm.allreduce(loc))
        return out


class LinearSolveFailure(RuntimeError):
    pass
