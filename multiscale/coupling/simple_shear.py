"""The simple-shear element test of issue 16 §1: a material point in simple shear at constant normal
stress, its friction and dilatancy from one sheared (YADE) cell.

Path (small strain, tension positive, SI): shear in the x-y plane with y the normal,
``gamma = 2 eps_xy`` (the DNS's ``F_xy``), ``eps_xx = eps_zz = 0`` (the DNS keeps those lengths),
``sigma_yy = -normal_stress`` held, ``sigma_yz = sigma_xz = 0``; the start is isotropic at
``-normal_stress`` (as a prepared cell is). The six end-of-step conditions are those of
:class:`multiscale.material_point.MaterialPoint` (``S_eps eps + S_sig sigma = r``, Newton with the
consistent tangent). The point's strain increments go to a :class:`multiscale.coupling.sheared_law.ShearedCellLaw`,
whose cell is probed by the same increment with ``yy`` held (``stress_axes = ("y",)``): the probe of a
simple shear at constant normal stress. The cell gets the pure-shear part only (no spin; see that
module) unless ``spin`` is asked for. Measures (section 5.2): ``tau / sigma_n`` with ``tau = sigma_xy``, ``sigma_n = -sigma_yy``;
the volume change ``eps_v = tr eps`` (= ``eps_yy``, dilation positive); the CPU seconds.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from ..constitutive import invariants as inv
from ..errors import ConvergenceError
from ..material_point import Control, mixed_step

XY = 5                  # Mandel index of the xy component (its entry is sqrt(2) eps_xy)
SQ2 = np.sqrt(2.0)


def simple_shear_control(normal_stress: float, gamma: float) -> Control:
    """End-of-step conditions of the path at shear strain ``gamma`` (module docstring)."""
    Se, Ss, r = np.zeros((6, 6)), np.zeros((6, 6)), np.zeros(6)
    Se[0, 0] = Se[2, 2] = 1.0                 # eps_xx = eps_zz = 0
    Ss[1, 1] = 1.0
    r[1] = -normal_stress                      # sigma_yy held
    Ss[3, 3] = Ss[4, 4] = 1.0                  # sigma_yz = sigma_xz = 0
    Se[XY, XY] = 1.0
    r[XY] = SQ2 * 0.5 * gamma                  # Mandel: sqrt(2) eps_xy, eps_xy = gamma / 2
    return Control(Se, Ss, r)


class SimpleShearPoint:
    """One homogeneous point in simple shear at constant normal stress (the stepper interface of
    :func:`multiscale.coupling.run.run_steps`: ``step``, ``commit``, ``save``, ``load``, ``n_points``)."""

    n_points = 1

    def __init__(self, model, normal_stress: float, gamma: float, steps: int, tol: float = 1e-12, maxit: int = 30):
        self.model, self.normal_stress, self.gamma, self.steps = model, float(normal_stress), float(gamma), int(steps)
        self.tol, self.maxit = tol, maxit
        self.eps = np.zeros((1, 6))
        self.sig = np.zeros((1, 6))
        self.sig[0, :3] = -self.normal_stress
        self.gamma_p = np.zeros(1)
        self.deps_guess = np.zeros((1, 6))
        self.iterations = 0
        self._trial = None

    def step(self, k: int, fr, di):
        ctl = simple_shear_control(self.normal_stress, self.gamma * k / self.steps)
        return mixed_step(self, ctl, fr, di, max(self.normal_stress, 1.0),
                          f"simple-shear point: Newton did not converge at step {k} of {self.steps}")

    def commit(self):
        self.eps, self.sig, self.gamma_p, self.deps_guess = self._trial
        self._trial = None

    def spin(self) -> np.ndarray:
        """The spin increment (1, 3, 3) of the last committed step, ``skew(grad du)``: simple shear's
        ``grad du = dgamma e_x (x) e_y`` plus the normal strain, so ``W_xy = -W_yx = deps_xy``."""
        W = np.zeros((1, 3, 3))
        W[0, 0, 1] = self.deps_guess[0, XY] / SQ2
        W[0, 1, 0] = -W[0, 0, 1]
        return W

    def save(self) -> dict:
        return {"eps": self.eps, "sig": self.sig, "gamma_p": self.gamma_p, "deps_guess": self.deps_guess}

    def load(self, d: dict):
        self.eps, self.sig = np.array(d["eps"]), np.array(d["sig"])
        self.gamma_p, self.deps_guess = np.array(d["gamma_p"]), np.array(d["deps_guess"])


def shear_columns(eps6, sig6) -> dict:
    """The simple-shear measures of strains and stresses (n, 6): gamma, tau, sigma_n, tau/sigma_n, eps_v."""
    e, s = np.atleast_2d(eps6), np.atleast_2d(sig6)
    tau, sn = s[:, XY] / SQ2, -s[:, 1]
    return {"gamma": SQ2 * e[:, XY], "tau": tau, "sigma_n": sn, "tau_over_sigma_n": tau / sn,
            "eps_v": inv.volumetric_strain(e)}


def run_element_test(base_cell, out: Path, model_name: str, K: float, G: float, normal_stress: float,
                     gamma: float, steps: int, *, mode: str = "independent", cfg_kw: dict | None = None,
                     resume: bool = False, progress: bool = True, stop_after: int | None = None,
                     spin: bool = False):
    """The multiscale element of the simple-shear test: one point, one YADE cell (a clone of
    ``base_cell`` in ``out/cell``), ``steps`` equal steps to ``gamma``; initial parameters from a
    probe of the first step's increment. Checkpointed (``resume``: continue, :func:`run_steps`;
    ``stop_after``: stop as if killed after that step). ``spin``: the cell gets the point's spin as well,
    i.e. the simple-shear displacement gradient ``[[0, dgamma], [0, deps_yy]]`` of each step (else the
    stretch only, as a continuum region's cells).
    Returns ``(history columns, law)``; the history has the :func:`shear_columns` too."""
    from ..constitutive.elasticity import Elasticity
    from ..materials import MODELS, dp_equivalent
    from .law import CellLawConfig
    from .run import committed_step, run_steps
    from .sheared_law import ShearedCellLaw, stretch_gradient
    from ..yade import YadeCell
    out = Path(out)
    cont = resume and committed_step(out) is not None
    cell_dir = out / "cell"
    if cont:
        cell = YadeCell.load(cell_dir)
    else:
        shutil.rmtree(cell_dir, ignore_errors=True)
        cell = base_cell.clone(cell_dir)
    el = Elasticity.from_bulk_shear(K, G)
    model = MODELS[model_name](el.E, el.nu, allow_dilatancy_above_friction=True)
    cfg = CellLawConfig(model=model_name, mode=mode, elastic=(K, G), stress_axes=("y",), **(cfg_kw or {}))
    point = SimpleShearPoint(model, normal_stress, gamma, steps)
    law = ShearedCellLaw(cfg, [cell], [np.arange(1)], 1, spin=point.spin if spin else None)
    if not cont:
        d6 = np.zeros(6)
        d6[XY] = SQ2 * 0.5 * gamma / steps
        H0 = np.zeros((3, 3))
        H0[0, 1] = gamma / steps            # the first step's simple shear, or its stretch
        law.initial_from_probe(H0 if spin else stretch_gradient(d6))

    def row(k, st, fr, di):
        mu, beta = dp_equivalent(model_name, fr, di)
        r = {"step": k, "mu": float(np.mean(mu)), "beta": float(np.mean(beta)), "gamma_p": float(st.gamma_p[0])}
        r.update({key: float(v[0]) for key, v in shear_columns(st.eps, st.sig).items()})
        for i, c in enumerate(("xx", "yy", "zz")):
            r[f"sig_{c}"] = float(st.sig[0, i])
            r[f"eps_{c}"] = float(st.eps[0, i])
        r["stress_ratio"] = float(inv.stress_ratio(st.sig)[0])   # -I2/I1, as the other histories
        return r

    h = run_steps(point, law, steps, out, row, label="element", resume=cont, progress=progress, stop_after=stop_after,
                  comments=["multiscale simple-shear element test (issue 16): one point, one YADE cell; SI units "
                            "(Pa), tension positive; gamma = 2 eps_xy, tau = sigma_xy, sigma_n = -sigma_yy, "
                            "eps_v = tr eps (dilation positive)"])
    return h, law
