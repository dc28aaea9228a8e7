"""A parameter law whose friction and dilatancy come from DEM unit cells (the method's STEP 1).

It plugs into the same hook as tables and stress-dilatancy (:mod:`multiscale.parameters`): after each
converged load step, ``update(strain, stress, gamma_p, friction, dilatancy)`` receives the converged
state at every point. For every cell:

1. *precondition*: the cell is advanced with the mean converged strain increment of the points it serves,
   expressed in the principal axes of that increment (the cell sees principal strains; LIGGGHTS 3.8.0 has
   no working sheared periodic box, see docs). The principal axes are ordered to match the global
   x, y, z as closely as possible, so a coaxial test keeps its axes. The angle between the cell's axes and
   that principal frame is recorded per cell (``CellLog.frame_angles``, :mod:`multiscale.coupling.frame`;
   a region warns above ``frame_warning_deg``); :mod:`multiscale.coupling.sheared_law` gives YADE cells
   the whole increment instead;
2. *probe*: from the new committed state, the strain-controlled axes follow the probe increment (by
   default the same increment, times ``probe_scale``) while the stress-controlled axes hold the cell's
   committed stress. Advance and probe run in one LIGGGHTS process
   (:meth:`multiscale.dem.cell.DEMCell.advance_and_probe`): the advance's restart is the committed
   state, the probe continues in memory and is discarded;
3. *upscale*: friction and dilatancy from the probe (:mod:`multiscale.coupling.upscaling`), given to all
   points of the cell for the next step. The plastic dilatancy is the probe's increment minus an elastic
   part (:mod:`multiscale.coupling.dilatancy_estimate`). By default (``moduli = "fixed"``) with the
   consolidated cell's K, G, which are also the continuum's: the continuum's elastic plus plastic strain
   then reproduces the probe's, whatever the cell's true moduli; the beta is used when the plastic shear
   is at least ``min_plastic_fraction`` of the shear (``acceptance = "fraction"``). Options (issue 16):
   ``moduli = "unloading"`` measures the compliance of the cell's new state by three uncommitted
   all-strain-controlled unloading probes, one per axis (``unloading_probe`` = 1e-5; a sheared cell's
   moduli are far from the consolidated cell's), ``"hertz"`` scales K, G by ``(p/p0)^(1/3)``;
   ``acceptance = "bound"`` uses a beta only when its half range over the stiffness uncertainty
   ``modulus_uncertainty`` is within ``beta_tolerance``. On the section 5.2 demo both options made the
   volumetric strain worse (docs/coupling.md, measured), hence the defaults. Every probe records the
   half range (``cell_beta_half_range``) and whether its beta was used (``cell_beta_accepted``).
   ``dilatancy = "paper"`` takes the total beta in independent mode and the plastic one in
   stress-dilatancy mode, as the paper does (section 4); a probe whose beta is not accepted leaves the
   cell's last accepted value.

Cells whose points all *unloaded* elastically in the step (no plastic shear and a stress ratio -I2/I1
that did not rise) are still advanced, so that their history follows the points, but are not probed:
their parameters stay. Points loading elastically towards the yield surface are probed, so that a
friction that is too high for the cell's current state cannot freeze them elastic for ever. A failed cell run is retried once
from its committed state (a DEM failure leaves that state intact); a second failure stops the run with
the cell's error (deck path and log tail).

A cell that loses its confinement under the continuum's increment (``on_collapse = "hold"``; default
``"stop"``, the behaviour above): its advance's end state must carry at least ``collapse_fraction`` x
its consolidation pressure on every wall (else :class:`multiscale.errors.CellCollapseError`,
``"open_wall"``), and such a failure, a non-compressive stress to hold or a servo that cannot hold its
target (:class:`multiscale.errors.ServoError`) *holds* the cell for that update instead of stopping the
run: nothing is committed (its committed state stays the last successful one), its points keep their
previous friction and dilatancy (as inadmissible pairs do), the increment it was given is dropped (the
next update gives it the next increment of its points), and the event is recorded (``CellLog.held``).
Such a failure is not retried (the same deck from the same restart repeats it). A cell held in more
than ``max_holds`` consecutive updates stops the run; any other failure stops it as before.

Adaptive groups (``grouping``, an :class:`multiscale.coupling.adaptive.AdaptiveGrouping`): before the
cells run in a step, the grouping is revisited with the step's converged strains; a point (or a set of
points) that leaves its group gets a new cell, a clone of the group cell's committed state (the state
before this step), which inherits the group's last measurable dilatancy. Then every cell runs as above.

The runs of a step go to a cell farm (:mod:`multiscale.coupling.farm`): longest first (each cell's
last measured run as its estimate) on ``workers`` threads, and, when the farm is shared by the ranks
of an MPI job (:class:`multiscale.coupling.region_law.DEMRegionLaw`), on the workers of every rank.
Where a cell runs does not change its history (the same deck from the same committed restart).

Strains are tension positive, the cell's increments are logarithmic principal strains; stresses in Pa.
"""
from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..constitutive import invariants as inv
from ..constitutive.tensors import from_mandel, to_mandel
from ..errors import DEMError, ParameterError
from .farm import CellFailure, CellFarm, Job, as_path
from .frame import frame_angle
from .dilatancy_estimate import (SCALINGS, accept, alignment, compliance_from_probes, estimate, mean_pressure,
                                 path_moduli, unloading_probe)
