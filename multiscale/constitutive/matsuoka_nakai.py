"""Three-invariant cohesionless Matsuoka-Nakai, non-associative (Andrade & Tu 2009, eqs. 2.12-2.13).

Units and signs: Pa, tension positive on input and output. Internally the return map works on the
*compressive* principal stresses ``x = -eig(sigma)`` (all positive inside the cone), with the mean
``P = (x1 + x2 + x3)/3`` and the deviator ``s = x - P 1``, ``d = s/|s|`` its unit direction.

Yield surface. Matsuoka-Nakai ``I1 I2' / I3 = alpha``, ``alpha = 9 + 8 tan^2 phi`` (verification.md),
written in the equivalent radial form (same zero set, degree one, defined everywhere off the axis)

    F(x) = |s| - rho_phi(d) P

where ``rho(d)`` is the radius of the deviatoric section at unit mean stress in direction ``d``.
On the section ``y = 1 + rho d`` the invariants are ``I1 = 3``, ``I2' = 3 - rho^2/2`` and
``I3 = 1 - rho^2/2 + rho^3 delta`` with ``delta = d1 d2 d3``, so rho is the smallest positive root of

    h(rho) = -alpha delta rho^3 + (alpha - 3)/2 rho^2 - (alpha - 9) = 0.

Plastic potential (Remark 5). G is the Matsuoka-Nakai function of the dilatancy angle psi, shifted
along the hydrostatic axis by the apparent cohesion ``c`` that makes it pass through the current stress:
``G(x) = MN_psi(x + c 1)`` with ``MN_psi(x + c 1) = 0``. A hydrostatic shift keeps the deviatoric
direction, so ``c = P (|s| / rho_psi(d) - 1)`` and the flow direction is the normal of the psi-cone
at the point of the same Lode direction:

    mu(d) = d - (rho_psi/3) 1 - rho_psi kappa_psi P_d grad(delta),   kappa = alpha / ((alpha-3) - 3 alpha delta rho)

(``P_d = I_dev - d (x) d``). It is used normalised, ``m = mu/|mu|``; its volumetric part ``-rho_psi/3``
makes the flow dilatant, and at psi = 0 it reduces to ``m = d`` (isochoric) without any special case.
A negative psi (contraction) reflects the volumetric part of the psi = |psi| direction, as a negative
beta does in Drucker-Prager. In triaxial compression the flow gives ``d eps_v^p / d eps_s^p =
6 sin psi / (3 - sin psi)``, the Drucker-Prager beta of the compression meridian.

Return map (perfect plasticity within the step): in principal space ``x = x_tr - dlam D m(x)``,
``F(x) = 0``, solved by a batched Newton on (x, dlam) with a backtracking line search. Trial states
beyond the apex return to ``sigma = 0``: the exact test is that the elastic trial strain lies in the
normal cone of the potential at the apex (exact for psi >= 0). With contractive flow (psi < 0) a trial
state that has no admissible cone return (tensile mean stress, or a negative multiplier) also goes to the
apex, which is what Drucker-Prager's closed form does when ``q_tr - 3 G dgamma < 0``. The consistent tangent is the principal-space derivative plus
the spectral (eigenvector rotation) terms, with the limit used for repeated eigenvalues.
"""
from __future__ import annotations

import numpy as np

from ..errors import ConvergenceError
from .base import PlasticityModel, StressUpdate
from .tensors import MANDEL_PAIRS, SQ2, from_mandel

_FACT = np.array([1.0, 1.0, 1.0, SQ2, SQ2, SQ2])
_IDEV3 = np.eye(3) - 1.0 / 3.0
_ONE3 = np.ones(3)
#: relative tolerance of the local Newton (on |R| / |x_tr|)
LOCAL_TOL = 1e-12
LOCAL_MAXIT = 60


def mn_alpha(phi):
    return 9.0 + 8.0 * np.tan(phi) ** 2


