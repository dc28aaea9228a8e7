"""DEM cell measurements from the parsed thermo table (pure numpy, no LIGGGHTS syntax).

Conventions: SI units, **tension positive** stresses and strains (LIGGGHTS pressures are minus the
stress). Cell tensors are 3x3 arrays in the cell (principal) axes; where a batch is passed to
:mod:`multiscale.constitutive.invariants` it is converted to Mandel 6-vectors
``(xx, yy, zz, sqrt2 yz, sqrt2 xz, sqrt2 xy)``.

* strains: logarithmic, from wall positions, ``eps_i = ln(L_i / L_i0)``;
* wall stress: ``sigma_ii = -(F_hi - F_lo) / (2 A_i)`` (mean of both faces; ``A_i`` the current
  cross-section between the other walls);
* Love-Weber stress over the cell volume ``V = Lx Ly Lz``: particle-particle contacts from the contact
  virial of ``compute pressure ... pair`` (``-P V_box / V``) plus the particle-wall contacts with their
  branch vector centre->contact (``-sum |f_w,i| r / V`` on the diagonal; walls are frictionless). With
  that boundary term the contact stress equals the wall stress at static equilibrium;
* dilatancy ``beta = d eps_v / d eps_s`` (dilation positive), optionally with the elastic part removed
  (``d eps^e = tr(dsigma)/(9K) 1 + dev(dsigma)/(2G)``, isotropic K, G); friction ``eta = -3 sqrt(3/2) I2/I1`` and the
  Matsuoka-Nakai friction angle of the cell stress.
"""
from __future__ import annotations

import numpy as np

from ..constitutive import invariants as inv
from ..constitutive.tensors import to_mandel

SQ23 = np.sqrt(2.0 / 3.0)


def lengths(th: dict) -> np.ndarray:
    """Cell edge lengths (n, 3) [m] from the wall positions."""
    return np.stack([th["xhi"] - th["xlo"], th["yhi"] - th["ylo"], th["zhi"] - th["zlo"]], axis=-1)


def log_strain(L, L0) -> np.ndarray:
    """Logarithmic strains ln(L/L0), tension positive (n, 3)."""
    return np.log(np.asarray(L, float) / np.asarray(L0, float))


def areas(L) -> np.ndarray:
    L = np.asarray(L, float)
    return np.stack([L[..., 1] * L[..., 2], L[..., 0] * L[..., 2], L[..., 0] * L[..., 1]], axis=-1)


def wall_stresses(th: dict) -> dict[str, np.ndarray]:
    """Tension-positive normal wall stresses [Pa]: ``lo``, ``hi`` (n, 3) and their ``mean``."""
    A = areas(lengths(th))
    hi = -np.stack([th["f_xhi"], th["f_yhi"], th["f_zhi"]], -1) / A
    lo = np.stack([th["f_xlo"], th["f_ylo"], th["f_zlo"]], -1) / A
    return {"lo": lo, "hi": hi, "mean": 0.5 * (lo + hi)}


def love_weber(th: dict, boundary: bool = True) -> np.ndarray:
    """Love-Weber contact stress (n, 3, 3), tension positive, over the wall-bounded volume [Pa]."""
    L = lengths(th)
    V = L.prod(-1)
    s = (th["vol_box"] / V)[:, None]
    P = np.zeros((len(V), 3, 3))
    P[:, 0, 0], P[:, 1, 1], P[:, 2, 2] = th["pxx"], th["pyy"], th["pzz"]
    P[:, 0, 1] = P[:, 1, 0] = th["pxy"]
    P[:, 0, 2] = P[:, 2, 0] = th["pxz"]
    P[:, 1, 2] = P[:, 2, 1] = th["pyz"]
    sig = -P * s[:, :, None]
    if boundary:
        for i, k in enumerate(("wbx", "wby", "wbz")):
            sig[:, i, i] -= th[k] / V
    return sig


def coordination(th: dict) -> np.ndarray:
    """Mean coordination 2 N_c / N over all grains (rattlers included)."""
    return th["ncontact2"] / np.maximum(th["atoms"], 1)


