"""Calibration of a DEM cell to one drained triaxial lab test (``multiscale dem-calibrate``).

Fitted: the interparticle friction ``mu``, the rolling-resistance coefficient ``rolling`` and the
grain Young's modulus ``E`` of :class:`multiscale.dem.params.DEMParams` (everything else, including
the rolling model, stays as given). Each evaluation is one DEM drained triaxial DNS
(:meth:`multiscale.dem.cell.DEMCell.triaxial`) on a freshly prepared cell with those parameters, run
at the test's confining stress to the test's largest axial strain.

**Features** of a curve (test or DNS; both through :func:`features`, the same code):

* ``E50`` [Pa]: secant modulus ``q50 / eps_a50`` at half the peak deviator, ``q = confining (sr - 1)``,
  eps_a50 linearly interpolated where q first reaches q50 (initial stiffness);
* ``sr_peak``: the largest sigma1/sigma3;
* ``sr_cv``: the mean sigma1/sigma3 over the last third of the axial strain range (the late test,
  "critical" as far as the test goes: the same window on both curves);
* ``dilatancy``: the largest dilation rate ``d eps_v / d eps_a`` (dilation and shortening positive),
  the secant slope over a window of ``window`` axial strain (default 1 %).

**Objective** ``J = sum r_k^2`` of the dimensionless residuals ``r_E = ln(E50/E50*)``,
``r_p = (sr_peak - sr_peak*)/sr_peak*``, ``r_c = (sr_cv - sr_cv*)/sr_cv*`` and
``r_d = (D - D*)/max(|D*|, 0.1)`` (``*``: the test), i.e. relative errors of the four features.

**Search** (:func:`fit`), in ``x = ln(mu, rolling, E)`` inside :data:`BOUNDS`: one run at the start
point; if its E50 is off by more than 20 %, one secant step on E alone with the Hertz exponent
(``E50 ~ E^(2/3)``: ``ln E += -1.5 r_E``), kept if it lowers J; one forward-difference run per parameter (step ``ln 1.3``, away from a bound) for the Jacobian
of the residuals, then Gauss-Newton steps (least squares, 4 residuals for 3 parameters), each limited
to a factor 2 per parameter and updated by Broyden's rank-one formula after every run; a step that
does not lower J halves the next one. It stops at ``max_runs`` runs, at ``J < objective_tol`` or when
the step falls below 1 % in every parameter. The best run (lowest J) is the result. The search is a
deterministic function of the run results, so a resumed calibration asks for the same parameters
again and finds the finished runs in ``runs/`` (keyed by their parameters).

Signs: the test and DNS curves here are in the lab's convention (axial strain and sigma1/sigma3 as
magnitudes, ``eps_v`` dilation positive); the files written say so in their headers.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DEMError, ParameterError
from .data import LabTest, read_test

PARAMS = ("mu", "rolling", "E")
#: search bounds of the fitted parameters (mu, rolling: dimensionless; E: Pa)
BOUNDS = {"mu": (0.05, 1.5), "rolling": (0.005, 1.0), "E": (1.0e7, 1.0e10)}
FEATURES = ("E50", "sr_peak", "sr_cv", "dilatancy")
SETTINGS = dict(max_runs=10, fd_step=math.log(1.3), max_step=math.log(2.0), step_tol=0.01, objective_tol=1e-3,
                stiffness_steps=1, stiffness_tol=math.log(1.2), cv_fraction=2.0 / 3.0, window=0.01)


class CalibrationError(ParameterError):
    """Bad input to the DEM calibration (the message says what to change)."""


class RunFailed(DEMError):
    """One DEM run of the calibration failed (kept as ``failed.txt`` in its folder, so a resume does not
    retry it): a Gauss-Newton step there counts as not improving; at the start or in the Jacobian the
    calibration stops."""


@dataclass
class Curve:
    """A drained triaxial curve in the lab's convention: ``axial`` = |eps_zz| (increasing), ``sr`` =
    sigma1/sigma3 (>= 1), ``eps_v`` = volumetric strain, **dilation positive**; ``confining`` [Pa]."""
    axial: np.ndarray
    sr: np.ndarray
    eps_v: np.ndarray
    confining: float


def curve_of_test(test: LabTest) -> Curve:
    return Curve(test.axial.copy(), test.sr.copy(), test.eps_v.copy(), float(test.confining))


def curve_of_history(h: dict, confining: float, extension: bool = False) -> Curve:
    """The curve of a DEM triaxial history (:meth:`DEMCell.triaxial` columns, tension positive): the
    wall stresses give sigma1/sigma3 = sigma_zz / mean(sigma_xx, sigma_yy), as a lab cell measures it
    (``extension``: its inverse, sigma1 radial); axial = |eps_zz|."""
    srr = 0.5 * (np.asarray(h["wall_xx"]) + np.asarray(h["wall_yy"]))
    sr = srr / np.asarray(h["wall_zz"]) if extension else np.asarray(h["wall_zz"]) / srr
    return Curve(np.abs(np.asarray(h["eps_zz"], float)), np.maximum(sr, 1.0), np.asarray(h["eps_v"], float),
                 float(confining))


def features(c: Curve, *, cv_fraction: float = 2.0 / 3.0, window: float = 0.01) -> dict:
    """The four features of the module doc (plus the axial strain at the peak)."""
    ax, sr, ev = np.asarray(c.axial, float), np.asarray(c.sr, float), np.asarray(c.eps_v, float)
    if ax.size < 5 or np.any(np.diff(ax) <= 0):
        raise CalibrationError(f"a curve needs >= 5 points of increasing axial strain, got {ax.size}")
    q = c.confining * (sr - sr[0])
    k = int(np.argmax(sr))
    q50 = 0.5 * q[k]
    j = int(np.nonzero(q[: k + 1] >= q50)[0][0])
    if j == 0:
        a50 = ax[0]
    else:
        a50 = ax[j - 1] + (q50 - q[j - 1]) * (ax[j] - ax[j - 1]) / (q[j] - q[j - 1])
    E50 = q50 / a50 if a50 > 0 else float("nan")
    late = ax >= cv_fraction * ax[-1]
    h = 0.5 * window
    grid = np.linspace(ax[0] + h, ax[-1] - h, max(int((ax[-1] - ax[0]) / (0.1 * window)), 2))
    if grid.size < 2 or ax[-1] - ax[0] < 2 * window:
        raise CalibrationError(f"a curve to {ax[-1]:.3g} axial strain is shorter than two dilatancy windows "
                               f"({window:g}); use a smaller window or a longer test")
    d = (np.interp(grid + h, ax, ev) - np.interp(grid - h, ax, ev)) / window
    return {"E50": float(E50), "sr_peak": float(sr[k]), "axial_peak": float(ax[k]),
            "sr_cv": float(np.mean(sr[late])), "dilatancy": float(np.max(d))}


def residuals(f: dict, target: dict) -> np.ndarray:
    """The dimensionless residuals (r_E, r_p, r_c, r_d) of the module doc."""
    return np.array([math.log(f["E50"] / target["E50"]),
                     (f["sr_peak"] - target["sr_peak"]) / target["sr_peak"],
                     (f["sr_cv"] - target["sr_cv"]) / target["sr_cv"],
                     (f["dilatancy"] - target["dilatancy"]) / max(abs(target["dilatancy"]), 0.1)])


def objective(f: dict, target: dict) -> float:
    r = residuals(f, target)
    return float(r @ r)


def check_start(start: dict) -> dict:
    out = {}
    for k in PARAMS:
        v = start.get(k)
        lo, hi = BOUNDS[k]
        if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
            raise CalibrationError(f"start value of {k} must be a number in [{lo:g}, {hi:g}], got {v!r}")
        out[k] = float(v)
    return out


def parse_start(text: str | None) -> dict:
    """``"mu=0.5,rolling=0.1,E=1e8"`` (any subset) -> dict; CalibrationError naming the bad item."""
    out = {}
    for item in (text or "").split(","):
        if not item.strip():
            continue
        k, sep, v = item.partition("=")
        k = k.strip()
        if not sep or k not in PARAMS:
            raise CalibrationError(f"--start {text!r}: {item!r} is not NAME=VALUE with NAME one of {', '.join(PARAMS)}")
        try:
            out[k] = float(v)
        except ValueError:
            raise CalibrationError(f"--start {text!r}: {v!r} is not a number") from None
    return out


def parse_cell(text: str | None) -> dict:
    """``"n_particles=300,inertial_target=5e-4"`` -> DEMParams settings (typed by the field); a fitted
    parameter, an unknown name or a bad value is a CalibrationError naming it."""
    from dataclasses import fields
    from ..dem.params import DEMParams
    types = {f.name: f.type for f in fields(DEMParams)}
    out = {}
    for item in (text or "").split(","):
        if not item.strip():
            continue
        k, sep, v = (t.strip() for t in item.partition("="))
        if not sep or k not in types:
            raise CalibrationError(f"--cell {text!r}: {item!r} is not NAME=VALUE with NAME a cell setting "
                                   "(multiscale.dem.params.DEMParams)")
        if k in PARAMS or k == "confining":
            raise CalibrationError(f"--cell {text!r}: {k} is fitted or set by the test, not a cell setting")
        try:
            t = str(types[k])
            out[k] = (v.lower() in ("1", "true", "yes", "on")) if t == "bool" else int(v) if t == "int" else (
                v if t == "str" else float(v))
        except ValueError:
            raise CalibrationError(f"--cell {text!r}: {v!r} is not a valid {types[k]} for {k}") from None
    return out


def _x(p: dict) -> np.ndarray:
    return np.log([p[k] for k in PARAMS])


def _p(x) -> dict:
    return {k: float(np.exp(v)) for k, v in zip(PARAMS, x)}


def _clip(x) -> np.ndarray:
    lo = np.log([BOUNDS[k][0] for k in PARAMS])
    hi = np.log([BOUNDS[k][1] for k in PARAMS])
    return np.clip(x, lo, hi)


def fit(evaluate, start: dict, target: dict, *, max_runs: int = 8, fd_step: float = math.log(1.3),
        max_step: float = math.log(2.0), step_tol: float = 0.01, objective_tol: float = 1e-3,
        stiffness_steps: int = 1, stiffness_tol: float = math.log(1.2), progress=None, **_ignored) -> dict:
    """Fit ``PARAMS`` so that ``evaluate(params) -> features`` matches ``target`` (module doc).

    ``evaluate`` is called with a dict of the three parameters, rounded to 6 significant digits (so a
    resumed search asks for exactly the same values). Returns ``{"runs": [...], "best": run, "stop": why}``,
    each run ``{"k", "role", "params", "features", "residuals", "objective"}``."""
    if max_runs < 4 + stiffness_steps:
        raise CalibrationError(f"max_runs must be >= {4 + stiffness_steps} (a start run, {stiffness_steps} "
                               f"stiffness step(s) and 3 Jacobian runs), got {max_runs}")
    runs = []
    lo = np.log([BOUNDS[k][0] for k in PARAMS])
    hi = np.log([BOUNDS[k][1] for k in PARAMS])

    def run(x, role):
        p = {k: float(f"{v:.6g}") for k, v in _p(_clip(x)).items()}
        if progress:
            progress(f"run {len(runs) + 1}/{max_runs} ({role}): "
                     + ", ".join(f"{k} = {p[k]:.4g}" for k in PARAMS))
        f = evaluate(p)
        r = residuals(f, target)
        rec = {"k": len(runs), "role": role, "params": p, "features": f, "residuals": r.tolist(),
               "objective": float(r @ r)}
        runs.append(rec)
        if progress:
            progress(f"run {len(runs)}/{max_runs} done: objective {rec['objective']:.4g} ("
                     + ", ".join(f"{n} {f[n]:.4g} vs {target[n]:.4g}" for n in FEATURES) + ")")
        return _x(p), r

    x, r = run(_x(start), "start")
    # a secant step on E alone with the Hertz exponent (E50 ~ E^(2/3) at a fixed packing), so that the
    # Jacobian is taken near the right stiffness: a grain modulus off by 10x would otherwise need several
    # factor-2 steps
    for _ in range(stiffness_steps):
        if abs(r[0]) <= stiffness_tol:
            break
        xs = x.copy()
        xs[2] -= 1.5 * r[0]
        xs, rs = run(xs, "stiffness")
        if rs @ rs < r @ r:
            x, r = xs, rs
    J = np.zeros((4, 3))
    for i, name in enumerate(PARAMS):
        h = fd_step if x[i] + fd_step <= hi[i] else -fd_step
        xi = x.copy()
        xi[i] += h
        xi, ri = run(xi, f"jacobian {name}")
        J[:, i] = (ri - r) / (xi[i] - x[i])
    best = min(runs, key=lambda q: q["objective"])
    x, r = _x(best["params"]), np.array(best["residuals"])
    radius, stop = max_step, f"max_runs ({max_runs}) reached"
    while len(runs) < max_runs:
        if r @ r < objective_tol:
            stop = f"objective below {objective_tol:g}"
            break
        dx = np.linalg.lstsq(J, -r, rcond=None)[0]
        dx = np.clip(dx, -radius, radius)
        dx = _clip(x + dx) - x
        if np.max(np.abs(dx)) < step_tol:
            stop = f"step below {step_tol:g} in every ln(parameter)"
            break
        try:
            xn, rn = run(x + dx, "gauss-newton")
        except RunFailed as e:
            if progress:
                progress(f"run failed ({e}); the step is halved")
            runs.append({"k": len(runs), "role": "gauss-newton (failed)", "params": _p(_clip(x + dx)),
                         "features": None, "residuals": None, "objective": float("inf")})
            radius *= 0.5
            continue
        dxa = xn - x
        J += np.outer(rn - r - J @ dxa, dxa) / (dxa @ dxa)         # Broyden's rank-one update
        if rn @ rn < r @ r:
            x, r, radius = xn, rn, max_step
        else:
            radius *= 0.5
    best = min(runs, key=lambda q: q["objective"])
    return {"runs": runs, "best": best, "stop": stop, "jacobian": J.tolist()}


# -- the DEM side ----------------------------------------------------------------------------------

def _key(p: dict) -> str:
    return ",".join(f"{k}={p[k]:.6g}" for k in PARAMS)


class DEMEvaluator:
    """``evaluate(params) -> features`` by one DEM triaxial DNS per parameter set, each kept in
    ``root/runs/run_KK/`` (``params.json`` first, the prepared ``cell/``, ``history.csv``, and
    ``features.json`` last: a run folder with ``features.json`` is finished and is reused by a resumed
    calibration; one without it is redone from scratch)."""

    def __init__(self, root: Path, base: dict, *, seed: int, confining: float, axial_strain: float,
                 n_records: int, cv_fraction: float, window: float, progress=None):
        self.root = Path(root)
        self.base, self.seed, self.confining = dict(base), int(seed), float(confining)
        self.axial_strain, self.n_records = float(axial_strain), int(n_records)
        self.cv_fraction, self.window = cv_fraction, window
        self.progress = progress
        self.reused = 0
        (self.root / "runs").mkdir(parents=True, exist_ok=True)

    def folder(self, p: dict) -> tuple[Path, bool]:
        """(run folder of ``p``, finished?)"""
        runs = sorted((self.root / "runs").glob("run_*"))
        for d in runs:
            f = d / "params.json"
            if f.exists() and json.loads(f.read_text()).get("key") == _key(p):
                return d, (d / "features.json").exists()
        return self.root / "runs" / f"run_{len(runs):02d}", False

    def params(self, p: dict):
        """The cell's DEMParams: ``base`` with the fitted values; unless ``base`` sets ``chunk``, the
        equilibrium-check chunk is scaled with the time step (``2000 sqrt(E / 1e8)`` steps, at least 2000),
        so that every run checks and gives up after the same physical time whatever its stiffness (a
        fixed step count made the preparation of stiff grains run out of chunks)."""
        from ..dem.params import DEMParams
        d = dict(self.base, confining=self.confining, **p)
        d.setdefault("chunk", int(round(2000 * max(1.0, math.sqrt(p["E"] / 1.0e8)))))
        return DEMParams.from_dict(d)

    def __call__(self, p: dict) -> dict:
        import shutil
        from ..dem.cell import DEMCell
        from ..dem.measures import SERVO_CHATTER_LIMIT
        from ..output import write_csv
        d, done = self.folder(p)
        if (d / "failed.txt").exists():
            self.reused += 1
            raise RunFailed(f"{d.name}: failed earlier: {(d / 'failed.txt').read_text().splitlines()[0]}")
        if done:
            self.reused += 1
            if self.progress:
                self.progress(f"  {d.name}: finished earlier, reused")
            return json.loads((d / "features.json").read_text())["features"]
        if d.exists():
            shutil.rmtree(d)           # an interrupted run: redone from the start
        d.mkdir(parents=True)
        prm = self.params(p)
        (d / "params.json").write_text(json.dumps({"key": _key(p), "seed": self.seed, "params": prm.to_dict()},
                                                  indent=1))
        t0 = time.perf_counter()
        try:
            cell = DEMCell.open(d / "cell", prm, seed=self.seed)
            t1 = time.perf_counter()
            h = cell.triaxial(self.axial_strain, confining=self.confining, n_records=self.n_records,
                              history=d / "history.csv", warn_chatter=self.progress is None)   # (said below)
        except DEMError as e:
            (d / "failed.txt").write_text(str(e))
            raise RunFailed(f"{d.name}: {str(e).splitlines()[0]}") from None
        meta = h.pop("_meta")
        c = curve_of_history(h, self.confining)
        write_curve(d / "curve.csv", c, f"DEM triaxial DNS, {_key(p)}, seed {self.seed}")
        f = features(c, cv_fraction=self.cv_fraction, window=self.window)
        rot = np.asarray(meta["ke_rot"]) / np.maximum(np.asarray(meta["ke_trans"]), 1e-300)
        info = {"features": f, "params": p, "wall_prepare_s": t1 - t0, "wall_triaxial_s": time.perf_counter() - t1,
                "cpu_triaxial_s": meta["cpu"], "steps": meta["steps"], "dt": meta["dt"],
                "ke_rot_over_trans_max": float(np.max(rot[1:])),
                "ke_ratio_max": float(np.max(h["ke_ratio"][1:])),
                "solid_fraction": float(cell.state["record"]["solid_fraction"]),
                "servo_chatter": meta["servo_chatter"], "servo_chatters": meta["servo_chatters"]}
        if meta["servo_chatters"] and self.progress:
            ix, iy = meta["servo_chatter"]
            self.progress(f"  {d.name}: WARNING: its lateral servo chatters (chatter index x {ix:.3g}, y {iy:.3g} > "
                          f"{SERVO_CHATTER_LIMIT:g}): the features come from swinging wall stresses; lower kp "
                          f"(now {prm.kp:g}; --cell kp=2.5)")
        tmp = d / "features.json.tmp"
        tmp.write_text(json.dumps(info, indent=1))
        tmp.replace(d / "features.json")
        return f

    def curve(self, p: dict) -> Curve:
        d, _ = self.folder(p)
        return read_curve(d / "curve.csv", self.confining)


def write_curve(path: Path, c: Curve, what: str) -> Path:
    """A curve in the lab test format (:mod:`multiscale.lab.data`: percent, compression positive), so
    ``read_test`` reads a DNS like a lab test."""
    from ..output import write_csv
    return write_csv(path, {"eps_a_pct": 100.0 * c.axial, "sr": c.sr, "eps_v_pct": -100.0 * c.eps_v}, [
        what, f"confining = {c.confining!r} Pa (held radial stress)",
        "columns: eps_a_pct = axial strain [%], compression positive; sr = sigma1'/sigma3'; "
        "eps_v_pct = volumetric strain [%], compression positive (dilation negative): the lab test format"])


def read_curve(path: Path, confining: float) -> Curve:
    return curve_of_test(read_test(path, confining))


def write_cell_table(path: Path, params: dict, test_path, best: dict) -> Path:
    """The calibrated cell as a ``[cell]`` table to paste into a scenario (only the settings that differ
    from the DEMParams defaults; ``confining`` left out: a scenario sets its own)."""
    from ..dem.params import DEMParams
    d = DEMParams().to_dict()
    lines = [f"# DEM cell calibrated on {Path(test_path).name} by multiscale dem-calibrate (run {best['k']}, "
             f"objective {best['objective']:.4g}); SI units", "[cell]"]
    for k, v in params.items():
        if k == "confining" or (d.get(k) == v and not (k == "rolling_model" and params.get("rolling", 0) > 0)):
            continue
        lines.append(f"{k} = " + ("true" if v is True else "false" if v is False else
                                  f'"{v}"' if isinstance(v, str) else repr(v)))
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)


def rms_stress_ratio(test: Curve, dns: Curve) -> float:
    """RMS of sigma1/sigma3 (DNS - test) over the test points within the DNS's axial range."""
    m = test.axial <= dns.axial[-1] + 1e-12
    return float(np.sqrt(np.mean((np.interp(test.axial[m], dns.axial, dns.sr) - test.sr[m]) ** 2)))