from .upscaling import measurable, parameters_from_probe

#: index of a cell axis by name (the stress_axes keys); fem.mesh.AXES is the string "xyz" of mesh axes
AXIS_INDEX = {"x": 0, "y": 1, "z": 2}


def principal_frame(deps6: np.ndarray):
    """Principal values (3,) and axes (3, 3, columns) of a Mandel strain increment, the axes permuted
    (and signed) so that column i is the one closest to global axis i."""
    w, V = np.linalg.eigh(from_mandel(np.asarray(deps6, float)))
    order = []
    free = [0, 1, 2]
    A = np.abs(V)
    # greedy assignment: the global axis with the most dominant component picks first
    for i in np.argsort(-A.max(axis=1)):
        j = max(free, key=lambda c: A[i, c])
        order.append((i, j))
        free.remove(j)
    perm = np.empty(3, int)
    for i, j in order:
        perm[i] = j
    V = V[:, perm]
    V *= np.sign(np.where(np.diag(V) == 0, 1.0, np.diag(V)))[None, :]
    return w[perm], V


def quantize(v: np.ndarray, digits: int = 12) -> np.ndarray:
    """Round a cell's principal increment to ``digits`` significant digits (of its largest entry).

    Granular dynamics amplify any difference in the imposed wall motion, so increments that differ only
    at round-off (a mean over 8 or over 16 equal points, MPI reduction order) would give measurably
    different cells after a few steps. Rounding at 1e-12 relative makes them bit-identical and changes
    nothing physical.
    """
    v = np.asarray(v, float)
    m = np.max(np.abs(v))
    if m == 0 or not np.isfinite(m):
        return v
    q = 10.0 ** (np.floor(np.log10(m)) - digits + 1)
    return np.round(v / q) * q