def strain_rates(th: dict, dt: float) -> np.ndarray:
    """Logarithmic strain rates (n, 3) [1/s] between consecutive rows (first row repeats the second)."""
    e = np.log(lengths(th))
    t = th["step"] * dt
    if len(t) < 2:
        return np.zeros_like(e)
    r = np.diff(e, axis=0) / np.maximum(np.diff(t), 1e-300)[:, None]
    return np.vstack([r[:1], r])


def inertial_number(rate, d_mean: float, density: float, pressure) -> np.ndarray:
    """I = |rate|_max d sqrt(rho / p) (quasi-static for I <= 1e-3)."""
    rate = np.atleast_2d(np.abs(np.asarray(rate, float))).max(-1)
    p = np.maximum(np.asarray(pressure, float), 1e-300)
    return rate * d_mean * np.sqrt(density / p)


def mandel(sig33) -> np.ndarray:
    return to_mandel(np.asarray(sig33, float))


def vol_dev(eps3) -> tuple[np.ndarray, np.ndarray]:
    """eps_v = tr eps and eps_s = sqrt(2/3)|dev eps| of principal strains (..., 3)."""
    e = np.asarray(eps3, float)
    ev = e.sum(-1)
    d = e - ev[..., None] / 3.0
    return ev, SQ23 * np.linalg.norm(d, axis=-1)


def plastic_increments(deps3, dsig33, K: float, G: float):
    """Split a principal strain increment (3,) with stress increment (3, 3) [Pa] by isotropic elasticity
    (K, G [Pa]; the elastic part is ``dsig_m/(3K)`` per axis plus ``dev(dsig)/(2G)``, principal/cell axes:
    only the diagonal is used). Returns ``(d eps_v^p, d eps_s^p, d eps_s)``, tension (dilation) positive.

    The plastic dilatancy is the ratio of the first two. It is only *measurable* when the plastic shear is
    a real part of the shear: where ``d eps_s^p / d eps_s`` is small both are differences of nearly equal
    numbers and the ratio is noise (see :func:`multiscale.coupling.upscaling.measurable`).
    """
    de = np.asarray(deps3, float)
    evp, esp = vol_dev(plastic_strain_increment(de, dsig33, K, G))
    return float(evp), float(esp), float(vol_dev(de)[1])


def plastic_strain_increment(deps3, dsig33, K: float, G: float) -> np.ndarray:
    """The elastic split of a principal strain increment: ``deps3`` (3,) minus the isotropic elastic part
    of the stress increment ``dsig33`` (3, 3) [Pa], ``dsig_m/(3K)`` per axis plus ``dev(dsig)/(2G)`` (K, G
    [Pa]; principal/cell axes: only the diagonal is used). Returns the plastic increment (3,), tension
    positive. The one split behind :func:`plastic_increments` and
    :func:`multiscale.coupling.upscaling.plastic_alignment`."""
    de = np.asarray(deps3, float).reshape(3)
    ds = np.diag(np.asarray(dsig33, float))
    m = ds.mean()
    return de - (m / (3.0 * K) + (ds - m) / (2.0 * G))


def dilatancy(deps3, dsig33=None, K: float | None = None, G: float | None = None) -> float:
    """beta = d eps_v / d eps_s of a principal strain increment (dilation positive); with ``dsig33`` and
    moduli ``K``, ``G`` of its plastic part (:func:`plastic_increments`)."""
    if dsig33 is not None and K is not None and G is not None:
        ev, es, _ = plastic_increments(deps3, dsig33, K, G)
    else:
        ev, es = vol_dev(np.asarray(deps3, float))
    return float(ev / es) if es > 0 else float("nan")


def friction(sig33) -> dict[str, np.ndarray]:
    """eta, stress ratio -I2/I1, MN friction angle [rad], p and q of (n, 3, 3) stresses."""
    m = np.atleast_2d(mandel(sig33))
    return {"eta": inv.eta(m), "stress_ratio": inv.stress_ratio(m), "mn_phi": inv.mn_friction_angle(m),
            "p": inv.pressure(m), "q": inv.q_invariant(m)}