def _checked_inputs(test_path: Path, confining: float, start: dict | None, base: dict | None, axial_strain,
                    settings: dict):
    """Every refusal of ``calibrate`` before any work: the settings, the test (a compression test), the start
    and the cell settings. Returns the settings, the test's curve, its target features, start, base and the
    axial strain to run to."""
    unknown = set(settings) - set(SETTINGS)
    if unknown:
        raise CalibrationError(f"unknown calibration setting(s) {sorted(unknown)}; known: {sorted(SETTINGS)}")
    s = dict(SETTINGS, **settings)
    if not (isinstance(s["max_runs"], int) and s["max_runs"] >= 4 + s["stiffness_steps"]):
        raise CalibrationError(f"max_runs must be an integer >= {4 + s['stiffness_steps']} (a start run, "
                               f"{s['stiffness_steps']} stiffness step(s) and 3 Jacobian runs), got {s['max_runs']!r}")
    test = read_test(test_path, confining)
    if test.is_extension:
        raise CalibrationError(f"{test_path}: an extension test; dem-calibrate fits a compression test "
                               "(the DEM triaxial DNS compresses)")
    tc = curve_of_test(test)
    target = features(tc, cv_fraction=s["cv_fraction"], window=s["window"])
    start = check_start(dict({"mu": 0.5, "rolling": 0.1, "E": 1.0e8}, **(start or {})))
    base = dict(base or {})
    base.setdefault("rolling_model", "epsd2")
    base.setdefault("rolling_torsion", base["rolling_model"] == "epsd2")
    bad = set(base) & (set(PARAMS) | {"confining"})
    if bad:
        raise CalibrationError(f"{sorted(bad)} are fitted or set by the test, not cell settings")
    from ..dem.params import DEMParams
    try:
        DEMParams.from_dict(dict(base, **start)).check()
    except ParameterError as e:
        raise CalibrationError(f"the cell settings are refused: {e}") from None
    return s, tc, target, start, base, float(axial_strain or test.axial[-1])


