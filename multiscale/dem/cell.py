"""A DEM unit cell: polydisperse spheres in six rigid walls (or, with ``DEMParams.boundary =
"periodic"``, in a periodic orthogonal box driven by ``fix deform``), driven by principal strain
increments.

Conventions: SI units; **tension-positive** stresses and strains (a compressive stress is negative);
cell tensors are 3x3 arrays in the cell axes, which are the principal axes of the imposed strain
increments (the Debian LIGGGHTS 3.8.0 cannot shear a periodic box, so the cell only sees principal
strains). ``confining`` and servo targets are compression magnitudes (> 0).

Working directory layout (kept for inspection; see ``docs/dem.md``)::

    workdir/
      cell.json              parameters, seed, time step, index of the committed state
      data.txt               the seeded loose packing (read_data)
      states/NNNN.restart    one LIGGGHTS restart per committed state
      states/NNNN.json       wall positions, stress and record of that state
      runs/KKKK_<op>/        one directory per LIGGGHTS run: in.lmp, *.stl, log.lammps,
                             screen.txt, out.restart (probe and failed runs are never committed)

Every deck re-issues what a restart does not keep (material properties, walls, fixes, time step,
neighbour settings). A committed state changes only when a run succeeded: the new restart is moved
into ``states/`` and ``cell.json`` is rewritten atomically last.

The cell is three parts: what bounds the grains (:mod:`multiscale.dem.boundary`: walls or a periodic
box, one strategy object), the committed states on disk (:mod:`multiscale.dem.store`, public API:
:meth:`DEMCell.open`, :meth:`DEMCell.committed_states`, :meth:`DEMCell.update_params`) and the engine
that runs a deck: every deck goes through :meth:`DEMCell._run_deck`, the one call of ``self.runner``.
This class plans the runs (servo targets, rates, step counts) and turns their thermo tables into records.
"""
from __future__ import annotations

import contextlib
import json
import math
from pathlib import Path

import numpy as np

from ..errors import CellCollapseError, ContactModelError, DEMError, ServoError
from ..output import write_csv, HISTORY_HEADER
from . import deck, measures as M
from .boundary import BOUNDARIES, Boundary, boundary_of  # noqa: F401  (BOUNDARIES: part of the API)
from .params import DEMParams
from .runner import RunResult, StepProgress, log_tail, make_runner
from .store import CellStore

QUASI_STATIC_I = 1.0e-3
#: the pressure that sets a motion's strain rate (inertial_target at that pressure) is at least this
#: fraction of the cell's consolidation pressure ``DEMParams.confining`` (and at least 1 Pa): a cell whose
#: confinement collapses in a band (p -> 0) would otherwise get a motion slower without bound (a 0.2 %
#: probe of 12.1 million time steps at p = 1 Pa was measured on the biaxial scene); at the floor it is at
#: most sqrt(1 / 0.01) = 10 times slower than at the consolidation pressure, and its inertial number at its
#: own pressure (recorded) exceeds the target
RATE_PRESSURE_FLOOR = 0.01
#: the runs after which the library engine's worker restores the committed state in memory
#: (:meth:`multiscale.dem.engine.LibraryRunner.calculate`): a probe (from its own start, still
#: committed) and a fused advance+probe (from the restart it commits)
RESTORE = {"probe": "start", "advance_probe": "commit"}

#: ``preparation = "k0"``: the loose lattice's height over its width. One-dimensional compaction from the
#: lattice's solid fraction (about 0.23) to a dense packing (about 0.6) shortens z by about 2.5, so the
#: compacted cell is about as high as it is wide (measured: docs/lab.md, "Anisotropic fabric")
K0_LATTICE_ASPECT = 2.5


def _refuse_inertial(rate: float, p: DEMParams, pressure: float, what: str) -> float:
    """Inertial number I = rate d_mean sqrt(rho / p) of a motion; DEMError above QUASI_STATIC_I."""
    I = abs(rate) * p.d_mean * math.sqrt(p.density / max(pressure, 1.0))
    if I > QUASI_STATIC_I * (1.0 + 1e-9):
        raise DEMError(f"{what}: strain rate {rate:.4g} 1/s at p = {pressure:.4g} Pa gives inertial number "
                       f"I = {I:.3g} > {QUASI_STATIC_I:g}: not quasi-static (the response would depend on the "
                       f"rate); lower the rate (quasi-static limit {rate * QUASI_STATIC_I / I:.4g} 1/s) or "
                       f"inertial_target (now {p.inertial_target:g})")
    return I


def make_packing(n: int, d_min: float, d_max: float, seed: int, aspect: float = 1.0):
    """Seeded loose packing: grains on a jittered cubic lattice of spacing 1.1 d_max.

    Returns (positions (n, 3), radii (n,), lo (3,), hi (3,)) with the cell centred at the origin.
    Diameters are uniform in [d_min, d_max]; lattice sites are picked at random. ``aspect`` > 1: a tall
    lattice, ``m x m x ceil(n / m^2)`` sites with ``m = round((n / aspect)^(1/3))`` (height about ``aspect``
    times the width; the one-dimensional compaction of ``DEMParams.preparation = "k0"`` shortens z alone).
    """
    rng = np.random.default_rng(seed)
    d = rng.uniform(d_min, d_max, n)
    a = 1.1 * d_max
    if aspect == 1.0:
        m = int(math.ceil(n ** (1.0 / 3.0)))
        shape = (m, m, m)
    else:
        m = max(1, int(round((n / aspect) ** (1.0 / 3.0))))
        shape = (m, m, int(math.ceil(n / m ** 2)))
    sites = np.array([(i, j, k) for i in range(shape[0]) for j in range(shape[1]) for k in range(shape[2])], float)
    sites = sites[np.sort(rng.choice(len(sites), n, replace=False))]
    L = np.array(shape, float) * a
    jitter = 0.5 * (a - d[:, None]) * rng.uniform(-0.9, 0.9, (n, 3))
    x = (sites + 0.5) * a - 0.5 * L + jitter
    return x, 0.5 * d, -0.5 * L, 0.5 * L


