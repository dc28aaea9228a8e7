"""Global Newton iteration with a true relative residual and load stepping with cut-back / re-growth.

One load step (:func:`newton_step`): put the prescribed displacements of the new time into ``u``, then
iterate ``J du = -R`` with homogeneous conditions on the constrained dofs. Convergence is measured on
the *residual* of the free dofs, relative to the residual at the start of the step (after the new loads
and prescribed displacements are applied):

    |R_k| <= rtol |R_0|     or     |R_k| <= atol + ftol |F|

where ``|F|`` is the norm of the full force vector (including reactions) and ``ftol`` a round-off floor.
This differs from dolfinx's ``NewtonSolver``, which divides by the first correction.

:class:`LoadStepper` advances the pseudo-time from 0 to ``t_end``: a step that fails (too many
iterations, divergence, non-finite numbers, a local return-map failure, a failed linear solve) is undone
and retried with ``dt * cutback``; after ``grow_after`` consecutive easy steps the step grows by ``grow``
up to ``dt_max``. Below ``dt_min`` it raises :class:`multiscale.errors.ConvergenceError`.

Options of the Newton (:class:`NewtonOptions`): a backtracking line search on ``|R_free|``
(:func:`backtrack`, shared with the path follower) and an elastic fallback (:class:`ElasticFallback`,
initial-stiffness iterations once the consistent tangent fails), for softening problems (the shear band).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..errors import ConvergenceError
from .problem import LinearSolveFailure, MechanicsProblem


@dataclass(frozen=True)
class ElasticFallback:
    """Initial-stiffness iterations of :func:`newton_step`: after ``after`` consistent-tangent iterations
    without convergence (past the loss of ellipticity the consistent tangent is indefinite), the iteration
    goes on with the elastic stiffness of every region (linearly convergent but robust), up to
    ``max_iterations`` iterations in all (counted from the start of the step).

    ``on_singular``: also switch at once when the linear solve with the consistent tangent fails (a
    singular or indefinite tangent: past a limit point of a perfectly plastic band a mechanism forms, and
    the direct solver finds a zero pivot); the residual equation is the same, so a converged step is an
    equilibrium of the same problem. False (the shear band's setting): such a failure fails the iteration
    and the stepper cuts back.

    ``anderson``: the depth of the Anderson acceleration of the elastic-stiffness iterations
    (:class:`multiscale.fem.anderson.Anderson`; 0: none, the plain initial-stiffness iteration). The same
    equations are solved; an accelerated iterate whose return map fails is replaced by the plain one and
    the history restarts."""
    after: int = 15
    max_iterations: int = 120
    on_singular: bool = False
    anderson: int = 0


@dataclass(frozen=True)
class NewtonOptions:
    """Options of :func:`newton_step` (the one FE Newton of the package).

    ``line_search``: backtrack on ``|R_free|`` (:func:`backtrack`: halve the correction down to
    ``min_step`` until the residual decreases); softening makes full steps cycle between elastic and
    plastic states of neighbouring points, the line search breaks the cycle. ``elastic_fallback``:
    :class:`ElasticFallback` or None. ``divergence``: ``|R_k| > divergence |R_0|`` counts as failure
    (``math.inf``: never)."""
    rtol: float = 1e-10
    atol: float = 0.0
    ftol: float = 1e-13
    max_iterations: int = 20
    divergence: float = 1e6     # |R_k| > divergence |R_0| counts as failure
    line_search: bool = False
    min_step: float = 1.0 / 64  # smallest line-search factor
    elastic_fallback: ElasticFallback | None = None


@dataclass
class NewtonResult:
    converged: bool
    iterations: int
    residuals: list = field(default_factory=list)   # |R_free| at iterations 0..k
    reason: str = ""
    #: converged after switching to the elastic stiffness (NewtonOptions.elastic_fallback)
    fallback: bool = False


def backtrack(problem: MechanicsProblem, u0: np.ndarray, du: np.ndarray, r: float, *, accept_full=False,
              min_step: float = 1.0 / 64, set_step: Callable[[float], None] | None = None):
    """Backtracking line search on ``|R_free|``: ``u = u0 + alpha du`` with ``alpha = 1, 1/2, ...`` until
    ``|R| < (1 - 1e-4 alpha) r`` or ``alpha <= min_step`` (or at once with ``accept_full``).
    ``set_step(alpha)`` is called after ``u`` is set (path following moves the load factor with it).
    Returns ``(|R_free|, |R_all|, err)``: ``err`` a return-map failure message (then ``|R| = inf`` and
    ``|R_all|`` None), else None. One loop for :func:`newton_step` and
    :func:`multiscale.fem.path_following.controlled_step`."""
    alpha = 1.0
    while True:
        problem.u.x.array[:] = u0 + alpha * du
        if set_step is not None:
            set_step(alpha)
        err = problem.update_state()
        rn, full = (math.inf, None) if err else problem.assemble_residual()
        if accept_full or rn < (1.0 - 1e-4 * alpha) * r or alpha <= min_step:
            return rn, full, err
        alpha *= 0.5


def _correct(problem: MechanicsProblem, opts: NewtonOptions, r: float, elastic: bool, aa=None):
    """One Newton correction from the current state: assemble (the elastic stiffness if ``elastic``),
    solve, update (with the line search of ``opts``; an elastic one Anderson-accelerated instead when ``aa``
    is given, :func:`_correct_accelerated`). Returns ``(|R_free|, |R_all|, err)``; raises
    LinearSolveFailure."""
    if elastic and aa is not None:
        return _correct_accelerated(problem, aa)
    problem.assemble_jacobian(elastic=elastic)
    if not opts.line_search:
        problem.solve_increment()
        err = problem.update_state()
        return (math.inf, None, err) if err else (*problem.assemble_residual(), None)
    u0 = problem.u.x.array.copy()
    problem.solve_increment()
    du = problem.u.x.array - u0
    return backtrack(problem, u0, du, r, accept_full=elastic, min_step=opts.min_step)


def owned_size(problem: MechanicsProblem) -> int:
    """The number of this rank's owned entries at the start of ``problem.u.x.array`` (owned dofs x block
    size; the ghosts follow)."""
    im = problem.V.dofmap
    return int(im.index_map.size_local * im.index_map_bs)


def accelerator(problem: MechanicsProblem, fb: ElasticFallback | None):
    """The :class:`~multiscale.fem.anderson.Anderson` of ``fb.anderson`` whose norm is over this rank's
    owned displacement entries (entries after them, ghosts and extras, are combined, not measured), or
    None."""
    if fb is None or not fb.anderson:
        return None
    from .anderson import Anderson
    return Anderson(fb.anderson, owned_size(problem), problem.comm)


def accelerate(problem: MechanicsProblem, aa, u0: np.ndarray, set_extra=None, extra0=(), extra_plain=()):
    """Replace the plain iterate in ``problem.u`` (reached from ``u0``; ``extra_plain`` the plain values of
    the extra entries, e.g. the load factor, from ``extra0``) by the Anderson iterate of ``aa`` and update
    the state there; on a return-map failure go back to the plain iterate and restart the history.
    ``set_extra(values)`` sets the extra entries. Returns the return map's error of the iterate kept."""
    plain = problem.u.x.array.copy()
    x0 = np.concatenate([u0, np.asarray(extra0, float)])
    xp = np.concatenate([plain, np.asarray(extra_plain, float)])
    xn = aa.step(x0, xp - x0)
    n = len(plain)
    problem.u.x.array[:] = xn[:n]
    if set_extra is not None:
        set_extra(xn[n:])
    err = problem.update_state()
    if err or not np.all(np.isfinite(xn)):
        aa.reset()
        problem.u.x.array[:] = plain
        if set_extra is not None:
            set_extra(np.asarray(extra_plain, float))
        err = problem.update_state()
    return err


