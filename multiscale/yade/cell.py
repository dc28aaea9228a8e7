"""A periodic DEM cell run by YADE that takes the whole strain increment: a 3x3 displacement gradient
(all six strain components and the rotation), through the cell's velocity gradient.

Same contract as :class:`multiscale.dem.cell.DEMCell`: :meth:`YadeCell.prepare` (seeded loose packing,
isotropic compaction to ``confining`` with the friction lowered to ``mu_prep``, then ``mu``),
:meth:`advance` (impose the increment ``H``, relax, commit), :meth:`probe` (the same with some normal
components stress-controlled at their committed stress; nothing committed), :meth:`load` (restart from
the committed state), every failure a :class:`multiscale.errors.DEMError` that commits nothing.

Conventions: SI units; stresses and strains **tension positive**; tensors are 3x3 in the cell's fixed
global axes. An increment ``H`` maps the committed cell matrix ``h0`` (columns = base vectors, m;
YADE's ``O.cell.hSize``) to ``(I + H) h0``; its small strain is ``sym(H)``, its rotation ``skew(H)``.
``stress`` is YADE's Love-Weber ``utils.getStress()`` (which is tension positive), symmetrised;
``stress_raw`` is the unsymmetrised sum.

Working directory::

    workdir/
      cell.json              {"params": YadeParams, "meta": seed, dt [s], index of the committed state, ...}
      states/NNNN.yade.gz    YADE's O.save of each committed state (0 = prepared)
      states/NNNN.json       cell matrix h [m], stress [Pa], strain since state 0 and the record
      runs/KKKK_<op>/        script.py (rerunnable: yade -n -x script.py), log.txt, result.json,
                             out.yade.gz (moved into states/ when the run is committed)

A state commits only after its run succeeded: the saved state is moved into ``states/``, its ``.json``
written, and ``cell.json`` rewritten atomically, last.
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import shutil
from pathlib import Path

import numpy as np

from ..errors import DEMError
from ..dem import measures as M
from ..dem.cell import QUASI_STATIC_I, make_packing
from . import kinematics as K
from . import script
from .params import YadeParams
from .engine import make_runner
from .runner import YadeResult


def _write_json(path: Path, obj) -> None:
    from ..output import _jsonable
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(_jsonable(obj), indent=2) + "\n")
    os.replace(tmp, path)


def _pressure(sig) -> float:
    return max(-float(np.trace(np.asarray(sig))) / 3.0, 1.0)


class YadeCell:
    """A YADE periodic cell in ``workdir`` (layout in the module docstring)."""

    def __init__(self, workdir, params: YadeParams, meta: dict):
        self.workdir = Path(workdir)
        self.params = params
        self.meta = meta
        #: the run-level engine's runner (multiscale.yade.engine: a worker, or a process per run)
        self.runner = make_runner(params.binary, params.timeout)
        #: CPU seconds of this object's YADE runs (the processes', or the worker's for each script: a
        #: worker's start, ~1.6 s once, is in no run's)
        self.cpu_time = 0.0

    # -- construction --------------------------------------------------------------------------------
    @staticmethod
    def holds_cell(workdir) -> bool:
        return (Path(workdir) / "cell.json").exists()

    @classmethod
    def load(cls, workdir) -> "YadeCell":
        """The cell of ``workdir`` at its committed state (a restart: the next run loads its saved state)."""
        f = Path(workdir) / "cell.json"
        if not f.exists():
            raise DEMError(f"{workdir}: no cell.json (not a YADE cell working directory)")
        d = json.loads(f.read_text())
        return cls(workdir, YadeParams.from_dict(d["params"]), d["meta"])

    @classmethod
    def prepare(cls, workdir, params: YadeParams | None = None, *, seed: int = 0) -> "YadeCell":
        """Seeded loose packing (:func:`multiscale.dem.cell.make_packing`: the LIGGGHTS cell's packing for
        the same seed), isotropic servo compaction to ``confining`` with friction ``mu_prep`` (stage A),
        then friction ``mu`` and equilibrium again (stage B); commits state 0. With
        ``prep_shear_servo`` the shear stresses are servo-controlled to 0 as well (the cell's shape
        changes by a spin-free pure shear), so the prepared stress is isotropic in all six components."""
        params = params or YadeParams()
        cls._check(params)
        workdir = Path(workdir)
        if cls.holds_cell(workdir):
            raise DEMError(f"{workdir} already holds a YADE cell; use YadeCell.load")
        x, r, lo, hi = make_packing(params.n_particles, params.d_min, params.d_max, seed)
        dt = params.dt_factor * M.rayleigh_time(r.min(), params.density, params.E, params.nu)
        meta = {"seed": int(seed), "dt": dt, "r_min": float(r.min()), "r_mean": float(r.mean()),
                "radii_sum3": float(np.sum(r ** 3)), "state": None, "engine": "yade"}
        (workdir / "states").mkdir(parents=True, exist_ok=True)
        (workdir / "runs").mkdir(exist_ok=True)
        cell = cls(workdir, params, meta)
        rate = cell.strain_rate(params.confining)
        rmax = params.prep_rate_factor * rate
        res, rundir = cell._run("prepare", {
            "h0": np.diag(hi - lo), "positions": x - lo, "radii": r, "E": params.E, "nu": params.nu,
            "density": params.density, "mu_prep": params.mu_prep, "confining": params.confining,
            "rmax": rmax, "chunk": params.chunk, "max_chunks": params.max_chunks, "every": params.chunk,
            "shear_servo": [[0, 1, 0.0], [0, 2, 0.0], [1, 2, 0.0]] if params.prep_shear_servo else []})
        rec = cell._record(res, None, np.diag(hi - lo))
        rec.update(rate_max=rmax, converged=res.result["converged"])
        cell.meta["h_ref"] = rec["h"]          # strains of later states are measured from this cell
        cell._commit(rundir, rec, "prepare")
        return cell

    @classmethod
    def open(cls, workdir, params: YadeParams | None = None, *, seed: int = 0, clone_of=None,
             state: int | None = None) -> "YadeCell":
        """The cell of ``workdir``: loaded if the folder holds one (its own parameters); else a clone of
        ``clone_of`` (a :class:`YadeCell` or a YADE cell folder; ``state``: an earlier committed state of
        it) if given; else prepared with ``params`` and ``seed``. ``cell.opened`` says which ("loaded",
        "cloned", "prepared"), as :meth:`multiscale.dem.cell.DEMCell.open`."""
        if cls.holds_cell(workdir):
            cell, how = cls.load(workdir), "loaded"
        elif clone_of is not None:
            src = clone_of if isinstance(clone_of, YadeCell) else cls.load(clone_of)
            src.check_contact_model()
            cell, how = src.clone(workdir, state=state), "cloned"
        else:
            cell, how = cls.prepare(workdir, params, seed=seed), "prepared"
        cell.opened = how
        cell.check_contact_model()
        return cell

    def check_contact_model(self) -> None:
        """A YADE cell folder (``meta["engine"] == "yade"``): its contact law is always Hertz-Mindlin
        (:mod:`multiscale.yade.script`); a LIGGGHTS cell folder is refused."""
        if self.meta.get("engine") != "yade":
            raise DEMError(f"{self.workdir}: not a YADE cell (engine {self.meta.get('engine')!r}); prepare it with "
                           "YadeCell.prepare or choose cell_engine = \"liggghts\"")

    def clone(self, new_workdir, state: int | None = None) -> "YadeCell":
        """A new cell in ``new_workdir`` holding a copy of the committed state (or of the earlier committed
        state ``state``) only, with ``meta["cloned_from"]``; its next run starts from that state."""
        new = Path(new_workdir)
        if self.holds_cell(new):
            raise DEMError(f"{new} already holds a YADE cell")
        k = self.meta["state"] if state is None else int(state)
        if not self.state_path(k).exists():
            raise DEMError(f"{self.workdir}: no committed state {k} to clone")
        (new / "states").mkdir(parents=True, exist_ok=True)
        (new / "runs").mkdir(exist_ok=True)
        for ext in ("yade.gz", "json"):
            shutil.copy2(self.workdir / "states" / f"{k:04d}.{ext}", new / "states" / f"{k:04d}.{ext}")
        meta = dict(self.meta, state=k, cloned_from=f"{self.workdir.resolve()} state {k}")
        _write_json(new / "cell.json", {"params": self.params.to_dict(), "meta": meta})
        return YadeCell.load(new)

    @contextlib.contextmanager
    def temporary_params(self, **changes):
        """``with cell.temporary_params(skip_relax=False): ...``: the YadeParams ``changes`` hold inside the
        block and are written to ``cell.json`` (clones made inside see them); the cell's own parameters
        come back at its end, also on an error. An unknown field is a DEMError."""
        bad = sorted(set(changes) - {f.name for f in dataclasses.fields(self.params)})
        if bad:
            raise DEMError(f"{self.workdir}: unknown YADE cell parameter(s) {bad}")
        own = self.params
        self.params = dataclasses.replace(own, **changes)
        _write_json(self.workdir / "cell.json", {"params": self.params.to_dict(), "meta": self.meta})
        try:
            yield self.params
        finally:
            self.params = own
            _write_json(self.workdir / "cell.json", {"params": own.to_dict(), "meta": self.meta})

    @staticmethod
    def _check(p: YadeParams):
        bad = [k for k in ("d_min", "d_max", "density", "E", "confining", "dt_factor", "inertial_target",
                           "stress_tol", "ufr_tol", "kp", "chunk", "timeout") if not getattr(p, k) > 0]
        if bad:
            raise DEMError(f"YADE cell parameters must be > 0: {bad}")
        if p.d_max < p.d_min:
            raise DEMError(f"d_max ({p.d_max!r}) must be >= d_min ({p.d_min!r})")
        if p.inertial_target > QUASI_STATIC_I:
            raise DEMError(f"inertial_target must be <= {QUASI_STATIC_I:g}, got {p.inertial_target!r}")

    # -- state ---------------------------------------------------------------------------------------
    def state_json(self, k: int | None = None) -> dict:
        k = self.meta["state"] if k is None else int(k)
        return json.loads((self.workdir / "states" / f"{k:04d}.json").read_text())

    @property
    def state(self) -> dict:
        """The committed state (``states/NNNN.json``): ``h`` [m], ``stress`` [Pa], ``record``."""
        return self.state_json()

    @property
    def stress(self) -> np.ndarray:
        return np.array(self.state["stress"])

    @property
    def h(self) -> np.ndarray:
        return np.array(self.state["h"])

    def state_path(self, k: int | None = None) -> Path:
        k = self.meta["state"] if k is None else int(k)
        return self.workdir / "states" / f"{k:04d}.yade.gz"

    def digest(self) -> str:
        """sha256 of cell.json and states/: unchanged exactly when nothing was committed."""
        import hashlib
        hsh = hashlib.sha256()
        for f in [self.workdir / "cell.json"] + sorted((self.workdir / "states").iterdir()):
            hsh.update(f.name.encode())
            hsh.update(f.read_bytes())
        return hsh.hexdigest()

    def strain_rate(self, pressure: float | None = None) -> float:
        """Strain rate [1/s] of ``inertial_target`` at ``pressure`` [Pa] (default: the state's p)."""
        p = self.params
        pr = pressure if pressure is not None else _pressure(self.stress)
        return p.inertial_target / (p.d_mean * math.sqrt(p.density / pr))

    # -- running -------------------------------------------------------------------------------------
    def _next_rundir(self, op: str) -> Path:
        runs = self.workdir / "runs"
        k = len([d for d in runs.iterdir() if d.is_dir()]) if runs.exists() else 0
        while True:
            d = runs / f"{k:04d}_{op}"
            if not d.exists():
                d.mkdir(parents=True)
                return d
            k += 1

    def _run(self, op: str, values: dict, kind: str | None = None) -> tuple[YadeResult, Path]:
        """THE call of YADE: the script of ``op`` in a new ``runs/KKKK_<op>``; DEMError on any failure."""
        p = self.params
        rundir = self._next_rundir(op)
        base = {"dt": self.meta["dt"], "mu": p.mu, "restitution": p.restitution, "kp": p.kp,
                "stress_tol": p.stress_tol, "ufr_tol": p.ufr_tol, "servo": {}, "servo_every": p.servo_every,
                "avoid_ratcheting": bool(p.avoid_ratcheting)}
        text = script.render(kind or op, f"{op} ({self.workdir.name})", dict(base, **values))
        res = self.runner.calculate(rundir, text)
        self.cpu_time += res.cpu_time
        return res, rundir

    def _record(self, res: YadeResult, h_start, h_ref) -> dict:
        """Summary of a run's result: cell matrix, strains, stress, diagnostics, series (SI, tension +)."""
        r = res.result
        h = np.array(r["h"])
        sraw = np.array(r["stress"])
        sig = K.sym(sraw)
        inc = K.increment_of(h_start if h_start is not None else h_ref, h)
        tot = K.increment_of(h_ref, h)
        fr = M.friction(sig[None])
        ser = r["series"]
        hs = np.array(ser["h"])
        ss = np.array(ser["stress"])
        p_rows = np.maximum(-np.trace(ss, axis1=1, axis2=2) / 3.0, 1.0)
        rec = {"h": h, "H": inc, "eps": K.sym(inc), "omega": K.skew(inc), "H_total": tot,
               "eps_total": K.sym(tot), "stress": sig, "stress_raw": sraw,
               "stress_asymmetry": float(np.abs(K.skew(sraw)).max() / max(np.abs(sraw).max(), 1e-300)),
               "p": float(fr["p"][0]), "q": float(fr["q"][0]), "eta": float(fr["eta"][0]),
               "stress_ratio": float(fr["stress_ratio"][0]), "mn_phi": float(fr["mn_phi"][0]),
               "coordination": float(r["coordination"]), "solid_fraction": float(r["solid_fraction"]),
               "ufr": float(ser["ufr"][-1]), "ke": float(ser["ke"][-1]), "n_particles": int(r["n_particles"]),
               "steps": int(ser["step"][-1] - ser["step"][0]), "cpu_time": res.cpu_time,
               "wall_time": res.wall_time, "rundir": str(res.script.parent), "yade_version": r["yade_version"],
               "series": {"step": np.array(ser["step"]), "h": hs, "stress": ss, "p": p_rows,
                          "ufr": np.array(ser["ufr"]), "ke": np.array(ser["ke"]),
                          "coordination": np.array(ser["coordination"]),
                          "solid_fraction": np.array(ser["solid_fraction"])}}
        return rec

    @staticmethod
    def _state_dict(k: int, rundir: Path, rec: dict, op: str) -> dict:
        """What ``states/NNNN.json`` holds for the state ``k`` of the run ``rundir`` with record ``rec``."""
        return {"index": k, "op": op, "run": rundir.name, "h": rec["h"], "stress": rec["stress"],
                "stress_raw": rec["stress_raw"], "H": rec["H"], "eps": rec["eps"],
                "eps_total": rec["eps_total"], "H_total": rec["H_total"],
                "units": "SI (m, Pa); tension positive; h = cell matrix (columns = base vectors); "
                         "H = displacement gradient increment from the previous state, eps = sym(H); "
                         "*_total: from the prepared state",
                "record": {kk: v for kk, v in rec.items() if kk != "series"}}

    def _commit(self, rundir: Path, rec: dict, op: str):
        k = 0 if self.meta["state"] is None else self.meta["state"] + 1
        src = rundir / "out.yade.gz"
        if not src.exists():
            raise DEMError(f"{rundir}: YADE wrote no out.yade.gz; nothing committed")
        shutil.move(str(src), str(self.state_path(k)))
        _write_json(self.workdir / "states" / f"{k:04d}.json", self._state_dict(k, rundir, rec, op))
        self.meta["state"] = k
        _write_json(self.workdir / "cell.json", {"params": self.params.to_dict(), "meta": self.meta})

    def committed_states(self) -> list[dict]:
        """Every ``states/NNNN.json`` kept in the folder, in order (a clone holds only its copied state)."""
        return [json.loads(f.read_text()) for f in sorted((self.workdir / "states").glob("[0-9][0-9][0-9][0-9].json"))]

    # -- increments ----------------------------------------------------------------------------------
    def _plan(self, H, stress_controlled, rate, st=None):
        p = self.params
        H = np.asarray(H, float).reshape(3, 3)
        sc = [bool(b) for b in stress_controlled]
        st = self.state if st is None else st
        sig0 = np.array(st["stress"])
        servo = {}
        for i in range(3):
            if sc[i]:
                if sig0[i, i] >= 0:
                    raise DEMError(f"component {'xyz'[i]}{'xyz'[i]} cannot hold a non-compressive stress "
                                   f"({sig0[i, i]:g} Pa)")
                servo[i] = float(sig0[i, i])
        pr = _pressure(sig0)
        rate = rate or self.strain_rate(pr)
        mask = np.ones((3, 3), bool)
        for i in servo:
            mask[i, i] = False
        emax = float(np.abs(H[mask]).max()) if mask.any() else 0.0
        I = rate * p.d_mean * math.sqrt(p.density / pr)
        if emax > 0 and I > QUASI_STATIC_I * (1 + 1e-9):
            raise DEMError(f"strain rate {rate:.4g} 1/s at p = {pr:.4g} Pa gives inertial number I = {I:.3g} > "
                           f"{QUASI_STATIC_I:g}: not quasi-static; lower the rate or inertial_target")
        dt = self.meta["dt"]
        n = max(int(math.ceil(emax / rate / dt)), 1) if emax > 0 else 0
        L = K.step_velocity_gradient(H, n, dt) if n else np.zeros((3, 3))
        for i in servo:
            L[i, i] = 0.0
        chunk = max(min(p.chunk, int(math.floor(p.relax_fraction * max(n, 200)))), 100)
        every = max(n // max(p.n_records, 1), 1) if n else chunk
        return {"H": H, "sc": sc, "servo": servo, "rate": rate, "n": n, "L": L, "chunk": chunk,
                "every": every, "inertial_number": I, "st": st}

    def _increment(self, op: str, H, stress_controlled, rate, save: bool, st=None,
                   state_file: Path | None = None) -> tuple[dict, Path]:
        """One increment run from the committed state (or from ``st``, the state dict ``states/NNNN.json``
        would hold, whose saved scene is ``state_file``: an advance not yet committed)."""
        p = self.params
        s = self._plan(H, stress_controlled, rate, st)
        state_file = self.state_path() if state_file is None else Path(state_file)
        res, rundir = self._run(op, {
            "state": str(state_file.resolve()), "L": s["L"], "n": s["n"], "servo": s["servo"],
            "rmax": p.servo_rate_factor * s["rate"], "relax_chunk": s["chunk"], "relax_chunks": p.relax_chunks,
            "skip_relax": bool(p.skip_relax), "save": save, "every": s["every"]}, kind="increment")
        st = s["st"]
        rec = self._record(res, np.array(st["h"]), np.array(self.meta["h_ref"]))
        sig0 = np.array(st["stress"])
        rec.update(H_imposed=s["H"], stress_controlled=s["sc"], stress0=sig0, dsigma=rec["stress"] - sig0,
                   n_move=s["n"], rate=s["rate"], inertial_number=s["inertial_number"],
                   quasi_static=s["inertial_number"] <= QUASI_STATIC_I,
                   relax_chunks_used=res.result["converged"]["R"],
                   H_after_motion=K.increment_of(np.array(st["h"]), np.array(res.result["h_after_motion"])))
        # a stress-controlled component must hold its committed stress
        err = [0.0, 0.0, 0.0]
        for i, t in s["servo"].items():
            err[i] = abs(float(rec["stress_raw"][i, i]) / t - 1.0)
            if err[i] > max(5 * p.stress_tol, 0.02):
                raise DEMError(f"servo on {'xyz'[i]}{'xyz'[i]} did not hold its stress: {rec['stress_raw'][i, i]:.6g}"
                               f" Pa against {t:.6g} Pa (error {err[i]:.2%})\nscript: {res.script}")
        rec["servo_error"] = err
        return rec, rundir

    def advance(self, H, *, rate: float | None = None, stress_controlled=(False, False, False)) -> dict:
        """Impose the displacement gradient increment ``H`` (3x3; the cell goes from ``h`` to ``(I + H) h``)
        at the strain rate of ``inertial_target`` (the largest ``|H_ij|`` sets the step count), relax,
        commit. Returns the record: ``H`` (measured from the cell matrices), ``eps = sym(H)``, ``omega``,
        ``stress`` (3x3 Pa, tension positive), ``dsigma``, diagnostics, ``series``.
        The normal components flagged in ``stress_controlled`` hold their committed stress instead (as in
        :meth:`probe`; their ``H_ii`` is ignored and measured): a committed stress path, e.g. the shear
        band's anisotropic consolidation (:func:`multiscale.shear_band.dem_source.consolidate`)."""
        rec, rundir = self._increment("advance", H, stress_controlled, rate, True)
        self._commit(rundir, rec, "advance")
        return rec

    def probe(self, H, stress_controlled=(False, False, False), *, rate: float | None = None) -> dict:
        """From the committed state: ``H`` on every component except the normal components flagged in
        ``stress_controlled``, which hold their committed stress (mixed conditions; their ``H_ii`` is
        ignored and measured). Nothing is committed."""
        rec, _ = self._increment("probe", H, stress_controlled, rate, False)
        return rec

    def advance_and_probe(self, H_advance, H_probe, stress_controlled=(False, False, False), *,
                          rate: float | None = None) -> tuple[dict, dict]:
        """``advance(H_advance)`` then ``probe(H_probe, stress_controlled)`` from the advanced state:
        returns ``(advance_record, probe_record)`` (the contract of
        :meth:`multiscale.dem.cell.DEMCell.advance_and_probe`). Two YADE runs: the probe starts from the
        advance's saved scene before it is committed, with the servo targets, rate and step count of the
        state dict the commit will write (the same JSON round trip), so it is the probe that
        :meth:`probe` would run after :meth:`advance`. The advance commits only after the probe
        succeeded: on any failure nothing is committed and the call can be retried."""
        from ..output import _jsonable
        rec_a, rundir = self._increment("advance", H_advance, (False, False, False), rate, True)
        if not (rundir / "out.yade.gz").exists():
            raise DEMError(f"{rundir}: YADE wrote no out.yade.gz; nothing committed")
        k = 0 if self.meta["state"] is None else self.meta["state"] + 1
        st_new = json.loads(json.dumps(_jsonable(self._state_dict(k, rundir, rec_a, "advance"))))
        rec_p, _ = self._increment("probe", H_probe, stress_controlled, rate, False, st=st_new,
                                   state_file=rundir / "out.yade.gz")
        self._commit(rundir, rec_a, "advance")
        return rec_a, rec_p

    # -- DNS (not committed) -------------------------------------------------------------------------
    def _dns(self, op: str, L, servo: dict, strain: float, rate: float, n_records: int) -> dict:
        p = self.params
        dt = self.meta["dt"]
        pr = _pressure(self.stress)
        I = rate * p.d_mean * math.sqrt(p.density / pr)
        if I > QUASI_STATIC_I * (1 + 1e-9):
            raise DEMError(f"{op}: inertial number {I:.3g} > {QUASI_STATIC_I:g}; lower the rate")
        n = max(int(math.ceil(strain / rate / dt)), n_records)
        res, rundir = self._run(op, {"state": str(self.state_path().resolve()), "L": L, "n": n, "servo": servo,
                                     "rmax": p.servo_rate_factor * rate, "every": max(n // n_records, 1)},
                                kind="dns")
        rec = self._record(res, self.h, np.array(self.meta["h_ref"]))
        rec.update(rate=rate, steps=n, inertial_number=I)
        return rec

    def triaxial(self, axial_strain: float = 0.1, *, confining: float | None = None, rate: float | None = None,
                 n_records: int = 100) -> dict:
        """Drained triaxial DNS from the committed state: ``xx``, ``yy`` hold ``confining`` (compression
        magnitude, Pa; default the committed mean lateral stress), ``zz`` compressed at a constant
        velocity gradient ``-rate`` to the log strain ``axial_strain`` (> 0). Not committed. Returns
        columns ``eps_xx, eps_yy, eps_zz`` (log strains of the cell lengths), ``eps_v``, ``p`` (compression positive), ``q``,
        ``eta = q/p``, ``stress_ratio = -I2/I1`` (as the LIGGGHTS history), the stresses and the diagnostics."""
        sig0 = self.stress
        c = float(confining) if confining is not None else float(-0.5 * (sig0[0, 0] + sig0[1, 1]))
        rate = rate or self.strain_rate(c)
        L = np.zeros((3, 3))
        L[2, 2] = -rate
        rec = self._dns("triaxial", L, {0: -c, 1: -c}, axial_strain, rate, n_records)
        ser = rec["series"]
        h0 = self.h
        lam = np.stack([np.log(np.diagonal(hh) / np.diagonal(h0)) for hh in ser["h"]])
        fr = M.friction(K.sym(ser["stress"]))
        cols = {"eps_xx": lam[:, 0], "eps_yy": lam[:, 1], "eps_zz": lam[:, 2], "eps_a": -lam[:, 2],
                "eps_v": lam.sum(1), "sig_xx": ser["stress"][:, 0, 0], "sig_yy": ser["stress"][:, 1, 1],
                "sig_zz": ser["stress"][:, 2, 2], "p": fr["p"], "q": fr["q"], "eta": fr["eta"],
                "stress_ratio": fr["stress_ratio"],
                "coordination": ser["coordination"], "solid_fraction": ser["solid_fraction"],
                "ufr": ser["ufr"], "step": ser["step"]}
        cols["_meta"] = {k: rec[k] for k in ("rate", "steps", "inertial_number", "cpu_time", "wall_time", "rundir")}
        cols["_meta"]["confining"] = c
        return cols

    def simple_shear(self, gamma: float = 0.2, *, normal_stress: float | None = None, rate: float | None = None,
                     n_records: int = 100) -> dict:
        """Simple-shear DNS at constant normal stress from the committed state: ``velGrad[x, y] = rate``
        (x displacement growing with y), ``yy`` holds ``normal_stress`` (compression magnitude, Pa;
        default the committed ``-sigma_yy``), ``xx`` and ``zz`` lengths fixed, to the shear strain
        ``gamma = F_xy`` (``F = h h0^-1``). Not committed. Columns: ``gamma``, ``tau = sigma_xy`` (sym),
        ``sigma_n = -sigma_yy``, ``stress_ratio = tau / sigma_n``, ``eps_v = ln det F`` (dilation
        positive) and the diagnostics."""
        sig0 = self.stress
        c = float(normal_stress) if normal_stress is not None else float(-sig0[1, 1])
        rate = rate or self.strain_rate(c)
        L = np.zeros((3, 3))
        L[0, 1] = rate
        rec = self._dns("simple_shear", L, {1: -c}, gamma, rate, n_records)
        ser = rec["series"]
        h0 = self.h
        F = np.stack([hh @ np.linalg.inv(h0) for hh in ser["h"]])
        sig = K.sym(ser["stress"])
        tau, sn = sig[:, 0, 1], -sig[:, 1, 1]
        fr = M.friction(sig)
        cols = {"gamma": F[:, 0, 1], "tau": tau, "sigma_n": sn, "stress_ratio": tau / sn,
                "eps_v": np.log(np.linalg.det(F)), "eps_yy": np.log(F[:, 1, 1]), "p": fr["p"], "q": fr["q"],
                "sig_xx": sig[:, 0, 0], "sig_zz": sig[:, 2, 2], "coordination": ser["coordination"],
                "solid_fraction": ser["solid_fraction"], "ufr": ser["ufr"], "step": ser["step"]}
        cols["_meta"] = {k: rec[k] for k in ("rate", "steps", "inertial_number", "cpu_time", "wall_time", "rundir")}
        cols["_meta"]["normal_stress"] = c
        return cols