def section_radius(delta, alpha):
    """Radius rho of the MN deviatoric section at unit mean stress and d rho / d delta.

    delta = d1 d2 d3 of the unit deviatoric direction (in [-1/(3 sqrt 6), 1/(3 sqrt 6)]), alpha >= 9.
    Returns (rho, kappa) with kappa = (d rho/d delta) / rho^2, finite as alpha -> 9.
    """
    shape = np.shape(delta)
    delta = np.asarray(delta, float).ravel()
    alpha = np.broadcast_to(np.asarray(alpha, float), shape).ravel()
    b = 0.5 * (alpha - 3.0)
    c0 = alpha - 9.0
    rho = np.sqrt(np.maximum(c0, 0.0) / b)
    live = c0 > 0
    for _ in range(40):
        if not live.any():
            break
        r = rho[live]
        a, d_, bb, cc = alpha[live], delta[live], b[live], c0[live]
        h = (-a * d_ * r + bb) * r * r - cc
        dh = (-3.0 * a * d_ * r + 2.0 * bb) * r
        step = h / dh
        rho[live] = r - step
        done = np.abs(step) <= 1e-14 * r  # quadratic: the next step would be ~1e-28
        idx = np.nonzero(live)[0]
        live[idx[done]] = False
    kappa = alpha / ((alpha - 3.0) - 3.0 * alpha * delta * rho)
    return rho.reshape(shape), kappa.reshape(shape)


_SQ23 = np.sqrt(2.0 / 3.0)


def _dir(theta):
    """Unit deviatoric principal direction at polar angle theta in the deviatoric plane, (n, 3)."""
    return _SQ23 * np.stack([np.cos(theta), np.cos(theta - 2 * np.pi / 3), np.cos(theta + 2 * np.pi / 3)], 1)


def _support(e, ne, alpha):
    """Support function max_d rho(d) (e . d) of the MN section (unit mean stress) in direction e.

    The section is convex and contains the origin, so along the boundary rho(theta) cos(theta - theta_e)
    is unimodal within +-90 degrees of theta_e: a golden-section search finds the maximum.
    """
    u = e / ne[:, None]
    # polar angle of u in the basis of _dir: u = cos(t) _dir(0) + sin(t) _dir(pi/2)
    th_e = np.arctan2(u @ _dir(np.array([np.pi / 2]))[0], u @ _dir(np.array([0.0]))[0])

    def h(t):
        d = _dir(t)
        rho, _ = section_radius(d[:, 0] * d[:, 1] * d[:, 2], alpha)
        return rho * np.einsum("ni,ni->n", d, e)

    g = (np.sqrt(5.0) - 1.0) / 2.0
    a, b = th_e - np.pi / 2, th_e + np.pi / 2
    c, d = b - g * (b - a), a + g * (b - a)
    hc, hd = h(c), h(d)
    for _ in range(40):  # interval shrinks to 0.618^40 * pi ~ 1e-8 rad
        left = hc > hd
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        c_new = b - g * (b - a)
        d_new = a + g * (b - a)
        c, d = c_new, d_new
        hc, hd = h(c), h(d)
    return np.maximum(hc, hd)


def _grad_delta(d):
    return np.stack([d[:, 1] * d[:, 2], d[:, 0] * d[:, 2], d[:, 0] * d[:, 1]], axis=1)


def _normal(d, alpha, want_jac):
    """Cone normal mu(d) = d - rho/3 1 - rho kappa P_d grad delta, and d mu / d d (n,3,3)."""
    delta = d[:, 0] * d[:, 1] * d[:, 2]
    rho, kappa = section_radius(delta, alpha)
    g = _grad_delta(d)
    dg = np.einsum("ni,ni->n", d, g)  # = 3 delta
    Pg = g - dg[:, None] * d
    Pg -= Pg.mean(axis=1, keepdims=True)  # g's isotropic part removed (I_dev)
    mu = d - (rho / 3.0)[:, None] - (rho * kappa)[:, None] * Pg
    if not want_jac:
        return mu, rho, kappa, None
    n = d.shape[0]
    rp = kappa * rho * rho                   # d rho / d delta
    dkap = 3.0 * kappa * kappa * (rho + delta * rp)  # d kappa / d delta
    Hd = np.zeros((n, 3, 3))
    Hd[:, 0, 1] = Hd[:, 1, 0] = d[:, 2]
    Hd[:, 0, 2] = Hd[:, 2, 0] = d[:, 1]
    Hd[:, 1, 2] = Hd[:, 2, 1] = d[:, 0]
    Pd = _IDEV3[None] - d[:, :, None] * d[:, None, :]
    J = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    J -= (rp / 3.0)[:, None, None] * g[:, None, :]
    coef = kappa * rp + rho * dkap
    J -= coef[:, None, None] * Pg[:, :, None] * g[:, None, :]
    # d(P_d g) = P_d Hd dd - (3 delta) dd - d (g . dd), then I_dev applied
    dPg = Pd @ Hd - dg[:, None, None] * np.eye(3)[None] \
        - d[:, :, None] * g[:, None, :]
    dPg -= dPg.mean(axis=1, keepdims=True)
    J -= (rho * kappa)[:, None, None] * dPg
    return mu, rho, kappa, J