@dataclass
class CellLawConfig:
    """Options of :class:`DEMCellLaw` (scenario keys of ``[material.dem]`` have the same names)."""

    model: str                              # "drucker_prager" or "matsuoka_nakai"
    mode: str = "independent"               # or "stress_dilatancy"
    critical_friction: float | None = None  # stress_dilatancy: eta_cv (DP) or phi_cv [rad] (MN)
    stress_axes: tuple = ("x", "y")         # axes held at the committed stress during a probe
    probe_scale: float = 1.0                # probe increment = probe_scale * last converged increment
    dilatancy: str = "plastic"              # "plastic" (elastic part removed), "total", or "paper" (total in
                                            # independent mode, plastic in stress_dilatancy mode)
    elastic: tuple | None = None            # (K, G) [Pa] for the elastic correction (the consolidated cell's)
    workers: int = 1                        # cells run concurrently per MPI rank (threads driving subprocesses)
    retries: int = 1
    min_plastic_fraction: float = 0.1       # acceptance "fraction": beta used when d eps_s^p >= this * d eps_s
    moduli: str = "fixed"                   # "fixed": K, G throughout (the continuum's: a consistent split);
                                            # "unloading": the compliance of three unloading probes of the
                                            # cell's new state, every step; "hertz": K, G x (p/p0)^(1/3)
    unloading_probe: float = 1e-5           # size of those probes (log strain)
    elastic_pressure: float | None = None   # p0 [Pa, compression positive] of `elastic`; None: the pressure
                                            # at the start of the cell's first probe (its consolidated state)
    acceptance: str = "fraction"            # "fraction": beta used when d eps_s^p >= min_plastic_fraction d eps_s;
                                            # "bound": when its half range over the modulus uncertainty
                                            # <= beta_tolerance (recorded either way: cell_beta_half_range)
    modulus_uncertainty: float = 0.1        # relative uncertainty of the elastic stiffness (bulk and shear,
                                            # each, either way; docs/coupling.md: measured)
    beta_tolerance: float = 0.05            # largest accepted half range of beta
    frame_warning_deg: float = 10.0         # warn (once per region) when a principal-axis cell's frame is
                                            # this far from its increment's principal frame (multiscale.coupling.frame)
    on_collapse: str = "stop"               # "stop": a failed cell stops the run; "hold": a cell that loses a
                                            # wall or whose servo fails keeps its state and its points' parameters
    collapse_fraction: float = 0.01         # hold: a wall below this x the cell's consolidation pressure is lost
    max_holds: int = 3                      # hold: consecutive holds of one cell before the run stops

    def __post_init__(self):
        if self.on_collapse not in ON_COLLAPSE:
            raise ParameterError(f"on_collapse must be one of {ON_COLLAPSE}, got {self.on_collapse!r}")
        if not 0.0 < self.collapse_fraction <= 0.5:     # the same range as the TOML reader's
            raise ParameterError(f"collapse_fraction must be in (0, 0.5], got {self.collapse_fraction!r}")
        if int(self.max_holds) != self.max_holds or self.max_holds < 1:
            raise ParameterError(f"max_holds must be an integer >= 1, got {self.max_holds!r}")
        if not 0.0 <= self.frame_warning_deg <= 90.0:
            raise ParameterError(f"frame_warning_deg must be in [0, 90] degrees, got {self.frame_warning_deg!r}")
        if self.dilatancy not in DILATANCY_ESTIMATES:
            raise ParameterError(f"dilatancy must be one of {DILATANCY_ESTIMATES}, got {self.dilatancy!r}")
        if self.moduli not in SCALINGS:
            raise ParameterError(f"moduli must be one of {SCALINGS}, got {self.moduli!r}")
        if self.acceptance not in ACCEPTANCES:
            raise ParameterError(f"acceptance must be one of {ACCEPTANCES}, got {self.acceptance!r}")
        if not (self.modulus_uncertainty >= 0 and self.beta_tolerance > 0):
            raise ParameterError("modulus_uncertainty must be >= 0 and beta_tolerance > 0, got "
                                 f"{self.modulus_uncertainty}, {self.beta_tolerance}")

    def plastic(self) -> bool:
        """True when the dilatancy is the probe's plastic part (else the total)."""
        return self.dilatancy == "plastic" or (self.dilatancy == "paper" and self.mode == "stress_dilatancy")


DILATANCY_ESTIMATES = ("plastic", "total", "paper")
ON_COLLAPSE = ("stop", "hold")


def farm_runs_per_update(cfg: CellLawConfig) -> int:
    """How many collective farm runs one :meth:`DEMCellLaw.update` makes: the step's runs, plus three
    rounds of unloading probes when the moduli are measured (a rank without cells of a shared farm must
    call ``farm.run([])`` as often)."""
    return 4 if (cfg.plastic() and cfg.moduli == "unloading") else 1
ACCEPTANCES = ("bound", "fraction")


def estimator_options(t) -> dict:
    """The dilatancy estimator's keys of a scenario table (:class:`multiscale.scenario.Table`), as
    :class:`CellLawConfig` keyword arguments: dilatancy, moduli, unloading_probe, elastic_pressure,
    acceptance, modulus_uncertainty, beta_tolerance, min_plastic_fraction."""
    return {"dilatancy": t.string("dilatancy", "plastic", choices=DILATANCY_ESTIMATES),
            "moduli": t.string("moduli", "fixed", choices=SCALINGS),
            "unloading_probe": t.number("unloading_probe", 1e-5, positive=True, hi=1e-3),
            "elastic_pressure": t.number("elastic_pressure", None, positive=True),
            "acceptance": t.string("acceptance", "fraction", choices=ACCEPTANCES),
            "modulus_uncertainty": t.number("modulus_uncertainty", 0.1, lo=0.0, hi=10.0),
            "beta_tolerance": t.number("beta_tolerance", 0.05, positive=True),
            "min_plastic_fraction": t.number("min_plastic_fraction", 0.1, lo=0.0, hi=1.0)}


