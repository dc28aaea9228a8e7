"""DEM cells as the material of an FE region (scenario kind ``fem``, table ``[material.REGION.dem]``).

::

    [material.band]
    model = "drucker_prager"
    E = 5.6e6
    nu = 0.11
    [material.band.dem]
    mapping = "element"          # "gauss", "element", "region" (one shared cell) or "adaptive"
    tolerance = 0.05             # adaptive only: allowed deviation of a point's strain history from its
                                 # cell's, relative to the region's largest strain (multiscale.coupling.adaptive)
    max_cells = 64               # adaptive only, optional stop rule: at most this many cells, worst-fitting split first
    split_growth = 0.5           # adaptive only, optional stop rule: split a group only while its spread grows
                                 # by more than split_growth x tolerance per step
    mode = "independent"         # or "stress_dilatancy" (then critical_friction under [material.band])
    prepared = "cells/base"      # optional: a prepared cell to clone (else one is prepared)
    seed = 1
    initial_probe = [0.0, -1e-3, 0.0]   # principal increment of the initial probe (x, y, z)
    stress_axes = ["x"]          # axes held at the committed stress during a probe
    probe_scale = 1.0
    workers = 2                  # cells run concurrently on each MPI rank (threads; default 1)
    engine = "library"           # or "process": how the decks run (multiscale.dem.engine), run-level
    cell_engine = "liggghts"     # or "yade": sheared cells given the whole increment (multiscale.coupling.sheared_law)
    cell_kinematics = "full"     # yade only: "full" (the whole increment) or "principal" (its principal values in
                                 # the cell's fixed axes, as a LIGGGHTS cell; refused with "liggghts")
    cell_spin = false            # yade, "full" only: true gives the cells their points' spin skew(grad du) as well
                                 # (refused with "liggghts" and "principal")
    frame_warning_deg = 10.0     # warn once when a principal-axis cell's frame angle exceeds this (degrees)
    on_collapse = "stop"         # or "hold": a cell that loses a wall (or whose servo fails) under the
                                 # continuum's increment keeps its committed state and its points their
                                 # parameters for that update (multiscale.coupling.law); recorded in held.csv
    collapse_fraction = 0.01     # hold only: a wall below this x the consolidation pressure is lost
    max_holds = 3                # hold only: a cell held in more consecutive updates stops the run
    [material.band.dem.cell]     # DEMParams of the prepared cell (if it is prepared here)
    n_particles = 300
    [material.band.dem.grains]   # optional: VTK files of these cells' grains in OUT/grains/ (multiscale.dem.vtk)
    cells = ["band:0"]           # REGION:K = the region's cell K (rank 0's under MPI), "band:*" every cell
    every = 1

One cell is prepared (or loaded) and cloned for every group of points, so all start from the same
packing; the initial friction and dilatancy come from one probe of it. The elastic correction of the
dilatancy uses the region's E and nu. Under MPI each rank owns the cells of the points it owns; a
``region`` cell spanning ranks is owned by rank 0, driven by the all-reduced mean strain increment, and
its parameters are broadcast, so the result does not depend on the partition.

Who *runs* a cell is not who owns it: every update of the region is one call of the cell farm
(:mod:`multiscale.coupling.farm`) on all ranks, which puts the cells of every rank on ``ranks x
workers`` slots by their last measured cost (longest first) and runs each where it was put, from its
folder (a shared filesystem). A band concentrated on one rank's partition so runs on all ranks; the
history is the same (the same decks from the same restarts).

``adaptive``: all points of the region start in one cell; after each converged step, before the cells
run, points whose accumulated strain leaves their cell's path by more than ``tolerance`` times the
region's largest accumulated strain get cells of their own, clones of their group cell's committed
state (:mod:`multiscale.coupling.adaptive` defines the rule; groups never merge). ``tolerance = 0``
reproduces ``gauss``, a tolerance of 2 or more ``region``. Under MPI the grouping is decided on the
gathered histories of all the region's points: rank 0 gathers the converged states, has every cell run
of the region (on the farm, so on every rank's workers) and scatters the parameters back. The result then does not depend
on the partition, except that the points are numbered rank by rank, which can change which of two
equally good seeds a cluster forms around.

Cell log: after every update rank 0 appends a row to ``OUT/cells/REGION/cells.csv`` (cells in
existence, new cells, cells run, cells probed, DEM seconds summed over ranks; the farm's slots, ranks
that ran cells, load imbalance and makespan), one row per cell run to ``OUT/cells/REGION/costs.csv``
(owner, where it ran, estimate, measured seconds) and prints one line ``[dem REGION] update k: ...,
farm X s on N slots (imbalance I)``. With ``on_collapse = "hold"`` the row has ``cells_held``, the line
says how many cells were held, each held cell gets a line of its own and a row of
``OUT/cells/REGION/held.csv`` (update, rank, cell, what failed, the wall stress and its limit, the
parameters its points kept, its consecutive holds), and :meth:`collapse_summary` goes to summary.json.

Resume: with every FE checkpoint the scenario calls :meth:`DEMRegionLaw.save` (a snapshot of this
rank's cells' committed states, the law's state and the cell log); ``--resume`` sets ``resuming``
before :meth:`initial` (which then clears the cell folders of the interrupted run and reads the initial
parameters from ``OUT/cells/REGION/initial.json`` instead of probing again) and calls :meth:`load`
with the snapshot of the checkpoint's step. The resumed run reruns the same LIGGGHTS decks from the same
restart files, so its history is the uninterrupted one.
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from ..errors import DEMError, ScenarioError, raised_on_every_rank
from ..output import write_csv
from .adaptive import AdaptiveGrouping
from .farm import CellFarm, cost_rows
from .law import CellLawConfig, farm_runs_per_update
from .sheared_law import CellEngine
from .mapping import groups as make_groups


HELD_COLUMNS = ("update", "rank", "cell", "folder", "op", "kind", "axis", "wall_stress_pa", "limit_pa", "friction",
                "dilatancy", "streak", "deps_1", "deps_2", "deps_3")
HELD_HEADER = ("DEM cells of region {region} held (on_collapse = \"hold\"): the cell's run failed in a known way "
               "(kind: open_wall = a wall below limit_pa after the increment, non_compressive, servo_chatter, "
               "servo_not_converged: limit_pa = the servo's target), nothing was committed (the cell keeps its "
               "last committed state), its points kept friction and dilatancy (the model's units) for that "
               "update; streak = consecutive updates held; deps_1..3 = the dropped increment (principal log strains "
               "in the cell's axes x, y, z, tension positive); stresses in Pa, compression positive")

COSTS_HEADER = ("DEM cell runs of region {region}, one row per cell and update: owner = the rank owning the cell's "
                "points, index = the cell's number on that rank, rank/slot = where it ran (slot = rank x workers + "
                "thread), estimate_s = the scheduler's estimate (the cell's last measured run; first update: "
                "grain count), cost_s = measured wall seconds of the run")


class DEMRegionLaw:
    """Parameter law of one FE region backed by DEM cells; bound to the region by :meth:`bind`."""

    is_dem = True
    collective = True   # initial() and update() must be called on every MPI rank

    def __init__(self, name: str, model_name: str, model, config, critical_friction=None):
        """``config``: the region's :class:`multiscale.coupling.config.DEMCoupling` (its ``mapping``,
        cell keys and estimator); ``critical_friction``: eta_cv (DP) or phi_cv [rad] (MN), needed by
        ``mode = "stress_dilatancy"``."""
        c = self.config = config
        self.name, self.model_name, self.model = name, model_name, model
        self.mapping = c.mapping
        self.tolerance, self.max_cells, self.split_growth = c.tolerance, c.max_cells, c.split_growth
        self.mode = c.mode
        if self.mode == "stress_dilatancy" and critical_friction is None:
            raise c.error("mode", "stress_dilatancy needs critical_friction in the material table")
        self.critical = critical_friction
        self.prepared, self.seed, self.initial_probe = c.prepared, c.seed, list(c.initial_probe)
        el = model.elastic
        self.cfg = CellLawConfig(model=model_name, mode=self.mode, critical_friction=critical_friction,
                                 elastic=(el.K, el.G), **c.cell_law_options())
        # which cells (issue 16 section 1): LIGGGHTS' principal-axis cell or YADE's sheared cell
        # (multiscale.coupling.sheared_law); the key is read by multiscale.coupling.config
        self.cells = CellEngine(c.cell_engine, c.cell_kinematics, yade_cell=c.yade_cell, spin=c.cell_spin)
        # cell_spin: the FE problem binds the points' spin source (bind_spin; multiscale.fem.problem)
        self.wants_spin = self.cells.spin
        self._spin_source = self._spin_now = None
        self._frame_warned = False
        from ..dem import engine as dem_engine
        self.engine = c.engine   # run-level (multiscale.dem.engine): the last region read sets it
        dem_engine.configure(self.engine)
        self.params = c.params
        self.grains = c.grains
        if self.grains is not None and self.cells.name == "yade":
            raise c.error("grains", "grain VTK output is written for LIGGGHTS cells only (cell_engine = \"yade\")")
        self.n_elements = None   # mesh elements of the region on this rank (bind)
        self.out = None
        self.comm = None
        self.inner = None
        self.shared = self.gathered = False
        self.cell_log: dict[str, list] = {}
        self.farm = None
        self.resuming = False   # set by the FE scenario on --resume, before initial(): see load()

    @classmethod
    def from_material(cls, mat, region: str, model_name: str, model, base: Path) -> "DEMRegionLaw":
        """The law of a ``[material.REGION]`` table with a ``dem`` sub-table (kind ``fem``; registered in
        :data:`multiscale.materials.LAWS`): ``critical_friction`` (MN in degrees) and the
        ``[material.REGION.dem]`` keys (:func:`multiscale.coupling.config.read_coupling`, kind ``fem``)."""
        from .config import read_coupling
        crit = mat.number("critical_friction", None, nonnegative=True)
        if crit is not None and model_name == "matsuoka_nakai":
            crit = float(np.radians(crit))
        t = mat.table("dem")
        cfg = read_coupling(t, "fem", base, regions=(region,))
        t.finish()
        return cls(region, model_name, model, cfg, crit)

    def bind(self, n_elements: int, out: Path, comm, point_keys=None):
        """Called by the FE scenario once the region's owned mesh elements and the output folder are known.

        ``point_keys`` (optional, one integer per owned point of the region, unique over all ranks and
        independent of the partition, e.g. the input cell index x points per cell + k): the adaptive
        grouping under MPI then orders the gathered points by it, so that its clusters (and the result)
        do not depend on how the mesh was partitioned. Without it the points are taken rank by rank."""
        self.n_elements, self.out, self.comm = int(n_elements), Path(out), comm
        self.point_keys = None if point_keys is None else np.asarray(point_keys, np.int64)

    # -- the law interface --------------------------------------------------------------------------
    def initial(self, n):
        Cell, DEMCellLaw = self.cells, self.cells.law   # the region's engine (LIGGGHTS or YADE cells)
        if self.out is None:
            raise ScenarioError(f"region {self.name}: DEM law used before bind()")
        comm = self.comm
        root = self.out / "cells" / self.name
        base_dir = root / "base"
        init_file = root / "initial.json"
        if comm.rank == 0:
            base = (Cell.load(self.prepared) if self.prepared is not None
                    else Cell.open(base_dir, self.params, self.seed))
            base.check_contact_model()   # a prepared folder of another model string: refused before any run
            if self.resuming and init_file.exists():
                init = tuple(json.loads(init_file.read_text()))
            else:
                probe_law = DEMCellLaw(self.cfg, [base], [np.arange(1)], 1)
                fr0, di0 = probe_law.initial_from_probe(self.initial_probe)
                init = (str(base.workdir), float(fr0[0]), float(di0[0]))
                root.mkdir(parents=True, exist_ok=True)
                init_file.write_text(json.dumps(init))
        else:
            init = None
        base_path, fr0, di0 = comm.bcast(init, root=0)
        base = Cell.load(base_path)
        if self.resuming:
            # the interrupted run's cells (possibly advanced past its last checkpoint, or created after
            # it) go: load() restores the checkpoint's cells into the same folders
            for d in [root / f"rank{comm.rank}"] + ([root / "shared"] if comm.rank == 0 else []):
                shutil.rmtree(d, ignore_errors=True)
            comm.barrier()
        nq = n // self.n_elements if self.n_elements else 1
        # one pool for the cells of every rank (multiscale.coupling.farm): `workers` threads per rank
        self.farm = CellFarm(comm, self.cfg.workers, self.cfg.retries)
        if self.mapping == "adaptive":
            # serial: this rank's points; MPI: every point of the region, gathered on rank 0
            self.gathered = comm.size > 1
            self.counts = comm.allgather(int(n)) if self.gathered else [int(n)]
            ntot = sum(self.counts)
            # the canonical order of the points (by their partition-independent keys; serial: the same)
            self.order = None
            if self.point_keys is not None and self.point_keys.size != n:
                raise ScenarioError(f"region {self.name}: {self.point_keys.size} point keys for {n} points")
            keys = comm.gather(self.point_keys, root=0) if self.gathered else [self.point_keys]
            if comm.rank == 0 and all(k is not None for k in keys) and ntot:
                self.order = np.argsort(np.concatenate(keys), kind="stable")
            if comm.rank == 0:
                grouping = AdaptiveGrouping(ntot, self.tolerance, self.max_cells, self.split_growth)
                cells = [base.clone(root / "rank0" / "g00000")] if ntot else []
                self._attach_grains(cells)
                self.inner = DEMCellLaw(self.cfg, cells, make_groups(np.arange(ntot), nq, "adaptive"), ntot,
                                        initial=(fr0, di0), **self._spin_kw(), grouping=grouping, new_cell=self._new_cell,
                                        farm=self.farm)
            else:
                self.inner = None
        elif self.mapping == "region" and comm.size > 1:
            # one shared cell, run on rank 0
            self.shared = True
            cells = [base.clone(root / "shared")] if comm.rank == 0 else []
            self._attach_grains(cells)
            grp = [np.arange(1)] if comm.rank == 0 else []
            self.inner = (DEMCellLaw(self.cfg, cells, grp, 1, initial=(fr0, di0), **self._spin_kw(), farm=self.farm)
                          if comm.rank == 0 else None)
        else:
            self.shared = False
            grp = make_groups(np.arange(n), nq, self.mapping)
            cells = [base.clone(root / f"rank{comm.rank}" / f"g{i:05d}") for i in range(len(grp))]
            self._attach_grains(cells)
            self.inner = DEMCellLaw(self.cfg, cells, grp, n, initial=(fr0, di0), **self._spin_kw(), farm=self.farm)
        self.n = n
        self._shared_params = (np.array([fr0]), np.array([di0]))   # the shared cell's current parameters
        return np.full(n, fr0), np.full(n, di0)

    def _attach_grains(self, cells, first: int = 0):
        """Cells named in the ``grains`` table write their grains to OUT/grains/ (rank 0's cells only)."""
        if self.grains is not None and self.comm.rank == 0:
            for i, c in enumerate(cells):
                self.grains.attach(c, self.name, first + i, self.out)

    def _new_cell(self, parent, index):
        """An adaptive split's cell: DEMCellLaw's default clone, named ``REGION:index`` for the grains."""
        cell = parent.clone(Path(parent.workdir).parent / f"g{index:05d}")
        self._attach_grains([cell], index)
        return cell

    def bind_spin(self, source):
        """``source()``: this rank's points' spin increments ``skew(grad du)`` (n, 3, 3) of the last committed
        step, in the order of the strains :meth:`update` gets (the FE problem binds it, ``wants_spin``)."""
        self._spin_source = source

    def _spin_kw(self) -> dict:
        """The inner law's ``spin=`` (the spins :meth:`_take_spin` arranged for its points), if wanted."""
        return {"spin": lambda: self._spin_now} if self.wants_spin else {}

    def _take_spin(self, n: int):
        """This update's spins for the inner law, arranged as its strains are: this rank's points, the
        region mean (a shared cell on rank 0) or every point gathered on rank 0 (adaptive, in its order)."""
        if self._spin_source is None:
            raise ScenarioError(f"region {self.name}: cell_spin = true but the driver gives no spin (its FE problem "
                                "did not bind one); remove cell_spin")
        W = np.asarray(self._spin_source(), float).reshape(-1, 3, 3)
        if W.shape[0] != n:
            raise ScenarioError(f"region {self.name}: {W.shape[0]} spins for {n} points")
        if self.shared:
            parts = self.comm.gather((W.sum(axis=0), n), root=0)
            W = (sum(p[0] for p in parts) / sum(p[1] for p in parts))[None] if self.comm.rank == 0 else None
        elif self.gathered:
            parts = self.comm.gather(W, root=0)
            W = np.concatenate(parts) if self.comm.rank == 0 else None
            if W is not None and self.order is not None:
                W = W[self.order]
        self._spin_now = W

    def update(self, strain, stress, gamma_p, friction, dilatancy):
        if self.wants_spin:
            self._take_spin(len(strain))
        if self.inner is not None:
            self.inner.defer_stop = True   # a max_holds stop is raised on every rank, in _log_step
        if self.gathered:
            f, d = self._update_gathered(strain, stress, gamma_p, friction, dilatancy)
        elif self.shared:
            f, d = self._update_shared(strain, stress, gamma_p, friction, dilatancy)
        else:
            f, d = self.inner.update(strain, stress, gamma_p, friction, dilatancy)
        self._log_step()
        return f, d

    def _update_gathered(self, strain, stress, gamma_p, friction, dilatancy):
        """Adaptive cells under MPI: rank 0 runs the whole region on the gathered states."""
        comm = self.comm
        parts = comm.gather(tuple(np.asarray(a, float) for a in (strain, stress, gamma_p, friction, dilatancy)),
                            root=0)
        if comm.rank == 0:
            cat = [np.concatenate([p[j] for p in parts]) for j in range(5)]
            if self.order is not None:   # the grouping sees the points in their canonical order
                f, d = self.inner.update(*[a[self.order] for a in cat])
                f, d = self._unsort(f), self._unsort(d)
            else:
                f, d = self.inner.update(*cat)
            cuts = np.cumsum(self.counts)[:-1]
            res = list(zip(np.split(np.asarray(f), cuts), np.split(np.asarray(d), cuts)))
        else:
            for _ in range(farm_runs_per_update(self.cfg)):
                self.farm.run([])   # rank 0's cells of the region also run here (the farm's collective call)
            res = None
        return comm.scatter(res, root=0)

    def _unsort(self, a):
        a = np.asarray(a)
        out = np.empty_like(a)
        out[self.order] = a
        return out

    def _warn_frame(self, k: int, fmax: float, root: Path):
        """Once per region and run: a principal-only cell's frame angle above ``frame_warning_deg``."""
        lim = self.cfg.frame_warning_deg
        if not (self.cells.law.principal_only and not self._frame_warned and fmax > lim):
            return
        self._frame_warned = True
        which, advice = (("LIGGGHTS", "cell_engine = \"yade\"") if self.cells.name == "liggghts"
                         else (self.cells.label, "cell_kinematics = \"full\""))
        print(f"[dem {self.name}] WARNING update {k}: a cell's frame is {fmax:.1f} degrees from the principal "
              f"frame of its strain increment (frame_warning_deg = {lim:g}); principal-axis ({which}) cells do not"
              f" see the rotation: consider {advice} for this region (frame_angle_max_deg in"
              f" {root / 'cells.csv'})", flush=True)

    def _log_step(self):
        """One row of OUT/cells/REGION/cells.csv and one progress line (rank 0), counts summed over ranks."""
        log = self.log
        loc = np.zeros(6)
        ang = np.array(getattr(log, "frame_angles", []) or [], float)
        if log is not None:
            loc[:] = (log.n_cells, log.n_new, log.n_advanced, log.n_probed, log.advance_s, log.advance_probe_s)
        tot = np.asarray(self.comm.allreduce(loc)) if self.comm.size > 1 else loc
        hold = self.cfg.on_collapse == "hold"
        held = self._held_to_rank0() if hold else None
        fmax = float(ang.max()) if ang.size else float("nan")
        fsum = np.array([ang.sum(), ang.size], float)
        if self.comm.size > 1:
            vals = [v for v in self.comm.allgather(fmax) if v == v]   # ranks without cells give nan
            fmax = max(vals) if vals else float("nan")
            fsum = np.asarray(self.comm.allreduce(fsum))
        fmean = float(fsum[0] / fsum[1]) if fsum[1] else float("nan")
        stop = self._collective_stop()
        if self.comm.rank != 0:
            if stop:
                raise raised_on_every_rank(DEMError(stop))
            return
        k = len(self.cell_log.get("update", [])) + 1
        st = self.farm.last
        row = {"update": k, "cells": int(tot[0]), "new_cells": int(tot[1]), "cells_run": int(tot[2]),
               "cells_probed": int(tot[3]), "advance_s": float(tot[4]), "advance_probe_s": float(tot[5]),
               "dem_slots": st.n_slots, "dem_ranks_used": len(st.ranks_used()), "dem_imbalance": st.imbalance,
               "dem_planned_imbalance": st.planned_imbalance, "dem_makespan_s": st.makespan_s,
               "dem_farm_wall_s": st.wall_s, "frame_angle_max_deg": fmax, "frame_angle_mean_deg": fmean}
        if hold:
            row["cells_held"] = len(held)
        grouping = getattr(self.inner, "grouping", None)
        if grouping is not None:   # adaptive: what the grouping did (the stop rules' holds, the deviation left)
            for key in ("splits_wanted", "held_by_growth", "held_by_budget", "max_deviation"):
                row[key] = grouping.last.get(key, 0)
        for key, v in row.items():   # a column new to a resumed log starts with NaN for the earlier updates
            self.cell_log.setdefault(key, [float("nan")] * (k - 1)).append(v)
        root = self.out / "cells" / self.name
        write_csv(root / "cells.csv", self.cell_log,
                  [f"DEM cells of region {self.name} (mapping {self.mapping}"
                   + (f", tolerance {self.tolerance:g}" if self.tolerance is not None else "") + ") per update;"
                   " cells_run = advance only + advance and probe; wall seconds of the cell runs, summed over cells;"
                   " the farm (multiscale.coupling.farm): dem_slots = ranks x workers, dem_imbalance = largest"
                   " slot's summed cell seconds / mean slot's (measured; planned: from the estimates),"
                   " dem_makespan_s = largest slot's seconds, dem_farm_wall_s = wall time of the cell runs;"
                   " frame_angle_*_deg = largest and mean angle over the cells between a cell's frame and the"
                   f" principal frame of its increment (multiscale.coupling.frame; cells: {self.cells.label})"
                   + ("; cells_held = cells held this update (on_collapse = \"hold\": nothing committed, not counted"
                      " in cells_run; see held.csv)" if hold else "")])
        self._append_costs(root / "costs.csv", cost_rows(st, k))
        if hold:
            self._report_held(root, k, held)
        self._warn_frame(k, fmax, root)
        print(f"[dem {self.name}] update {k}: cells {row['cells']} (+{row['new_cells']} new), ran {row['cells_run']}"
              f" ({row['cells_probed']} probed), dem {tot[4] + tot[5]:.2f} s, farm {st.wall_s:.2f} s on"
              f" {st.n_slots} slot{'s' if st.n_slots > 1 else ''} (imbalance {st.imbalance:.2f})"
              + (f", {len(held)} held" if hold else ""), flush=True)
        if stop:
            raise raised_on_every_rank(DEMError(stop))

    def _held_to_rank0(self) -> list | None:
        """Collective: every rank's held cells of this update (``CellLog.held``, each with its ``rank``)
        on rank 0, which alone reports them (progress lines, held.csv, cells.csv); None on the others."""
        log = self.log
        mine = [dict(r, rank=self.comm.rank) for r in (log.held if log is not None else [])]
        if self.comm.size == 1:
            return mine
        got = self.comm.gather(mine, root=0)
        return [r for lst in got for r in lst] if self.comm.rank == 0 else None

    def _collective_stop(self) -> str:
        """The message of a ``max_holds`` stop kept by this update on any rank ('' if none), the same on
        every rank (collective), so that all ranks stop together after the update's log is written."""
        err = getattr(self.inner, "pending_stop", None)
        if self.inner is not None:
            self.inner.pending_stop = None
        mine = str(err) if err is not None else ""
        if self.comm.size > 1:
            return next((m for m in self.comm.allgather(mine) if m), "")
        return mine

    def _report_held(self, root: Path, k: int, held: list):
        """Rank 0, on_collapse = "hold": one line per held cell and its row of held.csv (appended; a
        fresh file or update 1 starts with the header)."""
        for r in held:
            print(f"[dem {self.name}] update {k}: cell {r['cell']} ({Path(r['workdir']).name}) held ({r['kind']}, "
                  f"{r['streak']} of at most {self.cfg.max_holds} in a row): {r['message']}; nothing committed, its "
                  f"points keep friction {r['friction']:.6g} and dilatancy {r['dilatancy']:.6g}", flush=True)
        path = root / "held.csv"
        fresh = not path.exists() or k == 1
        if not held and not fresh:
            return
        with open(path, "w" if fresh else "a", newline="") as f:
            if fresh:
                f.write(f"# {HELD_HEADER.format(region=self.name)}\n" + ",".join(HELD_COLUMNS) + "\n")
            for r in held:
                vals = (k, r["rank"], r["cell"], Path(r["workdir"]).name, r["op"], r["kind"], r["axis"],
                        r["wall_stress"], r["limit"], r["friction"], r["dilatancy"], r["streak"],
                        *[float(v) for v in r["increment"]])
                f.write(",".join(repr(float(v)) if isinstance(v, float) else str(v) for v in vals) + "\n")

    def collapse_summary(self) -> dict | None:
        """For summary.json (rank 0; None unless on_collapse = "hold"): the policy, the number of holds,
        the updates with holds and the holds per cell folder, from held.csv."""
        if self.cfg.on_collapse != "hold":
            return None
        rows = _read_held(self.out / "cells" / self.name / "held.csv")
        per = {}
        for r in rows:   # keyed by the cell's folder under cells/REGION/ (unique over the ranks)
            key = f"rank{r['rank']}/{r['folder']}"
            per[key] = per.get(key, 0) + 1
        return {"on_collapse": "hold", "collapse_fraction": self.cfg.collapse_fraction,
                "max_holds": self.cfg.max_holds, "holds": len(rows),
                "updates_with_holds": sorted({int(r["update"]) for r in rows}), "holds_per_cell": per,
                "kinds": sorted({r["kind"] for r in rows}), "record": str(Path("cells") / self.name / "held.csv")}

    def _append_costs(self, path: Path, rows: dict):
        """Append one update's rows to costs.csv (rank 0; appended, not rewritten: it grows with cells x
        updates). A new file (or the first update) starts with the header."""
        cols = list(rows)
        fresh = not path.exists() or rows["update"][:1] == [1]
        with open(path, "w" if fresh else "a", newline="") as f:
            if fresh:
                f.write(f"# {COSTS_HEADER.format(region=self.name)}\n")
                f.write(",".join(cols) + "\n")
            for r in zip(*(rows[c] for c in cols)):
                f.write(",".join(repr(float(v)) if isinstance(v, float) else str(v) for v in r) + "\n")

    @staticmethod
    def _truncate_costs(path: Path, updates: int):
        """On resume: keep the rows of costs.csv up to the checkpoint's update."""
        if not path.exists():
            return
        lines = path.read_text().splitlines(keepends=True)
        head = [ln for ln in lines if ln.startswith("#")]
        body = [ln for ln in lines if not ln.startswith("#")]
        if not body:
            return
        keep = [body[0]] + [ln for ln in body[1:] if int(ln.split(",", 1)[0]) <= updates]
        tmp = path.with_suffix(".tmp")
        tmp.write_text("".join(head + keep))
        os.replace(tmp, path)

    def _update_shared(self, strain, stress, gamma_p, friction, dilatancy):
        comm = self.comm
        # region mean of the converged state (sums and counts over ranks), run on rank 0
        loc = [np.asarray(strain).sum(0), np.asarray(stress).sum(0), float(np.sum(gamma_p)), len(strain)]
        allv = comm.gather(loc, root=0)
        if comm.rank == 0:
            cnt = sum(a[3] for a in allv)
            s_e = sum(a[0] for a in allv)[None] / cnt
            s_s = sum(a[1] for a in allv)[None] / cnt
            g = np.array([sum(a[2] for a in allv) / cnt])
            f, d = self.inner.update(s_e, s_s, g, *self._shared_params)
            self._shared_params = (np.asarray(f), np.asarray(d))
            res = (float(f[0]), float(d[0]))
        else:
            for _ in range(farm_runs_per_update(self.cfg)):
                self.farm.run([])   # the shared cell may run on any rank (the farm's collective call)
            res = None
        f, d = comm.bcast(res, root=0)
        return np.full(len(strain), f), np.full(len(strain), d)

    @property
    def log(self):
        return getattr(self.inner, "log", None)

    # -- checkpoint ---------------------------------------------------------------------------------
    def save(self, folder: Path):
        """Snapshot of this rank's part of the region into ``folder/REGION/rank<r>/``: the committed
        states of its cells and the law's state (:meth:`DEMCellLaw.save`), the shared cell's current
        parameters, and (rank 0) the cell log."""
        d = Path(folder) / self.name / f"rank{self.comm.rank}"
        shutil.rmtree(d, ignore_errors=True)
        d.mkdir(parents=True)
        if self.inner is not None:
            self.inner.save(d / "law")
        np.savez(d / "region.npz", shared_friction=self._shared_params[0], shared_dilatancy=self._shared_params[1])
        if self.comm.rank == 0:
            (d / "cell_log.json").write_text(json.dumps(self.cell_log))
        (d / "done").write_text("")   # the snapshot is complete

    def load(self, folder: Path):
        """Restore a snapshot of :meth:`save` (after :meth:`initial`, with ``resuming`` set)."""
        from ..errors import ScenarioError
        d = Path(folder) / self.name / f"rank{self.comm.rank}"
        if not (d / "done").exists():
            raise ScenarioError(f"--resume: the DEM snapshot {d} of region {self.name} is missing or incomplete; "
                                "the checkpoint cannot be continued (start the run afresh in a new --out)")
        if self.inner is not None:
            self.inner.load(d / "law")
        z = np.load(d / "region.npz")
        self._shared_params = (z["shared_friction"], z["shared_dilatancy"])
        if self.comm.rank == 0:
            self.cell_log = json.loads((d / "cell_log.json").read_text())
            n_up = len(self.cell_log.get("update", []))
            self._truncate_costs(self.out / "cells" / self.name / "costs.csv", n_up)
            self._truncate_costs(self.out / "cells" / self.name / "held.csv", n_up)


def _read_held(path: Path) -> list[dict]:
    """The rows of a held.csv (:meth:`DEMRegionLaw._report_held`) as dicts of strings ([] if none)."""
    if not path.exists():
        return []
    lines = [ln for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]
    if not lines:
        return []
    cols = lines[0].split(",")
    return [dict(zip(cols, ln.split(","))) for ln in lines[1:]]
