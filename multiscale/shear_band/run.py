"""Driver of the plane-strain shear-band specimen (paper section 5.3) on :mod:`multiscale.fem`.

Loading: the anisotropic consolidation state ``sigma_yy = sigma_axial``, ``sigma_xx = sigma_zz =
sigma_lateral`` is imposed as the initial stress (elastic, in equilibrium with the loads at t = 0; strains
are measured from the consolidated state, as in the laboratory). Then plane-strain axial compression: the
top edge moves down to ``axial_strain * H`` (rough, ``u_y`` prescribed, ``u_x`` free: the upper platen may
translate, so the upper block can slide along the band), the bottom edge is fixed (``platens = "rough"``;
``"smooth"``: ``u_y = 0`` on the bottom and ``u_x = 0`` on the left face, a symmetry plane giving a
homogeneous field), and the lateral faces carry the constant pressure ``-sigma_lateral``.

Per step: the global stress ratio -I2/I1 of the boundary-averaged stress (``sigma_yy = F_y(top)/W``,
``sigma_xx = sigma_lateral``, ``sigma_zz`` the volume average), lateral strains of two LVDT pairs
(``(u_x(W, h) - u_x(0, h))/W``, tension positive, from the nodal displacements along the faces), and the
minimum normalised determinant of the acoustic tensor of the continuum tangent (H = 0) at one Gauss point
inside the band (``multiscale.localization``).

Control (``Loading.control``): ``"displacement"`` prescribes the top displacement throughout; past the
snap-back of the band mechanism (3.6 % with the shipped tables, docs/shear_band.md) no equilibrium exists
for a larger top displacement and the run stops at the last converged step. ``"band_slip"`` then continues
by indirect displacement control (:mod:`multiscale.fem.path_following`) on the slip across the band
(:func:`band_slip_functional`, [m]), the top displacement becoming an unknown, until the nominal axial
strain reaches its final value. The tables' clock is the largest nominal axial strain reached.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..constitutive import invariants as inv
from ..constitutive.drucker_prager import DruckerPrager
from ..errors import ConvergenceError, DEMError
from ..localization import continuum_tangent, min_det


def _band_angle(normal_deg):
    """Band inclination from the horizontal, in (-90, 90], of a band with normal at ``normal_deg``."""
    a = (normal_deg - 90.0) % 180.0
    return a - 180.0 if a > 90.0 else a


@dataclass
class Loading:
    sigma_axial: float = -210e3
    sigma_lateral: float = -105e3
    axial_strain: float = 0.07
    steps: int = 70
    platens: str = "rough"            # rough | smooth
    top_sliding: bool = True          # u_x of the top edge free (the upper platen translates)
    #: "displacement": the top displacement is prescribed throughout (the run stops where no equilibrium
    #: is found); "band_slip": where displacement control fails, continue by indirect displacement control
    #: on the slip across the band (multiscale.fem.path_following), the top displacement becoming an unknown
    control: str = "displacement"
    #: the largest principal strain increment a step may give any Gauss point [-] (None: no bound). A
    #: converged step beyond it is redone smaller; under displacement control a runaway that no step down
    #: to 1/8 of the nominal one keeps below it switches a "band_slip" run to the slip control, whose
    #: steps keep below it too. For DEM cells, whose friction and dilatancy are frozen within a step, it
    #: bounds the step's strain (the frozen-parameter error is first order in it)
    max_strain_increment: float | None = None


@dataclass
class CaseResult:
    columns: dict
    info: dict
    problem: object = None
    fields: dict = field(default_factory=dict)


def lvdt_strains(pb, width: float, heights):
    """Lateral strain of LVDT pairs at ``heights``: (u_x(W,h) - u_x(0,h)) / W, tension positive."""
    from ..fem.probes import edge_displacement
    return (edge_displacement(pb, width, heights) - edge_displacement(pb, 0.0, heights)) / width


def global_stress_ratio(sig_yy, sig_xx, sig_zz):
    s = np.array([[sig_xx, sig_yy, sig_zz, 0.0, 0.0, 0.0]])
    return float(inv.stress_ratio(s)[0])


def newton_options():
    """The band's Newton (:class:`multiscale.fem.newton.NewtonOptions`): 40 consistent-tangent iterations
    with a backtracking line search (the softening band makes full steps cycle between elastic and plastic
    states of neighbouring points), no divergence test, and after 15 iterations the elastic stiffness
    (past the loss of ellipticity in the band the consistent tangent is indefinite) up to 120 in all."""
    from ..fem.newton import ElasticFallback, NewtonOptions
    return NewtonOptions(max_iterations=40, divergence=math.inf, line_search=True,
                         elastic_fallback=ElasticFallback(after=15, max_iterations=120))


def build_problem(mesh, tags, height, laws, loading: Loading, model, quadrature_degree=None):
    """The specimen as a :class:`multiscale.fem.problem.MechanicsProblem` (module docstring: platens, lateral
    pressure, top displacement linear in t) in its consolidated initial stress; returns ``(problem,
    regions)``."""
    from ..fem import compat
    from ..fem.problem import Dirichlet, History, MechanicsProblem, Traction
    from ..fem.quadrature import Region
    nloc = compat.num_owned_cells(mesh)
    own = np.asarray(tags[:nloc])
    regions = []
    for tag, law in laws.items():
        regions.append(Region({1: "band", 0: "outside"}.get(tag, f"tag{tag}"),
                              np.nonzero(own == tag)[0].astype(np.int64), model, law))
    # linear in t, also beyond t = 1: a path-following iterate may pass the end of the history
    u_top = History(times=[0.0, 2.0], values=[0.0, -2.0 * loading.axial_strain * height])
    dirichlet = [Dirichlet("ymax", 1, u_top)]
    if not loading.top_sliding:
        dirichlet.append(Dirichlet("ymax", 0))
    if loading.platens == "rough":
        dirichlet += [Dirichlet("ymin", 0), Dirichlet("ymin", 1)]
    elif loading.platens == "smooth":
        dirichlet += [Dirichlet("ymin", 1), Dirichlet("xmin", 0)]
    else:
        raise ValueError(f"platens must be rough or smooth, got {loading.platens!r}")
    pl = -loading.sigma_lateral
    tractions = [Traction("xmin", pressure=History(pl)), Traction("xmax", pressure=History(pl))]
    pb = MechanicsProblem(mesh, regions, dirichlet=dirichlet, tractions=tractions, axis=1,
                          quadrature_degree=quadrature_degree)
    s0 = np.zeros(6)
    s0[0] = s0[2] = loading.sigma_lateral
    s0[1] = loading.sigma_axial
    pb.qmap.set_initial_stress(s0)
    return pb, regions


COLUMNS = ("step", "t", "axial_strain", "sig_yy", "sig_zz", "stress_ratio", "lvdt_lower", "lvdt_upper",
           "det_probe", "det_min_all", "det_probe_table_H", "H_table", "plastic_probe", "plastic_points",
           "newton_iterations", "control", "band_slip")


class BandRecorder:
    """The per-step records of one run (``COLUMNS``, the critical band normals) and the localization
    analysis at the probe Gauss point ``k_probe``. :meth:`before_commit` (the steppers' pre-commit hook)
    analyses the converged trial state with the parameters in force during the step and sets the tables'
    clock; :meth:`on_step` records the committed step and keeps its checkpoint (``last_committed``)."""

    def __init__(self, pb, model, regions, k_probe, width, loading, lvdt_heights, clock, slip, log, bar):
        self.pb, self.q, self.model = pb, pb.qmap, model
        self.k, self.width, self.loading, self.lvdt_heights = k_probe, width, loading, lvdt_heights
        self.clock, self.slip, self.log, self.bar = clock, slip, log, bar
        self.rows = {k: [] for k in COLUMNS}
        self.band_normal = []
        self.control = 0
        self.pending = {}
        self.probe_law = (next((r.law for r in regions if k_probe in set(r.points.tolist())), None)
                          if self.q.n else None)
        self.last_committed = None

    def localization(self, trial):
        """(min det at the probe, its normal, min det over all points, probe plastic) with H = 0."""
        q, model, i = self.q, self.model, self.k
        st = q.trial if trial else q.committed
        C = continuum_tangent(model, st["stress"][i:i + 1], q.committed["friction"][i:i + 1],
                              q.committed["dilatancy"][i:i + 1], H=0.0, plastic=q.plastic[i:i + 1])
        d, n = min_det(C, model.elastic, dim=2)
        Ca = continuum_tangent(model, st["stress"], q.committed["friction"], q.committed["dilatancy"],
                               H=0.0, plastic=q.plastic)
        da, _ = min_det(Ca, model.elastic, dim=2)
        return float(d[0]), n[0], float(da.min()), bool(q.plastic[i])

    def table_hardening(self):
        """H = pressure * d eta / d gamma_p at the probe over the step: the modulus implied by the parameter
        law (positive while the tables raise the friction, negative once they lower it). 0 for a DEM-backed
        law: calling it here would run (and commit) its cells a second time."""
        q, i = self.q, self.k
        t, c = q.trial, q.committed
        dg = t["gamma_p"][i] - c["gamma_p"][i]
        if not q.plastic[i] or dg <= 1e-14 or getattr(self.probe_law, "is_dem", False):
            return 0.0
        f_new, _ = self.probe_law.update(t["strain"][i:i + 1], t["stress"][i:i + 1], t["gamma_p"][i:i + 1],
                                         c["friction"][i:i + 1], c["dilatancy"][i:i + 1])
        pressure = -t["stress"][i, :3].mean()
        return float(pressure * (f_new[0] - c["friction"][i]) / dg)

    def localization_table_h(self):
        q, i = self.q, self.k
        H = self.table_hardening()
        C = continuum_tangent(self.model, q.trial["stress"][i:i + 1], q.committed["friction"][i:i + 1],
                              q.committed["dilatancy"][i:i + 1], H=H, plastic=q.plastic[i:i + 1])
        return float(min_det(C, self.model.elastic, dim=2)[0][0]), H

    def before_commit(self):
        # the acoustic tensor of the converged state with the parameters in force during the step,
        # before the semi-implicit update changes them; the tables then see the step's nominal strain
        self.pending["det"] = self.localization(trial=True)
        # the tables' abscissa: the largest nominal axial strain reached (equal to the current one under
        # displacement control; held while a controlled step moves the top back, i.e. during a snap-back)
        self.clock[0] = max(self.clock[0], self.loading.axial_strain * self.pb.t)
        self.pending["det_h"] = self.localization_table_h()

    def record(self, step, t, iters, det, det_h=(1.0, 0.0)):
        pb, q, rows, width, loading = self.pb, self.q, self.rows, self.width, self.loading
        rows["control"].append(self.control)
        rows["band_slip"].append(self.slip.value() if self.slip is not None else float("nan"))
        F = pb.boundary_forces()["ymax"]
        sig_yy = F[1] / width
        sig_zz = float(q.average("stress")[2])
        lv = lvdt_strains(pb, width, self.lvdt_heights)
        for k, v in (("step", step), ("t", t), ("axial_strain", loading.axial_strain * t),
                     ("sig_yy", float(sig_yy)), ("sig_zz", sig_zz),
                     ("stress_ratio", global_stress_ratio(sig_yy, loading.sigma_lateral, sig_zz)),
                     ("lvdt_lower", float(lv[0])), ("lvdt_upper", float(lv[1])), ("det_probe", det[0]),
                     ("det_min_all", det[2]), ("det_probe_table_H", det_h[0]), ("H_table", det_h[1]),
                     ("plastic_probe", int(det[3])), ("plastic_points", q.global_counts()["plastic_points"]),
                     ("newton_iterations", iters)):
            rows[k].append(v)
        self.band_normal.append(det[1])

    def record_initial(self):
        """Row 0: the elastic trial of the consolidated state (plastic flags false)."""
        self.q.update(self.pb.u)
        self.record(0, 0.0, 0, (1.0, np.array([1.0, 0.0, 0.0]), 1.0, False))
        self.last_committed = self.pb.checkpoint()

    def on_step(self, step, t, res):
        self.last_committed = self.pb.checkpoint()
        loading, rows, det = self.loading, self.rows, self.pending["det"]
        self.record(step, t, res.iterations, det, self.pending["det_h"])
        self.bar.step(min(loading.steps, int(t * loading.steps + 1e-9)),
                      f"axial {100 * loading.axial_strain * t:.2f} % ratio {rows['stress_ratio'][-1]:.4f}")
        if self.log and step % max(1, loading.steps // 7) == 0:
            self.log(f"  step {step} axial {100 * loading.axial_strain * t:.2f} % ratio "
                     f"{rows['stress_ratio'][-1]:.4f} det {det[0]:.3f} newton {res.iterations}")

    def columns(self):
        cols = {k: np.asarray(v) for k, v in self.rows.items()}
        nb = np.asarray(self.band_normal)
        cols["band_normal_angle_deg"] = np.degrees(np.arctan2(nb[:, 1], nb[:, 0])) % 180.0
        return cols


def probe_index(q, regions, probe):
    """The Gauss point nearest ``probe`` (x, y) [m] among the band's (all points if there is no band);
    -1 on a rank without points."""
    xyz = q.coordinates()
    band_pts = np.concatenate([r.points for r in regions if r.name == "band"] or [np.zeros(0, int)])
    cand = band_pts if band_pts.size else np.arange(q.n)
    return int(cand[np.argmin(np.linalg.norm(xyz[cand] - np.asarray(probe), axis=1))]) if q.n else -1


def run_case(mesh, tags, width, height, laws, loading: Loading, *, E=4e7, nu=0.2, probe=None,
             lvdt_heights=None, clock_ref=None, stop_on_failure=True, quadrature_degree=None,
             log=None, progress: str | None = None) -> CaseResult:
    """Run one specimen. ``laws``: {tag: law} (tags 0 outside, 1 band). ``probe``: (x, y) of the Gauss
    point followed by the localization analysis (default: the band point nearest the centre).
    ``clock_ref``: a one-element list the global-axial-strain laws read (set to the nominal axial strain
    before every parameter update). ``stop_on_failure``: a ConvergenceError (no equilibrium found even with
    line search and initial-stiffness iterations, in practice once the band point loses ellipticity) ends
    the run at the last converged step instead of raising, and so does a DEMError of the laws' cells (the
    FE state is put back to the last step the cells committed); ``info["stopped"]`` says so."""
    from ..fem.newton import LoadStepper, StepperOptions
    from ..progress import ProgressLine
    if loading.control not in CONTROLS:
        raise ValueError(f"control must be one of {CONTROLS}, got {loading.control!r}")
    model = DruckerPrager(E, nu)
    pb, regions = build_problem(mesh, tags, height, laws, loading, model, quadrature_degree)
    k_probe = probe_index(pb.qmap, regions, probe if probe is not None else (0.5 * width, 0.5 * height))
    if lvdt_heights is None:
        lvdt_heights = (0.25 * height, 0.75 * height)
    slip = band_slip_functional(pb, tags, width) if loading.control == "band_slip" else None
    bar = ProgressLine(loading.steps, progress, enabled=progress is not None)   # over the load factor
    rec = BandRecorder(pb, model, regions, k_probe, width, loading, lvdt_heights,
                       clock_ref if clock_ref is not None else [0.0], slip, log, bar)
    dt = 1.0 / loading.steps
    # band-slip runs fail fast under displacement control (3 cut-backs) before switching to the slip control
    stepper = LoadStepper(pb, newton_options(),
                          StepperOptions(dt=dt, dt_min=0.99 * dt * 0.5 ** 3 if slip is not None else 1e-2 / loading.steps,
                                         cutback=0.5, max_strain_increment=loading.max_strain_increment))
    stepper.on_step, stepper.before_commit = rec.on_step, rec.before_commit
    rec.record_initial()
    t0 = time.perf_counter()
    stopped, switched, follower = _run_controls(pb, stepper, rec, slip, loading, stop_on_failure, log)
    info = _case_info(mesh, pb, rec, stepper, follower, lvdt_heights, loading, stopped, switched)
    info["wall_time_s"] = time.perf_counter() - t0
    # end-of-run fields: deviatoric strain per cell, min det per point
    q = pb.qmap
    fields = {"eps_s_cell": q.cell_average(inv.deviatoric_strain(q.committed["strain"])), "points": q.coordinates()}
    return CaseResult(rec.columns(), info, pb, fields)


def _run_controls(pb, stepper, rec, slip, loading, stop_on_failure, log):
    """Displacement control to the end, then (``control = "band_slip"``, where it failed) the slip control.
    Returns ``(stopped, switched, follower)``: why the run stopped early (None: it did not), where it
    switched to the slip control (None: it did not) and the path follower (None)."""
    stopped = switched = follower = None
    dem_failed = False
    try:
        for k in range(loading.steps):
            stepper.advance((k + 1) / loading.steps)
    except ConvergenceError as e:
        if slip is None and not stop_on_failure:
            raise
        stopped = str(e)
    except DEMError as e:
        pb.restore(rec.last_committed)      # back to the last step the cells committed (its rows written)
        if not stop_on_failure:
            raise
        stopped, dem_failed = _dem_stop(e, loading, pb, log), True
    if slip is not None and stopped is not None and not dem_failed:
        switched = {"axial_strain": float(loading.axial_strain * pb.t), "reason": stopped}
        stopped = None
        rec.control = 1
        if log:
            log(f"  displacement control failed at {100 * loading.axial_strain * pb.t:.2f} %: band-slip control")
        try:
            follower = follow_band_slip(pb, slip, loading, rec.rows, rec.on_step, log,
                                        before_commit=rec.before_commit)
        except ConvergenceError as e:
            if not stop_on_failure:
                raise
            stopped = str(e)
        except DEMError as e:
            pb.restore(rec.last_committed)
            if not stop_on_failure:
                raise
            stopped = _dem_stop(e, loading, pb, log)
    return stopped, switched, follower


def _case_info(mesh, pb, rec, stepper, follower, lvdt_heights, loading, stopped, switched) -> dict:
    """The run's summary numbers (``CaseResult.info``)."""
    from ..fem import compat
    q, rows, k_probe = pb.qmap, rec.rows, rec.k
    cols = rec.columns()
    xyz = q.coordinates()
    hit = np.nonzero(cols["det_probe"] <= 0.0)[0]
    hit_h = np.nonzero(cols["det_probe_table_H"] <= 0.0)[0]
    fol = follower
    return {
        "cells": compat.num_global_cells(mesh), "gauss_points": q.comm.allreduce(q.n),
        "probe_point": [float(v) for v in xyz[k_probe]] if k_probe >= 0 else None,
        "lvdt_heights": [float(h) for h in lvdt_heights],
        "steps": len(rows["step"]) - 1, "cutbacks": stepper.cutbacks, "newton_iterations": stepper.iterations,
        "max_strain_increment": loading.max_strain_increment,
        "increment_cutbacks": stepper.increment_cutbacks + (fol.increment_cutbacks if fol else 0),
        "elastic_fallback_steps": stepper.fallbacks + (fol.fallbacks if fol else 0),
        "control": loading.control, "switched_to_band_slip": switched,
        "controlled_steps": fol.step if fol else 0,
        "controlled_iterations": fol.iterations if fol else 0,
        "controlled_cutbacks": fol.cutbacks if fol else 0,
        "max_axial_strain": float(np.max(np.asarray(rows["axial_strain"]))),
        "wall_time_s": None, "stopped": stopped,
        "final_axial_strain": float(cols["axial_strain"][-1]),
        "critical_band_angle_deg_last_step": float(_band_angle(cols["band_normal_angle_deg"][-1])),
        "peak_stress_ratio": float(cols["stress_ratio"].max()),
        "peak_axial_strain": float(cols["axial_strain"][np.argmax(cols["stress_ratio"])]),
        "localization_onset_step": int(cols["step"][hit[0]]) if hit.size else None,
        "localization_onset_axial_strain": float(cols["axial_strain"][hit[0]]) if hit.size else None,
        "localization_onset_axial_strain_table_H": float(cols["axial_strain"][hit_h[0]]) if hit_h.size else None,
    }