def incremental_beta(eps3) -> np.ndarray:
    """Row-wise beta of a strain path (n, 3): tr(d eps) / (sqrt(2/3)|dev d eps|) of the increment since
    the previous row; nan for row 0 and where the deviatoric increment vanishes."""
    e = np.asarray(eps3, float)
    d = np.diff(e, axis=0, prepend=e[:1])
    dv, ds = vol_dev(d)
    out = np.full(len(e), np.nan)
    ok = ds > 1e-14
    out[ok] = dv[ok] / ds[ok]
    return out


def hertz_estar(E: float, nu: float) -> float:
    """Effective modulus of two identical spheres, E* = E / (2 (1 - nu^2))."""
    return E / (2.0 * (1.0 - nu * nu))


def rayleigh_time(r_min: float, density: float, E: float, nu: float) -> float:
    """dt_R = pi r sqrt(rho/G) / (0.1631 nu + 0.8766) [s]."""
    G = E / (2.0 * (1.0 + nu))
    return np.pi * r_min * np.sqrt(density / G) / (0.1631 * nu + 0.8766)


def solid_fraction(radii, L) -> float:
    return float((4.0 / 3.0) * np.pi * np.sum(np.asarray(radii) ** 3) / np.prod(L))


#: Inertial number at which the stress servo's gain ``DEMParams.kp`` is tuned (the default
#: ``inertial_target``); see :func:`servo_gain`.
SERVO_I_REF = 2.5e-4


def servo_gain(kp: float, inertial_number: float) -> float:
    """The gain the stress servo runs with for motions at ``inertial_number`` (dimensionless): ``kp``
    itself up to :data:`SERVO_I_REF`, ``kp * SERVO_I_REF / I`` above it.

    Why: the servo (:func:`multiscale.dem.deck.servo_controllers`) moves its wall at ``v = vel_max
    clamp(kp e, -1, 1)`` with ``e`` the relative force error, and ``vel_max = 10 rate L`` grows with the
    strain rate, i.e. with I. In the linear range the wall moves ``kp vel_max dt e`` per step, which changes
    the error by ``G e`` with the per-step loop gain ``G = k_wall kp vel_max dt / F`` (``k_wall`` the
    packing's stiffness against the wall, ``F`` the target force); the discrete loop locks into the
    period-2 limit cycle of :func:`servo_chatter` once ``G`` passes a threshold of order 1. At a fixed
    ``kp``, ``G`` is proportional to I: the gain tuned at 2.5e-4 chattered at 5e-4 on the 1000-grain cell of
    ``benchmarks/study_speed_accuracy.py`` (docs/performance.md). Scaling ``kp`` by ``SERVO_I_REF / I``
    keeps ``kp vel_max``, hence ``G``, at its tuned value, while ``vel_max`` keeps its margin of 10x the
    rate over the lateral velocity a probe needs (the command stays unsaturated). The price is the
    proportional controller's lag while the cell moves: the error that commands a lateral velocity
    ``v ~ rate L`` is ``v / (kp vel_max)``, which grows like I (measured: docs/performance.md, section 1).
    Below the reference the gain is left as tuned (no change of any shipped deck)."""
    if inertial_number <= SERVO_I_REF:
        return kp
    return kp * SERVO_I_REF / inertial_number


#: :func:`servo_chatter` index above which a stress-controlled axis is taken to chatter (with drift < 0.5).
#: A plate in the limit cycle moves at +-vel_max, which needs a saturated command, so a chattering axis has
#: an index >= 1; a plate following a probe needs at most the lateral rate of a dilating cell, ~1.25 x the
#: axial rate for beta = 1, i.e. ~0.125 of ``vel_max = 10 rate L``. 0.5 sits between (2x and 4x away).
#: Measured by the sweep of ``benchmarks/stability_suite.py`` (300 grains, 100 kPa, -1e-3 probe, x and y
#: servo-controlled): 0.0048-0.048 without chatter (0.010 at the defaults kp = 10 and the driver's
#: vel_max), 1.11-37.5 in the limit cycle; the onset is set by kp * vel_max: none at 2x the defaults,
#: chatter at 3x (docs/stability.md).
SERVO_CHATTER_LIMIT = 0.5


