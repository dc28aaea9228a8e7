"""Path following by indirect displacement control: the load factor becomes an unknown.

Under displacement (or load) control the pseudo-time ``t`` of a :class:`~multiscale.fem.problem.MechanicsProblem`
is prescribed and the step's equilibrium ``R(u, t) = 0`` is solved for ``u``. Past a limit point of ``t`` along
the equilibrium path (a snap-back: the structure needs the prescribed displacement to *decrease* while it keeps
deforming, e.g. a strength drop in a thin band between long elastic blocks) no equilibrium exists for the next
``t`` at any step size. Indirect displacement control (de Borst 1987) prescribes instead a quantity that grows
monotonically along the path, a linear functional of the displacement

    phi(u) = sum_i w_i u_i        (a relative displacement: crack opening, slip across a band, ...)

and solves ``R(u, t) = 0``, ``phi(u) = phi_target`` for ``(u, t)``. Newton on the bordered system, per iteration
(two solves with the same consistent tangent ``J``):

    J da = -R,    J db = -q,    q = dR/dt (u_free fixed),
    dt = (phi_target - phi(u) - w . da) / (w . db),    u += da + dt db,    t += dt.

``q`` holds the loads' rate: on free rows ``K_fD g' - F_ext'`` (the prescribed displacements ``g(t)`` moving the
constrained dofs, through the unconstrained stiffness; traction/body-force rates), on constrained rows ``-g'``;
it is formed exactly for loads linear in ``t`` (one-sided difference quotient otherwise) with dolfinx's
``apply_lifting``. Convergence: ``|R_free| <= max(rtol |R|_ref, atol + ftol |F|)`` (as
:func:`multiscale.fem.newton.newton_step`; ``|R|_ref`` the largest free residual of the step's iterations, at
least ``|q_free| |dt_step|``, the out-of-balance of the load increment; the floor is ``ROUNDOFF_FACTOR`` times
``ftol |F|``) and ``|phi(u) - phi_target|`` at round-off. A backtracking line search on ``|R_free|``
(:func:`multiscale.fem.newton.backtrack`, the one of :func:`~multiscale.fem.newton.newton_step`) stops cycling
between elastic and plastic states.

SI units; the functional's weights are dimensionless (``phi`` in m when the weights are O(1)).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import dolfinx.fem.petsc  # noqa: F401  (fem.petsc)
import numpy as np
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from . import compat
from .newton import NewtonOptions, NewtonResult, accelerate, accelerator, backtrack, increment_cut
from .problem import LinearSolveFailure, MechanicsProblem


#: the bordered solve (two solutions combined with the load-factor correction) stagnates slightly above the
#: round-off floor ``ftol |F|`` of a plain Newton step (measured: 1.1-1.3e-13 |F| on the shear-band specimen);
#: its floor is this factor times ``ftol |F|``
ROUNDOFF_FACTOR = 10.0


class DisplacementFunctional:
    """``phi(u) = sum w_i u[dof_i]`` over owned dofs of ``V`` (flat indices into ``u.x.array``), summed over
    MPI ranks. Build it with :meth:`at_points`."""

    def __init__(self, problem: MechanicsProblem, dofs: np.ndarray, weights: np.ndarray, label: str = "phi"):
        self.problem = problem
        self.dofs = np.asarray(dofs, np.int64)
        self.weights = np.asarray(weights, float)
        if self.dofs.shape != self.weights.shape:
            raise ValueError("dofs and weights must have the same length")
        self.label = label
        # the functional as a vector (owned entries), for dot products with increments
        self.vec = problem.b.duplicate()
        with self.vec.localForm() as loc:
            loc.set(0.0)
            np.add.at(loc.array, self.dofs, self.weights)
        nrm = problem.comm.allreduce(float(np.abs(self.weights).sum()))
        if nrm == 0.0:
            raise ValueError(f"displacement functional {label!r}: no dof found on any rank (all weights zero)")

    @classmethod
    def at_points(cls, problem: MechanicsProblem, terms: Sequence[tuple[Sequence[float], int, float]],
                  tol: float = 1e-9, label: str = "phi") -> "DisplacementFunctional":
        """``terms = [(point, component, weight), ...]``: the displacement component of the **node** at
        ``point`` [m] (within ``tol`` times the extent of the mesh; ValueError if no node is there)."""
        V = problem.V
        bs = V.dofmap.index_map_bs
        nloc = V.dofmap.index_map.size_local
        X = V.tabulate_dof_coordinates()[:nloc]
        h = float(np.ptp(X, axis=0).max()) if nloc else 1.0
        h = problem.comm.allreduce(h, op=MPI.MAX)
        dofs, weights = [], []
        for p, comp, w in terms:
            p = np.zeros(3) + np.r_[np.asarray(p, float), np.zeros(3 - len(p))]
            d = np.linalg.norm(X - p[None, :], axis=1) if nloc else np.zeros(0)
            hit = np.nonzero(d <= tol * h)[0]
            found = problem.comm.allreduce(int(hit.size > 0))
            if not found:
                raise ValueError(f"displacement functional {label!r}: no mesh node at {p[:problem.gdim].tolist()}")
            if hit.size:
                dofs.append(int(hit[0]) * bs + int(comp))
                weights.append(float(w))
        return cls(problem, np.asarray(dofs, np.int64), np.asarray(weights, float), label)

    def value(self) -> float:
        a = self.problem.u.x.array
        return self.problem.comm.allreduce(float(np.dot(self.weights, a[self.dofs])))


def load_rate(problem: MechanicsProblem, h: float | None = None):
    """``q = dR/dt`` at fixed free dofs as a PETSc vector (see the module docstring). Leaves the problem at
    its current time; ``problem.b`` is overwritten (it holds the residual at the current time on return)."""
    t = problem.t
    # loads linear in t: exact for any h; h = 1e-4 keeps the round-off of the difference at ~1e-12 |F|
    h = h if h is not None else 1e-4 * max(1.0, abs(t))
    problem.assemble_residual()
    b0 = problem.b.copy()
    problem.set_time(t + h)
    problem.assemble_residual()
    q = problem.b.copy()
    q.axpy(-1.0, b0)                           # free rows: -(F_ext(t+h) - F_ext(t)); constrained: -(g(t+h) - g(t))
    lift = problem.b.duplicate()
    with lift.localForm() as loc:
        loc.set(0.0)
    # lift = -K (g(t+h) - u_D) over the constrained columns, i.e. -K_fD g' h on the free rows
    fem.petsc.apply_lifting(lift, [problem.a], [problem.bcs], [compat.petsc_vec(problem.u)], 1.0)
    lift.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    fem.petsc.set_bc(lift, problem.bcs, None, 0.0)
    q.axpy(-1.0, lift)
    q.scale(1.0 / h)
    problem.set_time(t)
    problem.assemble_residual()
    return q


@dataclass
class ControlResult(NewtonResult):
    """A controlled step's result: ``t`` the load factor and ``phi`` the controlled quantity at its end
    (``fallback``: the step ended on the elastic stiffness). Give ``t`` and ``phi`` by keyword: the 5th
    field is :attr:`NewtonResult.fallback`."""
    t: float = float("nan")          # load factor at the end of the step
    phi: float = float("nan")


def controlled_step(problem: MechanicsProblem, functional: DisplacementFunctional, target: float,
                    opts: NewtonOptions = NewtonOptions(), t_predictor: float | None = None,
                    log: Callable[[str], None] | None = None, line_search: bool = True,
                    fallback=None) -> ControlResult:
    """Solve ``R(u, t) = 0``, ``phi(u) = target`` from the committed state (``u``, ``problem.t``), Newton on
    the bordered system. ``t_predictor``: initial guess of the load factor (default: the current one).
    ``fallback`` (a :class:`~multiscale.fem.newton.ElasticFallback`, None: none; ``opts.elastic_fallback``
    is not used here): after ``fallback.after`` iterations, or at once when a solve with the consistent
    tangent fails and ``fallback.on_singular``, both solves use the elastic stiffness (the load rate through
    it too), up to ``fallback.max_iterations`` iterations; the equations solved are the same; with
    ``fallback.anderson`` the elastic iterates (displacement and load factor) are Anderson-accelerated.
    On failure the state is left as is (the caller restores a checkpoint)."""
    if problem.follow:
        raise ValueError("indirect displacement control does not support follower (true-triaxial) tractions")
    pb = problem
    if t_predictor is not None:
        pb.set_time(t_predictor)
    pb.apply_dirichlet()
    err = pb.update_state()
    if err:
        return ControlResult(False, 0, [], f"return map: {err}", t=pb.t, phi=functional.value())
    r, full = pb.assemble_residual()
    res = [r]
    r_ref = r
    da = pb.b.duplicate()
    db = pb.b.duplicate()
    phi_scale = max(abs(target), 1e-300)
    fb = fallback
    maxit = max(opts.max_iterations, fb.max_iterations) if fb is not None else opts.max_iterations
    elastic = False
    aa = accelerator(pb, fb)     # the load factor rides along, outside the norm (accelerate)
    for it in range(maxit + 1):
        if not math.isfinite(r):
            return ControlResult(False, it, res, "non-finite residual", t=pb.t, phi=functional.value(), fallback=elastic)
        gap = abs(functional.value() - target)
        tol = max(opts.rtol * r_ref, opts.atol + ROUNDOFF_FACTOR * opts.ftol * full)
        if log:
            log(f"    control {it:2d}: |R| = {r:.3e} (tol {tol:.2e}, |F| {full:.3e})  t = {pb.t:.8g}  "
                f"phi - target = {gap:.2e}" + ("  [elastic stiffness]" if elastic else ""))
        if it > 0 and r <= tol and gap <= 1e-9 * phi_scale + 1e-15:
            return ControlResult(True, it, res, "converged", t=pb.t, phi=functional.value(), fallback=elastic)
        if it == maxit:
            break
        if fb is not None and not elastic and it >= fb.after:
            elastic = True
        while True:
            q, reason = _bordered_solve(pb, da, db, elastic)
            if reason is None:
                break
            if elastic or fb is None or not fb.on_singular:
                return ControlResult(False, it, res, reason, t=pb.t, phi=functional.value(), fallback=elastic)
            if log:
                log(f"    control {it:2d}: the consistent tangent failed ({reason}); elastic stiffness from here")
            elastic = True
        wa, wb = float(functional.vec.dot(da)), float(functional.vec.dot(db))     # global (PETSc) dots
        if wb == 0.0 or not math.isfinite(wb):
            return ControlResult(False, it, res, f"the controlled quantity does not respond to the load factor "
                                 f"(w . db = {wb:.3g}, w . da = {wa:.3g})",
                                 t=pb.t, phi=functional.value(), fallback=elastic)
        dt = (target - functional.value() - wa) / wb
        if it == 0:
            # out-of-balance of the load increment: the step's force scale (as R_0 of newton_step)
            qn = q.norm()
            r_ref = max(r_ref, qn * abs(dt))
        rn, full_n, err = _move(pb, da, db, dt, r, aa if elastic else None,
                                accept_full=not line_search or it == 0 or elastic, min_step=opts.min_step)
        if err:
            return ControlResult(False, it + 1, res, f"return map: {err}", t=pb.t, phi=functional.value(), fallback=elastic)
        r, full = rn, full_n
        r_ref = max(r_ref, r)
        res.append(r)
    return ControlResult(False, maxit, res, f"no convergence in {maxit} iterations "
                         f"(|R| = {r:.2e}, tolerance {tol:.2e})", t=pb.t, phi=functional.value(), fallback=elastic)


def _move(pb: MechanicsProblem, da, db, dt: float, r: float, aa, accept_full: bool, min_step: float):
    """Move the state by the bordered correction ``u += da + dt db``, ``t += dt``: Anderson-accelerated
    when ``aa`` is given (:func:`multiscale.fem.newton.accelerate`, the load factor riding along), else
    with the line search of :func:`backtrack`. Returns ``(|R_free|, |R_all|, err)``."""
    u0 = pb.u.x.array.copy()
    t0 = pb.t
    da.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
    db.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
    with da.localForm() as la, db.localForm() as lb:
        du = la.array_r + dt * lb.array_r
    if aa is None:
        return backtrack(pb, u0, du, r, accept_full=accept_full, min_step=min_step,
                         set_step=lambda alpha: pb.set_time(t0 + alpha * dt))
    pb.u.x.array[:] = u0 + du
    pb.set_time(t0 + dt)
    err = accelerate(pb, aa, u0, set_extra=lambda v: pb.set_time(float(v[0])), extra0=(t0,),
                     extra_plain=(t0 + dt,))
    return (math.inf, None, err) if err else (*pb.assemble_residual(), None)


def _bordered_solve(pb: MechanicsProblem, da, db, elastic: bool):
    """The two solves of a bordered iteration, ``J da = -R`` and ``J db = -q`` with the consistent tangent
    (or the elastic stiffness, ``elastic``; the load rate ``q`` then through the same stiffness). Returns
    ``(-q, None)`` or ``(None, reason)`` on a failed solve (the solver is rebuilt: a failed factor would
    fail the next solve too; ``pb.b`` is left holding the residual)."""
    import contextlib
    pb.assemble_jacobian(elastic=elastic)
    with (pb.qmap.elastic_tangent() if elastic else contextlib.nullcontext()):
        q = load_rate(pb)
    pb.ksp.setOperators(pb.A)
    rhs = pb.b.copy()
    rhs.scale(-1.0)
    q.scale(-1.0)
    try:        # a PETSc error (MUMPS on a singular bordered tangent) is a failed iteration
        pb.ksp_solve(rhs, da)
        ok = pb.ksp.getConvergedReason()
        if ok >= 0:
            pb.ksp_solve(q, db)
            ok = min(ok, pb.ksp.getConvergedReason())
    except LinearSolveFailure as e:
        pb.assemble_residual()
        return None, str(e)
    if ok < 0:
        pb.rebuild_solver()
        pb.assemble_residual()
        return None, f"linear solver failed (PETSc reason {ok})"
    return q, None


@dataclass
class PathOptions:
    """Step control of :class:`PathFollower`: ``increment`` the initial increment of ``phi`` per step (its
    sign sets the direction); steps halve on failure (below ``min_increment`` ConvergenceError) and grow
    by ``grow`` after ``grow_after`` easy steps up to ``max_increment``; ``max_dt`` is the load-factor change
    a step aims at, at most (the increment is scaled by the last step's ratio; a step that changes ``t`` by
    more than 1.5 ``max_dt`` is redone with a smaller increment), so the output keeps its resolution;
    a step may end at most ``end_tolerance`` past ``t_end`` (after one prescribed-``t`` attempt, the
    controlled step is retried with a secant-scaled increment)."""

    increment: float
    min_increment: float = 0.0
    max_increment: float | None = None
    cutback: float = 0.5
    grow: float = 1.5
    grow_after: int = 3
    easy_iterations: int = 8
    max_dt: float | None = None
    end_tolerance: float = 1e-9     # a controlled step may end this far past t_end
    #: as StepperOptions.max_strain_increment: a converged step straining a point by more (largest absolute
    #: principal increment) is redone with a smaller increment; None: no bound. The prescribed-t step that
    #: lands :meth:`PathFollower.advance` on ``t_end`` is not checked against it
    max_strain_increment: float | None = None


@dataclass
class PathFollower:
    """Advance a problem by controlled steps ``phi -> phi + increment``.

    ``on_step(step, t, result)`` is called after every committed step and ``before_commit()`` before it
    (like :class:`LoadStepper`). :func:`multiscale.fem.newton.newton_step` with the ``newton`` options
    (line search and elastic fallback included, if set) lands the last step exactly on ``t_end`` under
    ordinary (prescribed-``t``) control when a controlled step would pass it; ``fallbacks`` counts those
    that converged on the elastic fallback."""

    problem: MechanicsProblem
    functional: DisplacementFunctional
    options: PathOptions
    newton: NewtonOptions = field(default_factory=lambda: NewtonOptions(max_iterations=40))
    log: Callable[[str], None] | None = None
    on_step: Callable | None = None
    step: int = 0
    iterations: int = 0
    cutbacks: int = 0                  # every redone step, whatever the reason
    increment_cutbacks: int = 0        # of which redone for PathOptions.max_strain_increment
    before_commit: Callable[[], None] | None = None
    fallbacks: int = 0
    #: the elastic fallback of the controlled steps (:func:`controlled_step`'s ``fallback``; None: none)
    control_fallback: object = None

    def __post_init__(self):
        self.increment = self.options.increment
        self._easy = 0
        self._last_dt = self._last_inc = None
        self.last = None

    def advance(self, t_end: float | None = None, hook: bool = True):
        """One committed step (after cut-backs): controlled, or, when the controlled step would end past
        ``t_end``, a prescribed step to ``t_end`` (:func:`~multiscale.fem.newton.newton_step`; if that fails, the controlled step is
        retried with the increment scaled to land near ``t_end``). Returns the step's result."""
        from ..errors import ConvergenceError
        from .newton import newton_step
        pb, o = self.problem, self.options
        max_inc = abs(o.max_increment) if o.max_increment else abs(o.increment)
        tried_finish = False
        if self._last_dt and self._last_inc * self.increment > 0:
            rate = self._last_dt / self._last_inc          # load-factor change per unit increment, last step
            if o.max_dt is not None and abs(rate * self.increment) > o.max_dt:
                self.increment = math.copysign(0.95 * o.max_dt / abs(rate), self.increment)
            if t_end is not None and rate > 0 and (t_end - pb.t) < rate * self.increment:
                # secant landing: the increment the last step's ratio predicts to reach t_end
                self.increment = (t_end - pb.t) / rate
        while True:
            ck = pb.checkpoint()
            phi0 = self.functional.value()
            target = phi0 + self.increment
            tp = pb.t + (self._last_dt * self.increment / self._last_inc if self._last_dt is not None else 0.0)
            res = controlled_step(pb, self.functional, target, self.newton, t_predictor=tp, log=self.log,
                                  fallback=self.control_fallback)
            self.iterations += res.iterations
            dt = pb.t - ck["t"]
            too_far = res.converged and o.max_dt is not None and abs(dt) > 1.5 * o.max_dt
            past = res.converged and t_end is not None and pb.t > t_end + o.end_tolerance
            big = pb.qmap.max_strain_increment() if res.converged and o.max_strain_increment else 0.0
            strained = big > (o.max_strain_increment or 0.0)
            if res.converged and not too_far and not past and not strained:
                self.fallbacks += bool(res.fallback)
                break
            pb.restore(ck)
            if strained:
                shrink = increment_cut(o.max_strain_increment, big, o.cutback)
                self.increment_cutbacks += 1
            elif past and not too_far and not tried_finish:
                tried_finish = True
                pb.set_time(t_end)
                fin = newton_step(pb, self.newton, self.log)
                self.iterations += fin.iterations
                if fin.converged:
                    res = ControlResult(True, fin.iterations, fin.residuals, "finished under prescribed t",
                                        fin.fallback, t=pb.t, phi=self.functional.value())
                    dt = pb.t - ck["t"]
                    self.fallbacks += fin.fallback
                    break
                pb.restore(ck)
                # secant: the increment that would have landed on t_end (kept away from 0 and from 1)
                shrink = min(0.95, max(0.05, (t_end - ck["t"]) / dt)) if dt > 0 else o.cutback
            elif too_far:
                shrink = max(0.1, min(o.cutback, 0.9 * o.max_dt / abs(dt)))
            else:
                shrink = o.cutback
            self.cutbacks += 1
            self._easy = 0
            new = self.increment * shrink
            if self.log:
                why = (res.reason if not res.converged else
                       f"strain increment {big:.3g} > {o.max_strain_increment:.3g}" if strained else
                       f"load-factor change {dt:.3g} > {o.max_dt:.3g}" if too_far else f"past t_end = {t_end:.6g}")
                self.log(f"  controlled step failed ({why}); increment {self.increment:.3g} -> {new:.3g}")
            if abs(new) < o.min_increment:
                raise ConvergenceError(
                    f"path following ({self.functional.label}) failed at t = {ck['t']:.6g}, phi = {phi0:.6g} "
                    f"({res.reason}); the increment {abs(new):.3g} would be below the minimum {o.min_increment:.3g}. "
                    "The controlled quantity may have stopped growing along the path (choose another "
                    "functional) or the problem is ill-posed.")
            self.increment = new
        if self.before_commit is not None:
            self.before_commit()
        pb.commit(hook=hook)
        self._committed(res, dt, max_inc)
        return res

    def _committed(self, res, dt, max_inc):
        """After a committed step: count it, grow the increment after easy steps, call ``on_step``."""
        o = self.options
        self.step += 1
        self._last_dt, self._last_inc = dt, self.increment
        if res.iterations <= o.easy_iterations:
            self._easy += 1
        else:
            self._easy = 0
        if self._easy >= o.grow_after and abs(self.increment) < max_inc:
            self.increment = math.copysign(min(abs(self.increment) * o.grow, max_inc), self.increment)
            self._easy = 0
        self.last = res
        if self.on_step:
            self.on_step(self.step, self.problem.t, res)