def _open_output(out: Path, setup: dict, resume: bool) -> None:
    """Create ``out`` and write ``setup.json``; refuse a second calibration in the same folder, a resume of
    none, and a resume with other settings (only ``max_runs`` may differ)."""
    if out.exists() and (out / "runs").exists() and not resume:
        raise CalibrationError(f"{out} holds a calibration already: continue it with --resume, or give another --out")
    if resume and not (out / "runs").exists():
        raise CalibrationError(f"--resume: {out} holds no calibration (no runs/ folder); start it without --resume")
    out.mkdir(parents=True, exist_ok=True)
    sf = out / "setup.json"
    if resume and sf.exists():
        old = json.loads(sf.read_text())
        new = json.loads(json.dumps(setup))
        for d in (old, new):       # a resume may allow more runs: the search replays and goes on
            d["settings"].pop("max_runs", None)
        if old != new:
            raise CalibrationError(f"--resume: {out} was started with other settings ({sf}); resume with the same "
                                   "command line (only --max-runs may differ), or give another --out")
    sf.write_text(json.dumps(setup, indent=1))


def calibrate(test_path: Path, confining: float, out: Path, *, start: dict | None = None, base: dict | None = None,
              seed: int = 1, n_records: int = 300, axial_strain: float | None = None, resume: bool = False,
              progress=print, **settings) -> dict:
    """``multiscale dem-calibrate``: fit, then write ``out/calibration.json``, ``out/runs.csv``,
    ``out/dns_vs_test.png``, ``out/cell.toml`` (the ``[cell]`` table of a scenario) and the prepared cell
    of the best run in ``out/cell/``."""
    from ..dem.cell import DEMCell
    out = Path(out)
    s, tc, target, start, base, ax = _checked_inputs(test_path, confining, start, base, axial_strain, settings)
    setup = {"test": str(test_path), "confining": float(confining), "start": start, "base": base, "seed": seed,
             "n_records": n_records, "axial_strain": ax, "settings": s}
    _open_output(out, setup, resume)
    say = (lambda m: progress(f"[dem-calibrate] {m}")) if progress else None
    ev = DEMEvaluator(out, base, seed=seed, confining=confining, axial_strain=ax, n_records=n_records,
                      cv_fraction=s["cv_fraction"], window=s["window"], progress=say)
    if say:
        say(f"target ({test_path.name}): " + ", ".join(f"{k} = {target[k]:.4g}" for k in FEATURES))
    t0 = time.perf_counter()
    res = fit(ev, start, target, progress=say, **s)
    best = res["best"]
    dns = ev.curve(best["params"])
    rms = rms_stress_ratio(tc, dns)
    # the prepared cell of the best run
    bdir, _ = ev.folder(best["params"])
    cell_out = out / "cell"
    if cell_out.exists():
        import shutil
        shutil.rmtree(cell_out)
    DEMCell.load(bdir / "cell").clone(cell_out, state=0)
    ok = [r for r in res["runs"] if r["features"] is not None]      # failed runs are in calibration.json only
    runinfo = [json.loads((ev.folder(r["params"])[0] / "features.json").read_text()) for r in ok]
    report = {
        "what": "DEM cell calibrated to one drained triaxial compression test (multiscale.lab.dem_calibrate)",
        "units": "SI; E50 in Pa; sr = sigma1/sigma3; dilatancy = d eps_v/d eps_a, dilation positive",
        "objective": "J = ln(E50/E50*)^2 + ((sr_peak - sr_peak*)/sr_peak*)^2 + ((sr_cv - sr_cv*)/sr_cv*)^2 "
                     "+ ((D - D*)/max(|D*|, 0.1))^2",
        "setup": setup, "target": target, "best": best, "stop": res["stop"], "jacobian_ln": res["jacobian"],
        "rms_stress_ratio_best": rms, "runs": res["runs"], "run_info": runinfo, "cell": str(cell_out),
        "runs_reused": ev.reused, "wall_s": time.perf_counter() - t0,
        "cell_params": ev.params(best["params"]).to_dict()}
    (out / "calibration.json").write_text(json.dumps(report, indent=1))
    write_cell_table(out / "cell.toml", report["cell_params"], test_path, best)
    _write_runs_csv(out / "runs.csv", ok, runinfo, target)
    _plot_calibration(out / "dns_vs_test.png", ev, ok, best, tc, dns, rms, test_path)
    if say:
        say(f"best run {best['k']}: " + ", ".join(f"{k} = {best['params'][k]:.4g}" for k in PARAMS)
            + f"; objective {best['objective']:.4g}; RMS sr error {rms:.3f}; stop: {res['stop']}")
    return report