class DEMCell:
    """A unit cell living in ``workdir``; see the module docstring for the layout.

    >>> cell = DEMCell.open(workdir, DEMParams(), seed=1)           # doctest: +SKIP
    >>> cell.advance([0, 0, -1e-3])                                 # commits a new state
    >>> rec = cell.probe([0, 0, -1e-3], stress_controlled=(True, True, False))
    >>> rec["beta"], rec["eta"], rec["mn_phi"], rec["stress"]       # stress: 3x3, Pa, tension +
    """

    def __init__(self, workdir: Path | CellStore, params: DEMParams | None = None, meta: dict | None = None):
        self.store = workdir if isinstance(workdir, CellStore) else CellStore(workdir, params, meta)
        self.boundary: Boundary = boundary_of(self.params)
        #: how :meth:`open` got the cell: "loaded", "cloned" or "prepared" (None otherwise)
        self.opened: str | None = None
        self.runner = make_runner(self.params.binary, self.params.timeout)   # engine: multiscale.dem.engine

    # the store's parameters and meta data (cell.json); change parameters with update_params
    @property
    def workdir(self) -> Path:
        return self.store.workdir

    @property
    def params(self) -> DEMParams:
        return self.store.params

    @params.setter
    def params(self, value: DEMParams):
        self.store.params = value

    @property
    def meta(self) -> dict:
        return self.store.meta

    @meta.setter
    def meta(self, value: dict):
        self.store.meta = value

    # -- construction ------------------------------------------------------------------------------
    @classmethod
    def open(cls, workdir, params: DEMParams | None = None, *, seed: int = 0, clone_of=None,
             state: int | None = None) -> "DEMCell":
        """The cell of ``workdir``: loaded if the folder holds one (``cell.json``); else a clone of
        ``clone_of`` (a :class:`DEMCell` or a cell folder; ``state``: an earlier committed state of it)
        if given; else prepared with ``params`` and ``seed`` (:meth:`prepare`). ``cell.opened`` says
        which ("loaded", "cloned", "prepared"). Loading ignores ``params``: a cell keeps the parameters
        it was prepared with (change them with :meth:`update_params`)."""
        workdir = Path(workdir)
        if CellStore.holds_cell(workdir):
            cell, how = cls.load(workdir), "loaded"
        elif clone_of is not None:
            src = clone_of if isinstance(clone_of, DEMCell) else cls.load(clone_of)
            cell, how = src.clone(workdir, state=state), "cloned"
        else:
            cell, how = cls.prepare(workdir, params, seed=seed), "prepared"
        cell.opened = how
        cell.check_contact_model()
        return cell

    @classmethod
    def prepare(cls, workdir, params: DEMParams | None = None, *, seed: int = 0, check: bool = True) -> "DEMCell":
        """Seeded packing, isotropic servo consolidation to ``params.confining`` with friction
        ``mu_prep``, then friction restored to ``mu`` and equilibrium again; commits state 0. With
        ``params.preparation = "k0"`` (walls only) the consolidation with ``mu_prep`` starts with a
        one-dimensional (K0) compaction of a tall lattice: the lateral walls held, z servoed to
        ``confining``; then all three axes are servoed to it (an anisotropic contact fabric at an
        isotropic stress, as a deposited and isotropically consolidated lab specimen).

        ``check=False`` skips :meth:`DEMParams.check` (the refused rolling laws), to measure a refused
        setting (benchmarks/bench_dem_rolling.py, tests/test_dem_rolling.py); never in a scenario.

        With ``params.target_solid_fraction > 0``, ``mu_prep`` is bisected in [0, mu] (lower compaction
        friction gives a denser packing) over at most ``max_trials`` preparations kept in
        ``workdir/calibration/trial_K``; the closest one becomes the cell."""
        params = params or DEMParams()
        workdir = Path(workdir)
        boundary_of(params)    # DEMError for an unknown boundary
        if check:
            params.check()     # ParameterError for an unstable rolling law (docs/dem.md, "Rolling resistance")
        if CellStore.holds_cell(workdir):
            raise DEMError(f"{workdir} already holds a DEM cell; use DEMCell.load")
        if params.target_solid_fraction > 0:
            return cls._prepare_to_density(workdir, params, seed)
        return cls._prepare_once(workdir, params, seed)

    @classmethod
    def _prepare_to_density(cls, workdir: Path, params: DEMParams, seed: int) -> "DEMCell":
        target = params.target_solid_fraction
        lo_mu, hi_mu = 0.0, params.mu          # solid fraction decreases with mu_prep
        trials = []
        mu_try = min(max(params.mu_prep, 0.0), params.mu)
        for k in range(params.max_trials):
            p = DEMParams.from_dict(dict(params.to_dict(), target_solid_fraction=0.0, mu_prep=mu_try))
            c = cls._prepare_once(workdir / "calibration" / f"trial_{k}", p, seed)
            phi = c.state["record"]["solid_fraction"]
            trials.append((abs(phi - target), mu_try, phi, c))
            if abs(phi - target) <= params.solid_fraction_tol:
                break
            if phi > target:
                lo_mu = mu_try
            else:
                hi_mu = mu_try
            mu_try = 0.5 * (lo_mu + hi_mu)
        err, mu_best, phi, best = min(trials, key=lambda t: t[0])
        meta = dict(best.meta, calibration=[{"mu_prep": t[1], "solid_fraction": t[2]} for t in trials])
        store = CellStore(workdir, DEMParams.from_dict(dict(params.to_dict(), mu_prep=mu_best)), meta)
        store.adopt(best.store)
        store.save()
        cell = cls(store)
        if err > params.solid_fraction_tol:
            import warnings
            warnings.warn(f"target solid fraction {target} not reached within {params.solid_fraction_tol} "
                          f"in {len(trials)} trials; using {phi:.4f} (mu_prep = {mu_best:.4g})")
        return cell

    @staticmethod
    def _new_packing(workdir: Path, params: DEMParams, seed: int):
        """The seeded loose packing of a new cell (:func:`make_packing`) and its meta data (time step
        [s], neighbour skin [m], radii statistics): ``(x, r, lo, hi, meta)``; the boundary sets
        ``meta["box"]`` (and its name)."""
        aspect = K0_LATTICE_ASPECT if params.preparation == "k0" else 1.0
        x, r, lo, hi = make_packing(params.n_particles, params.d_min, params.d_max, seed, aspect)
        dt = params.dt_factor * M.rayleigh_time(r.min(), params.density, params.E, params.nu)
        meta = {"seed": int(seed), "dt": dt, "skin": 0.3 * params.d_min, "r_mean": float(r.mean()),
                "r_min": float(r.min()), "radii_sum3": float(np.sum(r ** 3)), "state": None, "box": None,
                "contact_model": deck.contact_model(params.rolling, params.rolling_model, params.rolling_torsion)}
        return x, r, lo, hi, meta

    @classmethod
    def _prepare_once(cls, workdir: Path, params: DEMParams, seed: int) -> "DEMCell":
        x, r, lo, hi, meta = cls._new_packing(workdir, params, seed)
        cell = cls(CellStore.create(workdir, params, meta))
        plan, converge, label = cell.boundary.prepare(cell.workdir, params, x, r, lo, hi, meta)
        return cell._consolidate(plan, converge, label)

    def _consolidate(self, plan: deck.WallPlan, converge, label: str) -> "DEMCell":
        """The two consolidation stages of a preparation from ``data.txt``: A with ``mu_prep``, then B
        with ``mu`` (``converge(tag)`` gives each stage's deck block); DEMError unless both reach
        equilibrium; commits the prepared state."""
        params = self.params
        run = "\n".join([converge("A"), deck.friction(params.mu), converge("B"),
                         self._commit_restart_cmd()])
        res, rundir = self._run("prepare", plan, deck.read_data_cmd(str((self.workdir / "data.txt").resolve())),
                                params.mu_prep, run)
        for tag in sorted(set(res.converged) | {"A", "B"}):       # K: a K0 preparation's first stage
            if res.converged.get(tag) != 1:
                raise DEMError(f"{label} stage {tag} did not reach equilibrium in "
                               f"{params.max_chunks} x {params.chunk} steps (servo/ufr/ke criteria)\n"
                               f"deck: {res.deck}\nlog tail:\n{log_tail(res.log)}")
        self._commit(rundir, self._record(res.thermo, None), "prepare")
        return self

    @classmethod
    def load(cls, workdir) -> "DEMCell":
        return cls(CellStore.load(workdir))

    def digest(self) -> str:
        """sha256 of the committed states and the metadata on disk: equal before and after a call exactly
        when that call committed nothing (tests and the stability suite check failures with it)."""
        return self.store.digest()

    def clone(self, new_workdir, state: int | None = None) -> "DEMCell":
        """Copy the committed state (only) into a new working directory and return that cell.
        ``state``: the index of an earlier committed state to copy instead (one of ``states/``)."""
        return DEMCell(self.store.clone_to(new_workdir, state))

    # -- contact model -------------------------------------------------------------------------------
    @property
    def contact_model(self) -> str:
        """The contact model string the cell was prepared with (``meta["contact_model"]``, stored at
        preparation; a folder from before that key: the former string, with ``rolling_friction``)."""
        return self.meta.get("contact_model") or deck.legacy_contact_model(self.params.rolling_model)

    def check_contact_model(self) -> None:
        """ContactModelError unless the cell's parameters run the model string it was prepared with
        (a restart keeps the contact-history model: LIGGGHTS refuses it deep in ``read_restart``)."""
        stored = self.contact_model
        wanted = deck.contact_model(self.params.rolling, self.params.rolling_model, self.params.rolling_torsion)
        if stored == wanted:
            return
        how = ("stored in its cell.json" if "contact_model" in self.meta else
               "inferred: its cell.json stores no model string, so it predates the optimised kernel and its "
               "decks carried rolling_friction even with a rolling coefficient of 0")
        raise ContactModelError(
            f"DEM cell {self.workdir}: prepared with the contact model '{stored}' ({how}), but its parameters "
            f"(rolling = {self.params.rolling:g}, rolling_model = {self.params.rolling_model}) run '{wanted}'. "
            "A LIGGGHTS restart keeps the contact-history model it was written with (LIGGGHTS: 'saved "
            "simulation state used different contact history model - can not restart'), so this folder "
            "cannot be migrated: prepare the cell again (remove the folder, or give another one; a "
            "scenario's 'prepared' cell must be prepared again too)")

    # -- parameters (cell.json) ----------------------------------------------------------------------
    def update_params(self, **changes) -> DEMParams:
        """Change run-time parameters of this cell (e.g. ``advance_skip_relax=False, stress_tol=1e-3``)
        and write ``cell.json`` at once, so clones and :meth:`load` see them."""
        return self.store.update_params(**changes)

    def temporary_params(self, **changes) -> contextlib.AbstractContextManager:
        """``with cell.temporary_params(advance_skip_relax=False): ...``: changed inside the block,
        restored (and written) at its end, also on an error."""
        return self.store.temporary_params(**changes)

    def update_meta(self, **changes) -> dict:
        """Set (value None: remove) keys of the cell's meta data (e.g. ``grains``) and write cell.json."""
        return self.store.update_meta(**changes)

    # -- state ---------------------------------------------------------------------------------------
    @property
    def state(self) -> dict:
        return self.store.state()

    def committed_states(self) -> list[dict]:
        """Every committed state kept in the folder (``states/NNNN.json`` dicts: ``index``, ``op``,
        ``lo``, ``hi`` [m], ``stress``, ``wall_stress`` [Pa, tension positive], ``record``), in order."""
        return self.store.committed_states()

    @property
    def restart_path(self) -> Path:
        return self.store.restart_path()

    @property
    def stress(self) -> np.ndarray:
        """Love-Weber stress of the committed state (3x3, Pa, tension positive)."""
        return np.array(self.state["stress"])

    @property
    def lengths(self) -> np.ndarray:
        s = self.state
        return np.array(s["hi"]) - np.array(s["lo"])

    def _save_meta(self):
        """Kept for old callers: write ``cell.json`` (use :meth:`update_params` / :meth:`update_meta`)."""
        self.store.save()

    def _commit(self, rundir: Path, rec: dict, op: str):
        self.store.commit(rundir, self._state_dict(rec, op, None, str(rundir.name)))
        committed = getattr(self.runner, "committed", None)     # the library engine's resident cells
        if committed is not None:
            committed(rundir, self.store.restart_path())
        if self.meta.get("grains"):
            from .vtk import write_committed
            write_committed(self, rundir)

    def _commit_restart_cmd(self, committing: bool = True) -> str:
        """``write_restart out.restart`` of a run whose end state may be committed; a cell whose grains
        are written (``meta["grains"]``, :mod:`multiscale.dem.vtk`) first dumps them to ``grains.txt``."""
        cmd = deck.write_restart_cmd("out.restart")
        g = self.meta.get("grains")
        if committing and g and not g.get("contacts"):
            cmd = deck.write_grains_cmd("grains.txt") + "\n" + cmd
        return cmd

    def dump_grains(self, state: int | None = None, contacts: bool = False) -> tuple[dict, np.ndarray | None, Path]:
        """Every grain of committed state ``state`` (default: the current one) from one ``run 0`` on its
        restart (about 0.17 s on 400 grains): ``(columns, contacts, rundir)`` with the columns of
        :func:`deck.parse_grains` (SI: m, m/s, rad/s, N) and, if asked, the (n, 12) contact rows of
        :func:`deck.parse_contacts` (else None). Nothing is committed."""
        k = self.meta["state"] if state is None else int(state)
        path = self.store.restart_path(k)
        if not path.exists():
            raise DEMError(f"{self.workdir}: no committed state {k}")
        st = self.store.state(k)
        plan = deck.WallPlan(lo=np.array(st["lo"]), hi=np.array(st["hi"]))
        _, rundir = self._run("grains", plan, deck.read_restart_cmd(str(path.resolve())), self.params.mu,
                              deck.grain_dump("grains.txt", "contacts.txt" if contacts else None))
        return (deck.parse_grains(rundir / "grains.txt"),
                deck.parse_contacts(rundir / "contacts.txt") if contacts else None, rundir)

    # -- running -------------------------------------------------------------------------------------
    @property
    def periodic(self) -> bool:
        return self.boundary.periodic

    def _progress(self, op: str, total: int | None = None):
        """The progress lines of a long run (preparation, triaxial DNS; :class:`StepProgress`)."""
        p = self.params
        if op == "prepare":
            return StepProgress(f"dem prepare {self.workdir.name}", None, at_most=2 * p.chunk * p.max_chunks)
        if op == "triaxial":
            return StepProgress(f"dem triaxial {self.workdir.name}", total)
        return None

    def _run(self, op: str, plan: deck.WallPlan, start: str, mu: float, run_block: str, thermo_every=None,
             total: int | None = None):
        """Build the deck of one run (``start``: read_data / read_restart; ``run_block``: the motions,
        relaxations and writes) with the cell's boundary in a new ``runs/KKKK_<op>`` and run it:
        ``(RunResult, rundir)``. ContactModelError first if the cell was prepared with another contact
        model string (:meth:`check_contact_model`)."""
        self.check_contact_model()
        rundir = self.store.next_rundir(op)
        text = self.boundary.deck(rundir, title=f"{op} ({self.workdir.name})", start=start, params=self.params,
                                  meta=self.meta, mu=mu, plan=plan, run_block=run_block,
                                  thermo_every=thermo_every or self.params.chunk)
        return self._run_deck(op, rundir, text, total), rundir

    def _run_deck(self, op: str, rundir: Path, text: str, total: int | None = None) -> RunResult:
        """THE place where a deck is run (every LIGGGHTS run of the cell goes through here): ``text`` is
        the whole deck, to be run in ``rundir`` (its input files are there; it writes ``out.restart``
        there when the run may be committed); ``op`` is the operation ("prepare", "advance", "probe",
        "advance_probe", "triaxial", "grains", "contacts"); ``total`` the step count if known (progress).
        Returns the parsed :class:`RunResult`; raises DEMError on any failure (nothing committed)."""
        # an advance's end state is committed next: the library engine may keep it in its worker; after a
        # probe or a fused advance+probe its worker restores the committed state in memory (off the
        # critical path), so that the next deck continues there too
        return self.runner.calculate(rundir, text, progress=self._progress(op, total), keep=op == "advance",
                                     restore=RESTORE.get(op))

    def _record(self, th: dict, L_ref, rates_imposed=None, ref_state=None) -> dict:
        """Per-row series and the final-row summary of one run.

        A run started from a restart prints zero mesh forces in its first row (the walls have not
        been evaluated yet): those are replaced by the committed state's wall stresses."""
        p = self.params
        L = M.lengths(th)
        L_ref = L[0] if L_ref is None else np.asarray(L_ref, float)
        eps = M.log_strain(L, L_ref)
        sig, sig_int, ws, f0 = self.boundary.stresses(th)
        if ref_state is not None and not any(f0):
            r = ref_state["record"]
            ws["hi"][0], ws["lo"][0], ws["mean"][0] = r["wall_stress_hi"], r["wall_stress_lo"], r["wall_stress"]
        pres = -np.trace(sig, axis1=1, axis2=2) / 3.0
        rates = M.strain_rates(th, self.meta["dt"])
        I = M.inertial_number(rates, p.d_mean, p.density, pres)
        fr = M.friction(sig)
        series = {"step": th["step"], "time": th["step"] * self.meta["dt"],
                  "eps_xx": eps[:, 0], "eps_yy": eps[:, 1], "eps_zz": eps[:, 2],
                  "sig_xx": sig[:, 0, 0], "sig_yy": sig[:, 1, 1], "sig_zz": sig[:, 2, 2],
                  "sig_xy": sig[:, 0, 1], "sig_xz": sig[:, 0, 2], "sig_yz": sig[:, 1, 2],
                  "sig_int_xx": sig_int[:, 0, 0], "sig_int_yy": sig_int[:, 1, 1], "sig_int_zz": sig_int[:, 2, 2],
                  "wall_xx": ws["mean"][:, 0], "wall_yy": ws["mean"][:, 1], "wall_zz": ws["mean"][:, 2],
                  "wall_xhi": ws["hi"][:, 0], "wall_yhi": ws["hi"][:, 1], "wall_zhi": ws["hi"][:, 2],
                  "wall_xlo": ws["lo"][:, 0], "wall_ylo": ws["lo"][:, 1], "wall_zlo": ws["lo"][:, 2],
                  "p": fr["p"], "q": fr["q"], "stress_ratio": fr["stress_ratio"], "mu": fr["eta"],
                  "coordination": M.coordination(th), "ufr": th["ufr"], "ke": th["ke"] + th["erot"],
                  "ke_trans": th["ke"], "ke_rot": th["erot"],
                  "ke_ratio": th["ke_ratio"], "inertial_number": I, "n_particles": th["atoms"],
                  "solid_fraction": (4.0 / 3.0) * np.pi * self.meta["radii_sum3"] / L.prod(-1)}
        last = -1
        rec = {"lo": [float(th[f][last]) for f in ("xlo", "ylo", "zlo")],
               "hi": [float(th[f][last]) for f in ("xhi", "yhi", "zhi")],
               "lengths": L[last], "eps": eps[last], "stress": sig[last], "stress_internal": sig_int[last],
               "wall_stress": ws["mean"][last], "wall_stress_hi": ws["hi"][last], "wall_stress_lo": ws["lo"][last],
               "p": float(fr["p"][last]), "q": float(fr["q"][last]), "eta": float(fr["eta"][last]),
               "stress_ratio": float(fr["stress_ratio"][last]), "mn_phi": float(fr["mn_phi"][last]),
               "mn_phi_deg": float(np.degrees(fr["mn_phi"][last])),
               "coordination": float(series["coordination"][last]), "ufr": float(th["ufr"][last]),
               "ke": float(series["ke"][last]), "ke_ratio": float(th["ke_ratio"][last]),
               "inertial_number": float(np.max(I)), "quasi_static": bool(np.max(I) <= QUASI_STATIC_I),
               "n_particles": int(th["atoms"][last]), "solid_fraction": float(series["solid_fraction"][last]),
               "steps": int(th["step"][last] - th["step"][0]), "series": series}
        if rates_imposed is not None:
            rec["rate_imposed"] = np.asarray(rates_imposed, float)
        return rec

    @property
    def rate_pressure_floor(self) -> float:
        """The least pressure [Pa] that sets a motion's strain rate: ``RATE_PRESSURE_FLOOR x confining``,
        at least 1 Pa (the fused deck applies the same floor in LIGGGHTS)."""
        return max(1.0, RATE_PRESSURE_FLOOR * self.params.confining)

    def rate_pressure(self, pressure: float) -> float:
        """The pressure [Pa, compression positive] that sets a motion's strain rate at mean stress
        ``pressure``: ``pressure`` floored at :attr:`rate_pressure_floor`."""
        return max(float(pressure), self.rate_pressure_floor)

    def strain_rate(self, pressure: float | None = None) -> float:
        """Strain rate [1/s] giving ``inertial_target`` at ``pressure`` (default: the state's p, floored
        by :meth:`rate_pressure`)."""
        p = self.params
        pr = pressure if pressure is not None else self.rate_pressure(-np.trace(self.stress) / 3.0)
        return p.inertial_target / (p.d_mean * math.sqrt(p.density / pr))

    def servo_velocity_cap(self, rate: float, lengths) -> float:
        """The servo walls' velocity cap [m/s] of a motion at strain rate ``rate`` [1/s] of a cell with
        side lengths ``lengths`` [m]: ten times the imposed strain rate times the longest side (at least
        1e-4 m/s), and at most 0.2 of the neighbour skin per time step (``0.4 skin / (2 dt)``)."""
        return min(max(10.0 * rate * float(np.max(lengths)), 1e-4), 0.4 * self.meta["skin"] / (2 * self.meta["dt"]))

    def _increment_setup(self, deps, stress_controlled, st: dict, rate=None, vel_max_factor: float = 1.0) -> dict:
        """The plan of one strain increment from the state ``st`` (a ``states/NNNN.json`` dict):
        servo targets (the state's wall stresses), strain rate, step count, wall rates, thermo
        interval, relaxation chunk and the servo walls' velocity cap [m/s] (it follows the strain rate,
        times ``vel_max_factor``). Shared by advance, probe and advance_and_probe."""
        p = self.params
        deps = np.asarray(deps, float).reshape(3)
        sc = [bool(b) for b in stress_controlled]
        lo, hi = np.array(st["lo"]), np.array(st["hi"])
        L0 = hi - lo
        ws = np.array(st["wall_stress"])
        servo = [None, None, None]
        for i in range(3):
            if sc[i]:
                if ws[i] >= 0:
                    raise CellCollapseError(f"axis {'xyz'[i]} cannot hold a non-compressive stress ({ws[i]:g} Pa)",
                                            kind="non_compressive", axis="xyz"[i], wall_stress=float(-ws[i]))
                servo[i] = float(-ws[i])
        pr = self.rate_pressure(-np.trace(np.array(st["stress"])) / 3.0)
        if not rate:
            rate = self.strain_rate(pr)
        emax = max([abs(deps[i]) for i in range(3) if not sc[i]] + [0.0])
        if emax > 0:
            _refuse_inertial(rate, p, pr, "increment")
        dt = self.meta["dt"]
        n_move = max(int(math.ceil(emax / rate / dt)), 1) if emax > 0 else 0
        rates = [0.0 if sc[i] or n_move == 0 else deps[i] / (n_move * dt) for i in range(3)]
        vmax = self.servo_velocity_cap(rate, L0) * vel_max_factor
        kp = M.servo_gain(p.kp, p.inertial_target)    # the gain follows the rate (measures.servo_gain)
        plan = deck.WallPlan(lo=lo, hi=hi, servo=servo, rate=rates, vel_max=vmax, kp=kp)
        every = max(min(p.thermo_every, n_move // 10 if n_move >= 10 else 1), 1)
        chunk = max(min(p.chunk, int(math.floor(p.relax_fraction * max(n_move, 200)))), 100)
        return {"deps": deps, "sc": sc, "L0": L0, "ws": ws, "servo": servo, "rate": rate, "n_move": n_move,
                "rates": rates, "vmax": vmax, "kp": kp, "plan": plan, "every": every, "chunk": chunk}

    def _increment_blocks(self, s: dict, tag: str = "R", skip_if_converged: bool = False) -> list[str]:
        """Deck blocks of an increment planned by :meth:`_increment_setup`: motion, then relaxation
        (none if ``skip_if_converged`` and the equilibrium criteria already hold after the motion)."""
        blocks = []
        if s["n_move"]:
            start, stop = self.boundary.moves(s["plan"])
            blocks += [start, deck.run_cmd(s["n_move"]), stop]
        return blocks + [self.boundary.converge(tag, s["chunk"], self.params.relax_chunks, s["servo"],
                                                check_first=skip_if_converged and s["n_move"] > 0)]

    def _dns_chatter(self, th: dict, s: dict, confining: float, vmax: float, kp: float, warn: bool = True) -> dict:
        """Chatter of the DNS's lateral servos (:func:`measures.servo_chatter` on x and y): ``index`` per
        axis (always the measured value), ``chatters`` (any axis flagged: index above the limit and no
        drift), and a ``warning`` (also printed to stderr, with ``warn``) saying what it means: the
        lateral walls' stresses swing with the limit cycle while the grains' Love-Weber stress does not, so
        wall-based sigma1/sigma3 (``curve_of_history``) is not the grains'. A DNS is a measurement, not a
        commit, so it is kept and flagged rather than refused."""
        idx, flags = [], []
        for ax in "xy":
            ch = M.servo_chatter(-s[f"wall_{ax}{ax}"] / confining - 1.0, th[f"{ax}hi"] - th[f"{ax}lo"], s["time"],
                                 vmax, kp)
            idx.append(float(ch["index"]))
            flags.append(bool(ch["chatter"]))
        out = {"index": idx, "chatters": any(flags), "warning": ""}
        if out["chatters"]:
            out["warning"] = (f"WARNING: the lateral servo chatters (chatter index x {idx[0]:.3g}, y {idx[1]:.3g} > "
                              f"{M.SERVO_CHATTER_LIMIT:g}): the wall stresses swing, the wall-based sigma1/sigma3 is "
                              f"not the grains'; rerun with a lower kp (now {self.params.kp:g}, servo gain {kp:.4g})")
            if warn:
                import sys
                print(f"[dem triaxial {self.workdir.name}] {out['warning']}", file=sys.stderr, flush=True)
        return out

    def _increment_record(self, th: dict, converged, s: dict, st: dict, rundir: Path, res) -> dict:
        p = self.params
        rec = self._record(th, s["L0"], s["rates"], ref_state=st)
        rec.update(deps_imposed=s["deps"], stress_controlled=s["sc"], converged=converged == 1,
                   rundir=rundir, stress0=np.array(st["stress"]), wall_stress0=s["ws"], n_move=s["n_move"],
                   vel_max=s["vmax"], servo_gain=s["kp"])
        # a stress-controlled axis must hold its stress
        for i in range(3):
            if s["servo"][i] is not None:
                err = abs(-rec["wall_stress"][i] / s["servo"][i] - 1.0)
                rec.setdefault("servo_error", [0.0, 0.0, 0.0])[i] = err
                ax, ser = "xyz"[i], rec["series"]
                ch = M.servo_chatter(-ser[f"wall_{ax}{ax}"] / s["servo"][i] - 1.0, th[f"{ax}hi"] - th[f"{ax}lo"],
                                     ser["time"], s["vmax"], s["kp"])
                rec.setdefault("servo_chatter", [0.0, 0.0, 0.0])[i] = ch["index"]
                if ch["chatter"]:
                    scaled = "" if s["kp"] == p.kp else f"; run with {s['kp']:.4g} at I = {p.inertial_target:g}"
                    raise ServoError(f"servo on axis {ax} chatters: chatter index {ch['index']:.3g} > "
                                     f"{M.SERVO_CHATTER_LIMIT:g} (relative stress error {ch['amplitude']:.2%} RMS, "
                                     f"wall drift {ch['drift']:.2f} vel_max); lower kp (now {p.kp:g}{scaled}) or vel_max "
                                     f"(now {s['vmax']:.3g} m/s)\ndeck: {res.deck}\nlog tail:\n{log_tail(res.log)}",
                                     kind="chatter", axis=ax, chatter_index=float(ch["index"]),
                                     chatter_limit=float(M.SERVO_CHATTER_LIMIT), amplitude=float(ch["amplitude"]),
                                     drift=float(ch["drift"]), target=float(s["servo"][i]), kp=float(s["kp"]),
                                     vel_max=float(s["vmax"]))
                if err > max(5 * p.stress_tol, 0.02):
                    raise ServoError(f"servo on axis {'xyz'[i]} did not converge: wall stress "
                                     f"{-rec['wall_stress'][i]:.6g} Pa vs target {s['servo'][i]:.6g} Pa "
                                     f"(error {err:.2%})\ndeck: {res.deck}\nlog tail:\n{log_tail(res.log)}",
                                     kind="not_converged", axis=ax, wall_stress=float(-rec["wall_stress"][i]),
                                     target=float(s["servo"][i]), error=float(err), kp=float(s["kp"]),
                                     vel_max=float(s["vmax"]))
        return rec

    def _increment_run(self, op: str, deps, stress_controlled, rate=None, vel_max_factor: float = 1.0):
        """Impose the log strain increment ``deps`` (3,) on the strain-controlled axes, then relax."""
        st = self.state
        s = self._increment_setup(deps, stress_controlled, st, rate, vel_max_factor)
        skip = (op == "advance" and self.params.advance_skip_relax) or (op == "probe" and self.params.probe_skip_relax)
        blocks = self._increment_blocks(s, "R", skip) + [self._commit_restart_cmd(op != "probe")]
        res, rundir = self._run(op, s["plan"], deck.read_restart_cmd(str(self.restart_path.resolve())),
                                self.params.mu, "\n".join(blocks), thermo_every=s["every"])
        rec = self._increment_record(res.thermo, res.converged.get("R"), s, st, rundir, res)
        return rec, rundir

    @staticmethod
    def _state_dict(rec: dict, op: str = "advance", k=None, run: str = "") -> dict:
        """The ``states/NNNN.json`` content of a run's record (also the start state of a fused probe)."""
        return {"index": k, "op": op, "run": run, "lo": rec["lo"], "hi": rec["hi"],
                "stress": rec["stress"], "wall_stress": rec["wall_stress"],
                "record": {kk: v for kk, v in rec.items() if kk != "series"}}

    def contact_stress(self) -> dict:
        """The grain-grain contact stress of the committed state recomputed from the individual
        contacts (``compute pair/gran/local``, one ``run 0`` from the restart), for checking the
        thermo measure. Returns ``stress_contacts`` with ``[a, b] = -(1/V) sum_c l_a f_b`` (3x3, Pa,
        tension positive; l = x1 - x2 centre to centre, nearest periodic image, f the force on grain
        1, V = Lx Ly Lz; not symmetrised: tangential forces make it slightly asymmetric),
        ``stress_pressure`` from the pair pressure tensor (``M.love_weber(..., boundary=False)``; its
        off-diagonals are LIGGGHTS' ``P_ab = sum l_a f_b / V`` for a < b, mirrored),
        ``n_contacts`` and ``n_periodic`` (contacts across the periodic boundary). For a wall cell
        both are the grain-grain part only (the wall term is not included)."""
        st = self.state
        plan = deck.WallPlan(lo=np.array(st["lo"]), hi=np.array(st["hi"]))
        res, rundir = self._run("contacts", plan, deck.read_restart_cmd(str(self.restart_path.resolve())),
                                self.params.mu, deck.contact_dump("contacts.txt"))
        rows = deck.parse_contacts(rundir / "contacts.txt")
        L = np.array(st["hi"]) - np.array(st["lo"])
        l, f = self.boundary.branch(rows[:, 0:3] - rows[:, 3:6], L), rows[:, 9:12]
        sig_c = -np.einsum("ca,cb->ab", l, f) / L.prod()
        sig_p = M.love_weber(res.thermo, boundary=False)[-1]
        return {"stress_contacts": sig_c, "stress_pressure": sig_p, "n_contacts": int(len(rows)),
                "n_periodic": int(rows[:, 8].sum()), "rundir": rundir}

    # -- operations ----------------------------------------------------------------------------------
    def advance(self, deps_principal, *, rate: float | None = None,
                stress_controlled=(False, False, False), min_wall_stress: float | None = None) -> dict:
        """Impose a principal log strain increment on all three axes and commit the new state.
        Axes flagged in ``stress_controlled`` hold the committed wall stress instead, as in :meth:`probe`
        (their entry of ``deps_principal`` is ignored): a committed stress path, e.g. an anisotropic
        consolidation. ``min_wall_stress`` [Pa, compression positive]: if given, a new state with a wall
        stress below it is not committed (:class:`multiscale.errors.CellCollapseError`, ``"open_wall"``)."""
        rec, rundir = self._increment_run("advance", deps_principal, stress_controlled, rate)
        self._check_walls(rec, min_wall_stress, rundir)
        self._finish_probe(rec, None)
        self._commit(rundir, rec, "advance")
        return rec

    def probe(self, deps_principal, stress_controlled=(False, False, False), *, elastic=None,
              rate: float | None = None, vel_max_factor: float = 1.0) -> dict:
        """From the committed state: strain increment on the strain-controlled axes, the others hold
        the committed wall stress. The committed state is untouched.

        Returns a record with ``beta`` (d eps_v/d eps_s of the measured increment), ``beta_plastic``
        (if ``elastic=(K, G)`` [Pa] is given: elastic part removed), ``eta``, ``mn_phi`` [rad],
        ``stress`` (3x3 Pa, tension positive), ``deps`` (measured), the servo walls' ``vel_max`` [m/s]
        and ``servo_gain``, the DEM diagnostics and ``series``. ``vel_max_factor`` scales the servo
        velocity cap (which otherwise follows the strain rate): a diagnostic of the servo's stability
        (``benchmarks/stability_suite.py``), 1 in every coupling.
        """
        if not (math.isfinite(vel_max_factor) and vel_max_factor > 0):
            raise DEMError(f"vel_max_factor must be a positive number (got {vel_max_factor!r})")
        rec, _ = self._increment_run("probe", deps_principal, stress_controlled, rate, vel_max_factor)
        self._finish_probe(rec, elastic)
        return rec

    def advance_and_probe(self, deps_advance, deps_probe, stress_controlled=(False, False, False), *,
                          elastic=None, rate: float | None = None,
                          min_wall_stress: float | None = None) -> tuple[dict, dict]:
        """``advance(deps_advance)`` then ``probe(deps_probe, stress_controlled)`` from the new state,
        in ONE LIGGGHTS process: returns ``(advance_record, probe_record)``.

        The advance part of the deck is the one :meth:`advance` runs (same motion, relaxation and
        record); its restart becomes the new committed state, as with :meth:`advance`. The probe then
        continues from the in-memory end state (no restart read): its servo targets, strain rate and
        step count are computed in the deck from that state with the formulas :meth:`probe` uses
        (``deck.fused_probe``) and checked against the driver's own values from the advance record.
        Its end state is discarded. The advance record and restart are bit-identical to ``advance``'s;
        the probe differs from ``probe`` after ``advance`` only by round-off of the restart (thermo rows
        agree to 1e-15 at first), amplified by the granular dynamics over the probe: measured stress
        <= 2.2e-6 relative, eta <= 3.1e-6 relative, beta <= 3e-5 absolute along 8 coupled steps of
        0.2 % on 300 and 500 grains (tests/test_dem_fused.py asserts 1e-4).
        ``DEMParams.advance_skip_relax`` / ``probe_skip_relax`` apply as in ``advance`` / ``probe``.

        Failure: if anything fails (LIGGGHTS error, timeout, a servo that does not converge in the
        advance or the probe, a non-compressive wall stress to hold) **nothing is committed**; the
        committed state is the one before the call, so the call can simply be retried.
        ``min_wall_stress`` [Pa]: as in :meth:`advance`, checked on the advance's end state before
        the probe's record (a cell that lost a wall: :class:`multiscale.errors.CellCollapseError`).
        """
        p = self.params
        st = self.state
        a = self._increment_setup(deps_advance, (False, False, False), st, rate)
        sc = tuple(bool(b) for b in stress_controlled)
        params_block, probe_block = deck.fused_probe(
            deps=np.asarray(deps_probe, float).reshape(3), stress_controlled=sc, rate=rate or None,
            inertial_target=p.inertial_target, d_mean=p.d_mean, density=p.density, dt=self.meta["dt"],
            skin=self.meta["skin"], kp=M.servo_gain(p.kp, p.inertial_target), thermo_every=p.thermo_every, chunk=p.chunk,
            relax_fraction=p.relax_fraction,
            relax_chunks=p.relax_chunks, stress_tol=p.stress_tol, ufr_tol=p.ufr_tol, ke_tol=p.ke_tol, tag="P",
            skip_if_converged=p.probe_skip_relax, periodic=self.periodic,
            pressure_floor=self.rate_pressure_floor)
        blocks = (self._increment_blocks(a, "R", p.advance_skip_relax)
                  + [params_block, self._commit_restart_cmd(), probe_block])
        res, rundir = self._run("advance_probe", a["plan"],
                                deck.read_restart_cmd(str(self.restart_path.resolve())), p.mu,
                                "\n".join(blocks), thermo_every=a["every"])
        text_a, text_p = deck.split_fused_log(res.text)
        th_a, th_p = deck.parse_thermo(text_a), deck.parse_thermo(text_p)
        if res.resumed:       # continued in memory (library engine): the first row as from the restart
            deck.first_row_as_from_restart(th_a)
        if len(th_a["step"]) == 0 or len(th_p["step"]) == 0 or not (rundir / "out.restart").exists():
            raise DEMError(f"fused advance+probe: incomplete log or missing restart\ndeck: {res.deck}\n"
                           f"log tail:\n{log_tail(res.log)}")
        rec_a = self._increment_record(th_a, res.converged.get("R"), a, st, rundir, res)
        self._check_walls(rec_a, min_wall_stress, rundir)
        self._finish_probe(rec_a, None)
        # the probe's start state, exactly as states/NNNN.json would hold it after the commit
        from ..output import _jsonable
        st_new = json.loads(json.dumps(_jsonable(self._state_dict(rec_a))))
        b = self._increment_setup(deps_probe, sc, st_new, rate)
        # the deck's probe parameters must be the driver's (which `probe` would use) to round-off
        got = deck.fused_params(res.text)
        want = {"n": b["n_move"], "rate": b["rate"], "vel_max": b["vmax"], "every": b["every"], "chunk": b["chunk"]}
        want.update({f"target_{'xyz'[i]}": b["servo"][i] for i in range(3) if b["servo"][i] is not None})
        bad = [k for k, v in want.items() if k not in got or abs(got[k] - v) > 1e-9 * abs(v)]
        if bad:
            raise DEMError(f"fused probe: deck parameters {got} differ from the driver's {want} in {bad}\n"
                           f"deck: {res.deck}")
        # a run started from a restart prints zero mesh forces in its first row, replaced by the state's
        # wall stresses (see _record); the continuation prints the last forces: same treatment
        for f in ("f_xlo", "f_xhi", "f_ylo", "f_yhi", "f_zlo", "f_zhi"):
            if f in th_p:   # (a periodic cell has no wall forces)
                th_p[f][0] = 0.0
        rec_p = self._increment_record(th_p, res.converged.get("P"), b, st_new, rundir, res)
        self._finish_probe(rec_p, elastic)
        rec_p["fused"] = True
        self._commit(rundir, rec_a, "advance")
        return rec_a, rec_p

    @staticmethod
    def _check_walls(rec: dict, limit: float | None, rundir: Path):
        """Refuse (nothing committed) an end state whose least wall stress [Pa, compression positive]
        is below ``limit`` (None: no check): the cell's grains lost that wall under the increment."""
        if limit is None:
            return
        ws = -np.asarray(rec["wall_stress"], float)
        i = int(np.argmin(ws))
        if ws[i] < limit:
            raise CellCollapseError(f"the cell lost its confinement on axis {'xyz'[i]}: wall stress {ws[i]:.4g} Pa "
                                    f"after the increment, below {limit:.4g} Pa (wall stresses {ws[0]:.4g}, "
                                    f"{ws[1]:.4g}, {ws[2]:.4g} Pa)\nrun: {rundir}",
                                    kind="open_wall", axis="xyz"[i], wall_stress=float(ws[i]), limit=float(limit))

    @staticmethod
    def _finish_probe(rec, elastic):
        rec["deps"] = rec["eps"]
        rec["dsigma"] = rec["stress"] - rec["stress0"]
        rec["beta"] = M.dilatancy(rec["deps"])
        if elastic is not None:
            K, G = elastic
            rec["beta_plastic"] = M.dilatancy(rec["deps"], rec["dsigma"], K, G)

    def triaxial(self, axial_strain: float = 0.1, *, confining: float | None = None, n_records: int = 100,
                 rate: float | None = None, history: Path | None = None, extension: bool = False,
                 warn_chatter: bool = True) -> dict:
        """Drained triaxial DNS from the committed state: x and y walls servo at ``confining``
        (default: the committed lateral wall stress), z compressed at a constant log strain rate to
        ``axial_strain`` (> 0, the magnitude of eps_zz; ``rate`` [1/s] a magnitude too). ``extension``:
        z stretched instead (eps_zz rises to +axial_strain while the radial stress is held, so the axial
        compression falls below it: drained triaxial extension as the lab runs it). Not committed.
        Returns history columns (and writes them as ``history`` CSV if given). A chattering servo is
        flagged in ``_meta`` and the history's header, and printed to stderr unless ``warn_chatter`` is
        False (a caller that reports it in its own words)."""
        p = self.params
        st = self.state
        lo, hi = np.array(st["lo"]), np.array(st["hi"])
        ws = np.array(st["wall_stress"])
        c = float(confining) if confining is not None else float(-0.5 * (ws[0] + ws[1]))
        rate = rate or self.strain_rate(c)
        _refuse_inertial(rate, p, c, "triaxial")
        dt = self.meta["dt"]
        n = max(int(math.ceil(axial_strain / rate / dt)), n_records)
        every = max(n // n_records, 1)
        L0 = hi - lo
        vmax = self.servo_velocity_cap(rate, L0)
        plan = deck.WallPlan(lo=lo, hi=hi, servo=[c, c, None], rate=[0.0, 0.0, rate if extension else -rate],
                             vel_max=vmax, kp=M.servo_gain(p.kp, p.inertial_target))
        start, stop = self.boundary.moves(plan)
        dump = [deck.write_grains_cmd("grains.txt")] if self.meta.get("grains") else []
        res, rundir = self._run("triaxial", plan, deck.read_restart_cmd(str(self.restart_path.resolve())),
                                p.mu, "\n".join([start, deck.run_cmd(n)] + dump + [deck.write_restart_cmd("out.restart")]),
                                thermo_every=every, total=n)
        rec = self._record(res.thermo, L0, ref_state=st)
        if self.meta.get("grains"):   # the DNS end state (not committed) as the next frame of the grains
            from .vtk import write_run_end
            write_run_end(self, rundir, rec)
        s = rec["series"]
        eps = np.stack([s["eps_xx"], s["eps_yy"], s["eps_zz"]], -1)
        ev, es = M.vol_dev(eps)
        cols = {"step": np.arange(len(ev)), "eps_xx": s["eps_xx"], "eps_yy": s["eps_yy"], "eps_zz": s["eps_zz"],
                "sig_xx": s["sig_xx"], "sig_yy": s["sig_yy"], "sig_zz": s["sig_zz"], "p": s["p"], "q": s["q"],
                "eps_v": ev, "eps_s": es, "stress_ratio": s["stress_ratio"], "mu": s["mu"],
                "beta": M.incremental_beta(eps)}
        extra = ["coordination", "ufr", "ke", "ke_ratio", "inertial_number", "n_particles", "solid_fraction",
                 "wall_xx", "wall_yy", "wall_zz", "wall_xhi", "wall_yhi", "wall_zhi", "sig_int_xx",
                 "sig_int_yy", "sig_int_zz", "time"]
        for k in extra:
            cols[k] = s[k]
        cols["dem_step"] = s["step"]
        cols["servo_error_x"] = np.abs(-s["wall_xx"] / c - 1.0)
        cols["servo_error_y"] = np.abs(-s["wall_yy"] / c - 1.0)
        cols["quasi_static"] = (s["inertial_number"] <= QUASI_STATIC_I).astype(int)
        chatter = self._dns_chatter(res.thermo, s, c, vmax, plan.kp, warn_chatter)
        if history is not None:
            write_csv(history, cols, HISTORY_HEADER + [
                self.boundary.history_note(),
                f"confining = {c!r} Pa, axial log strain rate = {rate!r} 1/s, dt = {dt!r} s"
                + (" (triaxial extension: z stretched, eps_zz > 0)" if extension else ""),
                "beta = d eps_v / d eps_s between rows; quasi_static = inertial number <= 1e-3"]
                + ([chatter["warning"]] if chatter["chatters"] else []))
        cols["_meta"] = {"confining": c, "rate": rate, "dt": dt, "rundir": str(rundir), "steps": n,
                         "extension": bool(extension), "servo_chatter": chatter["index"],
                         "servo_chatters": chatter["chatters"],
                         "wall_time": res.wall_time, "ke_trans": s["ke_trans"], "ke_rot": s["ke_rot"],
                         "cpu": float(res.thermo["cpu"][-1])}
        return cols

    def relax(self, steps: int, *, n_records: int = 50) -> dict:
        """Hold the committed state for ``steps`` time steps: all six faces servo at their committed
        wall stresses, no imposed motion. Not committed. Returns the per-row series of
        :meth:`_record` (``ke_trans``, ``ke_rot`` [J], ``ke_ratio`` = KE/E_el, stresses ...) and
        ``cpu`` [s], LIGGGHTS' loop CPU time. The check of a stable contact law (docs/dem.md,
        "Rolling resistance"): the rotational energy of a consolidated cell must stay bounded."""
        p = self.params
        st = self.state
        lo, hi = np.array(st["lo"]), np.array(st["hi"])
        ws = -np.array(st["wall_stress"], float)
        n = max(int(steps), 1)
        every = max(n // max(int(n_records), 1), 1)
        plan = deck.WallPlan(lo=lo, hi=hi, servo=[float(v) for v in ws], vel_max=self.boundary._vel_max(lo, hi, self.meta),
                             kp=p.kp)
        res, rundir = self._run("relax", plan, deck.read_restart_cmd(str(self.restart_path.resolve())), p.mu,
                                deck.run_cmd(n), thermo_every=every, total=n)
        rec = self._record(res.thermo, None, ref_state=st)
        out = dict(rec["series"])
        out["cpu"] = float(res.thermo["cpu"][-1])
        return out
