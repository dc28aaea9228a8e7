"""Material-point driver: homogeneous stress-strain paths under mixed stress/strain control.

SI units, tension positive (the axial direction is z; sigma_zz is the loaded stress). Each step imposes
six linear conditions on the end-of-step state, ``S_eps eps + S_sig sigma = r``, e.g. for triaxial
compression ``eps_zz = target``, ``sigma_xx = sigma_yy = -confining`` and zero shear stresses. The
unknown strain increment is found by Newton with the consistent tangent,
``(S_eps + S_sig C_alg) d(deps) = -R``.

Friction and dilatancy are frozen within a step and updated after it from the converged state by the
parameter law (semi-implicit scheme of Andrade & Tu 2009, the one a DEM cell drives later).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import parameters as par
from .constitutive import invariants as inv
from .constitutive.drucker_prager import DruckerPrager
from .constitutive.matsuoka_nakai import MatsuokaNakai
from .errors import ConvergenceError, ScenarioError
from .output import HISTORY_HEADER, pyplot, write_csv, write_summary
from .scenario import Table

PATHS = ("triaxial_compression", "triaxial_extension", "true_triaxial", "plane_strain", "isotropic")
MODELS = {"drucker_prager": DruckerPrager, "matsuoka_nakai": MatsuokaNakai}
XX, YY, ZZ = 0, 1, 2


@dataclass
class Control:
    """Linear end-of-step conditions S_eps eps + S_sig sig = r (6 rows)."""

    S_eps: np.ndarray
    S_sig: np.ndarray
    r: np.ndarray


def path_control(path: str, confining: float, eps_zz: float, b: float | None = None) -> Control:
    """Conditions of a path at axial strain ``eps_zz`` (tension positive) and confining magnitude [Pa]."""
    Se, Ss, r = np.zeros((6, 6)), np.zeros((6, 6)), np.zeros(6)
    for k in (3, 4, 5):  # shear stresses vanish on every path
        Ss[k, k] = 1.0
    Se[ZZ, ZZ] = 1.0
    r[ZZ] = eps_zz
    if path in ("triaxial_compression", "triaxial_extension"):
        Ss[XX, XX] = Ss[YY, YY] = 1.0
        r[XX] = r[YY] = -confining
    elif path == "true_triaxial":
        # minor principal (x) held; intermediate sigma_yy = sigma_xx + b (sigma_zz - sigma_xx)
        Ss[XX, XX] = 1.0
        r[XX] = -confining
        Ss[YY, YY], Ss[YY, XX], Ss[YY, ZZ] = 1.0, -(1.0 - b), -b
    elif path == "plane_strain":
        Ss[XX, XX] = 1.0
        r[XX] = -confining
        Se[YY, YY] = 1.0
    elif path == "isotropic":
        Se[XX, XX] = Se[YY, YY] = 1.0
        r[XX] = r[YY] = eps_zz
    else:
        raise ValueError(f"unknown path {path!r}; one of {PATHS}")
    return Control(Se, Ss, r)


def dp_equivalent(model_name, friction, dilatancy):
    """(mu, beta) on the compression meridian: identity for DP, 6 sin/(3 - sin) for MN angles."""
    if model_name == "matsuoka_nakai":
        return inv.eta_from_phi(friction), inv.eta_from_phi(dilatancy)
    return np.asarray(friction, float), np.asarray(dilatancy, float)


class MaterialPoint:
    """One homogeneous material point stepping along a path; the state the coupled loop checkpoints.

    ``step(k, friction, dilatancy)`` solves load step k (1-based) with frozen parameters and returns the
    converged ``(strain, stress, gamma_p)`` as (1, 6), (1, 6), (1,) arrays without committing it;
    ``commit()`` makes it the new state. ``save()``/``load()`` give a dict of arrays (npz-friendly).
    """

    n_points = 1

    def __init__(self, model, path: str, confining: float, axial_strain: float, steps: int,
                 b: float | None = None, tol: float = 1e-12, maxit: int = 30):
        if path not in PATHS:
            raise ValueError(f"unknown path {path!r}; one of {PATHS}")
        if path == "true_triaxial" and (b is None or not 0.0 <= b <= 1.0):
            raise ValueError("true_triaxial needs 0 <= b <= 1")
        self.model, self.path, self.confining = model, path, confining
        self.axial_strain, self.steps, self.b, self.tol, self.maxit = axial_strain, steps, b, tol, maxit
        self.model_name = "matsuoka_nakai" if isinstance(model, MatsuokaNakai) else "drucker_prager"
        self.eps = np.zeros((1, 6))
        self.sig = np.zeros((1, 6))
        self.sig[0, :3] = -confining
        self.gamma_p = np.zeros(1)
        self.deps_guess = np.zeros((1, 6))
        self.iterations = 0
        self._trial = None

    def step(self, k: int, fr, di):
        ctl = path_control(self.path, self.confining, self.axial_strain * k / self.steps, self.b)
        deps = self.deps_guess.copy()
        ref = max(self.confining, 1.0)
        w = np.where(ctl.S_eps.any(axis=1), self.model.elastic.E, 1.0)  # strain rows in stress units
        for it in range(1, self.maxit + 1):
            up = self.model.integrate(self.sig, deps, fr, di, tangent=True)
            R = ctl.S_eps @ (self.eps[0] + deps[0]) + ctl.S_sig @ up.stress[0] - ctl.r
            if np.max(np.abs(R * w)) <= self.tol * max(ref, np.abs(up.stress).max()) and it > 1:
                break
            J = ctl.S_eps + ctl.S_sig @ up.tangent[0]
            deps = deps - np.linalg.solve(J, R)[None, :]
        else:
            raise ConvergenceError(
                f"material-point Newton did not converge at step {k} of {self.steps} on path {self.path} "
                f"(residual {np.max(np.abs(R * w)):.3e} Pa after {self.maxit} iterations). "
                "Use more steps.")
        self.iterations = it
        self._trial = (self.eps + deps, up.stress, self.gamma_p + up.dgamma, deps)
        return self._trial[:3]

    def commit(self):
        self.eps, self.sig, self.gamma_p, self.deps_guess = self._trial
        self._trial = None

    def save(self) -> dict:
        return {"eps": self.eps, "sig": self.sig, "gamma_p": self.gamma_p, "deps_guess": self.deps_guess}

    def load(self, d: dict):
        self.eps, self.sig = np.array(d["eps"]), np.array(d["sig"])
        self.gamma_p, self.deps_guess = np.array(d["gamma_p"]), np.array(d["deps_guess"])


def drive(model, law, path: str, confining: float, axial_strain: float, steps: int, b: float | None = None,
          tol: float = 1e-12, maxit: int = 30, progress=None):
    """Run a homogeneous path from the isotropic state ``-confining`` to ``eps_zz = axial_strain``.

    ``model``: a :class:`PlasticityModel`; ``law``: a parameter law (:mod:`multiscale.parameters`);
    ``progress``: an optional :class:`multiscale.progress.ProgressLine` told of every step.
    Returns a dict of numpy columns (the history.csv columns, plus ``gamma_p`` and ``newton_iterations``).
    """
    mp = MaterialPoint(model, path, confining, axial_strain, steps, b, tol, maxit)
    fr, di = law.initial(1)
    rows = {k: [] for k in ("step", "eps", "sig", "fr", "di", "gamma_p", "its")}

    def record(k, its):
        rows["step"].append(k)
        rows["eps"].append(mp.eps[0].copy())
        rows["sig"].append(mp.sig[0].copy())
        rows["fr"].append(float(fr[0]))
        rows["di"].append(float(di[0]))
        rows["gamma_p"].append(float(mp.gamma_p[0]))
        rows["its"].append(its)

    record(0, 0)
    for k in range(1, steps + 1):
        mp.step(k, fr, di)
        mp.commit()
        fr, di = law.update(mp.eps, mp.sig, mp.gamma_p, fr, di)
        fr, di = np.asarray(fr, float).reshape(1), np.asarray(di, float).reshape(1)
        record(k, mp.iterations)
        if progress is not None:
            progress.step(k, f"eps_zz {mp.eps[0, ZZ]:+.4e} stress_ratio {inv.stress_ratio(mp.sig)[0]:.4f}")
    if progress is not None:
        progress.close()
    return history_columns(rows, mp.model_name)


def state_columns(step, E, S, mu, beta) -> dict:
    """The history.csv contract columns of strains E and stresses S, (m, 6) each, and DP-equivalent
    (mu, beta) (m,)."""
    return {
        "step": np.asarray(step),
        "eps_xx": E[:, 0], "eps_yy": E[:, 1], "eps_zz": E[:, 2],
        "sig_xx": S[:, 0], "sig_yy": S[:, 1], "sig_zz": S[:, 2],
        "p": inv.pressure(S), "q": inv.q_invariant(S),
        "eps_v": inv.volumetric_strain(E), "eps_s": inv.deviatoric_strain(E),
        "stress_ratio": inv.stress_ratio(S),
        "mu": np.asarray(mu), "beta": np.asarray(beta),
    }


def history_columns(rows, model_name):
    mu, beta = dp_equivalent(model_name, np.array(rows["fr"]), np.array(rows["di"]))
    out = state_columns(np.array(rows["step"]), np.array(rows["eps"]), np.array(rows["sig"]), mu, beta)
    if model_name == "matsuoka_nakai":
        out["phi_deg"] = np.degrees(rows["fr"])
        out["psi_deg"] = np.degrees(rows["di"])
    out["gamma_p"] = np.array(rows["gamma_p"])
    out["newton_iterations"] = np.array(rows["its"])
    return out


# -- scenario reading ----------------------------------------------------------------------------

def _angle(model_name, v):
    """Scenario values: MN angles in degrees -> radians; DP values unchanged."""
    return np.radians(v) if model_name == "matsuoka_nakai" else v


def build_model(mat: Table):
    """The plasticity model of a ``[material]`` table (keys: model, E, nu, allow_dilatancy_above_friction)."""
    name = mat.string("model", choices=sorted(MODELS))
    E = mat.number("E", positive=True)
    nu = mat.number("nu", check=lambda v: None if -1 < v < 0.5 else "must lie in (-1, 0.5)")
    allow = mat.boolean("allow_dilatancy_above_friction", False)
    return name, MODELS[name](E, nu, allow_dilatancy_above_friction=allow)


def build_law(mat: Table, name: str, base: Path):
    """The parameter law of a ``[material]`` table.

    * ``friction``, ``dilatancy``: constants (DP eta, beta; MN phi, psi in degrees);
    * ``critical_friction``: turns on stress-dilatancy (friction from dilatancy, eq. 2.9 / 2.14);
    * ``[material.table]`` with ``measure`` ("eps_s", "gamma_p" or "axial"), ``x``, ``dilatancy`` and
      optionally ``friction`` lists, or ``file`` naming a CSV with those columns: evolving parameters.
    """
    crit = mat.number("critical_friction", None, nonnegative=True)
    crit = None if crit is None else _angle(name, crit)
    tab = mat.table("table", None)
    if tab is not None:
        measure = tab.string("measure", "eps_s", choices=par.TableLaw.POINT_MEASURES)
        f = tab.path_value("file", base, None)
        if f is not None:
            from .output import read_csv
            try:
                cols = read_csv(f)
            except UnicodeDecodeError as e:
                raise tab.error("file", f"{f} is not a text file (byte {e.start} is not UTF-8); give a CSV "
                                        "with the columns x, dilatancy (and friction)") from None
            except (ValueError, IndexError, OSError) as e:
                raise tab.error("file", f"cannot read {f} as a CSV: {e}") from None
            for key in ("x", "dilatancy"):
                if key not in cols:
                    raise tab.error("file", f"{f} has no column {key!r} (columns: {', '.join(cols)})")
            x, dil, fri = cols["x"], cols["dilatancy"], cols.get("friction")
        else:
            x = tab.numbers("x")
            dil = tab.numbers("dilatancy", length=len(x))
            fri = tab.numbers("friction", None, length=len(x))
        tab.finish()
        if fri is None and crit is None:
            raise mat.error("critical_friction", "a table without a friction column needs critical_friction "
                                                 "(stress-dilatancy)")
        try:
            return par.TableLaw(x, _angle(name, np.asarray(dil, float)),
                                None if fri is None else _angle(name, np.asarray(fri, float)),
                                model=name, critical_friction=crit, measure=measure)
        except ValueError as e:
            raise mat.error("table", str(e)) from None
    dil = _angle(name, mat.number("dilatancy"))
    if crit is not None:
        if mat.has("friction"):
            raise mat.error("friction", "give either friction or critical_friction (stress-dilatancy), not both")
        return par.StressDilatancy(par.Constant(0.0, dil), name, crit)
    return par.Constant(_angle(name, mat.number("friction", nonnegative=True)), dil)


def build_material(mat: Table, base: Path, where: str):
    """``(model name, model, law)`` of a ``[material]`` table, the law's initial parameters checked
    against the model (``where`` prefixes the error message). The table is finished."""
    name, model = build_model(mat)
    law = build_law(mat, name, base)
    try:
        model.check_parameters(*law.initial(1))
    except ValueError as e:
        raise ScenarioError(f"{where}: {e}") from None
    mat.finish()
    return name, model, law


def read_loading(load: Table):
    path = load.string("path", choices=PATHS)
    confining = load.number("confining", positive=True)
    axial = load.number("axial_strain")
    steps = load.steps("steps")
    b = load.number("b", None, lo=0.0, hi=1.0)
    if path == "true_triaxial" and b is None:
        raise load.error("b", "missing (required for path = 'true_triaxial')")
    if path == "triaxial_compression" and axial >= 0:
        raise load.error("axial_strain", f"must be negative for triaxial compression (tension positive), got {axial}")
    if path == "triaxial_extension" and axial <= 0:
        raise load.error("axial_strain", f"must be positive for triaxial extension (tension positive), got {axial}")
    return path, confining, axial, steps, b


def run_scenario(root: Table, out: Path, *, resume=None, check_only=False) -> dict | None:
    """Kind ``material_point``: writes history.csv, summary.json and stress_strain.png to ``out``.
    ``check_only``: read and validate the scenario, then return None (nothing run or written)."""
    from .progress import ProgressLine
    base = Path(root.source).parent
    mat = root.table("material")
    load = root.table("loading")
    name, model, law = build_material(mat, base, f"{root.source}: [material]")
    path, confining, axial, steps, b = read_loading(load)
    load.finish()
    root.raw("title", None)
    root.finish()
    if check_only:
        return None
    t0 = time.perf_counter()
    h = drive(model, law, path, confining, axial, steps, b, progress=ProgressLine(steps, "material_point"))
    wall = time.perf_counter() - t0
    out = Path(out)
    write_csv(out / "history.csv", h, HISTORY_HEADER + [f"material-point {path}, model {name}"])
    summary = {
        "kind": "material_point", "model": name, "path": path, "steps": steps,
        "peak_stress_ratio": float(h["stress_ratio"].max()),
        "final_stress_ratio": float(h["stress_ratio"][-1]),
        "final_eps_v": float(h["eps_v"][-1]),
        "max_newton_iterations": int(h["newton_iterations"].max()),
        "wall_time_s": wall,
    }
    write_summary(out / "summary.json", summary)
    plot_history(h, out / "stress_strain.png", f"{name}, {path}")
    return summary


def plot_history(h, png: Path, title: str):
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ea = -100 * h["eps_zz"]
    ax[0].plot(ea, h["stress_ratio"])
    ax[0].set_xlabel("axial strain -eps_zz [%]")
    ax[0].set_ylabel("stress ratio -I2/I1")
    ax[1].plot(ea, 100 * h["eps_v"])
    ax[1].set_xlabel("axial strain -eps_zz [%]")
    ax[1].set_ylabel("volumetric strain eps_v [%] (dilation +)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)