def _write_runs_csv(path: Path, ok: list, runinfo: list, target: dict) -> None:
    """One row per successful calibration run: its parameters, features, objective and DNS CPU time."""
    from ..output import write_csv
    cols = {"run": [r["k"] for r in ok]}
    for k in PARAMS:
        cols[k] = [r["params"][k] for r in ok]
    for k in FEATURES:
        cols[k] = [r["features"][k] for r in ok]
    cols["objective"] = [r["objective"] for r in ok]
    cols["cpu_triaxial_s"] = [i["cpu_triaxial_s"] for i in runinfo]
    write_csv(path, cols, ["DEM calibration runs (multiscale dem-calibrate); SI units, E and E50 in Pa",
                           "sr = sigma1/sigma3; dilatancy = d eps_v/d eps_a (dilation positive)",
                           f"target: " + ", ".join(f"{k} = {target[k]!r}" for k in FEATURES)])


def _plot_calibration(path: Path, ev, ok: list, best: dict, tc: Curve, dns: Curve, rms: float, test_path) -> None:
    """The test against the best run's DNS (stress ratio and volumetric strain), the other runs in grey."""
    from ..output import pyplot
    plt = pyplot()
    fig, axs = plt.subplots(1, 2, figsize=(10, 3.8))
    for r in ok:
        if r is not best:
            c = ev.curve(r["params"])
            axs[0].plot(100 * c.axial, c.sr, "-", color="0.8", lw=0.8)
            axs[1].plot(100 * c.axial, 100 * c.eps_v, "-", color="0.8", lw=0.8)
    axs[0].plot(100 * tc.axial, tc.sr, "ko", ms=2.5, label=f"test {test_path.stem}")
    axs[0].plot(100 * dns.axial, dns.sr, "r-", label="best DNS (" + ", ".join(
        f"{k} {best['params'][k]:.3g}" for k in PARAMS) + ")")
    axs[1].plot(100 * tc.axial, 100 * tc.eps_v, "ko", ms=2.5)
    axs[1].plot(100 * dns.axial, 100 * dns.eps_v, "r-")
    axs[0].set_ylabel(r"$\sigma_1/\sigma_3$")
    axs[1].set_ylabel(r"$\varepsilon_v$ [%] (dilation +)")
    for a in axs:
        a.set_xlabel("axial strain [%] (shortening +)")
        a.grid(alpha=0.3)
    axs[0].legend(fontsize=7)
    axs[0].set_title(f"RMS sr error {rms:.3f}; grey: other runs", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
