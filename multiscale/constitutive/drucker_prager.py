"""Two-invariant cohesionless Drucker-Prager, non-associative (Andrade & Tu 2009, eqs. 2.4-2.8, Box 1).

Tension positive, Pa. With the mean stress ``p = tr(sigma)/3`` (negative in compression) and
``q = sqrt(3/2)|s|``:

    yield       F = q + eta p <= 0          (eta = mu, the friction)
    potential   G = q + beta p              (beta, the dilatancy, > 0 dilates)

Perfect plasticity within a step: the return is closed form. With trial ``sigma_tr``,
``dgamma = F_tr / (3G + K eta beta)``, ``q = q_tr - 3 G dgamma``, ``p = p_tr - K beta dgamma``;
if ``q_tr - 3 G dgamma < 0`` the state returns to the apex, ``sigma = 0``. The plastic strain
increment is ``dgamma (sqrt(3/2) n + beta/3 1)``: ``d eps_v^p = beta dgamma``, ``d eps_s^p = dgamma``.

Implementation (throughput): one code path for every point. Elastic, smooth and apex points differ only
in per-point scalars (the deviator scale ``q/q_tr``, the new mean stress, and the tangent coefficients,
which reduce to the elastic ``C`` for ``dgamma = 0`` and are zeroed at the apex), so there is no fancy
indexing except on apex points. The batch is processed in cache-sized blocks, component-major ((6, k)
arrays, long inner loops); the (n, 6, 6) tangent is assembled as (6, 6, k) and transposed per block.
"""
from __future__ import annotations

import numpy as np

from ..errors import ParameterError
from .base import PlasticityModel, StressUpdate
from .tensors import I_DEV, ONE_ONE

SQ6 = np.sqrt(6.0)
SQ32 = np.sqrt(1.5)


class DruckerPrager(PlasticityModel):
    """Per-point ``friction`` = eta (dimensionless) and ``dilatancy`` = beta (dimensionless)."""

    friction_name = "friction eta"
    dilatancy_name = "dilatancy beta"

    def yield_function(self, stress, friction):
        """F = q + eta p [Pa] (p tension positive)."""
        s = np.asarray(stress, float)
        p = (s[:, 0] + s[:, 1] + s[:, 2]) / 3.0
        d = s.copy()
        d[:, :3] -= p[:, None]
        return SQ32 * np.sqrt(np.einsum("ij,ij->i", d, d)) + np.asarray(friction) * p

    def integrate(self, stress_n, deps, friction, dilatancy, tangent=True) -> StressUpdate:
        el = self.elastic
        K, G = el.K, el.G
        stress_n, deps, n, eta, beta = self._inputs(stress_n, deps, friction, dilatancy)
        A = 3.0 * G + K * eta * beta
        if np.any(A <= 0):
            raise ParameterError(
                "3G + K eta beta must be positive (a contractive beta too negative for this friction); "
                f"min value {A.min():g} Pa")
        stress = np.empty((n, 6))
        deps_p = np.empty((n, 6))
        dgam = np.empty(n)
        plastic = np.empty(n, bool)
        apex = np.empty(n, bool)
        Ct = np.empty((n, 6, 6)) if tangent else None
        # the batch is processed in blocks whose temporaries stay in cache; numpy work is done
        # component-major, (6, block) arrays, so that every ufunc runs a long contiguous inner loop
        m = max(1, min(_BLOCK, n))
        work = _Work(m, tangent)
        for lo in range(0, n, m):
            hi = min(lo + m, n)
            _dp_block(K, G, el.S, stress_n[lo:hi], deps[lo:hi], eta[lo:hi], beta[lo:hi], A[lo:hi],
                      work, stress[lo:hi], deps_p[lo:hi], dgam[lo:hi], plastic[lo:hi], apex[lo:hi],
                      None if Ct is None else Ct[lo:hi])
        return StressUpdate(stress, Ct, deps_p, dgam, plastic, apex)


def _dev(v):
    out = v.copy()
    out[:, :3] -= ((v[:, 0] + v[:, 1] + v[:, 2]) / 3.0)[:, None]
    return out


#: points per block: the (6, 6, block) tangent work array and the (6, block) ones stay in the L2 cache
_BLOCK = 4096


class _Work:
    """Scratch arrays of one block, reused from block to block (sliced for the last, shorter one)."""

    def __init__(self, m, tangent):
        self.m = m
        self.s = np.empty((6, m))     # trial deviator s_tr
        self.x = np.empty((6, m))     # scratch
        self.T = np.empty((6, 6, m)) if tangent else None
        self.coef = np.empty((5, m)) if tangent else None

    def get(self, k):
        if k == self.m:
            return self.s, self.x, self.T, self.coef
        return (self.s[:, :k], self.x[:, :k], None if self.T is None else self.T[:, :, :k],
                None if self.coef is None else self.coef[:, :k])