CONTROLS = ("displacement", "band_slip")


def _dem_stop(err, loading, pb, log) -> str:
    """The reason a run stops when its DEM cells fail a step (lost particles, a servo that missed its
    target, LIGGGHTS killed...): the outputs cover the steps before, every cell keeps that committed state."""
    why = (f"DEM cells failed the step after {100 * loading.axial_strain * pb.t:.3f} % axial strain; the run "
           f"stops at its last committed step (outputs up to there). Cause: {err}")
    if log:
        log(f"  {why}")
    return why


def band_slip_functional(pb, tags, width, tol=1e-9):
    """Slip across the band as a :class:`multiscale.fem.path_following.DisplacementFunctional` [m]:
    the mean over the two lateral faces of ``(u(lower edge) - u(upper edge)) . t``, the relative
    displacement of the band's lower edge node with respect to its upper edge node at ``x = 0`` and
    ``x = width`` along the band direction ``t`` (unit, from the lower edge's end points). Positive when
    the upper block slides down along a band rising to the right. The band is the set of cells tagged 1."""
    from ..fem import compat
    from ..fem.path_following import DisplacementFunctional
    from ..fem.probes import cell_node_coordinates
    nloc = compat.num_owned_cells(pb.mesh)
    band_cells = np.nonzero(np.asarray(tags[:nloc]) == 1)[0]
    P = cell_node_coordinates(pb, band_cells)[:, :2]       # of every rank
    ends = {}
    for x in (0.0, float(width)):
        y = P[np.abs(P[:, 0] - x) <= tol * width, 1]
        if y.size < 2:
            raise ValueError("band-slip control needs a band (cells tagged 1) crossing both lateral faces "
                             f"x = 0 and x = {width}; found {y.size} band nodes on the face x = {x}")
        ends[x] = (y.min(), y.max())
    t = np.array([width, ends[width][0] - ends[0.0][0]])
    t /= np.linalg.norm(t)
    terms = []
    for x, (lo, hi) in ends.items():
        for comp in (0, 1):
            terms += [((x, lo), comp, 0.5 * t[comp]), ((x, hi), comp, -0.5 * t[comp])]
    return DisplacementFunctional.at_points(pb, terms, label="band slip")