class MatsuokaNakai(PlasticityModel):
    """Per-point ``friction`` = phi and ``dilatancy`` = psi, both in **radians**."""

    friction_name = "friction angle phi"
    dilatancy_name = "dilatancy angle psi"

    def check_parameters(self, friction, dilatancy):
        f, d = super().check_parameters(friction, dilatancy)
        from ..errors import ParameterError
        if np.any(f >= np.pi / 2) or np.any(np.abs(d) >= np.pi / 2):
            raise ParameterError("friction and dilatancy angles must be below pi/2 rad (90 deg); "
                                 "Matsuoka-Nakai angles are in radians inside the package")
        return f, d

    # -- yield function and flow, on compressive principal values --------------------------------
    @staticmethod
    def _split(x):
        P = x.mean(axis=1)
        s = x - P[:, None]
        ns = np.sqrt(np.einsum("ni,ni->n", s, s))
        d = np.zeros_like(s)
        np.divide(s, ns[:, None], out=d, where=ns[:, None] > 0)
        d[ns == 0] = np.array([2.0, -1.0, -1.0]) / np.sqrt(6.0)  # any direction on the axis
        return P, s, ns, d

    def yield_function(self, stress, friction):
        """F = |s| - rho_phi(d) P [Pa] on the compressive principal stresses (F <= 0 admissible)."""
        x = -np.linalg.eigvalsh(from_mandel(np.asarray(stress, float)))
        P, _, ns, d = self._split(x)
        rho, _ = section_radius(d[:, 0] * d[:, 1] * d[:, 2], mn_alpha(np.asarray(friction, float)))
        return ns - rho * P

    def flow_direction(self, x, psi, want_jac=False):
        """Unit flow direction m (compressive principal space) and dm/dx (n,3,3) at principal x."""
        P, s, ns, d = self._split(x)
        mu, _, _, Jd = _normal(d, mn_alpha(np.abs(psi)), want_jac)
        neg = psi < 0
        if np.any(neg):  # reflect the volumetric part for contraction
            mu[neg] -= (2.0 / 3.0) * mu[neg].sum(axis=1, keepdims=True)
            if want_jac:
                Jd[neg] = Jd[neg] - (2.0 / 3.0) * Jd[neg].sum(axis=1, keepdims=True)
        nm = np.sqrt(np.einsum("ni,ni->n", mu, mu))
        m = mu / nm[:, None]
        if not want_jac:
            return m, None
        Pd = _IDEV3[None] - d[:, :, None] * d[:, None, :]
        dmu_dx = Jd @ Pd / np.where(ns > 0, ns, 1.0)[:, None, None]
        proj = np.eye(3)[None] - m[:, :, None] * m[:, None, :]
        return m, proj @ dmu_dx / nm[:, None, None]

    def _yield_and_grad(self, x, alpha):
        P, s, ns, d = self._split(x)
        mu, rho, kappa, _ = _normal(d, alpha, False)
        # grad F = d - rho/3 1 - P rho' P_d g / |s|, with rho' = kappa rho^2
        delta = d[:, 0] * d[:, 1] * d[:, 2]
        g = _grad_delta(d)
        Pg = g - (3.0 * delta)[:, None] * d
        Pg -= Pg.mean(axis=1, keepdims=True)
        fac = P * kappa * rho * rho / np.where(ns > 0, ns, 1.0)
        grad = d - (rho / 3.0)[:, None] - fac[:, None] * Pg
        return ns - rho * P, grad

    # -- apex test -------------------------------------------------------------------------------
    def _apex(self, eps_c, psi):
        """True where the elastic trial strain (compressive principal) lies in the potential's apex cone."""
        # The normal-cone test is exact for dilatant or isochoric flow (psi >= 0). With contractive flow
        # a compressive trial state may admit both a cone return and an apex return (non-associative
        # flow loses uniqueness); the cone return is taken when it exists (see integrate), so here only
        # tensile trial states go to the apex: contractive flow from them makes the state more tensile,
        # no cone return exists, and the cohesionless material carries no load (as in Drucker-Prager).
        neg = psi < 0
        e = eps_c.copy()
        tr = e.sum(axis=1)
        ed = e - tr[:, None] / 3.0
        ne = np.sqrt(np.einsum("ni,ni->n", ed, ed))
        alpha = mn_alpha(np.abs(psi))
        dmax = 1.0 / (3.0 * np.sqrt(6.0))
        r_hi, _ = section_radius(np.full_like(tr, dmax), alpha)
        r_lo, _ = section_radius(np.full_like(tr, -dmax), alpha)
        rmax, rmin = np.maximum(r_hi, r_lo), np.minimum(r_hi, r_lo)
        apex = np.where(neg, tr <= 0.0, tr + rmax * ne <= 0.0)
        unsure = ~neg & ~apex & (tr + rmin * ne <= 0.0)
        if np.any(unsure):
            idx = np.nonzero(unsure)[0]
            apex[idx] = _support(ed[idx], ne[idx], alpha[idx]) + tr[idx] <= 0.0
        return apex

    # -- the return map --------------------------------------------------------------------------
    def integrate(self, stress_n, deps, friction, dilatancy, tangent=True) -> StressUpdate:
        el = self.elastic
        K, G, lam = el.K, el.G, el.lame
        stress_n = np.asarray(stress_n, float)
        deps = np.asarray(deps, float)
        n = stress_n.shape[0]
        phi, psi = self.check_parameters(friction, dilatancy)
        phi = np.broadcast_to(phi, (n,)).copy()
        psi = np.broadcast_to(psi, (n,)).copy()
        D = lam * np.ones((3, 3)) + 2.0 * G * np.eye(3)
        Dinv = np.linalg.inv(D)

        sig_tr = stress_n + deps @ el.C.T
        w, V = np.linalg.eigh(from_mandel(sig_tr))       # tension-positive principal, ascending
        x_tr = -w                                          # compressive principal
        alpha_phi = mn_alpha(phi)
        F_tr, _ = self._yield_and_grad(x_tr, alpha_phi)
        scale = np.abs(x_tr).max(axis=1) + 1e-300
        plastic = F_tr > 1e-12 * scale

        x = x_tr.copy()
        dlam = np.zeros(n)
        apex = np.zeros(n, bool)
        iters = 0
        Jinv = None
        pidx = np.nonzero(plastic)[0]
        if pidx.size:
            a_idx = self._apex(x_tr[pidx] @ Dinv.T, psi[pidx])
            apex[pidx[a_idx]] = True
            sidx = pidx[~a_idx]
            if sidx.size:
                xs, dls, Jinv, iters, bad = self._newton(x_tr[sidx], alpha_phi[sidx], psi[sidx], D)
                # contractive flow without an admissible cone return (the multiplier would be negative or
                # the state tensile): the apex, exactly where Drucker-Prager's closed form gives q < 0
                none = (psi[sidx] < 0) & (bad | (dls < 0) | (xs.mean(axis=1) <= 0))
                bad &= ~none
                if np.any(none):
                    apex[sidx[none]] = True
                if np.any(bad):
                    raise ConvergenceError(
                        f"Matsuoka-Nakai local Newton did not converge at {int(bad.sum())} of {sidx.size} "
                        f"plastic points in {LOCAL_MAXIT} iterations (largest trial stress "
                        f"{np.abs(x_tr[sidx][bad]).max():.3g} Pa). Reduce the load step.")
                x[sidx], dlam[sidx] = xs, dls
                pos_ok = xs.mean(axis=1) > 0
                if not np.all(pos_ok):
                    apex[sidx[~pos_ok]] = True
            x[apex] = 0.0

        # back to Mandel tensors
        sig_p = -x
        M, N = _eigproj(V)
        stress = _spectral_compose(sig_p, M)
        stress[~plastic] = sig_tr[~plastic]
        deps_p = deps - (stress - stress_n) @ el.S.T
        deps_p[~plastic] = 0.0
        e = deps_p.copy()
        e[:, :3] -= e[:, :3].mean(axis=1, keepdims=True)
        dgamma = np.sqrt(2.0 / 3.0) * np.sqrt(np.einsum("ij,ij->i", e, e))

        Ct = None
        if tangent:
            Ct = np.empty((n, 6, 6))
            Ct[:] = el.C
            smooth = plastic & ~apex
            if np.any(smooth):
                # principal block: d x / d x_tr = Jinv[:3,:3]; d x_tr/d eps_c = D
                loc = np.nonzero(smooth[sidx])[0]
                a = Jinv[loc, :3, :3] @ D
                ii = sidx[loc]
                Ct[ii] = _spectral_tangent(a, sig_p[ii], -x_tr[ii], M[ii], N[ii], 2.0 * G)
            Ct[apex] = 0.0
        return StressUpdate(stress, Ct, deps_p, dgamma, plastic, apex, iters)

    def _newton(self, x_tr, alpha_phi, psi, D):
        """Batched local Newton on (x, E*dlam). Returns x, dlam, J^-1 (n,4,4), iterations, failed mask."""
        n = x_tr.shape[0]
        E = self.elastic.E
        G = self.elastic.G
        K = self.elastic.K
        P, s, ns, d = self._split(x_tr)
        # predictor: the Drucker-Prager-like closed form with the cone radius and the flow of the trial
        # Lode direction (exact when the return keeps the Lode angle, as on both meridians)
        rho, _ = section_radius(d[:, 0] * d[:, 1] * d[:, 2], alpha_phi)
        mu, rho_psi, _, _ = _normal(d, mn_alpha(np.abs(psi)), False)
        sgn = np.where(psi < 0, -1.0, 1.0)
        nmu = np.sqrt(np.einsum("ni,ni->n", mu, mu))
        dl = (ns - rho * P) / (2.0 * G + sgn * K * rho * rho_psi)
        P0 = P + sgn * K * rho_psi * dl
        r0 = np.maximum(ns - 2.0 * G * dl, 0.0)
        x = P0[:, None] + r0[:, None] * d
        z = dl * nmu * E                                  # E * dlam
        ref = np.sqrt(np.einsum("ni,ni->n", x_tr, x_tr)) + 1e-300

        def residual(x, z):
            m, dm = self.flow_direction(x, psi, want_jac=True)
            Dm = m @ D.T
            R1 = x - x_tr + (z / E)[:, None] * Dm
            F, gF = self._yield_and_grad(x, alpha_phi)
            return np.concatenate([R1, F[:, None]], axis=1), m, dm, Dm, gF

        R, m, dm, Dm, gF = residual(x, z)
        live = np.ones(n, bool)
        Jinv = np.zeros((n, 4, 4))
        it = 0
        for it in range(1, LOCAL_MAXIT + 1):
            J = np.zeros((n, 4, 4))
            J[:, :3, :3] = np.eye(3)[None] + (z / E)[:, None, None] * D @ dm
            J[:, :3, 3] = Dm / E
            J[:, 3, :3] = gF
            li = np.nonzero(live)[0]
            dz = -np.linalg.solve(J[li], R[li][:, :, None])[:, :, 0]
            # backtracking on the residual norm
            r0 = np.linalg.norm(R[li], axis=1)
            t = np.ones(li.size)
            todo = np.arange(li.size)          # points whose step is not yet accepted
            for _ in range(12):
                g = li[todo]
                xn = x[g] + t[todo, None] * dz[todo, :3]
                zn = z[g] + t[todo] * dz[todo, 3]
                Rn, mn, dmn, Dmn, gFn = self._res_sub(xn, zn, x_tr[g], alpha_phi[g], psi[g], D, E)
                rn = np.linalg.norm(Rn, axis=1)
                # accept a decrease, or anything already at round-off level
                worse = ~(rn < r0[todo] * (1 - 1e-4 * t[todo])) & (rn > 1e-10 * ref[g])
                ok = ~worse
                go = g[ok]
                x[go], z[go] = xn[ok], zn[ok]
                R[go], m[go], dm[go], Dm[go], gF[go] = Rn[ok], mn[ok], dmn[ok], Dmn[ok], gFn[ok]
                todo = todo[worse]
                if todo.size == 0:
                    break
                t[todo] *= 0.5
            if todo.size:  # line search exhausted: take the last (smallest) step anyway
                g = li[todo]
                x[g], z[g] = xn[worse], zn[worse]
                R[g], m[g], dm[g], Dm[g], gF[g] = Rn[worse], mn[worse], dmn[worse], Dmn[worse], gFn[worse]
            conv = (np.linalg.norm(R[li], axis=1) <= LOCAL_TOL * ref[li]) & \
                   (np.abs(t[:, None] * dz[:, :3]).max(axis=1) <= 1e-8 * ref[li])
            live[li[conv]] = False
            if not live.any():
                break
        # Jacobian at the solution, for the consistent tangent
        J = np.zeros((n, 4, 4))
        J[:, :3, :3] = np.eye(3)[None] + (z / E)[:, None, None] * D @ dm
        J[:, :3, 3] = Dm / E
        J[:, 3, :3] = gF
        Jinv = np.linalg.inv(J)
        return x, z / E, Jinv, it, live

    def _res_sub(self, x, z, x_tr, alpha_phi, psi, D, E):
        m, dm = self.flow_direction(x, psi, want_jac=True)
        Dm = m @ D.T
        R1 = x - x_tr + (z / E)[:, None] * Dm
        F, gF = self._yield_and_grad(x, alpha_phi)
        return np.concatenate([R1, F[:, None]], axis=1), m, dm, Dm, gF

    def plastic_dilatancy_ratio(self, stress, psi):
        """d eps_v^p / d eps_s^p of the flow rule at ``stress`` (n,6) for dilatancy angle psi [rad].

        Positive for dilation. In triaxial compression it equals 6 sin psi / (3 - sin psi).
        """
        x = -np.linalg.eigvalsh(from_mandel(np.asarray(stress, float)))
        psi = np.broadcast_to(np.asarray(psi, float), (x.shape[0],))
        m, _ = self.flow_direction(x, psi)
        tr = m.sum(axis=1)
        dv = m - tr[:, None] / 3.0
        return -tr / (np.sqrt(2.0 / 3.0) * np.sqrt(np.einsum("ni,ni->n", dv, dv)))