# Numeric kernel, longer than 80 lines on purpose: one pass over a block of points with preallocated work
# arrays and in-place writes into the caller's views (the return map of every Gauss point each Newton
# iteration; split into functions it would allocate temporaries per call; timed by bench_return_maps.py).
def _dp_block(K, G, S, sn, de, eta, beta, A, work, o_stress, o_deps_p, o_dgam, o_plastic, o_apex, o_C):
    """Drucker-Prager return of one block of points (arrays (k, 6) and (k,)), written into the o_* views.
    (A numeric kernel kept in one piece, over 80 lines on purpose: the smooth, apex and tangent branches share
    the block's work arrays in place; split, each part would copy them.)

    Smooth points scale the trial deviator by q/q_tr = 1 - 3G dg/q_tr and shift p by -K beta dg;
    elastic points keep the trial state; apex points go to zero.
    """
    k = sn.shape[0]
    s, x, T, coef = work.get(k)
    snT, deT = sn.T, de.T
    dv = deT[0] + deT[1]
    dv += deT[2]
    p_tr = snT[0] + snT[1]
    p_tr += snT[2]
    p_tr *= 1.0 / 3.0                                   # p_n
    # s_tr = dev(sigma_n) + 2G dev(deps)
    np.multiply(deT, 2.0 * G, out=s)
    s += snT
    s[:3] -= p_tr + (2.0 * G / 3.0) * dv
    p_tr += K * dv
    np.multiply(s, s, out=x)
    ns = np.add.reduce(x, axis=0)
    np.sqrt(ns, out=ns)
    q_tr = SQ32 * ns
    F_tr = eta * p_tr
    F_tr += q_tr
    # relative tolerance on the yield test, scaled by the stress level
    scale = np.abs(p_tr)
    np.maximum(scale, q_tr, out=scale)
    scale += 1e-300
    scale *= 1e-12
    plastic = np.greater(F_tr, scale, out=o_plastic)
    any_plastic = plastic.any()
    if any_plastic:
        dgamma = np.divide(F_tr, A, out=F_tr)
        dgamma[~plastic] = 0.0
        q = q_tr - 3.0 * G * dgamma
        apex = np.logical_and(plastic, q < 0.0, out=o_apex)
        any_apex = apex.any()
        smooth = plastic & ~apex if any_apex else plastic
        dg = o_dgam                                     # smooth multiplier, 0 elsewhere
        np.copyto(dg, dgamma)
        if any_apex:
            dg[apex] = 0.0
        inv_ns = np.divide(1.0, ns, out=np.zeros(k), where=smooth)   # smooth => q_tr > 0
        r = dg * inv_ns                                 # dg / |s_tr|
        fac = 1.0 - (3.0 * G / SQ32) * r                # = q / q_tr on the cone, 1 if elastic
        pnew = p_tr - K * beta * dg
        if any_apex:
            fac[apex] = 0.0
            pnew[apex] = 0.0
    else:
        o_apex[:] = False
        o_dgam[:] = 0.0
        any_apex = False
        pnew = p_tr
    # stress
    if any_plastic:
        np.multiply(s, fac, out=x)
        x[:3] += pnew
    else:
        np.copyto(x, s)
        x[:3] += p_tr
    np.copyto(o_stress.T, x)
    # plastic strain increment, closed form on the cone: dg (sqrt(3/2) n + beta/3 1)
    if any_plastic:
        np.multiply(s, SQ32 * r, out=x)
        x[:3] += beta * dg * (1.0 / 3.0)
        np.copyto(o_deps_p.T, x)
        if any_apex:
            # apex: deps - S (0 - sigma_n)
            idx = np.nonzero(apex)[0]
            ep = de[idx] + sn[idx] @ S.T
            o_deps_p[idx] = ep
            e = _dev(ep)
            dg[idx] = np.sqrt(2.0 / 3.0) * np.sqrt(np.einsum("ij,ij->i", e, e))
    else:
        o_deps_p[:] = 0.0
    if o_C is None:
        return
    if not any_plastic:
        o_C[:] = 2.0 * G * I_DEV + K * ONE_ONE
        return
    # consistent tangent with per-point coefficients (verification.md); the elastic C is the same
    # form with a = 2G, b = c = 0, e = K:
    #   C = a I + (e - a/3) 1(x)1 + b n(x)n - c (eta n(x)1 + beta 1(x)n)
    # a = 2G(1 - 3G dg/q_tr), b = 6G^2 (dg/q_tr - 1/A), c = sqrt6 G K / A, e = K (1 - K eta beta / A)
    invA = np.divide(1.0, A, out=np.zeros(k), where=smooth)
    rq = r * (1.0 / SQ32)                               # dg / q_tr
    a = 1.0 - 3.0 * G * rq
    a *= 2.0 * G
    b = rq - invA
    b *= 6.0 * G * G
    c = (SQ6 * G * K) * invA
    # n = s_tr / |s_tr|: the normalisation goes into the coefficients
    inv_ns *= inv_ns
    np.multiply(b, inv_ns, out=coef[0])                 # s (x) s
    np.sqrt(inv_ns, out=inv_ns)
    c *= inv_ns
    np.multiply(c, eta, out=coef[1])                    # s (x) 1
    np.multiply(c, beta, out=coef[2])                   # 1 (x) s
    e = eta * beta
    e *= invA
    e *= K
    np.subtract(1.0, e, out=e)
    e *= K
    np.subtract(e, a * (1.0 / 3.0), out=coef[3])        # 1 (x) 1
    coef[4] = a                                         # I
    _assemble(s, coef, T, x)
    np.copyto(o_C.transpose(1, 2, 0), T)
    if any_apex:
        o_C[apex] = 0.0


def _assemble(s, coef, T, u):
    """T_ij = s_i (k0 s_j - k1 1_j) - k2 1_i s_j + k3 1_i 1_j + k4 delta_ij, component-major (6, 6, k).

    ``s`` (6, k), ``coef`` (5, k) = (k0, k1, k2, k3, k4), ``u`` (6, k) scratch.
    """
    k0, k1, k2, k3, k4 = coef
    np.multiply(s, k0, out=u)
    u[:3] -= k1                                         # u = k0 s - k1 1
    np.multiply(s[:, None, :], u[None, :, :], out=T)    # s (x) u
    np.multiply(s, k2, out=u)
    T[:3] -= u[None, :, :]                              # - k2 1 (x) s
    T[:3, :3] += k3                                     # + k3 1 (x) 1
    for i in range(6):
        T[i, i] += k4