def _correct_accelerated(problem: MechanicsProblem, aa):
    """One elastic-stiffness correction, Anderson-accelerated (:func:`accelerate`); as :func:`_correct`."""
    problem.assemble_jacobian(elastic=True)
    u0 = problem.u.x.array.copy()
    problem.solve_increment()
    err = accelerate(problem, aa, u0)
    return (math.inf, None, err) if err else (*problem.assemble_residual(), None)


def newton_step(problem: MechanicsProblem, opts: NewtonOptions = NewtonOptions(),
                log: Callable[[str], None] | None = None) -> NewtonResult:
    """Solve the current load step from the committed state. Returns the residual history; failure is
    reported as ``converged=False`` with a reason (the caller cuts back). ``opts`` may add a line search
    and an elastic fallback (:class:`NewtonOptions`)."""
    problem.apply_dirichlet()
    res = []
    err = problem.update_state()
    if err:
        return NewtonResult(False, 0, res, f"return map: {err}")
    r, full = problem.assemble_residual()
    r0 = r
    res.append(r)
    fb = opts.elastic_fallback
    maxit = max(opts.max_iterations, fb.max_iterations) if fb is not None else opts.max_iterations
    elastic_from = fb.after if fb is not None else None    # the iteration the elastic stiffness starts at
    aa = accelerator(problem, fb)
    for it in range(maxit + 1):
        if not math.isfinite(r):
            return NewtonResult(False, it, res, "non-finite residual")
        tol = max(opts.rtol * r0, opts.atol + opts.ftol * full)
        if log:
            log(f"    newton {it:2d}: |R| = {r:.3e}  (|R|/|R0| = {r / r0 if r0 > 0 else 0.0:.3e})")
        if r <= tol:
            return NewtonResult(True, it, res, "converged", fallback=elastic_from is not None and it > elastic_from)
        if it == maxit:
            break
        if r > opts.divergence * max(r0, 1e-300):
            return NewtonResult(False, it, res, "diverging")
        elastic = elastic_from is not None and it >= elastic_from
        try:
            r, full, err = _correct(problem, opts, r, elastic=elastic, aa=aa)
        except LinearSolveFailure as e:
            if elastic or fb is None or not fb.on_singular:
                return NewtonResult(False, it, res, str(e))
            if log:
                log(f"    newton {it:2d}: the consistent tangent failed ({e}); elastic stiffness from here")
            elastic_from = it
            try:
                problem.assemble_residual()   # the failed solve consumed the residual vector (ksp_solve)
                r, full, err = _correct(problem, opts, r, elastic=True, aa=aa)
            except LinearSolveFailure as e2:
                return NewtonResult(False, it, res, str(e2))
        if err:
            return NewtonResult(False, it + 1, res, f"return map: {err}")
        res.append(r)
    return NewtonResult(False, maxit, res, f"no convergence in {maxit} iterations")