def plastic_dilatancy_ratio(stress, psi):
    """Module-level convenience: see :meth:`MatsuokaNakai.plastic_dilatancy_ratio` (elastic constants unused)."""
    return MatsuokaNakai(1.0, 0.0).plastic_dilatancy_ratio(stress, psi)


def _eigproj(V):
    """Mandel eigenprojectors M_a (n,3,6) and unit shear bases N_ab (n,3,6) for (0,1),(0,2),(1,2)."""
    i = np.array([p[0] for p in MANDEL_PAIRS])
    j = np.array([p[1] for p in MANDEL_PAIRS])
    Vi, Vj = V[:, i, :], V[:, j, :]                     # (n, 6, 3): components i, j of each eigenvector
    M = (Vi * Vj * _FACT[None, :, None]).transpose(0, 2, 1)
    a = np.array([0, 0, 1])
    b = np.array([1, 2, 2])
    N = ((Vi[:, :, a] * Vj[:, :, b] + Vi[:, :, b] * Vj[:, :, a]) * (_FACT / SQ2)[None, :, None]).transpose(0, 2, 1)
    return M, N


def _spectral_compose(vals, M):
    return np.einsum("na,nak->nk", vals, M)


def _spectral_tangent(a, sig, sig_tr, M, N, twoG):
    """C = sum a_ij M_i (x) M_j + sum_{i<j} (s_i - s_j)/(e_i - e_j) N_ij (x) N_ij.

    The trial strain gaps are (sig_tr_i - sig_tr_j)/(2G); for (nearly) repeated trial eigenvalues the
    ratio takes its limit (a_ii - a_ij + a_jj - a_ji)/2.
    """
    Mt = M.transpose(0, 2, 1)
    C = Mt @ a @ M
    scale = np.abs(sig_tr).max(axis=1) + 1e-300
    ratio = np.empty((a.shape[0], 3))
    for q, (i, j) in enumerate(((0, 1), (0, 2), (1, 2))):
        gap = sig_tr[:, i] - sig_tr[:, j]
        close = np.abs(gap) <= 1e-9 * scale
        ratio[:, q] = np.where(close, 0.5 * (a[:, i, i] - a[:, i, j] + a[:, j, j] - a[:, j, i]),
                               twoG * (sig[:, i] - sig[:, j]) / np.where(close, 1.0, gap))
    C += N.transpose(0, 2, 1) @ (ratio[:, :, None] * N)
    return C