@dataclass
class CellLog:
    """What the law did in one update, for progress lines and histories."""

    n_advanced: int = 0             # cells that ran in the step (advance only, or advance + probe)
    n_probed: int = 0               # of those, cells probed (the others unloaded: advance only)
    n_cells: int = 0                # cells in existence after the step
    n_new: int = 0                  # cells created in the step (adaptive splits: clones)
    probes: list = field(default_factory=list)
    advance_s: float = 0.0          # advance-only runs (unloading cells), summed over cells
    advance_probe_s: float = 0.0    # fused advance + probe runs, summed over cells
    # the farm's run of the update (multiscale.coupling.farm.FarmStats; over all MPI ranks' cells)
    imbalance: float = 1.0          # largest worker slot's summed cell seconds / the mean slot's
    makespan_s: float = 0.0         # largest worker slot's summed cell seconds
    farm_wall_s: float = 0.0        # wall time of the farm's run (the slowest rank)
    slots: int = 1                  # ranks x workers
    ranks_used: int = 1             # ranks that ran at least one cell
    # per cell (in cell order): the angle [degrees] between the cell's frame and the principal frame of the
    # increment it was given (multiscale.coupling.frame.frame_angle); a sheared cell takes the whole increment
    frame_angles: list = field(default_factory=list)
    # on_collapse = "hold": the cells held in the update (nothing committed, parameters kept), one dict each
    hold: bool = False              # the policy is "hold" (the held count is then a history column)
    held: list = field(default_factory=list)

    @property
    def n_held(self) -> int:
        return len(self.held)

    def columns(self) -> dict:
        """Mean probe diagnostics of the step (history columns; nan when nothing was probed)."""
        out = {}   # beta_half_range: half range of the plastic beta over modulus_uncertainty (inf: unbounded)
        for k in ("beta_total", "plastic_fraction", "beta_half_range", "stress_ratio"):
            v = [p[k] for p in self.probes]
            out[f"cell_{k}"] = float(np.mean(v)) if v else float("nan")
        acc = [float(p["measured"]) for p in self.probes]
        out["cell_beta_accepted"] = float(np.mean(acc)) if acc else float("nan")
        out["dem_inadmissible_kept"] = float(sum(bool(p.get("inadmissible_kept")) for p in self.probes))
        out["cell_frame_angle_max_deg"] = float(max(self.frame_angles)) if self.frame_angles else float("nan")
        out.update(dem_cells=float(self.n_cells), dem_cells_new=float(self.n_new),
                   dem_cells_advanced_only=float(self.n_advanced - self.n_probed),
                   dem_imbalance=float(self.imbalance), dem_makespan_s=float(self.makespan_s),
                   dem_farm_wall_s=float(self.farm_wall_s), dem_slots=float(self.slots))
        if self.hold:
            out["dem_cells_held"] = float(self.n_held)
        return out