def servo_chatter(rel_error, length, time, vel_max: float, kp: float) -> dict:
    """Chatter index of one stress-controlled axis from its thermo rows (pure numpy).

    ``rel_error`` (n,): relative stress error ``sigma_wall / sigma_target - 1`` of the axis per row
    (dimensionless; either sign convention, it is squared); ``length`` (n,) [m]: the cell length along the
    axis, ``hi - lo`` (with walls only the hi wall moves; a periodic box changes its length), whose rate
    the servo sets; ``time`` (n,) [s]; ``vel_max`` [m/s] and ``kp`` the controller's cap and gain
    (:func:`multiscale.dem.deck.servo_controllers`: ``v = vel_max clamp(kp e, -1, 1)``). Row 0 is skipped
    (the controller is off on the first step of a run and the first row's mesh force is not measured).

    An over-tuned controller does not diverge: it locks into a period-2 limit cycle, the wall moving by
    ``+-vel_max dt`` on alternate steps and the stress error alternating between ``+-a`` with
    ``a ~ k_wall vel_max dt / F`` (seen step by step in LIGGGHTS 3.8.0). Rows are printed every N steps,
    so the cycle is aliased (a constant ``+a`` or ``-a`` for even N), but its amplitude survives as the RMS
    error. Returns:

    * ``index`` = ``kp * RMS(e)``: the RMS demand of the controller in units of full speed; below 1 the
      controller is linear, above 1 it is saturated; the chatter limit is :data:`SERVO_CHATTER_LIMIT`;
    * ``drift`` = net length change over rows 1..n divided by ``vel_max`` times the elapsed time: near
      1 for a servo that is saturated because it lags behind (a real demand, not chatter), near 0 for the
      limit cycle, whose alternating steps cancel (whatever the row interval);
    * ``chatter`` = ``index > limit and drift < 0.5``; ``amplitude`` = RMS(e).

    Why the limit holds beyond the calibration: in the cycle the wall moves at +-vel_max, which needs a
    saturated command, ``kp |e| >= 1``, so a chattering axis has ``index >= 1`` whatever the cell, the
    pressure or the contact stiffness; an axis that follows a probe's lateral strain needs ``|v| <~ 0.125
    vel_max`` (lateral rate ~1.25 x the axial rate for beta = 1, ``vel_max = 10 rate L``), an index below
    ~0.125.
    """
    e = np.asarray(rel_error, float)[1:]
    x = np.asarray(length, float)
    t = np.asarray(time, float)
    if len(e) == 0:
        return {"index": 0.0, "amplitude": 0.0, "drift": 0.0, "chatter": False}
    amp = float(np.sqrt(np.mean(e * e)))
    span = t[-1] - t[1] if len(t) > 2 else 0.0
    drift = float(abs(x[-1] - x[1]) / (span * vel_max)) if span > 0 and vel_max > 0 else 0.0
    index = float(kp) * amp
    return {"index": index, "amplitude": amp, "drift": drift,
            "chatter": bool(index > SERVO_CHATTER_LIMIT and drift < 0.5)}


def contact_fabric(branch) -> dict:
    """The contact-normal fabric of contacts with branch vectors ``branch`` (n, 3) [m] (centre to
    centre; sign and length do not matter): ``F = <n n>`` (3x3, trace 1; ``I/3`` for an isotropic
    fabric), its deviator ``F - I/3``, and Rothenburg & Bathurst's anisotropy tensor ``a = 15/2 (F - I/3)``,
    the second-order term of the normal density ``E(n) = (1 + a_ij n_i n_j) / (4 pi)``; ``a_zz > 0``:
    normals concentrated towards z. ``count``: the number of contacts. ValueError for no contact or a
    zero branch vector."""
    b = np.asarray(branch, float).reshape(-1, 3)
    nrm = np.linalg.norm(b, axis=1)
    if len(b) == 0 or not np.all(nrm > 0):
        raise ValueError("contact_fabric needs at least one contact and non-zero branch vectors")
    n = b / nrm[:, None]
    F = np.einsum("ci,cj->ij", n, n) / len(n)
    dev = F - np.eye(3) / 3.0
    return {"F": F, "deviator": dev, "a": 7.5 * dev, "count": int(len(n))}
