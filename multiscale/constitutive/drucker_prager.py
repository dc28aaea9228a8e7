"""Two-invariant cohesionless Drucker-Prager, non-associative (Andrade & Tu 2009, eqs. 2.4-2.8, Box 1).

Tension positive, Pa. With the mean stress ``p = tr(sigma)/3`` (negative in compression) and
``q = sqrt(3/2)|s|``:

    yield       F = q + eta p <= 0          (eta = mu, the friction)
    potential   G = q + beta p              (beta, the dilatancy, > 0 dilates)

Perfect plasticity within a step: the return is closed form. With trial ``sigma_tr``,
``dgamma = F_tr / (3G + K eta beta)``, ``q = q_tr - 3 G dgamma``, ``p = p_tr - K beta dgamma``;
if ``q_tr - 3 G dgamma < 0`` the state returns to the apex, ``sigma = 0``. The plastic strain
increment is ``dgamma (sqrt(3/2) n + beta/3 1)``: ``d eps_v^p = beta dgamma``, ``d eps_s^p = dgamma``.
"""
from __future__ import annotations

import numpy as np

from ..errors import ParameterError
from .base import PlasticityModel, StressUpdate
from .tensors import ONE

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
        stress_n = np.asarray(stress_n, float)
        deps = np.asarray(deps, float)
        n = stress_n.shape[0]
        eta, beta = self.check_parameters(friction, dilatancy)
        eta = np.broadcast_to(eta, (n,))
        beta = np.broadcast_to(beta, (n,))
        A = 3.0 * G + K * eta * beta
        if np.any(A <= 0):
            raise ParameterError(
                "3G + K eta beta must be positive (a contractive beta too negative for this friction); "
                f"min value {A.min():g} Pa")

        # trial state
        dv = deps[:, 0] + deps[:, 1] + deps[:, 2]
        p_tr = (stress_n[:, 0] + stress_n[:, 1] + stress_n[:, 2]) / 3.0 + K * dv
        s_tr = _dev(stress_n) + 2.0 * G * _dev(deps)
        ns = np.sqrt(np.einsum("ij,ij->i", s_tr, s_tr))
        q_tr = SQ32 * ns
        F_tr = q_tr + eta * p_tr
        # relative tolerance on the yield test, scaled by the stress level
        scale = np.maximum(np.abs(p_tr), q_tr) + 1e-300
        plastic = F_tr > 1e-12 * scale
        dgamma = np.where(plastic, F_tr / A, 0.0)
        q = q_tr - 3.0 * G * dgamma
        apex = plastic & (q < 0.0)
        smooth = plastic & ~apex

        nvec = np.zeros_like(s_tr)
        np.divide(s_tr, ns[:, None], out=nvec, where=ns[:, None] > 0)

        stress = s_tr.copy()
        stress[:, :3] += p_tr[:, None]
        if np.any(smooth):
            fac = np.where(smooth, q / np.where(q_tr > 0, q_tr, 1.0), 1.0)
            p = p_tr - K * beta * dgamma
            stress = s_tr * fac[:, None]
            stress[:, :3] += np.where(smooth, p, p_tr)[:, None]
        stress[apex] = 0.0

        # plastic strain increment: deps - S (sigma - sigma_n)
        deps_p = deps - (stress - stress_n) @ el.S.T
        deps_p[~plastic] = 0.0
        dgam = np.where(smooth, dgamma, 0.0)
        if np.any(apex):
            e = _dev(deps_p[apex])
            dgam[apex] = np.sqrt(2.0 / 3.0) * np.sqrt(np.einsum("ij,ij->i", e, e))

        Ct = None
        if tangent:
            Ct = np.empty((n, 6, 6))
            Ct[:] = el.C
            idx = np.nonzero(smooth)[0]
            if idx.size:
                Ct[idx] = _dp_tangent(K, G, eta[idx], beta[idx], dgamma[idx], q_tr[idx], nvec[idx], A[idx])
            Ct[apex] = 0.0
        return StressUpdate(stress, Ct, deps_p, dgam, plastic, apex)


def _dev(v):
    out = v.copy()
    out[:, :3] -= ((v[:, 0] + v[:, 1] + v[:, 2]) / 3.0)[:, None]
    return out


def _dp_tangent(K, G, eta, beta, dgamma, q_tr, nvec, A):
    """Consistent tangent on the smooth cone (verification.md):

    C = 2G(1 - 3G dg/q_tr) I_dev + 6G^2 (dg/q_tr - 1/A) n(x)n - (sqrt6 G K/A)(eta n(x)1 + beta 1(x)n)
        + K (1 - K eta beta/A) 1(x)1
    """
    a = 2.0 * G * (1.0 - 3.0 * G * dgamma / q_tr)   # coefficient of I_dev
    b = 6.0 * G * G * (dgamma / q_tr - 1.0 / A)     # n (x) n
    c = SQ6 * G * K / A
    e = K * (1.0 - K * eta * beta / A)              # 1 (x) 1
    # n (x) (b n - c eta 1) + 1 (x) (-c beta n) + a I + (e - a/3) 1(x)1
    u = b[:, None] * nvec - (c * eta)[:, None] * ONE
    out = nvec[:, :, None] * u[:, None, :]
    out[:, :3, :] -= (c * beta)[:, None, None] * nvec[:, None, :]
    out[:, :3, :3] += (e - a / 3.0)[:, None, None]
    i = np.arange(6)
    out[:, i, i] += a[:, None]
    return out

