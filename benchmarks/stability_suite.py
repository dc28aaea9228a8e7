"""Stability suite (issue 7, part 3): drive each part of multiscale to where it breaks and record what it does.

Every case runs the real code (return maps, FE Newton, LIGGGHTS cells, the coupled loop, the CLI) to or past
its limit and records one row: ``group, case, input, outcome, numbers``, where ``outcome`` is one of

* ``converged``          the part did what was asked (possibly with a warning sign in the numbers);
* ``cut back``           the FE stepper cut the step and recovered;
* ``retried``            a failed DEM run left the committed state intact and the next call succeeded;
* ``stopped: <line>``    a clear error (the first line of its message);
* ``detected: <what>``   a guard of the code flagged the condition (chatter, not quasi-static, noisy beta,
                         an unphysical coupled response).

Groups: ``return_maps`` (pure numpy), ``newton`` (dolfinx), ``dem`` (LIGGGHTS, 300-grain cells), ``coupling``
(frozen-parameter scheme on the material point; DEM probes). Units SI, stresses tension positive, Mandel
6-vectors (xx, yy, zz, sqrt2 yz, sqrt2 xz, sqrt2 xy).

Writes ``OUT/stability.csv``, ``OUT/stability.md`` (the table of docs/stability.md) and PNG + CSV curves:
``servo_chatter.png`` (chatter index vs kp and vs vel_max), ``beta_noise.png`` (spread of the measured
dilatancy vs probe size), ``frozen_step_error.png`` (error of the frozen-parameter scheme vs load step).
CPU seconds (self + children) are printed per group beside wall seconds (the machine is shared).

Run:  .venv/bin/python benchmarks/stability_suite.py --out /tmp/stability [--only GROUP] [--quick]
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from multiscale import parameters as par  # noqa: E402
from multiscale.constitutive.drucker_prager import DruckerPrager  # noqa: E402
from multiscale.constitutive.matsuoka_nakai import MatsuokaNakai  # noqa: E402
from multiscale.errors import MultiscaleError  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
GROUPS = ("return_maps", "newton", "dem", "coupling")


from multiscale.clock import cpu_s as cpu  # noqa: E402  (this process + its LIGGGHTS children and workers)


def first_line(e: BaseException) -> str:
    return (str(e).strip().splitlines() or [type(e).__name__])[0]


class Suite:
    def __init__(self, out: Path, quick: bool):
        self.out, self.quick = out, quick
        self.rows: list[dict] = []
        self.bugs = 0

    def case(self, group: str, name: str, inp: str, fn):
        """Run ``fn() -> (outcome, numbers)``; an expected error (MultiscaleError) is the outcome
        ``stopped: <first line>``; anything else is a bug of the code or the suite (recorded, exit 1)."""
        c0, t0 = cpu(), time.perf_counter()
        try:
            outcome, nums = fn()
        except MultiscaleError as e:
            outcome, nums = f"stopped: {first_line(e)}", {}
        except Exception as e:  # a bug: keep going, report it
            self.bugs += 1
            traceback.print_exc()
            outcome, nums = f"BUG: {type(e).__name__}: {first_line(e)}", {}
        row = {"group": group, "case": name, "input": inp, "outcome": outcome,
               "numbers": "; ".join(f"{k} = {_fmt(v)}" for k, v in nums.items()),
               "cpu_s": round(cpu() - c0, 2), "wall_s": round(time.perf_counter() - t0, 2)}
        self.rows.append(row)
        print(f"[{group}] {name}: {outcome} | {row['numbers']} | cpu {row['cpu_s']} s", flush=True)
        return outcome, nums

    def write(self):
        self.out.mkdir(parents=True, exist_ok=True)
        keys = ["group", "case", "input", "outcome", "numbers", "cpu_s", "wall_s"]
        with open(self.out / "stability.csv", "w", newline="") as f:
            w = csv.DictWriter(f, keys)
            w.writeheader()
            w.writerows(self.rows)
        esc = lambda s: str(s).replace("|", "\\|")  # noqa: E731
        lines = ["| group | case | input | outcome | key numbers | CPU s |", "|---|---|---|---|---|---|"]
        lines += [f"| {r['group']} | {r['case']} | {esc(r['input'])} | {esc(r['outcome'])} | {esc(r['numbers'])} "
                  f"| {r['cpu_s']} |" for r in self.rows]
        (self.out / "stability.md").write_text("\n".join(lines) + "\n")


def _fmt(v):
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.3g}"
    return str(v)


def write_curve(path: Path, cols: dict, comment: str):
    from multiscale.output import write_csv
    write_csv(path, {k: np.asarray(v, float) for k, v in cols.items()}, [comment])


def pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


# ======================================================================================================
# return maps
# ======================================================================================================
E, NU, P0 = 300e6, 0.25, 1e5


def _iso(n=1, p=P0):
    s = np.zeros((n, 6))
    s[:, :3] = -p
    return s


def _rm_numbers(model, r, fr, scale=P0):
    F = model.yield_function(r.stress, np.broadcast_to(fr, (len(r.stress),)))
    smooth = r.plastic & ~r.apex
    res = float(np.max(np.abs(F[smooth])) / scale) if np.any(smooth) else 0.0
    return {"iterations": r.iterations, "plastic": int(r.plastic.sum()), "apex": int(r.apex.sum()),
            "|F|/p0 (cone)": res, "max|sigma| Pa": float(np.abs(r.stress).max())}


def group_return_maps(S: Suite):
    g = "return_maps"
    dp = DruckerPrager(E, NU)
    mn = MatsuokaNakai(E, NU)
    phi, psi = math.radians(35), math.radians(10)

    def tension(model, fr, di, mag):
        def f():
            de = np.array([[mag, mag, mag, 0, 0, 0], [mag, 0.2 * mag, -0.1 * mag, 0.3 * mag, 0, 0]])
            r = model.integrate(_iso(2), de, np.full(2, fr), np.full(2, di))
            n = _rm_numbers(model, r, fr)
            ok = bool(np.all(r.apex)) and n["max|sigma| Pa"] == 0.0
            return ("converged" if ok else "detected: not returned to the apex"), n
        return f

    for mag in (1e-2, 1.0, 1e3):
        S.case(g, f"DP tension beyond apex, eps_v {3 * mag:g}", f"p0 = 100 kPa, eta = 1.1, beta = 0.3, deps_v = {3 * mag:g}",
               tension(dp, 1.1, 0.3, mag))
        S.case(g, f"MN tension beyond apex, eps_v {3 * mag:g}", f"p0 = 100 kPa, phi = 35 deg, psi = 10 deg, deps_v = {3 * mag:g}",
               tension(mn, phi, psi, mag))

    def huge(model, fr, di, mag):
        def f():
            de = np.array([[0.5 * mag, 0.5 * mag, -mag, 0, 0, 0], [0.3 * mag, -0.1 * mag, -mag, 0.2 * mag, 0.1 * mag, 0]])
            r = model.integrate(_iso(2), de, np.full(2, fr), np.full(2, di))
            n = _rm_numbers(model, r, fr, scale=max(np.abs(r.stress).max(), P0))
            n["|F|/|sigma|"] = n.pop("|F|/p0 (cone)")
            return "converged", n
        return f

    for mag in (1e-3, 1e-1, 1.0, 10.0):
        S.case(g, f"DP huge increment {mag:g}", f"deviatoric compression deps_zz = -{mag:g}, eta = 1.1, beta = 0.3",
               huge(dp, 1.1, 0.3, mag))
        S.case(g, f"MN huge increment {mag:g}", f"deviatoric compression deps_zz = -{mag:g}, phi = 35, psi = 10 deg",
               huge(mn, phi, psi, mag))

    def corners():
        sig = _iso(4)
        de = np.array([[1, 1, -2, 0, 0, 0], [-1, -1, 2, 0, 0, 0], [-2, 1, 1, 0, 0, 0], [0.5, 0.5, -1, 0, 0, 0]],
                      float) * 1.5e-3
        de[3, :3] -= 1e-4
        out = {}
        for name, m, fr, di in (("DP", dp, 1.1, 0.3), ("MN", mn, phi, psi)):
            r = m.integrate(sig, de, np.full(4, fr), np.full(4, di))
            # Lode angle of the returned states: compression meridian (theta = +-30 deg) and extension
            n = _rm_numbers(m, r, fr)
            out[f"{name} |F|/p0"] = n["|F|/p0 (cone)"]
            out[f"{name} iterations"] = n["iterations"]
            out[f"{name} finite tangent"] = bool(np.all(np.isfinite(r.tangent)))
        return "converged", out
    S.case(g, "Lode corners (repeated eigenvalues)", "trial states exactly on the compression and extension "
           "meridians (TXC, TXE, 2 more)", corners)

    def low_friction(model, fr, di):
        def f():
            de = np.array([[1e-3, 1e-3, -2e-3, 0, 0, 0]])
            r = model.integrate(_iso(1), de, np.full(1, fr), np.full(1, di))
            from multiscale.constitutive import invariants as inv
            q = float(inv.q_invariant(r.stress)[0])
            p = abs(float(inv.pressure(r.stress)[0]))
            n = _rm_numbers(model, r, fr)
            n["q/p"] = abs(q / p)
            n["finite tangent"] = bool(np.all(np.isfinite(r.tangent)))
            return ("converged" if np.all(np.isfinite(r.stress)) else "detected: non-finite"), n
        return f

    for fr in (1e-3, 1e-8, 0.0):
        S.case(g, f"DP friction {fr:g}", f"eta = {fr:g}, beta = 0, deviatoric 2e-3", low_friction(dp, fr, 0.0))
        S.case(g, f"MN friction {fr:g} rad", f"phi = {fr:g} rad, psi = 0", low_friction(mn, fr, 0.0))

    def above(model, fr, di, allow):
        def f():
            m = type(model)(E, NU, allow_dilatancy_above_friction=allow)
            de = np.array([[1e-3, 1e-3, -3e-3, 0, 0, 0]])
            r = m.integrate(_iso(1), de, np.full(1, fr), np.full(1, di))
            n = _rm_numbers(m, r, fr)
            n["deps_v^p / deps_s^p"] = float(np.sum(r.deps_p[0, :3]) / max(r.dgamma[0], 1e-300))
            return "converged", n
        return f
    S.case(g, "DP dilatancy above friction", "eta = 0.5, beta = 0.8 (default check)", above(dp, 0.5, 0.8, False))
    S.case(g, "DP dilatancy above friction, allowed", "eta = 0.5, beta = 0.8, allow_dilatancy_above_friction",
           above(dp, 0.5, 0.8, True))
    S.case(g, "MN dilatancy above friction", "phi = 20, psi = 30 deg (default check)",
           above(mn, math.radians(20), math.radians(30), False))
    S.case(g, "MN dilatancy above friction, allowed", "phi = 20, psi = 30 deg, allowed",
           above(mn, math.radians(20), math.radians(30), True))
    S.case(g, "DP contractive beta, 3G + K eta beta <= 0", "eta = 1.1, beta = -3 G/(K eta) - 0.1",
           above(dp, 1.1, -3 * dp.elastic.G / (dp.elastic.K * 1.1) - 0.1, False))
    S.case(g, "MN friction 90 deg", "phi = pi/2", above(mn, math.pi / 2, 0.0, False))


# ======================================================================================================
# FE Newton
# ======================================================================================================
def group_newton(S: Suite):
    g = "newton"
    try:
        from multiscale.fem.drivers import biaxial_weak_square
        from multiscale.fem.newton import LoadStepper, NewtonOptions, StepperOptions
    except ImportError as e:  # dolfinx missing
        S.case(g, "all", "-", lambda: (f"stopped: dolfinx not importable ({e})", {}))
        return

    def cutback():
        pb = biaxial_weak_square(law_weak=par.Constant(0.8, 0.2), law_sand=par.Constant(1.1, 0.3))
        st = LoadStepper(pb, NewtonOptions(max_iterations=4), StepperOptions(dt=1.0, grow_after=2))
        st.run(1.0)
        pb.update_state()
        r, full = pb.assemble_residual()
        return ("cut back" if st.cutbacks else "converged"), {
            "cutbacks": st.cutbacks, "committed steps": st.step, "Newton iterations": st.iterations,
            "final |R|/|F|": r / full, "t": pb.t}
    S.case(g, "cut-back path", "biaxial 8x16 quads, whole history (2 % top) in 1 step, max 4 iterations", cutback)

    def limit_load():
        from multiscale.fem.drivers import specimen
        from multiscale.fem.problem import Dirichlet, History, MechanicsProblem, Traction
        from multiscale.fem.quadrature import Region
        m = DruckerPrager(40e6, 0.2)
        base = specimen(m, par.Constant(1.1, 0.3), "triaxial_compression", 100e3, -1e-3)
        bcs = [Dirichlet("xmin", 0), Dirichlet("ymin", 1), Dirichlet("zmin", 2)]
        tr = [Traction("xmax", pressure=History(1e5)), Traction("ymax", pressure=History(1e5)),
              Traction("zmax", pressure=History(times=[0, 1], values=[1e5, 4e5]))]
        pb = MechanicsProblem(base.mesh, [Region("all", np.arange(1), m, par.Constant(1.1, 0.3))],
                              dirichlet=bcs, tractions=tr)
        pb.qmap.set_initial_stress(np.array([-1e5, -1e5, -1e5, 0, 0, 0]))
        st = LoadStepper(pb, NewtonOptions(max_iterations=8), StepperOptions(dt=0.1, dt_min=1e-3))
        try:
            st.run(1.0)
        except MultiscaleError as e:
            return f"stopped: {first_line(e)}", {"t at failure": pb.t, "limit t (closed form)": 0.579,
                                                  "cutbacks": st.cutbacks}
        return "converged", {"t": pb.t}
    S.case(g, "step too small to recover (beyond limit load)",
           "1 brick, DP eta = 1.1, axial pressure ramp 100 -> 400 kPa (limit 273.7 kPa), dt_min = 1e-3", limit_load)

    # post-peak softening: friction drops with the plastic shear strain; localization in the weak zone
    def softening(steps, max_it, dt_min):
        def f():
            soft = par.TableLaw([0.0, 0.002, 0.02], [0.3, 0.1, 0.0], [1.1, 1.1, 0.7], measure="gamma_p")
            weak = par.TableLaw([0.0, 0.002, 0.02], [0.2, 0.1, 0.0], [0.8, 0.8, 0.5], measure="gamma_p")
            pb = biaxial_weak_square(top=-0.04, law_weak=weak, law_sand=soft)
            st = LoadStepper(pb, NewtonOptions(max_iterations=max_it), StepperOptions(dt=1.0 / steps, dt_min=dt_min))
            fy = []

            def on(step, t, res):
                fy.append((t, float(pb.qmap.average("stress")[1])))
            st.on_step = on
            nums = {}
            try:
                st.run(1.0)
                outcome = "cut back" if st.cutbacks else "converged"
            except MultiscaleError as e:
                outcome = f"stopped: {first_line(e)}"
                nums["t at failure"] = pb.t
            if fy:
                s = -np.array([v for _, v in fy])
                k = int(np.argmax(s))
                nums.update({"peak mean sigma_yy kPa": s[k] / 1e3, "t at peak": fy[k][0],
                             "drop after peak %": 100 * (1 - s[-1] / s[k])})
            gp = pb.qmap.committed["gamma_p"]
            nums.update({"gamma_p max/mean": float(gp.max() / max(gp.mean(), 1e-300)), "cutbacks": st.cutbacks,
                         "committed steps": st.step})
            return outcome, nums
        return f
    S.case(g, "post-peak softening + localization", "biaxial, eta 1.1 -> 0.7 over gamma_p 0.002-0.02 "
           "(weak zone 0.8 -> 0.5), 4 % top, 40 steps", softening(40, 20, 1e-4))
    S.case(g, "softening, no room to cut back", "same, 10 steps, max 5 iterations, dt_min = 0.05",
           softening(10, 5, 0.05))


# ======================================================================================================
# DEM
# ======================================================================================================
def _probe_vmax(cell, deps, sc, vfac):
    """One probe (:meth:`DEMCell.probe`, always relaxing after the motion) with the servo velocity cap
    multiplied by ``vfac`` (the cap is not a parameter: it follows the strain rate). Returns the
    record and the cap used [m/s]."""
    with cell.temporary_params(probe_skip_relax=False):
        rec = cell.probe(deps, sc, vel_max_factor=vfac)
    return rec, rec["vel_max"]


def _chatter_outcome(fn):
    from multiscale.errors import ServoError
    try:
        rec, vmax = fn()
        return "converged", float(max(rec["servo_chatter"])), float(max(rec["servo_error"])), vmax
    except ServoError as e:
        if e.kind == "chatter":
            return "detected: chatter", e.chatter_index, float("nan"), e.vel_max
        raise


def group_dem(S: Suite):
    g = "dem"
    if shutil.which("liggghts") is None:
        S.case(g, "all", "-", lambda: ("stopped: liggghts binary not installed", {}))
        return
    from multiscale.dem import DEMCell, DEMParams
    from multiscale.dem.measures import SERVO_CHATTER_LIMIT
    from multiscale.errors import DEMError
    wd = S.out / "work" / "dem"
    shutil.rmtree(wd, ignore_errors=True)
    base = DEMCell.prepare(wd / "base", DEMParams(n_particles=300), seed=3)
    deps, sc = [0.0, 0.0, -1e-3], (True, True, False)
    n = [0]

    def fresh(**params):
        n[0] += 1
        c = base.clone(wd / f"c{n[0]}")
        for k, v in params.items():
            setattr(c.params, k, v)
        return c

    # -- servo chatter: sweep kp at the driver's vel_max, and vel_max at kp = 10 --------------------
    kps = [3, 10, 30, 100, 1000] if S.quick else [1, 3, 10, 20, 30, 50, 100, 300, 1000]
    vfs = [0.3, 1, 3, 10] if S.quick else [0.1, 0.3, 1, 2, 3, 5, 10, 30]
    sweep = {"kp": [], "vel_factor": [], "vel_max": [], "index": [], "chatter": []}
    for kp in kps:
        res = {}

        def f(kp=kp):
            o, idx, err, vmax = _chatter_outcome(lambda: _probe_vmax(fresh(kp=float(kp)), deps, sc, 1.0))
            res.update(o=o, idx=idx, vmax=vmax)
            return o, {"chatter index": idx, "servo error": err, "limit": SERVO_CHATTER_LIMIT}
        S.case(g, f"servo kp = {kp:g}", "300 grains, 100 kPa, probe deps_zz = -1e-3, x y stress-controlled, "
               "driver's vel_max", f)
        if res:
            sweep["kp"].append(kp); sweep["vel_factor"].append(1.0); sweep["vel_max"].append(res["vmax"])
            sweep["index"].append(res["idx"]); sweep["chatter"].append(res["o"] != "converged")
    for vf in vfs:
        if vf == 1:
            continue
        res = {}

        def f(vf=vf):
            o, idx, err, vmax = _chatter_outcome(lambda: _probe_vmax(fresh(), deps, sc, vf))
            res.update(o=o, idx=idx, vmax=vmax)
            return o, {"chatter index": idx, "servo error": err, "vel_max m/s": vmax}
        S.case(g, f"servo vel_max x {vf:g}", "kp = 10, vel_max = factor x the driver's", f)
        if res:
            sweep["kp"].append(10.0); sweep["vel_factor"].append(vf); sweep["vel_max"].append(res["vmax"])
            sweep["index"].append(res["idx"]); sweep["chatter"].append(res["o"] != "converged")
    _plot_chatter(S.out, sweep)
    default = [i for k, v, i in zip(sweep["kp"], sweep["vel_factor"], sweep["index"]) if k == 10 and v == 1]
    onset = [i for i, c in zip(sweep["index"], sweep["chatter"]) if c]
    if default:
        S.case(g, "chatter margin at the defaults", "limit / index at kp = 10, driver's vel_max",
               lambda: ("converged", {"index at defaults": default[0], "limit": SERVO_CHATTER_LIMIT,
                                      "margin": SERVO_CHATTER_LIMIT / default[0],
                                      "smallest chattering index": min(onset) if onset else float("nan")}))

    # -- inertial number ---------------------------------------------------------------------------
    p = base.params
    r_qs = p.inertial_target / (p.d_mean * math.sqrt(p.density / 1e5))
    for I in (9e-4, 2e-3, 1e-2):
        def f(I=I):
            c = fresh()
            rec = c.probe([0, 0, -1e-3], rate=r_qs * I / p.inertial_target)
            return "converged", {"measured I (max)": rec["inertial_number"], "steps": rec["steps"]}
        S.case(g, f"probe at I = {I:g}", f"strain rate for I = {I:g} at 100 kPa (limit 1e-3)", f)

    def tri():
        c = fresh()
        c.triaxial(0.01, rate=r_qs * 4e-3 / p.inertial_target)
        return "converged", {}
    S.case(g, "DNS triaxial at I = 4e-3", "DEMCell.triaxial(0.01, rate for I = 4e-3)", tri)

    def table():
        from multiscale.dem.params import DEMParams as P
        from multiscale.scenario import Table
        P.from_table(Table({"inertial_target": 5e-3}, "stability.toml", "cell"))
        return "converged", {}
    S.case(g, "scenario inertial_target = 5e-3", "[cell] inertial_target = 5e-3", table)

    # -- particle loss -----------------------------------------------------------------------------
    def lost():
        c = fresh()
        before = c.digest()
        c.meta["dt"] *= 100
        try:
            c.probe([0, 0, -0.05], rate=r_qs * 1e-3 / p.inertial_target)
        except DEMError as e:
            c.meta["dt"] /= 100
            intact = c.digest() == before
            rec = c.probe(deps)
            return f"stopped: {first_line(e)}", {"committed state intact": intact,
                                                 "next probe (dt restored) n_particles": rec["n_particles"]}
        return "converged", {}
    S.case(g, "particle loss", "time step x 100, probe -5 % at I = 1e-3", lost)

    # -- a LIGGGHTS child killed mid-probe -----------------------------------------------------------
    def killed():
        c = fresh()
        ref = fresh().probe([0, 0, -2e-2])
        before = c.digest()
        box = {}

        def work():
            try:
                box["rec"] = c.probe([0, 0, -2e-2])
            except DEMError as e:
                box["err"] = e
        th = threading.Thread(target=work)
        th.start()
        pid, t0 = None, time.time()
        while pid is None and th.is_alive() and time.time() - t0 < 60:
            pid = _child("liggghts")
            time.sleep(0.02)
        if pid is not None:
            time.sleep(0.3)
            os.kill(pid, signal.SIGKILL)
        th.join()
        if "err" not in box:
            return "detected: the probe finished before it could be killed", {}
        intact = c.digest() == before
        rec = c.probe([0, 0, -2e-2])
        same = bool(np.array_equal(np.asarray(rec["stress"]), np.asarray(ref["stress"])))
        return "retried", {"error": first_line(box["err"]), "committed state intact": intact,
                           "retry equals an undisturbed probe": same}
    S.case(g, "LIGGGHTS killed mid-probe", "SIGKILL the liggghts child 0.3 s into a -2 % probe, then probe again",
           killed)

    # -- the whole coupled run killed and resumed ------------------------------------------------------
    S.case(g, "multiscale run killed (SIGKILL) and resumed", "dem_multiscale_triaxial, 300 grains, 4 steps of "
           "0.2 %, killed after step 2, then --resume", lambda: _kill_resume(S.out / "work" / "cli"))


def _child(name: str):
    """Pid of a child process of this process named ``name`` (from /proc), or None."""
    me = os.getpid()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        comm = stat[stat.index("(") + 1:stat.rindex(")")]
        ppid = int(stat[stat.rindex(")") + 2:].split()[1])
        if ppid == me and comm == name:
            return int(d.name)
    return None


SCENARIO = """# stability suite: a small coupled run (killed and resumed)
kind = "dem_multiscale_triaxial"
seed = 3
[cell]
n_particles = 300
[test]
confining = 1e5
axial_strain = 0.008
steps = 4
[continuum]
model = "drucker_prager"
element = "point"
[coupling]
modes = ["independent"]
workers = 1
"""


def _kill_resume(wd: Path):
    from multiscale.output import read_csv
    shutil.rmtree(wd, ignore_errors=True)
    wd.mkdir(parents=True)
    toml = wd / "small.toml"
    toml.write_text(SCENARIO)
    cmd = [sys.executable, "-m", "multiscale", "run", str(toml)]
    full = subprocess.run(cmd + ["--out", str(wd / "full")], capture_output=True, text=True, cwd=ROOT, timeout=900)
    if full.returncode:
        raise RuntimeError(f"uninterrupted run failed: {full.stderr[-500:]}")
    out = wd / "killed"
    proc = subprocess.Popen(cmd + ["--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            cwd=ROOT, start_new_session=True)
    latest = out / "independent" / "checkpoint" / "latest.json"
    t0, killed_at = time.time(), None
    while proc.poll() is None and time.time() - t0 < 900:
        try:
            k = json.loads(latest.read_text())["step"]
        except (OSError, ValueError, KeyError):
            k = 0
        if k >= 2:
            os.killpg(proc.pid, signal.SIGKILL)   # the run and its liggghts children (its own session)
            killed_at = k
            break
        time.sleep(0.05)
    proc.wait()
    if killed_at is None:
        return "detected: the run finished before it could be killed", {}
    res = subprocess.run(cmd + ["--resume", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=900)
    if res.returncode:
        return f"stopped: resume failed: {(res.stderr.strip().splitlines() or ['?'])[-1]}", {"killed after step": killed_at}
    a, b = read_csv(wd / "full" / "independent" / "history.csv"), read_csv(out / "independent" / "history.csv")
    cols = ("stress_ratio", "eps_v", "mu", "beta")
    same = all(np.array_equal(a[c], b[c]) for c in cols)
    diff = max(float(np.nanmax(np.abs(a[c] - b[c]))) for c in cols)
    return ("retried" if same else "detected: resumed run differs"), {
        "killed after step": killed_at, "exit code when killed": proc.returncode, "rows": len(b["stress_ratio"]),
        "resumed == uninterrupted (stress_ratio, eps_v, mu, beta)": same, "max |difference|": diff}


def _plot_chatter(out: Path, sw: dict):
    if not sw["kp"]:
        return
    from multiscale.dem.measures import SERVO_CHATTER_LIMIT as lim
    plt = pyplot()
    write_curve(out / "servo_chatter.csv", {k: sw[k] for k in ("kp", "vel_factor", "vel_max", "index", "chatter")},
                "servo chatter index (kp * RMS relative stress error) of a -1e-3 stress-controlled probe, "
                "300 grains, 100 kPa; chatter = 1 where DEMCell raised")
    fig, axs = plt.subplots(1, 2, figsize=(9, 3.8), sharey=True)
    kp, vf, idx, ch = (np.array(sw[k], float) for k in ("kp", "vel_factor", "index", "chatter"))
    for ax, sel, x, lab in ((axs[0], vf == 1, kp, "kp (vel_max = driver's)"),
                            (axs[1], kp == 10, vf, "vel_max / driver's vel_max (kp = 10)")):
        o = np.argsort(x[sel])
        ax.loglog(x[sel][o], idx[sel][o], "k-", lw=0.8)
        for c, mk, name in ((0, "o", "converged"), (1, "x", "detected: chatter")):
            m = sel & (ch == c)
            ax.loglog(x[m], idx[m], mk, ms=7, label=name)
        ax.axhline(lim, color="r", ls="--", lw=0.8, label=f"limit {lim:g}")
        ax.set_xlabel(lab)
        ax.grid(alpha=0.3, which="both")
    axs[0].set_ylabel("chatter index kp * RMS(e)")
    axs[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "servo_chatter.png", dpi=120)
    plt.close(fig)


# ======================================================================================================
# coupling
# ======================================================================================================
def group_coupling(S: Suite):
    g = "coupling"
    from multiscale.material_point import drive
    # the frozen-parameter scheme: friction and dilatancy of step k are those updated after step k-1
    xs = [0.0, 0.005, 0.02, 0.06]
    eta_t, beta_t = [0.6, 1.1, 1.1, 0.9], [0.0, 0.4, 0.1, -0.05]
    law = par.TableLaw(xs, beta_t, eta_t, measure="gamma_p")
    axial, p0 = -0.05, 1e5
    m = DruckerPrager(50e6, 0.25)
    ref = drive(m, law, "triaxial_compression", p0, axial, 4000)
    e1r, qr, evr = -ref["eps_zz"], ref["q"], ref["eps_v"]
    steps_list = [400, 100, 25, 10, 5, 2] if S.quick else [1000, 400, 200, 100, 50, 25, 10, 5, 3, 2, 1]
    curve = {"steps": [], "step_size": [], "q_error": [], "eps_v_error": [], "unphysical": []}
    for steps in steps_list:
        def f(steps=steps):
            h = drive(m, law, "triaxial_compression", p0, axial, steps)
            e1 = -h["eps_zz"]
            err_q = float(np.max(np.abs(h["q"] - np.interp(e1, e1r, qr))) / qr.max())
            err_v = float(np.max(np.abs(h["eps_v"] - np.interp(e1, e1r, evr))) / np.abs(evr).max())
            # unphysical = qualitatively wrong, not merely inaccurate: the reference softens after its peak
            # and dilates; a response that never softens (its last q/p is its largest) or whose final
            # volumetric strain has the other sign contradicts the tables it was given
            qp = h["q"] / np.abs(h["p"])
            no_soft = bool(qp[-1] >= qp.max() * (1 - 1e-9))
            wrong_sign = bool(np.sign(h["eps_v"][-1]) != np.sign(evr[-1]))
            bad = no_soft or wrong_sign
            curve["steps"].append(steps); curve["step_size"].append(abs(axial) / steps)
            curve["q_error"].append(err_q); curve["eps_v_error"].append(err_v); curve["unphysical"].append(bad)
            nums = {"step": abs(axial) / steps, "max q error / q_peak": err_q, "max eps_v error / max|eps_v|": err_v,
                    "max q/p": qp.max(), "final q/p": qp[-1], "final eps_v": h["eps_v"][-1]}
            what = ", ".join(w for w, c in (("no softening", no_soft), ("contracts where the tables dilate", wrong_sign)) if c)
            return (f"detected: unphysical ({what})" if bad else "converged"), nums
        S.case(g, f"frozen parameters, {steps} steps", f"material point, DP, triaxial to 5 %, eta/beta tables on "
               f"gamma_p (peak then softening), {steps} steps", f)
    _plot_frozen(S.out, curve)

    # noisy dilatancy from small probes on a 300-grain cell
    if shutil.which("liggghts") is None:
        S.case(g, "beta noise", "-", lambda: ("stopped: liggghts binary not installed", {}))
        return
    S.case(g, "coupled DEM point, step size", "material point + 300-grain cell (DEMCellLaw, independent), "
           "triaxial to 1 %, errors of the final state against the finest run", lambda: _coupled_steps(S))
    S.case(g, "beta spread vs probe size", "300 grains, 100 kPa, 4 packings (3 with --quick) after 1 % axial "
           "shortening; stress-controlled axial probes of each size, with the default probe_skip_relax and the "
           "other setting; spread over the packings", lambda: _beta_noise(S))


def _coupled_steps(S: Suite):
    """The frozen-parameter scheme with the real DEM law: the same coupled triaxial test in fewer, larger
    load steps, compared at the end with the finest run (the DEM cell is a clone of one packing)."""
    from multiscale.constitutive import invariants as inv
    from multiscale.constitutive.elasticity import Elasticity
    from multiscale.coupling.law import CellLawConfig, DEMCellLaw
    from multiscale.coupling.run import run_steps
    from multiscale.coupling.triaxial import elastic_probe
    from multiscale.dem import DEMCell, DEMParams
    from multiscale.material_point import MaterialPoint
    wd = S.out / "work" / "coupled"
    shutil.rmtree(wd, ignore_errors=True)
    base = DEMCell.prepare(wd / "base", DEMParams(n_particles=300), seed=3)
    K, G = elastic_probe(base)
    el = Elasticity.from_bulk_shear(K, G)
    axial = -0.01
    steps_list = [10, 5, 2, 1] if S.quick else [20, 10, 5, 2, 1]
    res = {}

    def row(k, mp, fr, di):
        return {"step": k, "eps_zz": mp.eps[0, 2], "eps_v": mp.eps[0, :3].sum(),
                "stress_ratio": inv.stress_ratio(mp.sig)[0], "mu": fr[0], "beta": di[0]}
    for n in steps_list:
        cell = base.clone(wd / f"s{n}" / "cell")
        model = DruckerPrager(el.E, el.nu, allow_dilatancy_above_friction=True)
        law = DEMCellLaw(CellLawConfig(model="drucker_prager", elastic=(K, G)), [cell], [np.array([0])], 1)
        law.initial_from_probe([0.0, 0.0, axial / n])
        mp = MaterialPoint(model, "triaxial_compression", 1e5, axial, n)
        try:
            h = run_steps(mp, law, n, wd / f"s{n}", row, progress=False)
            res[n] = (float(h["stress_ratio"][-1]), float(h["eps_v"][-1]), float(h["mu"][-1]), None)
        except MultiscaleError as e:
            res[n] = (np.nan, np.nan, np.nan, first_line(e))
    ref = res[steps_list[0]]
    nums = {}
    for n in steps_list:
        sr, ev, mu, err = res[n]
        nums[f"{n} steps"] = (f"stopped: {err}" if err else
                              f"SR {sr:.4f} (d {sr - ref[0]:+.4f}), eps_v {ev:+.2e}, eta {mu:.3f}")
    failed = [n for n in steps_list if res[n][3]]
    return (f"stopped at {failed[0]} steps" if failed else "converged"), nums


def _beta_noise(S: Suite):
    """Spread of the measured dilatancy over independent 300-grain packings (seeds) brought to the same
    macroscopic state, against the probe size: the estimator's variance (plus the real scatter of
    beta between small packings, which does not shrink with the probe). Each probe is run twice from the
    same committed state: with the default ``probe_skip_relax`` and with the other setting (relaxation
    after the motion, whose creep at fixed axial strain enters the measured increment)."""
    from multiscale.coupling.triaxial import elastic_probe
    from multiscale.coupling.upscaling import measurable
    from multiscale.dem import DEMCell, DEMParams
    from multiscale.dem.measures import plastic_increments
    wd = S.out / "work" / "beta"
    shutil.rmtree(wd, ignore_errors=True)
    sizes = [1e-5, 1e-4, 1e-3, 1e-2] if S.quick else [1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2]
    seeds = [11, 12, 13] if S.quick else [11, 12, 13, 14]
    default = DEMParams().probe_skip_relax
    settings = (default, not default)
    bt = {(k, s): [] for k in settings for s in sizes}
    bp = {(k, s): [] for k in settings for s in sizes}
    meas = {(k, s): [] for k in settings for s in sizes}
    for seed in seeds:
        cell = DEMCell.prepare(wd / f"cell{seed}", DEMParams(n_particles=300), seed=seed)
        K, G = elastic_probe(cell)
        for _ in range(2):                       # to 1 % axial shortening, lateral expansion 0.3 %
            cell.advance([1.5e-3, 1.5e-3, -5e-3])
        for skip in settings:
            cell.params.probe_skip_relax = skip
            for s in sizes:
                rec = cell.probe([0, 0, -s], (True, True, False), elastic=(K, G))
                bt[skip, s].append(rec["beta"])
                bp[skip, s].append(rec["beta_plastic"])
                evp, esp, es = plastic_increments(rec["deps"], rec["dsigma"], K, G)
                meas[skip, s].append(measurable(esp, es, 0.1))
    cols = {"probe_size": sizes}
    for skip in settings:
        tag = "skip_relax" if skip else "relaxed"
        cols[f"beta_mean_{tag}"] = [np.mean(bt[skip, s]) for s in sizes]
        cols[f"beta_std_{tag}"] = [np.std(bt[skip, s], ddof=1) for s in sizes]
        cols[f"beta_plastic_mean_{tag}"] = [np.mean(bp[skip, s]) for s in sizes]
        cols[f"beta_plastic_std_{tag}"] = [np.std(bp[skip, s], ddof=1) for s in sizes]
        cols[f"measurable_fraction_{tag}"] = [np.mean(meas[skip, s]) for s in sizes]
    write_curve(S.out / "beta_noise.csv", cols, f"dilatancy of stress-controlled axial probes (x, y servo) of "
                f"{len(seeds)} packings (seeds {seeds}), 300 grains, 100 kPa, after 1 % axial shortening; std over "
                f"the seeds (ddof 1); measurable = plastic shear >= 0.1 of the shear (coupling.upscaling.measurable); "
                f"beta_plastic with each packing's K, G from a 1e-5 probe; skip_relax = probe_skip_relax True "
                f"(no relaxation after the motion when already in equilibrium), relaxed = False")
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for skip, ls in ((True, "-"), (False, "--")):
        tag = "skip_relax" if skip else "relaxed"
        lab = "probe_skip_relax" if skip else "relaxed probe"
        ax.loglog(sizes, cols[f"beta_std_{tag}"], "o" + ls, label=f"total beta, {lab}")
        ax.loglog(sizes, cols[f"beta_plastic_std_{tag}"], "s" + ls, label=f"plastic beta, {lab}")
    ax.set_xlabel("probe size |deps_zz|")
    ax.set_ylabel(f"std of beta over {len(seeds)} packings")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(S.out / "beta_noise.png", dpi=120)
    plt.close(fig)
    nums, noisy = {}, {}
    for skip in settings:
        tag = "skip_relax" if skip else "relaxed"
        for s, b, m, mf in zip(sizes, cols[f"beta_plastic_std_{tag}"], cols[f"beta_plastic_mean_{tag}"],
                               cols[f"measurable_fraction_{tag}"]):
            nums[f"{tag} beta_p @ {s:g}"] = f"{m:.3g} +- {b:.2g} ({100 * mf:.0f} % measurable)"
        bad = [s for s, mf in zip(sizes, cols[f"measurable_fraction_{tag}"]) if mf < 1]
        if bad:
            noisy[tag] = max(bad)
    what = "; ".join(f"{k}: not measurable at probe sizes <= {v:g}" for k, v in noisy.items())
    return ((f"detected: {what}" if noisy else "converged"), nums)


def _plot_frozen(out: Path, c: dict):
    if not c["steps"]:
        return
    write_curve(out / "frozen_step_error.csv", c, "frozen-parameter scheme, DP material point, triaxial to 5 %: "
                "max errors against a 4000-step run; unphysical = 1 where flagged")
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    h = np.array(c["step_size"])
    ax.loglog(h, c["q_error"], "o-", label="q error / q_peak")
    ax.loglog(h, c["eps_v_error"], "s-", label="eps_v error / max|eps_v|")
    bad = np.array(c["unphysical"], bool)
    if np.any(bad):
        ax.loglog(h[bad], np.array(c["q_error"])[bad], "rx", ms=10, label="flagged unphysical")
    ax.loglog(h, np.array(c["q_error"])[0] * h / h[0], "k:", lw=0.8, label="first order")
    ax.set_xlabel("axial strain per load step")
    ax.set_ylabel("max relative error")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "frozen_step_error.png", dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output folder (stability.csv, stability.md, PNGs)")
    ap.add_argument("--only", choices=GROUPS, help="run one group")
    ap.add_argument("--quick", action="store_true", help="fewer sweep points (~3 min CPU)")
    a = ap.parse_args(argv)
    S = Suite(Path(a.out), a.quick)
    S.out.mkdir(parents=True, exist_ok=True)
    fns = {"return_maps": group_return_maps, "newton": group_newton, "dem": group_dem, "coupling": group_coupling}
    c_all, t_all = cpu(), time.perf_counter()
    for gname in ([a.only] if a.only else GROUPS):
        c0, t0 = cpu(), time.perf_counter()
        fns[gname](S)
        S.write()
        print(f"== {gname}: {cpu() - c0:.1f} s CPU (self + children), {time.perf_counter() - t0:.1f} s wall", flush=True)
    shutil.rmtree(S.out / "work", ignore_errors=True)
    print(f"== total: {cpu() - c_all:.1f} s CPU, {time.perf_counter() - t_all:.1f} s wall; {len(S.rows)} cases; "
          f"table in {S.out / 'stability.md'}")
    return 1 if S.bugs else 0


if __name__ == "__main__":
    sys.exit(main())
