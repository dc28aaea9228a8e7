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

from dataclasses import dataclass

import numpy as np

from .constitutive import invariants as inv
from .constitutive.matsuoka_nakai import MatsuokaNakai
from .errors import ConvergenceError
from .materials import dp_equivalent

PATHS = ("triaxial_compression", "triaxial_extension", "true_triaxial", "plane_strain", "isotropic")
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


def mixed_step(point, ctl: Control, fr, di, ref: float, what: str):
    """The trial state of one step of ``point`` (a :class:`MaterialPoint` or a driver with its state:
    ``model``, ``eps``, ``sig``, ``gamma_p``, ``deps_guess``, ``tol``, ``maxit``) under the mixed control
    ``ctl``: Newton on the strain increment, the strain rows weighted by E so both kinds of rows are in
    Pa; ``ref`` [Pa] the scale of the stress tolerance. Sets ``point.iterations`` and the uncommitted
    trial; returns (strain, stress, gamma_p). Raises ConvergenceError starting with ``what``. One loop
    for every driver of a point (:class:`MaterialPoint`, :class:`multiscale.coupling.simple_shear.SimpleShearPoint`).

    An iterate whose tangent makes the system singular (a cohesionless cone's return to its apex, when a
    large elastic predictor puts the trial stress in tension: e.g. the first 0.5 % step of triaxial
    extension of stiff grains) is not used: the increment goes back half-way towards the last iterate
    with a regular system and the loop goes on (a state that converges never reaches this branch, so a
    path that converged before is unchanged)."""
    deps = point.deps_guess.copy()
    last = deps.copy()
    w = np.where(ctl.S_eps.any(axis=1), point.model.elastic.E, 1.0)  # strain rows in stress units
    for it in range(1, point.maxit + 1):
        up = point.model.integrate(point.sig, deps, fr, di, tangent=True)
        R = ctl.S_eps @ (point.eps[0] + deps[0]) + ctl.S_sig @ up.stress[0] - ctl.r
        if np.max(np.abs(R * w)) <= point.tol * max(ref, np.abs(up.stress).max()) and it > 1:
            break
        J = ctl.S_eps + ctl.S_sig @ up.tangent[0]
        try:
            d = np.linalg.solve(J, R)
        except np.linalg.LinAlgError:
            d = None
        if d is None or not np.all(np.isfinite(d)):
            deps = 0.5 * (deps + last)      # singular at this iterate: back half-way (see the docstring)
            continue
        last = deps
        deps = deps - d[None, :]
    else:
        raise ConvergenceError(f"{what} (residual {np.max(np.abs(R * w)):.3e} Pa after {point.maxit} "
                               "iterations). Use more steps.")
    point.iterations = it
    point._trial = (point.eps + deps, up.stress, point.gamma_p + up.dgamma, deps)
    return point._trial[:3]


class MaterialPoint:
    """One homogeneous material point stepping along a path; the state the coupled loop checkpoints.

    ``step(k, friction, dilatancy)`` solves load step k (1-based) with frozen parameters and returns the
    converged ``(strain, stress, gamma_p)`` as (1, 6), (1, 6), (1,) arrays without committing it;
    ``commit()`` makes it the new state. ``save()``/``load()`` give a dict of arrays (npz-friendly).
    ``initial_stress``: the stress at the start, (6,) Mandel or the (3,) normal stresses xx, yy, zz
    [Pa, tension positive]; default the isotropic ``-confining``.
    """

    n_points = 1

    def __init__(self, model, path: str, confining: float, axial_strain: float, steps: int,
                 b: float | None = None, tol: float = 1e-12, maxit: int = 30, initial_stress=None):
        if path not in PATHS:
            raise ValueError(f"unknown path {path!r}; one of {PATHS}")
        if path == "true_triaxial" and (b is None or not 0.0 <= b <= 1.0):
            raise ValueError("true_triaxial needs 0 <= b <= 1")
        self.model, self.path, self.confining = model, path, confining
        self.axial_strain, self.steps, self.b, self.tol, self.maxit = axial_strain, steps, b, tol, maxit
        self.model_name = "matsuoka_nakai" if isinstance(model, MatsuokaNakai) else "drucker_prager"
        self.eps = np.zeros((1, 6))
        self.sig = np.zeros((1, 6))
        if initial_stress is None:
            self.sig[0, :3] = -confining
        else:
            s0 = np.asarray(initial_stress, float).reshape(-1)
            if s0.size not in (3, 6) or not np.all(np.isfinite(s0)):
                raise ValueError(f"initial_stress must be 3 normal stresses or a (6,) Mandel stress [Pa], got {s0}")
            self.sig[0, :s0.size] = s0
        self.gamma_p = np.zeros(1)
        self.deps_guess = np.zeros((1, 6))
        self.iterations = 0
        self._trial = None

    def step(self, k: int, fr, di):
        ctl = path_control(self.path, self.confining, self.axial_strain * k / self.steps, self.b)
        return mixed_step(self, ctl, fr, di, max(self.confining, 1.0),
                          f"material-point Newton did not converge at step {k} of {self.steps} on path {self.path}")

    def commit(self):
        self.eps, self.sig, self.gamma_p, self.deps_guess = self._trial
        self._trial = None

    def save(self) -> dict:
        return {"eps": self.eps, "sig": self.sig, "gamma_p": self.gamma_p, "deps_guess": self.deps_guess}

    def load(self, d: dict):
        self.eps, self.sig = np.array(d["eps"]), np.array(d["sig"])
        self.gamma_p, self.deps_guess = np.array(d["gamma_p"]), np.array(d["deps_guess"])


def drive(model, law, path: str, confining: float, axial_strain: float, steps: int, b: float | None = None,
          tol: float = 1e-12, maxit: int = 30, progress=None, initial_stress=None):
    """Run a homogeneous path from the isotropic state ``-confining`` (or ``initial_stress``, see
    :class:`MaterialPoint`) to ``eps_zz = axial_strain``; the strains are counted from that state.

    ``model``: a :class:`PlasticityModel`; ``law``: a parameter law (:mod:`multiscale.parameters`);
    ``progress``: an optional :class:`multiscale.progress.ProgressLine` told of every step.
    Returns a dict of numpy columns (the history.csv columns, plus ``gamma_p`` and ``newton_iterations``).
    """
    mp = MaterialPoint(model, path, confining, axial_strain, steps, b, tol, maxit, initial_stress)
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


def history_columns(rows, model_name):
    mu, beta = dp_equivalent(model_name, np.array(rows["fr"]), np.array(rows["di"]))
    out = inv.state_columns(np.array(rows["step"]), np.array(rows["eps"]), np.array(rows["sig"]), mu, beta)
    if model_name == "matsuoka_nakai":
        out["phi_deg"] = np.degrees(rows["fr"])
        out["psi_deg"] = np.degrees(rows["di"])
    out["gamma_p"] = np.array(rows["gamma_p"])
    out["newton_iterations"] = np.array(rows["its"])
    return out
