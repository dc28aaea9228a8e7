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


def edge_displacement(pb, x_edge: float, heights, tol=1e-9):
    """u_x at heights along the vertical edge x = x_edge, linear between its nodes (exact for Q1)."""
    V = pb.V
    bs = V.dofmap.index_map_bs
    nloc = V.dofmap.index_map.size_local
    X = V.tabulate_dof_coordinates()[:nloc]
    ux = pb.u.x.array.reshape(-1, bs)[:nloc, 0]
    on = np.abs(X[:, 0] - x_edge) < tol * max(1.0, abs(x_edge)) + 1e-12
    ys = pb.comm.allgather(X[on, 1])
    us = pb.comm.allgather(ux[on])
    y, u = np.concatenate(ys), np.concatenate(us)
    o = np.argsort(y)
    return np.interp(np.asarray(heights, float), y[o], u[o])


def lvdt_strains(pb, width: float, heights):
    """Lateral strain of LVDT pairs at ``heights``: (u_x(W,h) - u_x(0,h)) / W, tension positive."""
    return (edge_displacement(pb, width, heights) - edge_displacement(pb, 0.0, heights)) / width


def global_stress_ratio(sig_yy, sig_xx, sig_zz):
    s = np.array([[sig_xx, sig_yy, sig_zz, 0.0, 0.0, 0.0]])
    return float(inv.stress_ratio(s)[0])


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
    from ..fem import compat
    from ..fem.newton import LoadStepper, NewtonOptions, StepperOptions
    from ..fem.problem import Dirichlet, History, MechanicsProblem, Traction
    from ..fem.quadrature import Region
    model = DruckerPrager(E, nu)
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
    q = pb.qmap
    s0 = np.zeros(6)
    s0[0] = s0[2] = loading.sigma_lateral
    s0[1] = loading.sigma_axial
    q.set_initial_stress(s0)

    xyz = q.coordinates()
    band_pts = np.concatenate([r.points for r in regions if r.name == "band"] or [np.zeros(0, int)])
    if probe is None:
        probe = (0.5 * width, 0.5 * height)
    cand = band_pts if band_pts.size else np.arange(q.n)
    k_probe = int(cand[np.argmin(np.linalg.norm(xyz[cand] - np.asarray(probe), axis=1))]) if q.n else -1
    if lvdt_heights is None:
        lvdt_heights = (0.25 * height, 0.75 * height)
    clock = clock_ref if clock_ref is not None else [0.0]

    rows = {k: [] for k in ("step", "t", "axial_strain", "sig_yy", "sig_zz", "stress_ratio", "lvdt_lower",
                            "lvdt_upper", "det_probe", "det_min_all", "det_probe_table_H", "H_table", "plastic_probe", "plastic_points",
                            "newton_iterations", "control", "band_slip")}
    band_normal = []

    def localization(trial):
        st = q.trial if trial else q.committed
        i = k_probe
        C = continuum_tangent(model, st["stress"][i:i + 1], q.committed["friction"][i:i + 1],
                              q.committed["dilatancy"][i:i + 1], H=0.0, plastic=q.plastic[i:i + 1])
        d, n = min_det(C, model.elastic, dim=2)
        Ca = continuum_tangent(model, st["stress"], q.committed["friction"], q.committed["dilatancy"],
                               H=0.0, plastic=q.plastic)
        da, _ = min_det(Ca, model.elastic, dim=2)
        return float(d[0]), n[0], float(da.min()), bool(q.plastic[i])

    probe_law = next((r.law for r in regions if k_probe in set(r.points.tolist())), None) if q.n else None

    def table_hardening():
        """H = pressure * d eta / d gamma_p at the probe over the step: the modulus implied by the parameter
        law (positive while the tables raise the friction, negative once they lower it). 0 for a DEM-backed
        law: calling it here would run (and commit) its cells a second time."""
        i = k_probe
        t, c = q.trial, q.committed
        dg = t["gamma_p"][i] - c["gamma_p"][i]
        if not q.plastic[i] or dg <= 1e-14 or getattr(probe_law, "is_dem", False):
            return 0.0
        f_new, _ = probe_law.update(t["strain"][i:i + 1], t["stress"][i:i + 1], t["gamma_p"][i:i + 1],
                                    c["friction"][i:i + 1], c["dilatancy"][i:i + 1])
        pressure = -t["stress"][i, :3].mean()
        return float(pressure * (f_new[0] - c["friction"][i]) / dg)

    def localization_table_h():
        i = k_probe
        H = table_hardening()
        C = continuum_tangent(model, q.trial["stress"][i:i + 1], q.committed["friction"][i:i + 1],
                              q.committed["dilatancy"][i:i + 1], H=H, plastic=q.plastic[i:i + 1])
        return float(min_det(C, model.elastic, dim=2)[0][0]), H

    slip = band_slip_functional(pb, tags, width) if loading.control == "band_slip" else None
    mode = {"control": 0}

    def record(step, t, iters, det, det_h=(1.0, 0.0)):
        rows["control"].append(mode["control"])
        rows["band_slip"].append(slip.value() if slip is not None else float("nan"))
        F = pb.boundary_forces()["ymax"]
        sig_yy = F[1] / width
        sig_zz = float(q.average("stress")[2])
        lv = lvdt_strains(pb, width, lvdt_heights)
        rows["step"].append(step)
        rows["t"].append(t)
        rows["axial_strain"].append(loading.axial_strain * t)
        rows["sig_yy"].append(float(sig_yy))
        rows["sig_zz"].append(sig_zz)
        rows["stress_ratio"].append(global_stress_ratio(sig_yy, loading.sigma_lateral, sig_zz))
        rows["lvdt_lower"].append(float(lv[0]))
        rows["lvdt_upper"].append(float(lv[1]))
        rows["det_probe"].append(det[0])
        rows["det_min_all"].append(det[2])
        rows["det_probe_table_H"].append(det_h[0])
        rows["H_table"].append(det_h[1])
        rows["plastic_probe"].append(int(det[3]))
        rows["plastic_points"].append(q.global_counts()["plastic_points"])
        rows["newton_iterations"].append(iters)
        band_normal.append(det[1])

    pending = {}
    orig_commit = pb.commit

    def commit(hook=True):
        # the acoustic tensor of the converged state with the parameters in force during the step,
        # before the semi-implicit update changes them; the tables then see the step's nominal strain
        pending["det"] = localization(trial=True)
        # the tables' abscissa: the largest nominal axial strain reached (equal to the current one under
        # displacement control; held while a controlled step moves the top back, i.e. during a snap-back)
        clock[0] = max(clock[0], loading.axial_strain * pb.t)
        pending["det_h"] = localization_table_h()
        try:
            orig_commit(hook)
        except DEMError:
            # the cells could not follow the step: back to the last step they committed, whose history
            # rows are written; the run stops there (below)
            pb.restore(last_committed[0])
            raise
        last_committed[0] = pb.checkpoint()

    pb.commit = commit
    stepper = LoadStepper(pb, NewtonOptions(max_iterations=40),
                          StepperOptions(dt=1.0 / loading.steps, dt_min=1e-2 / loading.steps,
                                         max_strain_increment=loading.max_strain_increment))

    from ..progress import ProgressLine
    bar = ProgressLine(loading.steps, progress, enabled=progress is not None)   # over the load factor

    def on_step(step, t, res):
        record(step, t, res.iterations, pending["det"], pending["det_h"])
        bar.step(min(loading.steps, int(t * loading.steps + 1e-9)),
                 f"axial {100 * loading.axial_strain * t:.2f} % ratio {rows['stress_ratio'][-1]:.4f}")
        if log and step % max(1, loading.steps // 7) == 0:
            log(f"  step {step} axial {100 * loading.axial_strain * t:.2f} % ratio {rows['stress_ratio'][-1]:.4f}"
                f" det {pending['det'][0]:.3f} newton {res.iterations}")

    stepper.on_step = on_step
    q.update(pb.u)     # elastic trial of the initial state (plastic flags false)
    record(0, 0.0, 0, (1.0, np.array([1.0, 0.0, 0.0]), 1.0, False))
    last_committed = [pb.checkpoint()]
    t0 = time.perf_counter()
    stepper.newton_solver = newton_line_search
    if loading.control not in CONTROLS:
        raise ValueError(f"control must be one of {CONTROLS}, got {loading.control!r}")
    if slip is not None:
        # fail fast under displacement control (3 cut-backs) before switching to the slip control
        stepper.opts.dt_min = 0.99 * stepper.opts.dt * stepper.opts.cutback ** 3
    stopped = switched = None
    follower = None
    dem_failed = False
    try:
        for k in range(loading.steps):
            stepper.advance((k + 1) / loading.steps)
    except ConvergenceError as e:
        if slip is None and not stop_on_failure:
            raise
        stopped = str(e)
    except DEMError as e:
        if not stop_on_failure:
            raise
        stopped, dem_failed = _dem_stop(e, loading, pb, log), True
    if slip is not None and stopped is not None and not dem_failed:
        switched = {"axial_strain": float(loading.axial_strain * pb.t), "reason": stopped}
        stopped = None
        mode["control"] = 1
        if log:
            log(f"  displacement control failed at {100 * loading.axial_strain * pb.t:.2f} %: band-slip control")
        try:
            follower = follow_band_slip(pb, slip, loading, rows, on_step, log)
        except ConvergenceError as e:
            if not stop_on_failure:
                raise
            stopped = str(e)
        except DEMError as e:
            if not stop_on_failure:
                raise
            stopped = _dem_stop(e, loading, pb, log)
    wall = time.perf_counter() - t0
    cols = {k: np.asarray(v) for k, v in rows.items()}
    nb = np.asarray(band_normal)
    cols["band_normal_angle_deg"] = np.degrees(np.arctan2(nb[:, 1], nb[:, 0])) % 180.0
    det = cols["det_probe"]
    hit = np.nonzero(det <= 0.0)[0]
    hit_h = np.nonzero(cols["det_probe_table_H"] <= 0.0)[0]
    info = {
        "cells": compat.num_global_cells(mesh), "gauss_points": q.comm.allreduce(q.n),
        "probe_point": [float(v) for v in xyz[k_probe]] if k_probe >= 0 else None,
        "lvdt_heights": [float(h) for h in lvdt_heights],
        "steps": len(rows["step"]) - 1, "cutbacks": stepper.cutbacks, "newton_iterations": stepper.iterations,
        "max_strain_increment": loading.max_strain_increment,
        "increment_cutbacks": stepper.increment_cutbacks + (follower.increment_cutbacks if follower else 0),
        "control": loading.control, "switched_to_band_slip": switched,
        "controlled_steps": follower.step if follower else 0,
        "controlled_iterations": follower.iterations if follower else 0,
        "controlled_cutbacks": follower.cutbacks if follower else 0,
        "max_axial_strain": float(np.max(np.asarray(rows["axial_strain"]))),
        "wall_time_s": wall, "stopped": stopped,
        "final_axial_strain": float(cols["axial_strain"][-1]),
        "critical_band_angle_deg_last_step": float(_band_angle(cols["band_normal_angle_deg"][-1])),
        "peak_stress_ratio": float(cols["stress_ratio"].max()),
        "peak_axial_strain": float(cols["axial_strain"][np.argmax(cols["stress_ratio"])]),
        "localization_onset_step": int(cols["step"][hit[0]]) if hit.size else None,
        "localization_onset_axial_strain": float(cols["axial_strain"][hit[0]]) if hit.size else None,
        "localization_onset_axial_strain_table_H": float(cols["axial_strain"][hit_h[0]]) if hit_h.size else None,
    }
    # end-of-run fields: deviatoric strain per cell, min det per point
    eps_s_cell = q.cell_average(inv.deviatoric_strain(q.committed["strain"]))
    fields = {"eps_s_cell": eps_s_cell, "points": xyz}
    return CaseResult(cols, info, pb, fields)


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
    V = pb.V
    nloc = compat.num_owned_cells(pb.mesh)
    band_cells = np.nonzero(np.asarray(tags[:nloc]) == 1)[0]
    X = V.tabulate_dof_coordinates()
    nodes = np.unique(np.concatenate([V.dofmap.cell_dofs(int(c)) for c in band_cells])) if band_cells.size \
        else np.zeros(0, int)
    P = X[nodes, :2] if nodes.size else np.zeros((0, 2))
    ends = {}
    for x in (0.0, float(width)):
        on = P[np.abs(P[:, 0] - x) <= tol * width] if P.size else np.zeros((0, 2))
        ys = pb.comm.allgather(on[:, 1])
        y = np.concatenate(ys)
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


def follow_band_slip(pb, slip, loading, rows, on_step, log=None):
    """Continue a run whose displacement control failed by indirect displacement control on ``slip``
    (:class:`multiscale.fem.path_following.PathFollower`) until the nominal load factor reaches 1 (the
    prescribed final axial strain). The first slip increment is the slip of the last converged prescribed
    step; a step may change the load factor by at most 1/steps (the output resolution of the prescribed
    run); the last one ends within 1e-3/steps of t = 1. Returns the follower (its step, iteration and cut-back
    counts)."""
    from ..fem.newton import NewtonOptions
    from ..fem.path_following import PathFollower, PathOptions
    s = np.asarray(rows["band_slip"], float)
    inc0 = float(s[-1] - s[-2]) if s.size >= 2 else 0.0
    if not inc0 > 0.0:
        inc0 = 1e-3 * max(abs(float(s[-1])), 1e-9)
    opts = PathOptions(increment=0.5 * inc0, min_increment=1e-4 * inc0, max_increment=50.0 * inc0,
                       max_dt=1.0 / loading.steps, end_tolerance=1e-3 / loading.steps,
                       max_strain_increment=loading.max_strain_increment)
    first = int(rows["step"][-1])
    fol = PathFollower(pb, slip, opts, NewtonOptions(max_iterations=40), log=None,
                       on_step=lambda step, t, res: on_step(first + step, t, res),
                       finish_solver=newton_line_search)
    max_steps = 50 * loading.steps
    while pb.t < 1.0 - opts.end_tolerance:
        if fol.step >= max_steps:
            raise ConvergenceError(f"band-slip control: {max_steps} controlled steps did not reach the final "
                                   f"axial strain (at {100 * loading.axial_strain * pb.t:.3f} %); the slip grows "
                                   "without the top moving down: raise [loading] steps or check the set-up")
        fol.advance(1.0)
    return fol


def compare_curves(ref: dict, other: dict, along: str | None = None, *, relative_to: str = "point",
                   upto: float | None = None) -> dict:
    """Largest difference of the global stress ratio (``stress_ratio``) of two band runs.

    Both runs are cut at the axial strain both reached (a run that stopped early: at its stop; the other one
    interpolated linearly in axial strain to exactly there) and compared
    along ``along``: ``"band_slip"`` or ``"axial_strain"``, which must increase strictly in both; by default
    the slip when it does in both (a path-following run: the axial strain is not monotone across a
    snap-back), else the axial strain. **Every record of both runs** is compared with the other run
    interpolated linearly there; beyond the end of the shorter curve its last value is held, so a drop that
    one run shows by the common end and the other not yet is counted in full (comparing over the common
    range only would leave it out). ``upto`` cuts both along ``along`` (e.g. the reference's peak).

    ``relative_to``: ``"point"``, each difference over |stress_ratio| of ``ref`` at that abscissa;
    ``"peak"``, all over the largest stress ratio of ``ref``. Returns ``max_relative_difference``,
    ``compared_along``, ``common_axial_strain`` (where both were cut), ``coverage`` (the abscissa ``other``
    reached there over ``ref``'s, at most 1) and ``compared_up_to`` (the larger of the two ends).
    """
    def ok(x):
        return x.size > 1 and np.all(np.isfinite(x)) and np.all(np.diff(x) > 0)

    a_end = min(float(np.asarray(ref["axial_strain"], float)[-1]), float(np.asarray(other["axial_strain"], float)[-1]))

    def cut(h, key):
        """``key`` and the stress ratio of ``h`` up to the common end: the records up to the last one not
        beyond it (1e-4 relative: the same end; under path following the axial strain goes back and forth
        around a snap-back, so a run may pass the end and come back), and the state where it passes the end
        for the last time, interpolated linearly in axial strain."""
        e, x, r = (np.asarray(h[k], float) for k in ("axial_strain", key, "stress_ratio"))
        inside = np.nonzero(e <= a_end * (1 + 1e-4))[0]
        i = int(inside[-1]) if inside.size else 0
        if i == e.size - 1:
            return x, r
        x, r = x[:i + 2].copy(), r[:i + 2].copy()
        if e[i] < a_end * (1 - 1e-12):
            w = (a_end - e[i]) / (e[i + 1] - e[i])
            x[i + 1], r[i + 1] = x[i] + w * (x[i + 1] - x[i]), r[i] + w * (r[i + 1] - r[i])
            return x, r
        return x[:i + 1], r[:i + 1]

    keys = [along] if along is not None else ["band_slip", "axial_strain"]
    for key in keys:
        if key not in ref or key not in other:
            continue
        (xa, ra), (xb, rb) = cut(ref, key), cut(other, key)
        if not (ok(xa) and ok(xb)):
            continue
        coverage = float(min(1.0, xb[-1] / xa[-1])) if xa[-1] != 0 else 1.0
        if upto is not None:
            ka, kb = xa <= upto + 1e-12 * abs(upto), xb <= upto + 1e-12 * abs(upto)
            xa, ra, xb, rb = xa[ka], ra[ka], xb[kb], rb[kb]
        x = np.concatenate([xa, xb])
        d = np.abs(np.concatenate([np.interp(xa, xb, rb) - ra, rb - np.interp(xb, xa, ra)]))
        if relative_to == "point":
            d = d / np.abs(np.interp(x, xa, ra))
        elif relative_to == "peak":
            d = d / float(np.max(np.abs(np.asarray(ref["stress_ratio"], float))))
        else:
            raise ValueError(f"compare_curves: relative_to must be 'point' or 'peak', got {relative_to!r}")
        return {"max_relative_difference": float(np.max(d)), "compared_along": key,
                "compared_up_to": float(max(xa[-1], xb[-1])), "common_axial_strain": a_end, "coverage": coverage}
    raise ValueError(f"compare_curves: {' nor '.join(keys)} does not increase strictly in both runs")


ELASTIC_FALLBACK = {"after": 15, "max_iterations": 120, "used": 0}


def newton_line_search(problem, opts, log=None):
    """:func:`multiscale.fem.newton.newton_step` with a backtracking line search on |R_free|.

    The softening band (parameters lowered after the peak) makes full Newton steps cycle between elastic and
    plastic states of neighbouring points; halving the correction (down to 1/64) until the residual
    decreases breaks the cycle. Same convergence test as the FE solver. After ``ELASTIC_FALLBACK["after"]``
    consistent-tangent iterations without convergence (past the loss of ellipticity in the band the consistent
    tangent is indefinite), the iteration continues with the elastic stiffness (initial-stiffness method,
    linearly convergent but robust) up to ``ELASTIC_FALLBACK["max_iterations"]`` iterations in all."""
    import math
    from ..fem.newton import NewtonResult
    from ..fem.problem import LinearSolveFailure
    pb = problem
    pb.apply_dirichlet()
    err = pb.update_state()
    if err:
        return NewtonResult(False, 0, [], f"return map: {err}")
    r, full = pb.assemble_residual()
    r0 = r
    res = [r]
    maxit = max(opts.max_iterations, ELASTIC_FALLBACK["max_iterations"])
    q = pb.qmap
    for it in range(maxit + 1):
        if not math.isfinite(r):
            return NewtonResult(False, it, res, "non-finite residual")
        if r <= max(opts.rtol * r0, opts.atol + opts.ftol * full):
            if it > ELASTIC_FALLBACK["after"]:
                ELASTIC_FALLBACK["used"] += 1
            return NewtonResult(True, it, res, "converged")
        if it == maxit:
            break
        elastic = it >= ELASTIC_FALLBACK["after"]
        if elastic:
            b = q.tangent_q.x.array.reshape(-1, 36)
            saved_t = b.copy()
            for reg in q.regions:
                b[q._dof36[reg.points]] = reg.model.elastic.C.reshape(36)
        pb.assemble_jacobian()
        if elastic:
            b[:] = saved_t
        u0 = pb.u.x.array.copy()
        try:
            pb.solve_increment()
        except LinearSolveFailure as e:
            return NewtonResult(False, it, res, str(e))
        du = pb.u.x.array - u0
        alpha = 1.0
        while True:
            pb.u.x.array[:] = u0 + alpha * du
            err = pb.update_state()
            if err:
                rn = math.inf
            else:
                rn, full = pb.assemble_residual()
            if elastic or rn < (1.0 - 1e-4 * alpha) * r or alpha <= 1.0 / 64:
                break
            alpha *= 0.5
        if err:
            return NewtonResult(False, it + 1, res, f"return map: {err}")
        r = rn
        res.append(r)
    return NewtonResult(False, maxit, res, f"no convergence in {maxit} iterations")