class DEMCellLaw:
    """Friction and dilatancy from DEM cells; ``groups[i]`` are the point indices served by ``cells[i]``.

    ``grouping`` (optional, :class:`multiscale.coupling.adaptive.AdaptiveGrouping`) makes the groups
    adaptive: it must start with the groups given, and the new cells of its splits are made by
    ``new_cell(parent_cell, index)`` (default: a clone into ``g{index:05d}`` beside the first cell).
    ``farm`` (optional, :class:`multiscale.coupling.farm.CellFarm`): the pool the cells run on (default:
    this process's own, ``cfg.workers`` threads); a farm shared by MPI ranks must be called on every
    rank at every update (``farm.run([])`` where a rank has no law).
    """

    def __init__(self, cfg: CellLawConfig, cells, groups, n_points: int, initial=None, grouping=None,
                 new_cell=None, farm: CellFarm | None = None):
        if len(cells) != len(groups):
            raise ParameterError("one group of points per cell")
        if grouping is not None:
            if grouping.n != n_points or grouping.n_groups != len(groups) or any(
                    not np.array_equal(a, b) for a, b in zip(grouping.groups, groups)):
                raise ParameterError("the adaptive grouping must start with the law's groups")
        self.grouping = grouping
        self._new_cell = new_cell
        if cfg.plastic() and cfg.elastic is None:
            raise ParameterError(f"dilatancy = {cfg.dilatancy!r} in mode {cfg.mode!r} needs the elastic moduli "
                                 "(K, G) of the continuum")
        self.cfg, self.cells, self.groups, self.n = cfg, list(cells), [np.asarray(g) for g in groups], n_points
        covered = np.concatenate(self.groups) if self.groups else np.zeros(0, int)
        if np.unique(covered).size != covered.size:
            raise ParameterError("a point is served by two cells")
        self.prev_strain = np.zeros((n_points, 6))
        self.prev_gamma = np.zeros(n_points)
        self.prev_ratio = np.zeros(n_points)
        self.beta = np.zeros(len(cells))     # last measurable plastic dilatancy of each cell (0 at start)
        self.p0 = cfg.elastic_pressure       # pressure of the moduli cfg.elastic (None: the first probe's)
        self._initial = initial
        self.log = CellLog(n_cells=len(self.cells))
        self.records: list[list[dict]] = []
        # the pool the cells run on (all MPI ranks' cells when it is shared by the ranks of a region:
        # multiscale.coupling.farm); the cost estimate of each cell is its last measured run [s]
        self.farm = farm if farm is not None else CellFarm(None, cfg.workers, cfg.retries)
        self.cost = np.full(len(self.cells), np.nan)
        # on_collapse = "hold": per cell, consecutive updates held (0: its last run committed) and all holds
        self.held_streak = np.zeros(len(self.cells), int)
        self.held_total = np.zeros(len(self.cells), int)

    # -- the law interface --------------------------------------------------------------------------
    def initial(self, n):
        if self._initial is None:
            raise ParameterError("DEMCellLaw needs initial (friction, dilatancy); use initial_from_probe()")
        f, d = self._initial
        return np.broadcast_to(np.asarray(f, float), (n,)).copy(), np.broadcast_to(np.asarray(d, float), (n,)).copy()

    def initial_from_probe(self, deps_principal, stress_axes=None):
        """Initial parameters of every cell from a probe of its committed state (nothing committed)."""
        d = np.asarray(deps_principal, float)
        out = self._map([self._job(i, "probe", (d, self._control(stress_axes))) for i in range(len(self.cells))])
        res = [self._upscale(i, rec) for i, rec in enumerate(out)]
        fr = np.zeros(self.n)
        di = np.zeros(self.n)
        for i, (f, d, rec) in enumerate(res):
            fr[self.groups[i]], di[self.groups[i]] = f, d
        self._initial = (fr, di)
        return fr.copy(), di.copy()

    def update(self, strain, stress, gamma_p, friction, dilatancy):
        strain = np.asarray(strain, float)
        deps = strain - self.prev_strain
        dgam = np.asarray(gamma_p, float) - self.prev_gamma
        ratio = inv.stress_ratio(np.asarray(stress, float))
        unloading = (dgam <= 0.0) & (ratio <= self.prev_ratio + 1e-12)
        fr, di = np.array(friction, float, copy=True), np.array(dilatancy, float, copy=True)
        n_new = self._regroup(strain) if self.grouping is not None else 0

        jobs = []
        angles = []
        for i, g in enumerate(self.groups):
            d6 = deps[g].mean(axis=0)
            angles.append(frame_angle(d6))
            vals = self._cell_increment(d6, g)
            if np.all(unloading[g]):
                # elastic unloading: advanced with the points, keeps its parameters, costs no probe
                jobs.append(self._job(i, "advance", (vals,)))
            else:
                # advance (committed) and probe (discarded) in one LIGGGHTS process; on failure nothing
                # is committed, so a retry repeats both
                jobs.append(self._job(i, "advance_probe", (vals, self.cfg.probe_scale * vals, self._control(None))))
        out = self._map(jobs)
        held = {i: o for i, o in enumerate(out) if isinstance(o, CellFailure)}
        compliance = (self._unloading_compliance(jobs, out, held) if self._measures_moduli()
                      else [None] * len(jobs))
        times = np.zeros((len(self.cells), 2))
        res = []
        for i, (j, o) in enumerate(zip(jobs, out)):
            c = self.cost[i]
            if j.op == "advance" or i in held:
                times[i, 0 if j.op == "advance" else 1] = c
                res.append(None)
            else:
                times[i, 1] = c
                if compliance[i] is not None:
                    o[1]["elastic_compliance"] = compliance[i]
                elif self._measures_moduli():
                    o[1]["compliance_missing"] = True
                res.append(self._upscale(i, o[1]))
        recs = []
        for i, r in enumerate(res):
            if r is None:
                continue
            f, d, rec = r
            kept = not self._admissible(f, d)
            if kept:
                # the return map cannot take these parameters (Drucker-Prager: 3G + K eta beta <= 0, a
                # contractive beta too negative for the friction): the points keep the previous ones
                f, d = float(np.mean(fr[self.groups[i]])), float(np.mean(di[self.groups[i]]))
            else:
                fr[self.groups[i]], di[self.groups[i]] = f, d
            recs.append({"cell": i, "inadmissible_kept": kept, "beta": rec["beta_used"], "friction": f, "dilatancy": d,
                         "stress": rec["stress"], "beta_total": float(rec["beta"]),
                         "plastic_fraction": float(rec.get("plastic_fraction", np.nan)),
                         "beta_half_range": float(rec.get("beta_half_range", np.nan)),
                         "measured": bool(rec.get("measured", True)),
                         "stress_ratio": float(inv.stress_ratio(to_mandel(np.asarray(rec["stress"]))[None])[0])})
        held_recs = self._hold(held, jobs, fr, di)
        self.log = CellLog(n_advanced=len(self.cells) - len(held), n_probed=len(recs), n_cells=len(self.cells),
                           n_new=n_new, probes=recs,
                           advance_s=float(times[:, 0].sum()), advance_probe_s=float(times[:, 1].sum()),
                           frame_angles=angles, hold=self.cfg.on_collapse == "hold", held=held_recs,
                           **self._farm_log())
        self.records.append(recs)
        self.prev_strain = strain.copy()
        self.prev_gamma = np.asarray(gamma_p, float).copy()
        self.prev_ratio = ratio
        return fr, di

    # -- internals ----------------------------------------------------------------------------------
    #: the cell takes principal values only (LIGGGHTS); a sheared cell's law says False
    principal_only = True
    #: a stop for too many consecutive holds is kept in ``pending_stop`` instead of raised, for a caller that
    #: must raise it on every MPI rank at once (:class:`multiscale.coupling.region_law.DEMRegionLaw`)
    defer_stop = False
    pending_stop = None

    def _hold(self, held: dict, jobs, fr, di) -> list[dict]:
        """The records of the cells held in this update (``on_collapse = "hold"``): their points keep
        the friction and dilatancy they had (``fr``, ``di`` are left as given), their committed state is
        untouched (the failed run committed nothing). Counts the consecutive holds; a cell held in more
        than ``max_holds`` consecutive updates stops the run (DEMError)."""
        n = len(self.cells)
        for a in ("held_streak", "held_total"):   # cells created by adaptive splits start at 0
            v = getattr(self, a)
            if v.size < n:
                setattr(self, a, np.concatenate([v, np.zeros(n - v.size, int)]))
        ok = np.ones(n, bool)
        ok[list(held)] = False
        self.held_streak[ok] = 0
        recs = []
        for i, e in sorted(held.items()):
            self.held_streak[i] += 1
            self.held_total[i] += 1
            g = self.groups[i]
            recs.append({"cell": i, "workdir": str(self.cells[i].workdir), "op": jobs[i].op, "kind": e.kind,
                         "axis": e.axis, "wall_stress": e.wall_stress, "limit": e.limit,
                         "friction": float(np.mean(fr[g])), "dilatancy": float(np.mean(di[g])),
                         "increment": [float(v) for v in jobs[i].args[0]], "streak": int(self.held_streak[i]),
                         "message": e.summary})
        over = [r for r in recs if r["streak"] > self.cfg.max_holds]
        if over:
            r = over[0]
            err = DEMError(f"cell {r['cell']} ({r['workdir']}) was held in {r['streak']} consecutive updates "
                           f"(on_collapse = \"hold\", max_holds = {self.cfg.max_holds}); the run stops at its last "
                           f"committed step; raise max_holds or take smaller load steps ([stepping]). Last failure "
                           f"({r['kind']}):\n{held[r['cell']].message}")
            if not self.defer_stop:
                raise err
            self.pending_stop = err    # raised on every rank by the region law, after its collective log
        return recs

    def _cell_increment(self, d6, points):
        """What the cell is advanced by for the mean Mandel increment ``d6`` of its ``points``: its
        principal values (3,) in the matched axes (:func:`principal_frame`), quantized."""
        vals, _ = principal_frame(d6)
        return quantize(vals)

    @staticmethod
    def _estimate(deps, dsigma, K, G, delta, compliance=None):
        return estimate(deps, dsigma, K, G, delta, compliance=compliance)

    @staticmethod
    def _alignment(deps, dsigma, stress, K, G, compliance=None):
        return alignment(deps, dsigma, stress, K, G, compliance)

    def _admissible(self, friction: float, dilatancy: float) -> bool:
        """Whether the continuum's return map accepts a cell's parameters: for Drucker-Prager the
        consistency denominator ``3G + K eta beta`` [Pa] (continuum moduli ``cfg.elastic``) must be
        positive (:meth:`multiscale.constitutive.drucker_prager.DruckerPrager.integrate`)."""
        if self.cfg.model != "drucker_prager" or self.cfg.elastic is None:
            return True
        K, G = self.cfg.elastic
        return bool(3.0 * G + K * friction * dilatancy > 0.0)

    def _regroup(self, strain) -> int:
        """Adaptive splits for this step, before any cell runs: clones of the parents' committed states."""
        splits = self.grouping.regroup(strain)
        for sp in splits:
            if sp.child != len(self.cells):
                raise ParameterError(f"adaptive grouping numbered a new group {sp.child}, expected {len(self.cells)}")
            parent = self.cells[sp.parent]
            if self._new_cell is not None:
                cell = self._new_cell(parent, sp.child)
            else:
                cell = parent.clone(Path(self.cells[0].workdir).parent / f"g{sp.child:05d}")
            self.cells.append(cell)
            self.beta = np.append(self.beta, self.beta[sp.parent])
            self.cost = np.append(self.cost, self.cost[sp.parent])   # a clone costs what its parent did
        self.groups = [np.asarray(g) for g in self.grouping.groups]
        return len(splits)

    def _job(self, i, op, args) -> Job:
        c = self.cells[i]
        job = Job(workdir=as_path(c.workdir), op=op, args=args, estimate=float(self.cost[i]),
                  grains=int(c.params.n_particles), label=str(i))
        if self.cfg.on_collapse == "hold" and op in ("advance", "advance_probe"):
            # the continuum's increment must leave every wall at least this loaded (CellCollapseError)
            job.hold, job.min_wall_stress = True, self.cfg.collapse_fraction * float(c.params.confining)
        return job

    def _map(self, jobs):
        """Run the cells' jobs (one per cell, in cell order) on the farm: every rank's cells of this update
        on ``ranks x workers`` slots, longest (last measured cost) first; returns the results in order
        and records each cell's measured cost for the next update's estimate."""
        if len(jobs) != len(self.cells):
            raise ParameterError("one job per cell")
        out = self.farm.run(jobs, self.cells)
        for i, c in self.farm.last_cost().items():
            self.cost[i] = c
        return out

    def _farm_log(self) -> dict:
        st = self.farm.last
        return {"imbalance": st.imbalance, "makespan_s": st.makespan_s, "farm_wall_s": st.wall_s,
                "slots": st.n_slots, "ranks_used": len(st.ranks_used())}

    def _measures_moduli(self) -> bool:
        return self.cfg.plastic() and self.cfg.moduli == "unloading"

    def _unloading_compliance(self, jobs, out, held=()):
        """Per probed cell, the compliance (3, 3) of its new committed state from three uncommitted
        all-strain-controlled unloading probes, one per axis (dilatancy_estimate.compliance_from_probes);
        None for cells not probed. The farm's statistics and cost estimates stay those of the main runs.
        Only the probed cells run them: a held cell (nothing committed) or one advanced only (unloading)
        has no compliance to measure, its probes' results would be discarded. Every rank calls the farm
        three times, with or without cells of its own (the farm's collective call)."""
        last, cost = self.farm.last, self.cost.copy()
        probed = [j.op == "advance_probe" and i not in held for i, j in enumerate(jobs)]
        idx = [i for i, ok in enumerate(probed) if ok]
        recs = [[None] * 3 for _ in jobs]
        for k in range(3):
            # from the new committed state, the advance's end (the record of the fused run's advance)
            kj = [self._job(i, "probe", (unloading_probe(out[i][0]["stress"], self.cfg.unloading_probe, k),
                                         (False, False, False))) for i in idx]
            for i, r in zip(idx, self.farm.run(kj, [self.cells[i] for i in idx])):
                recs[i][k] = r
        self.farm.last, self.cost = last, cost
        res = []
        for i, ok in enumerate(probed):
            if not ok:
                res.append(None)
                continue
            try:
                res.append(compliance_from_probes([r["deps"] for r in recs[i]], [r["dsigma"] for r in recs[i]]))
            except (ValueError, np.linalg.LinAlgError):
                res.append(None)   # a degenerate measurement: the cell's beta is not accepted this step
        return res

    def _control(self, stress_axes):
        axes = self.cfg.stress_axes if stress_axes is None else stress_axes
        ctl = [False, False, False]
        for a in axes:
            ctl[AXIS_INDEX[a]] = True
        return tuple(ctl)

    def _upscale(self, i, rec):
        """(friction, dilatancy, record) from a probe record; updates the cell's measurable beta."""
        cfg = self.cfg
        if cfg.plastic():
            stress0 = np.asarray(rec["stress"], float) - np.asarray(rec["dsigma"], float)
            if self.p0 is None:
                # the moduli are the consolidated cell's: its pressure is that of the first probe's start
                self.p0 = mean_pressure(stress0)
            S = rec.get("elastic_compliance")
            if rec.get("compliance_missing"):
                # its unloading probes gave no compliance (degenerate): the probe's beta is not used
                rec["measured"] = False
            scaling = "hertz" if cfg.moduli == "hertz" else "fixed"
            K, G = path_moduli(*cfg.elastic, self.p0, stress0, rec["stress"], scaling)
            if S is not None:
                K = G = None
            est = self._estimate(rec["deps"], rec["dsigma"], K, G, cfg.modulus_uncertainty, compliance=S)
            es = est.esp / est.plastic_fraction if est.plastic_fraction > 0 else 0.0
            rec["plastic_fraction"] = est.plastic_fraction
            rec["beta_half_range"] = est.half_width
            rec["plastic_alignment"] = self._alignment(rec["deps"], rec["dsigma"], rec["stress"], K, G, S)
            if rec.get("measured") is False:
                pass
            elif cfg.acceptance == "bound":
                rec["measured"] = accept(est, cfg.beta_tolerance, rec["plastic_alignment"])
            else:
                rec["measured"] = bool(est.esp > 0) and measurable(est.esp, es, cfg.min_plastic_fraction,
                                                                   rec["plastic_alignment"])
            if rec["measured"]:
                self.beta[i] = est.evp / est.esp
            # else: a probe whose plastic dilatancy is not known well enough (nearly elastic: a difference
            # of nearly equal numbers) or one that unloads the cell (plastic strain against the stress
            # deviator): the last value is kept
        else:
            self.beta[i] = rec["beta"]
        beta = self.beta[i]
        rec["beta_used"] = float(beta)
        s6 = to_mandel(np.asarray(rec["stress"], float))[None]
        f, d = parameters_from_probe(self.cfg.model, s6, [beta], self.cfg.mode, self.cfg.critical_friction)
        return float(f[0]), float(d[0]), rec

    # -- checkpoint ---------------------------------------------------------------------------------
    def save(self, folder: Path):
        """Snapshot the law and every cell's committed state into ``folder``."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        extra = {}
        if self.grouping is not None:
            extra = {f"grouping_{k}": v for k, v in self.grouping.state().items()}
        if self.p0 is not None:
            extra["p0"] = np.array(self.p0)
        if self.cfg.on_collapse == "hold":
            extra.update(held_streak=self.held_streak, held_total=self.held_total)
        np.savez(folder / "law.npz", prev_strain=self.prev_strain, prev_gamma=self.prev_gamma, beta=self.beta,
                 prev_ratio=self.prev_ratio, **extra)
        for i, c in enumerate(self.cells):
            c.clone(folder / f"cell{i}")
        (folder / "law.json").write_text(json.dumps({"n_cells": len(self.cells),
                                                     "workdirs": [str(c.workdir) for c in self.cells]}))

    def load(self, folder: Path):
        """Restore a snapshot written by :meth:`save`: cells go back to their workdirs (an adaptive law
        also gets back its groups, and the cells created after the snapshot are dropped)."""
        from .farm import load_cell
        folder = Path(folder)
        d = np.load(folder / "law.npz")
        self.prev_strain, self.prev_gamma, self.beta = d["prev_strain"], d["prev_gamma"], d["beta"]
        self.prev_ratio = d["prev_ratio"]
        if "p0" in d.files:
            self.p0 = float(d["p0"])
        # a snapshot of a run without on_collapse = "hold" (or of older code): no cell was ever held
        self.held_streak = d["held_streak"].astype(int) if "held_streak" in d.files else np.zeros(0, int)
        self.held_total = d["held_total"].astype(int) if "held_total" in d.files else np.zeros(0, int)
        info = json.loads((folder / "law.json").read_text())
        if self.grouping is not None:
            from .adaptive import AdaptiveGrouping
            self.grouping = AdaptiveGrouping.from_state(
                {k[len("grouping_"):]: d[k] for k in d.files if k.startswith("grouping_")})
            self.groups = [np.asarray(g) for g in self.grouping.groups]
        elif info["n_cells"] != len(self.cells):
            raise ParameterError(f"snapshot {folder} holds {info['n_cells']} cells, this law has {len(self.cells)}")
        for i, saved in enumerate(info["workdirs"]):
            # the law's own workdirs; cells created after start-up go beside the first, under their saved names
            if i < len(self.cells):
                wd = Path(self.cells[i].workdir)
            else:
                wd = Path(self.cells[0].workdir).parent / Path(saved).name
            grains = self.cells[i].meta.get("grains") if i < len(self.cells) else None
            shutil.rmtree(wd, ignore_errors=True)
            cell = load_cell(folder / f"cell{i}").clone(wd)
            if grains:   # a clone forgets its grain output (multiscale.dem.vtk): the cell it replaces had one
                cell.update_meta(grains=grains)
            if i < len(self.cells):
                self.cells[i] = cell
            else:
                self.cells.append(cell)
        for c in self.cells[info["n_cells"]:]:
            shutil.rmtree(Path(c.workdir), ignore_errors=True)
        del self.cells[info["n_cells"]:]
        self.cost = np.full(len(self.cells), np.nan)   # re-measured at the first update after the resume