def follow_band_slip(pb, slip, loading, rows, on_step, log=None, before_commit=None):
    """Continue a run whose displacement control failed by indirect displacement control on ``slip``
    (:class:`multiscale.fem.path_following.PathFollower`) until the nominal load factor reaches 1 (the
    prescribed final axial strain). The first slip increment is the slip of the last converged prescribed
    step; a step may change the load factor by at most 1/steps (the output resolution of the prescribed
    run); the last one ends within 1e-3/steps of t = 1. Returns the follower (its step, iteration and cut-back
    counts). ``before_commit``: the follower's pre-commit hook."""
    from ..fem.path_following import PathFollower, PathOptions
    s = np.asarray(rows["band_slip"], float)
    inc0 = float(s[-1] - s[-2]) if s.size >= 2 else 0.0
    if not inc0 > 0.0:
        inc0 = 1e-3 * max(abs(float(s[-1])), 1e-9)
    opts = PathOptions(increment=0.5 * inc0, min_increment=1e-4 * inc0, max_increment=50.0 * inc0,
                       max_dt=1.0 / loading.steps, end_tolerance=1e-3 / loading.steps,
                       max_strain_increment=loading.max_strain_increment)
    first = int(rows["step"][-1])
    fol = PathFollower(pb, slip, opts, newton_options(), log=None,
                       on_step=lambda step, t, res: on_step(first + step, t, res), before_commit=before_commit)
    max_steps = 50 * loading.steps
    while pb.t < 1.0 - opts.end_tolerance:
        if fol.step >= max_steps:
            raise ConvergenceError(f"band-slip control: {max_steps} controlled steps did not reach the final "
                                   f"axial strain (at {100 * loading.axial_strain * pb.t:.3f} %); the slip grows "
                                   "without the top moving down: raise [loading] steps or check the set-up")
        fol.advance(1.0)
    return fol
