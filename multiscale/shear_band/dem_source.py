"""DEM cells as the material of the plane-strain band specimen (scenario kind ``shear_band``, table ``[dem]``).

The band's and the outside's friction and dilatancy come from LIGGGHTS unit cells instead of tables: one
cell per band element and one cell shared by the whole outside region (the "extraction performed
computationally" of the paper). The coupling itself is :class:`multiscale.coupling.region_law.DEMRegionLaw`
(one per region; STEP 1 of the method in :mod:`multiscale.coupling.law`); this module only

* reads the ``[dem]`` table::

      [dem]
      inside = "element"        # mapping of the band: "element" (one cell per element), "gauss" or "region"
      outside = "region"        # mapping of the outside region: one shared cell
      tolerance = 0.05          # for an "adaptive" mapping: see multiscale.coupling.adaptive
      mode = "independent"      # or "stress_dilatancy" (eta_cv = [material] critical_friction, eq. 2.9)
      seed = 1
      prepared = "path/to/cell" # optional: start from this prepared cell instead of preparing one
      consolidate = true        # committed stress path to the specimen's consolidation stress (below)
      consolidation_increment = 2.5e-3   # largest axial log-strain increment of that path
      consolidation_tolerance = 0.005    # relative tolerance on the axial (wall) stress reached
      initial_probe = [0.0, -1e-3, 0.0]  # principal increment (x, y, z) of the probe giving the initial parameters
      stress_axes = ["x"]       # axes held at the committed stress during every probe
      probe_scale = 1.0
      workers = 2               # cells run concurrently per MPI rank (threads of the cell farm,
                                # multiscale.coupling.farm; default 1)
      engine = "library"        # or "process": how the decks run (multiscale.dem.engine)
      cell_engine = "liggghts"  # or "yade": sheared YADE cells given the whole increment (below)
      cell_kinematics = "full"  # yade only: "full" (default) or "principal": the YADE cells take the principal
                                # values of the increment in their fixed axes, as LIGGGHTS cells (below)
      cell_spin = false         # yade, "full" only: true gives the cells their points' spin skew(grad du) too
      min_plastic_fraction = 0.1   # with acceptance = "fraction"; the dilatancy estimator's keys
                                   # dilatancy, moduli, acceptance, modulus_uncertainty, beta_tolerance,
                                   # elastic_pressure: multiscale.coupling.law (defaults: hertz, bound)
      E = "cell"                # continuum elasticity of the DEM run: "cell" (default, elastic probe of the
      nu = "cell"               # consolidated cell, cell_elasticity) or numbers [Pa], [-]
      elastic_probe = 1e-5      # axial log strain of that probe
      [dem.cell]                # DEMParams of the prepared cell; confining defaults to -sigma_lateral
      [dem.grains]              # optional: VTK files of the grains of these cells (multiscale.dem.vtk)
      cells = ["band:0", "outside:0"]   # band:K = the cell of band element K, outside:0 the shared one
      every = 1                 # every k-th committed state; contacts = true adds the contact network

* prepares one cell (isotropic at ``-sigma_lateral``) and **preconditions** it to the specimen's
  anisotropic consolidation state ``diag(sigma_lateral, sigma_axial, sigma_lateral)`` (x lateral, y axial,
  z out of plane): a committed stress path on which x and z hold their committed wall stress and y is
  shortened in secant-controlled increments until the cell's y wall stress equals ``sigma_axial``
  within the tolerance (:func:`consolidate`). Every region cell is a clone of that consolidated cell, so
  cells and continuum start from the same stress; the initial friction and dilatancy come from one probe
  of it;
* takes the continuum's elasticity from the consolidated cell (``E = nu = "cell"``, the default;
  :func:`cell_elasticity`): an uncommitted all-strain-controlled probe of ``-elastic_probe`` along y, the
  specimen's driven axis, x and z held at zero strain (the plane-strain specimen's constrained modulus in
  the loading direction of the anisotropic packing). The FE elasticity and the elastic correction of the
  cells' plastic dilatancy (``DEMRegionLaw`` uses the model's K, G) are then the cells' own; explicit
  numbers replace either. The ``[material]`` E, nu stay those of the ``[tables]`` reference run;
* chooses the plane-strain probe: the cell axes are the principal axes of each increment, ordered to
  match x, y, z (:func:`multiscale.coupling.law.principal_frame`). In the x-y plane-strain specimen z is
  always a principal direction with a zero increment, so it stays cell axis z and is strain controlled
  with a zero increment; ``stress_axes = ["x"]`` holds the in-plane lateral axis at its stress, as the
  lateral faces of the specimen hold 105 kPa;
* with ``cell_engine = "yade"`` (docs/yade.md) runs YADE periodic cells instead
  (:class:`multiscale.coupling.sheared_law.ShearedCellLaw`, the region law's sheared cells): the base cell
  is prepared from the same ``[dem.cell]`` DEMParams and consolidated along the same stress path
  (:class:`multiscale.yade.principal.PrincipalView`), the elasticity probe is the same, and each cell is
  then advanced by the whole symmetric increment of its points, ``H = exp(deps) - I`` in the specimen's
  axes (the stretch, with the shear component eps_xy the principal-axis cells drop; **no spin**: the
  band driver hands the parameter law the converged strains only). The plane-strain probe is the same
  ``H`` with the normal xx held (``stress_axes = ["x"]``, global axes) and zz, xz, yz strain controlled
  at the continuum's zero increments (``cell_spin = true``: plus the spin, below). Refused at reading: ``[dem.grains]``, ``moduli = "unloading"``,
  a LIGGGHTS ``prepared`` folder; ``on_collapse`` is no key of this kind;
* with ``cell_kinematics = "principal"`` (YADE cells only; refused by name with LIGGGHTS cells) the same
  YADE cells are driven principal-only, exactly as the LIGGGHTS cells: ``H = diag(expm1(v))`` with ``v``
  the principal values of the points' mean increment in the cell's fixed axes
  (:class:`multiscale.coupling.sheared_law.PrincipalShearedCellLaw`). Set against ``"full"`` on the same
  packing, that isolates the frame error of principal-axis cells (docs/yade.md). Their frame angle is
  recorded as every cell's (``cells/REGION/cells.csv``) and warned about above ``frame_warning_deg``;
* with ``cell_spin = true`` (YADE cells with ``cell_kinematics = "full"`` only; refused by name otherwise)
  each cell gets ``H = deps + W``: its points' mean strain increment plus their mean spin
  ``W = skew(grad du)`` of the converged step, evaluated at the Gauss points by the FE problem
  (:meth:`multiscale.fem.quadrature.QuadratureMap.track_spin`). In the band the material turns (half the
  shear, in simple shear), and the cells' fabric turns with it;
* records per step what the cells cost (:class:`TimedRegionLaw`: cells advanced and probed, wall time of
  the update, CPU time of the LIGGGHTS children) and the parameters each cell gave, and keeps every
  point's dilatancy at most its friction (Drucker-Prager): a point whose cell reports more keeps its
  previous parameters, and the step is printed and counted (``TimedRegionLaw._admissible``).

SI units, tension positive (consolidation stresses negative); cell increments are logarithmic principal
strains (a YADE cell's: the 3x3 increment above); friction/dilatancy are the Drucker-Prager ``eta`` and
``beta``. "LIGGGHTS children" in the cost records read "YADE children" for YADE cells.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..clock import children_cpu_s
from ..coupling.config import DEMCoupling, read_coupling
from ..coupling.region_law import DEMRegionLaw
from ..errors import DEMError, ScenarioError
from ..scenario import Table

REGION_NAMES = {1: "band", 0: "outside"}


@dataclass(frozen=True)
class DEMSource:
    """The ``[dem]`` table of a shear_band scenario (see the module docstring): the DEM coupling keys
    (``coupling``, the one reader :func:`multiscale.coupling.config.read_coupling` with the shear band's
    defaults: mappings ``inside``/``outside``, ``initial_probe`` along y, ``stress_axes = ["x"]``, the
    cell's ``confining = -sigma_lateral``) and this kind's own: the consolidation and the continuum's
    elasticity."""

    coupling: DEMCoupling
    consolidate: bool = True
    consolidation_increment: float = 2.5e-3
    consolidation_tolerance: float = 0.005
    E: float | None = None          # None: from the consolidated cell (cell_elasticity)
    nu: float | None = None
    elastic_probe: float = 1e-5

    @classmethod
    def from_table(cls, t: Table, base: Path, sigma_lateral: float) -> "DEMSource":
        c = read_coupling(t, "shear_band", Path(base), regions=tuple(REGION_NAMES.values()),
                          cell_defaults={"confining": -float(sigma_lateral)})
        kw = {"consolidate": t.boolean("consolidate", True),
              "consolidation_increment": t.number("consolidation_increment", 2.5e-3, positive=True, hi=0.05),
              "consolidation_tolerance": t.number("consolidation_tolerance", 0.005, positive=True, hi=0.2)}
        for key, hi in (("E", None), ("nu", 0.499)):
            v = t.raw(key, "cell")
            if v == "cell":
                v = None
            elif isinstance(v, str):
                raise t.error(key, f'must be "cell" (from the consolidated cell) or a number, got {v!r}')
            else:
                v = t.number(key, positive=(key == "E"), nonnegative=(key == "nu"), hi=hi)
            kw[key] = v
        kw["elastic_probe"] = t.number("elastic_probe", 1e-5, positive=True, hi=1e-3)
        t.finish()
        return cls(coupling=c, **kw)

    # the coupling keys the shear band's scenario and base cell read
    inside = property(lambda self: self.coupling.mapping_of("inside"))
    outside = property(lambda self: self.coupling.mapping_of("outside"))
    mode = property(lambda self: self.coupling.mode)
    seed = property(lambda self: self.coupling.seed)
    prepared = property(lambda self: self.coupling.prepared)
    stress_axes = property(lambda self: self.coupling.stress_axes)
    grains = property(lambda self: self.coupling.grains)
    cell_engine = property(lambda self: self.coupling.cell_engine)
    cell_kinematics = property(lambda self: self.coupling.cell_kinematics)
    cell_spin = property(lambda self: self.coupling.cell_spin)

    def params(self):
        """The DEMParams of the base cell (``[dem.cell]``, confining defaulting to -sigma_lateral)."""
        return self.coupling.params

    def region_config(self, tag: int, base_cell: Path) -> DEMCoupling:
        """The :class:`DEMCoupling` of region ``tag`` for :class:`DEMRegionLaw`: its mapping, the
        consolidated ``base_cell`` as the prepared cell, the grains of its cells."""
        g = self.grains.for_region(REGION_NAMES[tag]) if self.grains is not None else None
        return self.coupling.for_region("inside" if tag == 1 else "outside", prepared=Path(base_cell).resolve(),
                                        grains=g)


def cell_elasticity(cell, de: float = 1e-5) -> dict:
    """Isotropic elastic constants [Pa, -] of ``cell`` from an uncommitted, all-strain-controlled probe of
    ``-de`` (log strain, shortening) along y with x and z held at zero strain.

    That probe gives the constrained modulus ``M = d sig_yy / d eps_yy`` and the lateral coefficient
    ``lam = d sig_lat / d eps_yy`` (mean of x and z), so ``K = (M + 2 lam)/3``, ``G = (M - lam)/2``
    (:func:`multiscale.dem.elastic.elastic_moduli`, which the section 5.2 cell uses along z).
    Along y because y is the specimen's driven axis and the consolidated packing is anisotropic (x, for
    comparison, gives an M about 12 % lower at 400 grains); compression because that is the loading path; 1e-5 because
    it is elastic: at 400 grains a +1e-5 probe gives the same M within 3 % and a 1e-4 probe one 45 % lower
    (plastic). The lateral increments are small (a few Pa against ~120 Pa axially), so nu is the
    least certain number (0.02-0.05 measured); a negative nu is refused. Returns
    ``{"E", "nu", "K", "G", "M", "lam", "probe"}``.
    """
    from ..dem.elastic import elastic_moduli
    m = elastic_moduli(cell, "y", de)
    M, lam = m["M"], m["lam"]
    # = m["K"], m["G"] up to round-off (the last bit); kept in this order so that the band's outputs stay bit
    # for bit those before issue 18 (the initial probe's dilatancy moved by 3e-16 with m["K"], m["G"])
    K, G = (M + 2.0 * lam) / 3.0, (M - lam) / 2.0
    if not (K > 0 and G > 0):
        raise DEMError(f"DEM cell {cell.workdir}: the elastic probe ({-de:g} along y) gave K = {K:.4g} Pa, "
                       f"G = {G:.4g} Pa (not positive): give [dem] E and nu explicitly")
    E = 9.0 * K * G / (3.0 * K + G)
    nu = (3.0 * K - 2.0 * G) / (2.0 * (3.0 * K + G))
    if not 0.0 <= nu < 0.5:
        raise DEMError(f"DEM cell {cell.workdir}: the elastic probe gave nu = {nu:.4g} (outside [0, 0.5), the "
                       f"lateral stress increments are round-off sized): give [dem] nu explicitly")
    return {"E": float(E), "nu": float(nu), "K": float(K), "G": float(G), "M": float(M), "lam": float(lam),
            "probe": -float(de)}


def continuum_elasticity(src: DEMSource, cell) -> dict:
    """``{"E", "nu", "source", ...}`` of the DEM run's continuum: the ``[dem]`` numbers, or (``"cell"``)
    those of :func:`cell_elasticity` of the consolidated ``cell``."""
    info = {"source": "explicit"}
    if src.E is None or src.nu is None:
        w0, c0 = time.perf_counter(), children_cpu_s()
        info = dict(cell_elasticity(cell, src.elastic_probe), source="cell",
                    wall_s=time.perf_counter() - w0, cpu_s=children_cpu_s() - c0)
        info["cell_E"], info["cell_nu"] = info["E"], info["nu"]
    if src.E is not None:
        info["E"] = float(src.E)
    if src.nu is not None:
        info["nu"] = float(src.nu)
    if src.E is not None or src.nu is not None:
        info["source"] = "explicit" if (src.E is not None and src.nu is not None) else "cell+explicit"
    return info


def consolidate(cell, sigma_axial: float, sigma_lateral: float, *, max_increment=2.5e-3, tol=0.01,
                lateral_tol=0.02, max_advances=80) -> list[dict]:
    """Take ``cell`` along a committed stress path to ``diag(sigma_lateral, sigma_axial, sigma_lateral)``
    [Pa, tension positive]: x and z hold their committed wall stress (which must be ``sigma_lateral``
    within ``lateral_tol``), y is shortened (or lengthened) in increments of at most ``max_increment``
    (log strain) until the y wall stress is within ``tol`` (relative) of ``sigma_axial``.
    The increments after the first follow the secant slope of the last one. Returns one record per
    advance (axial increment, stresses, solid fraction, wall time); ``[]`` if the cell is already there.

    The axial target is on the wall stress, the measure the lateral servo holds, so the consolidated
    wall stresses are the specimen's and their ratio q/p is the specimen's 0.75 (for -210/-105 kPa). The
    Love-Weber stress the upscaling uses is about 0.8 % above the wall stress on every axis at
    N = 150-500 (the wall-contact term, docs/dem.md), which leaves its q/p within ~0.003 of the walls'.
    """
    # every advance of the path relaxes after its motion: with DEMParams.advance_skip_relax an advance ends
    # as soon as the wall stresses are within stress_tol (0.5 %) of their targets, and since each advance
    # holds the previous committed stress those errors add up along the path (measured: the lateral stress
    # drifted 3.5 % over 12 advances at 150 grains, against 0.02 % with relaxation)
    # (restored and written at the end: the clones and DEMCell.load see the cell's own setting again)
    with cell.temporary_params(advance_skip_relax=False):
        path = _consolidate(cell, sigma_axial, sigma_lateral, max_increment, tol, lateral_tol, max_advances)
    ws = np.asarray(cell.state["wall_stress"], float)
    for i in (0, 2):
        if abs(ws[i] / sigma_lateral - 1.0) > lateral_tol:
            raise DEMError(f"DEM cell {cell.workdir}: the consolidation path ended with the {'xyz'[i]} wall stress "
                           f"{ws[i]:.6g} Pa, more than {lateral_tol:.0%} from the lateral stress {sigma_lateral:.6g} "
                           "Pa (the servo drifted); lower [dem] consolidation_increment")
    return path


def _consolidate(cell, sigma_axial, sigma_lateral, max_increment, tol, lateral_tol, max_advances):
    ws = np.asarray(cell.state["wall_stress"], float)
    for i in (0, 2):
        if abs(ws[i] / sigma_lateral - 1.0) > lateral_tol:
            raise ScenarioError(
                f"DEM cell {cell.workdir}: its {'xyz'[i]} wall stress {ws[i]:.6g} Pa is not the specimen's "
                f"lateral stress {sigma_lateral:.6g} Pa (within {lateral_tol:.0%}); prepare the cell with "
                f"[dem.cell] confining = {-sigma_lateral:g} (the default) or give a cell prepared so")
    slope, sy = None, None

    def next_increment(k, last):
        nonlocal slope, sy
        if last is not None:   # secant slope of the last advance (sigma, eps tension positive: > 0)
            ds = float(last.record["wall_stress"][1]) - sy
            if ds / last.deps[1] > 0:
                slope = ds / last.deps[1]
        sy = float(cell.state["wall_stress"][1])
        if abs(sy / sigma_axial - 1.0) <= tol:
            return None
        if k == max_advances:
            raise DEMError(f"DEM cell {cell.workdir}: the consolidation path did not reach sigma_yy = {sigma_axial:g} Pa "
                           f"within {tol:.1%} in {max_advances} advances (last {sy:.6g} Pa); raise "
                           "[dem] consolidation_increment or consolidation_tolerance")
        d = (sigma_axial - sy) / slope if slope else -np.sign(sy - sigma_axial) * max_increment
        return [0.0, float(np.clip(d, -max_increment, max_increment)), 0.0]

    from ..dem.stress_path import drive_path
    return [_path_record(p) for p in drive_path(cell, next_increment, (True, False, True))]


def _path_record(p) -> dict:
    rec = p.record
    return {"advance": p.advance, "deps_yy": p.deps[1], "eps_yy_measured": float(rec["eps"][1]),
            "sig_xx": float(rec["stress"][0][0]), "sig_yy": float(rec["stress"][1][1]), "sig_zz": float(rec["stress"][2][2]),
            "wall_xx": float(rec["wall_stress"][0]), "wall_yy": float(rec["wall_stress"][1]),
            "wall_zz": float(rec["wall_stress"][2]), "eta": float(rec["eta"]),
            "solid_fraction": float(rec["solid_fraction"]), "wall_s": p.wall_s}


def base_cell(src: DEMSource, folder: Path, sigma_axial: float, sigma_lateral: float):
    """The consolidated cell every region cell is cloned from, in ``folder`` (reused if it is there), of
    the ``[dem] cell_engine``: a LIGGGHTS cell, or a YADE cell prepared from the same DEMParams
    (:meth:`multiscale.yade.YadeParams.from_dem`) and consolidated along the same committed stress path
    through its principal-axis view (:class:`multiscale.yade.principal.PrincipalView`: x and z hold
    their stress, y is stretched by ``diag(expm1(deps))``, no shear).

    Returns ``(cell, info)``: ``cell`` has the principal-axis interface (``probe`` by principal log
    strains, for :func:`cell_elasticity`; ``workdir``, the folder the regions clone); ``info`` has the
    preparation and consolidation costs and the path."""
    from ..coupling.sheared_law import CellEngine
    from ..dem import engine as dem_engine
    # the run-level [dem] engine, before the base cell is made (the region laws set it again later)
    dem_engine.configure(src.coupling.engine)
    engine = CellEngine(src.cell_engine, yade_cell=src.coupling.yade_cell)
    folder = Path(folder)
    info = {"folder": str(folder)}
    w0, c0 = time.perf_counter(), children_cpu_s()
    opened = engine.open(folder, src.params(), src.seed, clone_of=src.prepared)
    cell = engine.principal(opened)
    if opened.opened == "loaded":
        info["reused"] = True
    elif opened.opened == "cloned":
        info["prepared_from"] = str(src.prepared)
    info["prepare_wall_s"] = time.perf_counter() - w0
    info["prepare_cpu_s"] = children_cpu_s() - c0
    info["n_particles"] = int(cell.state["record"]["n_particles"])
    info["solid_fraction_prepared"] = float(cell.state["record"]["solid_fraction"])
    path = []
    if src.consolidate:
        w1, c1 = time.perf_counter(), children_cpu_s()
        path = consolidate(cell, sigma_axial, sigma_lateral, max_increment=src.consolidation_increment,
                           tol=src.consolidation_tolerance)
        info["consolidation_wall_s"] = time.perf_counter() - w1
        info["consolidation_cpu_s"] = children_cpu_s() - c1
    s = cell.stress
    info.update(consolidation_advances=len(path), consolidation_path=path,
                consolidated_stress=[float(s[i, i]) for i in range(3)],
                consolidated_wall_stress=[float(v) for v in cell.state["wall_stress"]],
                consolidation_axial_strain=float(sum(p["eps_yy_measured"] for p in path)),
                solid_fraction=float(cell.state["record"]["solid_fraction"]))
    return cell, info


class TimedRegionLaw(DEMRegionLaw):
    """:class:`DEMRegionLaw` that keeps, per call, the cost of its cells and the parameters they gave.

    ``steps[k]`` describes call k (0 = :meth:`initial`, then one per committed load step, the rows of the
    run's history): cells, cells probed, wall time of the call, CPU time of the LIGGGHTS children it
    waited for, the summed per-cell times of :class:`multiscale.coupling.law.CellLog`, and per cell the
    (friction, dilatancy) given to its points; with ``cell_spin`` also per cell the mean spin (3x3) of its
    points (``spin_mean``)."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.steps: list[dict] = []

    def _cells_params(self, friction, dilatancy):
        g = self.inner.groups
        return [(float(friction[p[0]]), float(dilatancy[p[0]])) for p in g]

    def initial(self, n):
        w0, c0 = time.perf_counter(), children_cpu_s()
        f, d = super().initial(n)
        self.steps.append({"call": 0, "cells": len(self.inner.cells), "probed": 1,
                           "advanced": 0, "wall_s": time.perf_counter() - w0, "cpu_s": children_cpu_s() - c0,
                           "advance_s": 0.0, "advance_probe_s": 0.0, "params": self._cells_params(f, d)})
        return f, d

    def update(self, strain, stress, gamma_p, friction, dilatancy):
        w0, c0 = time.perf_counter(), children_cpu_s()
        f, d = super().update(strain, stress, gamma_p, friction, dilatancy)
        f, d, kept = self._admissible(f, d, friction, dilatancy)
        log = self.inner.log
        e = np.asarray(strain, float)
        self.steps.append({"call": len(self.steps), "cells": len(self.inner.cells), "probed": log.n_probed,
                           # per cell, the mean converged strain (Mandel 6-vector) of its points: the continuum's
                           "strain_mean": [e[np.asarray(g)].mean(axis=0).tolist() for g in self.inner.groups],
                           "advanced": log.n_advanced, "wall_s": time.perf_counter() - w0,
                           "cpu_s": children_cpu_s() - c0, "advance_s": log.advance_s,
                           "advance_probe_s": log.advance_probe_s, "params": self._cells_params(f, d),
                           "unmeasured": sum(1 for p in log.probes if not p.get("measured", True)),
                           "imbalance": log.imbalance, "makespan_s": log.makespan_s,
                           "ranks_used": log.ranks_used, "cell_costs": [float(c) for c in self.inner.cost],
                           "inadmissible_kept": kept})
        if self.wants_spin:   # per cell, the mean spin skew(grad du) of its points (the FE problem's)
            W = np.asarray(self._spin_source(), float)
            self.steps[-1]["spin_mean"] = [W[np.asarray(g)].mean(axis=0).tolist() for g in self.inner.groups]
        return f, d

    def _admissible(self, f, d, f_prev, d_prev):
        """Drucker-Prager needs dilatancy <= friction (the return map refuses more). Points whose cell
        reports more keep their previous (admissible) friction and dilatancy for the next step; each
        such step is printed. Returns ``(f, d, number of points kept)``. Since unloading probes no
        longer update the dilatancy (:func:`multiscale.coupling.upscaling.plastic_alignment`) this did
        not happen in the demo; it stays as the explicit guard."""
        f, d = np.array(f, float, copy=True), np.array(d, float, copy=True)
        if self.model_name != "drucker_prager":
            return f, d, 0
        bad = d > f + 1e-12
        if np.any(bad):
            worst = float(np.max(d[bad] - f[bad]))
            f[bad] = np.asarray(f_prev, float)[bad]
            d[bad] = np.asarray(d_prev, float)[bad]
            print(f"[dem {self.name}] update {len(self.steps)}: {int(bad.sum())} point(s) got dilatancy above "
                  f"friction (by up to {worst:.3g}); they keep their previous parameters", flush=True)
        return f, d, int(bad.sum())

    @property
    def cells_used(self) -> int:
        """Number of DEM cells this region runs (``n_elements`` is DEMRegionLaw's element count)."""
        return len(self.inner.cells) if self.inner is not None else 0


def make_laws(src: DEMSource, tags_owned: np.ndarray, model, model_name: str, base: Path, out: Path, comm,
              critical_friction=None, rerun: bool = False) -> dict:
    """{tag: TimedRegionLaw} for the band (1) and outside (0) regions, bound to their element counts;
    the cells live under ``out/cells/{band,outside}/``. ``rerun`` (``--resume``: this kind keeps no
    checkpoints and runs again from the start): the cell folders a previous run left there are cleared
    and its initial parameters (``initial.json``, the same probe of the same base cell) are reused
    (``DEMRegionLaw.resuming``); no snapshot is loaded, so the cells start again from the base cell."""
    laws = {}
    for tag in (1, 0):
        law = TimedRegionLaw(REGION_NAMES[tag], model_name, model, src.region_config(tag, base), critical_friction)
        law.bind(int(np.sum(np.asarray(tags_owned) == tag)), out, comm)
        law.resuming = bool(rerun)
        laws[tag] = law
    return laws