def increment_cut(limit: float, measured: float, cutback: float) -> float:
    """Factor on the step of a converged step that strained a point by ``measured`` > ``limit`` (largest
    absolute principal increment): about 0.9 of the limit, at least the usual ``cutback`` and at most a
    tenfold cut. One rule for the load stepper and the path follower."""
    return max(0.1, min(cutback, 0.9 * limit / measured))


@dataclass
class StepperOptions:
    dt: float = 0.01          # initial step (fraction of the loading history)
    dt_min: float = 1e-6
    dt_max: float | None = None   # default: the initial dt
    cutback: float = 0.5
    grow: float = 1.5
    grow_after: int = 3       # consecutive converged steps with <= easy_iterations before growing
    easy_iterations: int = 6
    #: a converged step whose largest principal strain increment at any point
    #: (:meth:`~multiscale.fem.quadrature.QuadratureMap.max_strain_increment`) exceeds this is redone with a
    #: step scaled to about 0.9 of the limit (at least a tenfold cut): the bound on what one step may ask of a
    #: DEM cell, whose parameters stay frozen within the step. None: no bound
    max_strain_increment: float | None = None


class LoadStepper:
    """Advance a :class:`MechanicsProblem` through its load history with automatic step control.

    ``on_step(step, t, result)`` is called after every converged and committed step; it may write output.
    ``before_commit()`` (None: nothing) is called on the converged trial state of a step, before
    ``problem.commit`` updates the parameters (e.g. to analyse the state the step solved with).
    ``fallbacks`` counts the committed steps that converged on the elastic fallback
    (:attr:`NewtonOptions.elastic_fallback`).
    """

    def __init__(self, problem: MechanicsProblem, newton: NewtonOptions = NewtonOptions(),
                 stepping: StepperOptions = StepperOptions(), log: Callable[[str], None] | None = None):
        self.problem, self.newton, self.opts, self.log = problem, newton, stepping, log
        self.dt = stepping.dt
        self.dt_max = stepping.dt_max or stepping.dt
        self.cutbacks = 0
        self.increment_cutbacks = 0     # converged steps redone for StepperOptions.max_strain_increment
        self.iterations = 0
        self.step = 0
        self._easy = 0
        self.fallbacks = 0
        self.timers = {"newton": 0.0}
        self.before_commit: Callable[[], None] | None = None

    def advance(self, t_target: float, hook=True) -> NewtonResult:
        """One converged step ending exactly at ``t_target`` if it converges; cuts back (sub-steps)
        as needed, so several committed steps may be made. Returns the last Newton result."""
        pb = self.problem
        while pb.t < t_target - 1e-14 * max(1.0, abs(t_target)):
            dt = min(self.dt, t_target - pb.t)
            if t_target - (pb.t + dt) < 1e-9 * dt:    # avoid a sliver at the end
                dt = t_target - pb.t
            ck = pb.checkpoint()
            t_new = t_target if dt == t_target - pb.t else pb.t + dt
            pb.set_time(t_new)
            t0 = time.perf_counter()
            res = newton_step(pb, self.newton, self.log)
            self.timers["newton"] += time.perf_counter() - t0
            self.iterations += res.iterations
            limit = self.opts.max_strain_increment
            big = pb.qmap.max_strain_increment() if res.converged and limit else 0.0
            if not res.converged or (limit and big > limit):
                pb.restore(ck)
                self._easy = 0
                if res.converged:      # converged, but the step strains some point too much
                    self.increment_cutbacks += 1
                    new = dt * increment_cut(limit, big, self.opts.cutback)
                    why = f"strain increment {big:.3g} > max_strain_increment {limit:.3g}"
                else:
                    self.cutbacks += 1
                    new = dt * self.opts.cutback
                    why = res.reason
                if self.log:
                    self.log(f"  step at t = {t_new:.6g} failed ({why}); cut back dt {dt:.3g} -> {new:.3g}")
                if new < self.opts.dt_min:
                    if res.converged:
                        raise ConvergenceError(
                            f"at t = {t_new:.6g} every step down to {dt:.3g} strains a point by more than "
                            f"max_strain_increment = {limit:.3g} (last: {big:.3g}): the response runs away at fixed "
                            "load (a snap-through, or a snap-back that needs another control variable); use path "
                            "following (the fem kind's [path_following] control = \"band_slip\", the shear_band kind's "
                            "[loading] control = \"band_slip\"), raise the limit, or lower the "
                            "minimum step.")
                    raise ConvergenceError(
                        f"FE Newton failed at t = {t_new:.6g} ({res.reason}) and the step {new:.3g} would be "
                        f"below the minimum step {self.opts.dt_min:.3g}. The load may exceed the limit load "
                        "(a collapse mechanism), or the mesh/parameters are ill-posed; reduce the load, refine "
                        "the stepping ([stepping] steps) or lower [stepping] min_step.")
                self.dt = new
                continue
            if self.before_commit is not None:
                self.before_commit()
            pb.commit(hook=hook)
            self.step += 1
            self.fallbacks += res.fallback
            if res.iterations <= self.opts.easy_iterations:
                self._easy += 1
            else:
                self._easy = 0
            if self._easy >= self.opts.grow_after and self.dt < self.dt_max:
                self.dt = min(self.dt * self.opts.grow, self.dt_max)
                self._easy = 0
            self.last = res
            self.on_step(self.step, pb.t, res)
        return getattr(self, "last", None)

    def on_step(self, step, t, res):   # overridden or replaced by callers
        pass

    def run(self, t_end: float = 1.0, targets=None):
        """Advance to ``t_end`` through the ``targets`` times (default: multiples of the initial dt)."""
        if targets is None:
            n = max(1, int(round(t_end / self.opts.dt)))
            targets = [t_end * (i + 1) / n for i in range(n)]
        for tt in targets:
            self.advance(tt)
