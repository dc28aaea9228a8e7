"""Dilatancy evolution of a test, extracted from its own measured volumetric strain.

Procedure (Andrade & Tu 2009, section 5.1), for one test and calibrated elastic constants E, nu:

1. Elastic strains from the measured stresses, ``eps_e = S : (sigma - sigma_0)`` (linear isotropic
   elasticity, sigma_0 the isotropic consolidation state); plastic strains ``eps_p = eps - eps_e``.
   ``eps_v^p = tr(eps_p)`` (dilation positive) and the plastic deviatoric strain
   ``g = (2/3)|eps_p,zz - eps_p,rr|`` (signed along the loading direction: it is the driver's
   accumulated ``gamma_p`` in an axisymmetric test).
2. The plastic dilatancy ratio ``r = d eps_v^p / d g`` at each data point is the slope of a least-squares
   line through the ``2k + 1`` points centred on it (``k = smooth``, default 2: about 0.4 % of axial
   strain for these files), which filters the measurement noise of point-to-point differences.
   Where the plastic deviatoric strain grows by less than ``min_plastic`` (default 0.2) times the axial
   strain over that window the response is essentially elastic and ``r`` is undefined; such points take
   the nearest defined value (the model is elastic there and only the onset of yield depends on it).
3. Drucker-Prager: ``beta = r`` (its flow rule gives d eps_v^p = beta dgamma, d eps_s^p = dgamma).
   Matsuoka-Nakai: ``psi`` solves ``plastic_dilatancy_ratio(sigma, psi) = r`` at the measured stress
   (vectorised bisection), i.e. the MN flow rule reproduces the measured plastic dilatancy.
4. Contractive values are bounded so friction from stress-dilatancy stays positive (beta >= -0.9 eta_cv,
   tan psi >= -0.9 tan phi_cv) and a contractive perfectly plastic step stays stable
   (:func:`contraction_bound`). None of the shipped tests reaches these bounds.

Tables are returned against the axial strain magnitude |eps_zz| (increasing in compression and in
extension) and used through :func:`axial_law`, a law for :func:`multiscale.material_point.drive`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..constitutive.elasticity import Elasticity
from ..constitutive import invariants as inv
from ..errors import ParameterError
from ..constitutive.matsuoka_nakai import psi_from_ratio
from ..parameters import TableLaw
from .data import LabTest


def plastic_strains(test: LabTest, E: float, nu: float):
    """(eps_v^p, g, axial) of the test: plastic volumetric strain (dilation positive), plastic
    deviatoric strain along the loading direction, axial strain magnitude."""
    el = Elasticity(E, nu)
    sig = test.stress()
    sig0 = np.zeros(6)
    sig0[:3] = -test.confining
    ep = test.strain() - (sig - sig0) @ el.S.T
    evp = ep[:, :3].sum(1)
    sgn = 1.0 if test.is_extension else -1.0
    g = (2.0 / 3.0) * sgn * (ep[:, 2] - ep[:, 0])
    return evp, g, test.axial


def dilatancy_ratio(test: LabTest, E: float, nu: float, smooth: int = 2, min_plastic: float = 0.2):
    """Measured plastic dilatancy ratio r = d eps_v^p / d eps_s^p at every data point.

    Returns ``(r, defined)``: ``r`` (m,) with undefined (elastic) points filled from the nearest
    defined one, and the boolean mask of points where it was measured.
    """
    evp, g, ax = plastic_strains(test, E, nu)
    m = len(test)
    r = np.full(m, np.nan)
    for i in range(m):
        lo, hi = max(0, i - smooth), min(m, i + smooth + 1)
        if hi - lo < 3:
            continue
        dg = g[hi - 1] - g[lo]
        dax = ax[hi - 1] - ax[lo]
        if dax <= 0 or dg < min_plastic * dax:
            continue
        x = g[lo:hi] - g[lo:hi].mean()
        y = evp[lo:hi] - evp[lo:hi].mean()
        r[i] = (x @ y) / (x @ x)
    defined = np.isfinite(r)
    if not defined.any():
        raise ParameterError(f"{test.path}: no plastic deformation found: E = {E:g} Pa, nu = {nu:g} "
                             "explain the whole test elastically")
    idx = np.nonzero(defined)[0]
    r = np.interp(np.arange(m), idx, r[idx])   # nearest at the ends, linear inside
    return r, defined


@dataclass
class DilatancyTable:
    """Dilatancy of one test against its axial strain magnitude (model units: beta, or psi in rad)."""

    model: str
    axial: np.ndarray
    dilatancy: np.ndarray
    ratio: np.ndarray
    measured: np.ndarray

    def columns(self):
        d = {"axial_strain": self.axial, "plastic_dilatancy_ratio": self.ratio,
             "measured": self.measured.astype(int)}
        if self.model == "drucker_prager":
            d["beta"] = self.dilatancy
        else:
            d["psi_deg"] = np.degrees(self.dilatancy)
        return d


def extract(test: LabTest, model: str, E: float, nu: float, critical_friction: float,
            smooth: int = 2, min_plastic: float = 0.2) -> DilatancyTable:
    """Dilatancy table of ``test`` for ``model`` ("drucker_prager": beta; "matsuoka_nakai": psi [rad]).

    ``critical_friction`` (eta_cv, or phi_cv in rad) only bounds contractive values (see module doc).
    """
    r, defined = dilatancy_ratio(test, E, nu, smooth, min_plastic)
    if model == "drucker_prager":
        d = np.maximum(r, max(-0.9 * critical_friction, contraction_bound(E, nu, critical_friction)))
    elif model == "matsuoka_nakai":
        d = psi_from_ratio(test.stress(), r)
        b_min = contraction_bound(E, nu, float(inv.eta_from_phi(critical_friction)))
        psi_min = np.arctan(-0.9 * np.tan(critical_friction))
        if np.isfinite(b_min) and -b_min < 3.0:
            psi_min = max(psi_min, -float(inv.phi_from_eta(-b_min)))
        d = np.maximum(d, psi_min)
    else:
        raise ParameterError(f"unknown model {model!r}")
    return DilatancyTable(model, test.axial.copy(), d, r, defined)


def contraction_bound(E: float, nu: float, eta_cv: float) -> float:
    """Most contractive beta allowed: keeps the Drucker-Prager plastic modulus ``3G + K eta beta``
    (eta = eta_cv + beta) at or above half its dilatancy-free value 3G, so that a perfectly plastic
    contractive step stays stable. Used for MN through the compression-meridian equivalent."""
    el = Elasticity(E, nu)
    disc = eta_cv ** 2 - 6.0 * el.G / el.K
    if disc < 0:
        return -np.inf
    return 0.5 * (-eta_cv + np.sqrt(disc))


def axial_law(table: DilatancyTable, critical_friction: float) -> TableLaw:
    """Friction and dilatancy law for the driver: dilatancy interpolated in ``table`` against the axial
    strain magnitude |eps_zz| (held constant beyond the ends), friction from stress-dilatancy (DP eq. 2.9
    or MN eq. 2.14) with the critical-state friction. Works for compression and extension (the abscissa
    increases in both); a :class:`multiscale.parameters.TableLaw` with ``measure = "abs_axial"``."""
    return TableLaw(table.axial, table.dilatancy, model=table.model, critical_friction=float(critical_friction),
                    measure="abs_axial")


def mobilised_friction(test: LabTest, model: str):
    """Mobilised friction of the measured stresses: DP eta = q/p, MN phi [rad] (= Mohr-Coulomb in
    triaxial states: sin phi = (sr - 1)/(sr + 1))."""
    if model == "drucker_prager":
        return inv.eta(test.stress())
    s = (test.sr - 1.0) / (test.sr + 1.0)
    return np.arcsin(s)


class LawTable(TableLaw):
    """:func:`axial_law` with the friction from a stress-dilatancy law of :mod:`multiscale.lab.laws`
    (Matsuoka-Nakai only): the tabulated dilatancy angle psi and plastic dilatancy ratio r against
    |eps_zz|, and for the state-dependent law the void ratio ``e0 + (1 + e0) tr(eps)`` and the mean
    stress of the driven point itself (not the measured ones)."""

    def __init__(self, table: DilatancyTable, law: str, constants: dict, extension: bool,
                 void_ratio: float | None = None, confining: float | None = None):
        from . import laws as sd
        if table.model != "matsuoka_nakai":
            raise ParameterError(f"dilatancy law {law!r} needs the matsuoka_nakai dilatancy table")
        if law == "li_dafalias" and void_ratio is None:
            raise ParameterError("dilatancy law 'li_dafalias' needs the predicted test's initial void ratio "
                                 "(void_ratio of the [[tests]] entry, or --void-ratio of lab-predict)")
        super().__init__(table.axial, table.dilatancy, model=table.model,
                         critical_friction=float(np.radians(constants["phi_cv_deg"])), measure="abs_axial")
        self.table = table
        self.law, self.c, self.extension, self.e0 = law, dict(constants), bool(extension), void_ratio
        self.p0 = float(confining) if confining is not None else float(self.c.get("p_ref_Pa", 1.0))
        self._sd = sd

    def _at(self, ax, e=None, p=None):
        ax = np.atleast_1d(np.asarray(ax, float))
        d = np.interp(ax, self.table.axial, self.table.dilatancy)
        r = np.interp(ax, self.table.axial, self.table.ratio)
        if self.law == "li_dafalias" and e is None:     # before any strain: the initial state
            e = np.full(ax.shape, self.e0)
        if self.law == "li_dafalias" and p is None:
            p = np.full(ax.shape, np.nan)
        return self._sd.friction(self.law, self.c, d, r, self.extension, e, p), d

    def initial(self, n):
        f, d = self._at(np.zeros(n), np.full(n, self.e0 if self.e0 is not None else np.nan),
                        np.full(n, self.p0))
        return np.atleast_1d(f).copy(), np.atleast_1d(d).copy()

    def update(self, strain, stress, gamma_p, friction, dilatancy):
        strain, stress = np.atleast_2d(np.asarray(strain, float)), np.atleast_2d(np.asarray(stress, float))
        e = p = None
        if self.law == "li_dafalias":
            e = self._sd.void_ratio(self.e0, strain[:, :3].sum(1))
            p = -stress[:, :3].sum(1) / 3.0
        return self._at(np.abs(strain[:, 2]), e, p)
