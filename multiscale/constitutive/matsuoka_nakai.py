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

Implementation (throughput): the batch is integrated in blocks of ``_MN_BLOCK`` points, and within a block
every array is component-major ((3, k) principal vectors, (3, 3, k) matrices) so that numpy runs long
inner loops over the points. The trial eigen-decomposition is closed form (``_eig_sym``: trigonometric
eigenvalues, Newton-refined isolated root, cross-product eigenvector, Jacobi rotation in its orthogonal
complement, robust for repeated eigenvalues); the 4x4 Newton system is solved by the Schur complement
of its 3x3 block (LAPACK on the 4x4 system where that block is ill-conditioned, near the axis); the
line search evaluates residuals only and the Jacobian is formed once per iteration at the accepted point;
the section radius Newton is warm-started from the previous iterate.
"""
from __future__ import annotations

import numpy as np

from ..errors import ConvergenceError
from .base import PlasticityModel, StressUpdate
from .tensors import MANDEL_PAIRS, SQ2, from_mandel

_IDEV3 = np.eye(3) - 1.0 / 3.0
_ONE3 = np.ones(3)
#: relative tolerance of the local Newton (on |R| / |x_tr|)
LOCAL_TOL = 1e-12
LOCAL_MAXIT = 60
#: points per block of the return map (the work arrays stay in cache)
_MN_BLOCK = 8192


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
    rho = _rho(delta, alpha, 0.5 * (alpha - 3.0), alpha - 9.0)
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
        b, c0 = 0.5 * (alpha - 3.0), alpha - 9.0
        r_hi = _rho(np.full_like(tr, dmax), alpha, b, c0)
        r_lo = _rho(np.full_like(tr, -dmax), alpha, b, c0)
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
        stress_n, deps, n, phi, psi = self._inputs(stress_n, deps, friction, dilatancy)
        if n <= _MN_BLOCK:
            return self._integrate_block(stress_n, deps, phi, psi, tangent)
        # blocks of points whose work arrays stay in cache
        stress = np.empty((n, 6))
        deps_p = np.empty((n, 6))
        dgamma = np.empty(n)
        plastic = np.empty(n, bool)
        apex = np.empty(n, bool)
        Ct = np.empty((n, 6, 6)) if tangent else None
        iters = 0
        for lo in range(0, n, _MN_BLOCK):
            hi = min(lo + _MN_BLOCK, n)
            r = self._integrate_block(stress_n[lo:hi], deps[lo:hi], phi[lo:hi], psi[lo:hi], tangent,
                                      None if Ct is None else Ct[lo:hi])
            stress[lo:hi], deps_p[lo:hi], dgamma[lo:hi] = r.stress, r.deps_p, r.dgamma
            plastic[lo:hi], apex[lo:hi] = r.plastic, r.apex
            iters = max(iters, r.iterations)
        return StressUpdate(stress, Ct, deps_p, dgamma, plastic, apex, iters)

    # Numeric kernel, longer than 80 lines on purpose: the vectorised spectral return of one block of
    # points (trial state, local Newton on the principal values, consistent tangent) shares its arrays
    # between the stages; splitting it would pass a dozen (k, 3) / (k, 3, 3) arrays between functions.
    def _integrate_block(self, stress_n, deps, phi, psi, tangent, Ct=None) -> StressUpdate:
        # A numeric kernel kept in one piece, over 80 lines on purpose: the vectorised spectral return map
        # (trial, local Newton in principal space, apex, consistent tangent) over one block of points, whose
        # stages share the block's principal arrays.
        el = self.elastic
        K, G, lam = el.K, el.G, el.lame
        n = stress_n.shape[0]
        D = lam * np.ones((3, 3)) + 2.0 * G * np.eye(3)
        Dinv = np.linalg.inv(D)

        # trial stress sigma_n + C deps with C = 2G I + lam 1 (x) 1
        sig_tr = np.multiply(deps, 2.0 * G)
        sig_tr += stress_n
        sig_tr[:, :3] += (lam * (deps[:, 0] + deps[:, 1] + deps[:, 2]))[:, None]
        w, V = _eig_sym(np.ascontiguousarray(sig_tr.T))    # tension-positive principal, ascending
        x_tr = -w                                          # compressive principal (3, n)
        alpha_phi = mn_alpha(phi)
        F_tr = _yield_cm(x_tr, alpha_phi)
        scale = np.abs(x_tr).max(axis=0) + 1e-300
        plastic = F_tr > 1e-12 * scale

        x = x_tr.copy()
        dlam = np.zeros(n)
        apex = np.zeros(n, bool)
        iters = 0
        Jx = None
        sidx = np.zeros(0, int)
        pidx = np.nonzero(plastic)[0]
        if pidx.size:
            a_idx = self._apex(x_tr[:, pidx].T @ Dinv.T, psi[pidx])
            apex[pidx[a_idx]] = True
            sidx = pidx[~a_idx]
            if sidx.size:
                xs, dls, Jx, iters, bad = _local_newton(x_tr[:, sidx], alpha_phi[sidx], psi[sidx],
                                                        el.E, G, K, lam)
                Ps = (xs[0] + xs[1] + xs[2]) / 3.0
                # contractive flow without an admissible cone return (the multiplier would be negative or
                # the state tensile): the apex, exactly where Drucker-Prager's closed form gives q < 0
                none = (psi[sidx] < 0) & (bad | (dls < 0) | (Ps <= 0))
                bad &= ~none
                if np.any(none):
                    apex[sidx[none]] = True
                if np.any(bad):
                    raise ConvergenceError(
                        f"Matsuoka-Nakai local Newton did not converge at {int(bad.sum())} of {sidx.size} "
                        f"plastic points in {LOCAL_MAXIT} iterations (largest trial stress "
                        f"{np.abs(x_tr[:, sidx][:, bad]).max():.3g} Pa). Reduce the load step.")
                x[:, sidx], dlam[sidx] = xs, dls
                pos_ok = Ps > 0
                if not np.all(pos_ok):
                    apex[sidx[~pos_ok]] = True
            x[:, apex] = 0.0

        # back to Mandel tensors: sigma = sum_a sigma_a M_a on the cone, 0 at the apex
        stress = sig_tr.copy()
        stress[apex] = 0.0
        smooth = plastic & ~apex
        ii = np.nonzero(smooth)[0]
        if ii.size:
            M, N = _mandel_projectors(V[:, :, ii])
            sig_p = -x[:, ii]
            sc = M[0] * sig_p[0]
            sc += M[1] * sig_p[1]
            sc += M[2] * sig_p[2]
            stress[ii] = sc.T
        # deps_p = deps - S (sigma - sigma_n), S = I/(2G) + (1/(9K) - 1/(6G)) 1 (x) 1
        ds = stress - stress_n
        deps_p = deps - ds * (1.0 / (2.0 * G))
        deps_p[:, :3] -= ((ds[:, 0] + ds[:, 1] + ds[:, 2]) * (1.0 / (9.0 * K) - 1.0 / (6.0 * G)))[:, None]
        deps_p[~plastic] = 0.0
        e = deps_p.copy()
        e[:, :3] -= e[:, :3].mean(axis=1, keepdims=True)
        dgamma = np.sqrt(2.0 / 3.0) * np.sqrt(np.einsum("ij,ij->i", e, e))

        if tangent:
            if Ct is None:
                Ct = np.empty((n, 6, 6))
            Ct[:] = el.C
            if ii.size:
                # principal block: d x / d x_tr (the 3x3 block of J^-1); d x_tr / d eps_c = D
                loc = np.nonzero(smooth[sidx])[0]
                Jl = Jx[:, :, loc]
                a = (2.0 * G) * Jl
                a += lam * Jl.sum(axis=1)[:, None, :]
                Ct[ii] = _spectral_tangent_cm(a, sig_p, w[:, ii], M, N, 2.0 * G).transpose(2, 0, 1)
            Ct[apex] = 0.0
        return StressUpdate(stress, Ct, deps_p, dgamma, plastic, apex, iters)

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


def psi_from_ratio(stress, ratio, tol=1e-10):
    """Matsuoka-Nakai dilatancy angle psi [rad] whose flow rule has the plastic dilatancy ratio
    ``ratio`` (d eps_v^p / d eps_s^p) at ``stress`` (n, 6); bisection on (-pi/2, pi/2), clipped."""
    stress = np.atleast_2d(np.asarray(stress, float))
    ratio = np.broadcast_to(np.asarray(ratio, float), (stress.shape[0],))
    lo = np.full(ratio.shape, -np.pi / 2 + 1e-3)
    hi = np.full(ratio.shape, np.pi / 2 - 1e-3)
    f_lo = plastic_dilatancy_ratio(stress, lo) - ratio
    f_hi = plastic_dilatancy_ratio(stress, hi) - ratio
    incr = np.mean(f_hi - f_lo) > 0          # the ratio increases with psi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        f = plastic_dilatancy_ratio(stress, mid) - ratio
        up = (f < 0) if incr else (f > 0)
        lo = np.where(up, mid, lo)
        hi = np.where(up, hi, mid)
        if np.max(hi - lo) < tol:
            break
    return 0.5 * (lo + hi)


# ------------------------------------------------------------------------------------------------
# Component-major kernels of the return map. Arrays are (3, k) for principal vectors and (3, 3, k)
# for 3x3 matrices, so that numpy runs long contiguous inner loops over the points instead of
# per-point 3-loops; the 3x3 algebra (eigen-decomposition, inverse, products) is written out.
# ------------------------------------------------------------------------------------------------

_AXIS_DIR = np.array([2.0, -1.0, -1.0]) / np.sqrt(6.0)


def _rho(delta, alpha, b, c0, rho=None):
    """Smallest positive root of h(rho) (see section_radius), all points iterated together.

    ``rho`` warm-starts the Newton iteration (a nearby Lode direction); it defaults to the delta = 0
    root. Iterates until every step is below 1e-14 rho (quadratic: the next one would be ~1e-28).
    """
    if rho is None:
        rho = np.sqrt(np.maximum(c0, 0.0) / b)
    else:
        rho = rho.copy()
    ad = alpha * delta
    for _ in range(40):
        t = ad * rho
        h = (b - t) * rho
        h *= rho
        h -= c0
        dh = (2.0 * b - 3.0 * t) * rho
        dh[dh == 0.0] = 1.0        # c0 = 0: rho = 0 is the root, h = 0
        h /= dh
        rho -= h
        np.abs(h, out=h)
        if np.all(h <= 1e-14 * rho):
            break
    return rho


# Numeric kernel, longer than 80 lines on purpose: closed-form (Cardano) eigenvalues and eigenvectors of
# many symmetric 3x3 tensors at once, with the repeated-eigenvalue branches inline (vectorised masks).
def _eig_sym(sT):
    """Eigen-decomposition of symmetric tensors given as Mandel components (6, k).
    (A numeric kernel kept in one piece, over 80 lines on purpose: the closed-form roots and the eigenvector
    cases for distinct, double and triple eigenvalues read as one derivation.)

    Returns eigenvalues ascending (3, k) and eigenvectors V (3, 3, k) with V[:, a] the a-th (unit)
    eigenvector; repeated eigenvalues get an orthonormal basis of their eigenspace.
    Closed form: trigonometric eigenvalues of the deviator, the most isolated one refined by Newton
    on the characteristic polynomial, its eigenvector by a cross product, the other two from the
    2x2 problem in its orthogonal complement (a Jacobi rotation: robust for repeated eigenvalues).
    """
    k = sT.shape[1]
    a00, a11, a22 = sT[0], sT[1], sT[2]
    a12, a02, a01 = sT[3] / SQ2, sT[4] / SQ2, sT[5] / SQ2
    m = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - m, a11 - m, a22 - m
    off2 = a01 * a01 + a02 * a02 + a12 * a12
    J2 = 0.5 * (b00 * b00 + b11 * b11 + b22 * b22) + off2
    J3 = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)
    p = np.sqrt(J2 / 3.0)
    safe = np.where(p > 0, p, 1.0)
    r = np.clip(0.5 * J3 / (safe * safe * safe), -1.0, 1.0)
    phi = np.arccos(r) / 3.0
    top = r >= 0.0                          # the largest eigenvalue is the isolated one, else the smallest
    lam = 2.0 * p * np.where(top, np.cos(phi), np.cos(phi + 2.0 * np.pi / 3.0))
    for _ in range(2):                      # Newton on lam^3 - J2 lam - J3 (a simple root)
        f = (lam * lam - J2) * lam - J3
        df = 3.0 * lam * lam - J2
        lam -= f / np.where(df != 0, df, 1.0)
    # eigenvector of lam: the largest cross product of two rows of B - lam I
    c00, c11, c22 = b00 - lam, b11 - lam, b22 - lam
    # rows r0 = (c00, a01, a02), r1 = (a01, c11, a12), r2 = (a02, a12, c22)
    x01 = (a01 * a12 - a02 * c11, a02 * a01 - c00 * a12, c00 * c11 - a01 * a01)
    x02 = (a01 * c22 - a02 * a12, a02 * a02 - c00 * c22, c00 * a12 - a01 * a02)
    x12 = (c11 * c22 - a12 * a12, a12 * a02 - a01 * c22, a01 * a12 - c11 * a02)
    n01 = x01[0] ** 2 + x01[1] ** 2 + x01[2] ** 2
    n02 = x02[0] ** 2 + x02[1] ** 2 + x02[2] ** 2
    n12 = x12[0] ** 2 + x12[1] ** 2 + x12[2] ** 2
    u = np.array(x01)
    nn = n01.copy()
    sel = n02 > nn
    u[:, sel] = np.array(x02)[:, sel]
    nn[sel] = n02[sel]
    sel = n12 > nn
    u[:, sel] = np.array(x12)[:, sel]
    nn[sel] = n12[sel]
    zero = nn <= 0.0                        # isotropic: any direction
    nn[zero] = 1.0
    u[:, zero] = np.array([1.0, 0.0, 0.0])[:, None]
    u /= np.sqrt(nn)
    # orthonormal basis (e, f) of the complement of u
    big0 = np.abs(u[0]) > np.abs(u[1])
    e = np.empty((3, k))
    e[0] = np.where(big0, -u[2], 0.0)
    e[1] = np.where(big0, 0.0, u[2])
    e[2] = np.where(big0, u[0], -u[1])
    e /= np.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    f = np.empty((3, k))
    f[0] = u[1] * e[2] - u[2] * e[1]
    f[1] = u[2] * e[0] - u[0] * e[2]
    f[2] = u[0] * e[1] - u[1] * e[0]
    # B e, B f and the 2x2 block
    Be = np.empty((3, k))
    Be[0] = b00 * e[0] + a01 * e[1] + a02 * e[2]
    Be[1] = a01 * e[0] + b11 * e[1] + a12 * e[2]
    Be[2] = a02 * e[0] + a12 * e[1] + b22 * e[2]
    Bf = np.empty((3, k))
    Bf[0] = b00 * f[0] + a01 * f[1] + a02 * f[2]
    Bf[1] = a01 * f[0] + b11 * f[1] + a12 * f[2]
    Bf[2] = a02 * f[0] + a12 * f[1] + b22 * f[2]
    ee = e[0] * Be[0] + e[1] * Be[1] + e[2] * Be[2]
    ef = e[0] * Bf[0] + e[1] * Bf[1] + e[2] * Bf[2]
    ff = f[0] * Bf[0] + f[1] * Bf[1] + f[2] * Bf[2]
    half = 0.5 * (ee - ff)
    th = 0.5 * np.arctan2(ef, half)
    c, s = np.cos(th), np.sin(th)
    mid = 0.5 * (ee + ff)
    h = np.hypot(half, ef)
    v_hi = c * e + s * f                    # eigenvalue mid + h
    v_lo = c * f - s * e                    # eigenvalue mid - h
    # Rayleigh quotient of the isolated vector (accurate to round-off)
    Bu0 = b00 * u[0] + a01 * u[1] + a02 * u[2]
    Bu1 = a01 * u[0] + b11 * u[1] + a12 * u[2]
    Bu2 = a02 * u[0] + a12 * u[1] + b22 * u[2]
    lu = u[0] * Bu0 + u[1] * Bu1 + u[2] * Bu2
    w = np.empty((3, k))
    V = np.empty((3, 3, k))
    # top: (lo, hi, u); else (u, lo, hi)
    w[0] = np.where(top, mid - h, lu)
    w[1] = np.where(top, mid + h, mid - h)
    w[2] = np.where(top, lu, mid + h)
    V[:, 0] = np.where(top, v_lo, u)
    V[:, 1] = np.where(top, v_hi, v_lo)
    V[:, 2] = np.where(top, u, v_hi)
    w += m
    return w, V


def _mandel_projectors(V):
    """Eigenprojectors M_a (3, 6, k) and unit shear bases N_ab (3, 6, k), pairs (0,1), (0,2), (1,2)."""
    k = V.shape[2]
    M = np.empty((3, 6, k))
    N = np.empty((3, 6, k))
    for q, (i, j) in enumerate(MANDEL_PAIRS):
        vi, vj = V[i], V[j]                  # (3, k): component i (j) of each eigenvector
        if q < 3:
            np.multiply(vi, vi, out=M[:, q])
        else:
            np.multiply(vi, vj, out=M[:, q])
            M[:, q] *= SQ2
        for p_, (a, b) in enumerate(((0, 1), (0, 2), (1, 2))):
            t = vi[a] * vj[b]
            t += vi[b] * vj[a]
            if q < 3:
                t *= 1.0 / SQ2
            N[p_, q] = t
    return M, N


class _Ctx:
    """Per-point constants of the local problem (component-major)."""

    def __init__(self, x_tr, alpha_phi, psi, E, G, lam):
        self.x_tr = x_tr
        self.ap = alpha_phi
        self.bp = 0.5 * (alpha_phi - 3.0)
        self.cp = alpha_phi - 9.0
        apsi = mn_alpha(np.abs(psi))
        self.aq = apsi
        self.bq = 0.5 * (apsi - 3.0)
        self.cq = apsi - 9.0
        self.neg = psi < 0
        self.any_neg = bool(self.neg.any())
        self.E, self.G, self.lam = E, G, lam

    def sub(self, idx):
        c = object.__new__(_Ctx)
        c.x_tr = self.x_tr[:, idx]
        for name in ("ap", "bp", "cp", "aq", "bq", "cq", "neg"):
            setattr(c, name, getattr(self, name)[idx])
        c.any_neg = bool(c.neg.any())
        c.E, c.G, c.lam = self.E, self.G, self.lam
        return c


def _evaluate(x, z, c, rho_p0=None, rho_q0=None):
    """Residual R (4, k) of the local problem at (x, z = E dlam) and what its Jacobian needs."""
    P = (x[0] + x[1] + x[2]) * (1.0 / 3.0)
    s = x - P
    ns = np.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2])
    pos = ns > 0
    inv = 1.0 / np.where(pos, ns, 1.0)
    d = s * inv
    if not pos.all():
        d[:, ~pos] = _AXIS_DIR[:, None]
    delta = d[0] * d[1] * d[2]
    g = np.empty_like(d)
    np.multiply(d[1], d[2], out=g[0])
    np.multiply(d[0], d[2], out=g[1])
    np.multiply(d[0], d[1], out=g[2])
    S1 = d[0] + d[1] + d[2]
    dg = d[0] * g[0] + d[1] * g[1] + d[2] * g[2]     # = 3 delta
    Pg = g - dg * d
    Pg -= (Pg[0] + Pg[1] + Pg[2]) * (1.0 / 3.0)
    rho_p = _rho(delta, c.ap, c.bp, c.cp, rho_p0)
    rho_q = _rho(delta, c.aq, c.bq, c.cq, rho_q0)
    kap_p = c.ap / ((c.ap - 3.0) - 3.0 * c.ap * delta * rho_p)
    kap_q = c.aq / ((c.aq - 3.0) - 3.0 * c.aq * delta * rho_q)
    # yield function and its gradient
    F = ns - rho_p * P
    fac = P * kap_p * rho_p * rho_p * inv
    gF = d - rho_p * (1.0 / 3.0) - fac * Pg
    # flow direction
    rk = rho_q * kap_q
    mu = d - rho_q * (1.0 / 3.0) - rk * Pg
    if c.any_neg:
        mu -= np.where(c.neg, (2.0 / 3.0) * (mu[0] + mu[1] + mu[2]), 0.0)
    nm = np.sqrt(mu[0] * mu[0] + mu[1] * mu[1] + mu[2] * mu[2])
    mv = mu / nm
    # D m = lam tr(m) 1 + 2G m
    Dm = (2.0 * c.G) * mv
    Dm += c.lam * (mv[0] + mv[1] + mv[2])
    R = np.empty((4, x.shape[1]))
    np.subtract(x, c.x_tr, out=R[:3])
    R[:3] += (z / c.E) * Dm
    R[3] = F
    st = dict(ns=ns, d=d, delta=delta, g=g, S1=S1, Pg=Pg, rho_q=rho_q, kap_q=kap_q, rk=rk, inv=inv,
              nm=nm, m=mv, Dm=Dm, gF=gF, rho_p=rho_p)
    return R, st


def _jacobian_blocks(st, z, c):
    """A3 = I + (z/E) D dm/dx (3, 3, k), b = D m / E, cvec = grad F."""
    d, delta, g, S1, Pg = st["d"], st["delta"], st["g"], st["S1"], st["Pg"]
    rho, kap, rk = st["rho_q"], st["kap_q"], st["rk"]
    rp = kap * rho * rho                                   # d rho / d delta
    dkap = 3.0 * kap * kap * (rho + delta * rp)
    coef = kap * rp + rho * dkap
    # d mu / d d:  Jd_ij = delta_ij (1 + 3 rk delta) - a_i g_j - rk Hd_ij + c_j
    ai = coef * Pg
    ai += rp * (1.0 / 3.0) + rk * S1
    ai -= (3.0 * rk) * d
    cj = (S1 - d) * (1.0 / 3.0)
    cj -= delta
    cj *= rk
    Jd = np.multiply(ai[:, None, :], g[None, :, :])
    np.subtract(cj[None, :, :], Jd, out=Jd)
    rkd = rk * d                                           # rk Hd, Hd_ij = d_(3-i-j) off the diagonal
    Jd[0, 1] -= rkd[2]
    Jd[1, 0] -= rkd[2]
    Jd[0, 2] -= rkd[1]
    Jd[2, 0] -= rkd[1]
    Jd[1, 2] -= rkd[0]
    Jd[2, 1] -= rkd[0]
    diag = 1.0 + 3.0 * rk * delta
    for i in range(3):
        Jd[i, i] += diag
    if c.any_neg:
        Jd -= np.where(c.neg, (2.0 / 3.0) * (Jd[0] + Jd[1] + Jd[2]), 0.0)[None]
    # X = Jd P_d, P_d = I_dev - d (x) d:  X_ij = Jd_ij - rowsum_i / 3 - (Jd d)_i d_j
    rs3 = Jd[:, 0] + Jd[:, 1]
    rs3 += Jd[:, 2]
    rs3 *= 1.0 / 3.0
    Jdd = Jd[:, 0] * d[0] + Jd[:, 1] * d[1] + Jd[:, 2] * d[2]
    X = np.multiply(Jdd[:, None, :], d[None, :, :])
    X += rs3[:, None, :]
    np.subtract(Jd, X, out=X)
    # dm = (I - m (x) m) X / (|s| |mu|)
    m = st["m"]
    mX = m[0] * X[0] + m[1] * X[1] + m[2] * X[2]           # (3, k): (m^T X)_j
    X -= m[:, None, :] * mX[None, :, :]
    # A3 = I + (z/E) (2G dm + lam 1 (x) colsum(dm)), all scalings in one
    col = X[0] + X[1] + X[2]
    col *= c.lam / (2.0 * c.G)
    X += col[None]
    X *= (2.0 * c.G / c.E) * z * st["inv"] / st["nm"]
    A3 = X
    for i in range(3):
        A3[i, i] += 1.0
    return A3, st["Dm"] / c.E, st["gF"]


def _cross(a, b):
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _inv3(A):
    """Inverse (3, 3, k) of (3, 3, k) matrices by cofactors, and the determinants."""
    r0, r1, r2 = A[0], A[1], A[2]
    c0, c1, c2 = _cross(r1, r2), _cross(r2, r0), _cross(r0, r1)
    det = r0[0] * c0[0] + r0[1] * c0[1] + r0[2] * c0[2]
    inv = np.stack([c0, c1, c2], axis=1)                   # columns
    inv /= det
    return inv, det


def _matvec(A, v):
    return A[:, 0] * v[0] + A[:, 1] * v[1] + A[:, 2] * v[2]


def _ill(A3, det, *vals):
    """Points where the Schur-complement solve is unreliable: A3 (nearly) singular, as when the state
    is close to the hydrostatic axis (d m / d x ~ 1/|s|), or a non-finite result."""
    amax = np.abs(A3).max(axis=(0, 1))
    bad = ~(np.abs(det) > 1e-10 * amax * amax * amax)
    for v in vals:
        bad |= ~np.isfinite(v).reshape(-1, bad.size).all(axis=0)
    return bad


def _J4(A3, bv, cv):
    """The full (k, 4, 4) Jacobian [[A3, b], [c^T, 0]]."""
    k = A3.shape[2]
    J = np.zeros((k, 4, 4))
    J[:, :3, :3] = A3.transpose(2, 0, 1)
    J[:, :3, 3] = bv.T
    J[:, 3, :3] = cv.T
    return J


def _newton_step(R, A3, bv, cv):
    """Newton step of [[A3, b], [c^T, 0]] (dx, dz) = -R by the Schur complement on the 3x3 block
    (LAPACK on the 4x4 system where the block is ill-conditioned)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        Ai, det = _inv3(A3)
        y = -_matvec(Ai, R[:3])
        w = _matvec(Ai, bv)
        cw = cv[0] * w[0] + cv[1] * w[1] + cv[2] * w[2]
        dz = (cv[0] * y[0] + cv[1] * y[1] + cv[2] * y[2] + R[3]) / cw
        dx = y - w * dz
    bad = _ill(A3, det, dx, dz)
    if bad.any():
        sol = -np.linalg.solve(_J4(A3[:, :, bad], bv[:, bad], cv[:, bad]), R[:, bad].T[:, :, None])[:, :, 0]
        dx[:, bad] = sol[:, :3].T
        dz[bad] = sol[:, 3]
    return dx, dz


def _dx_dxtr(A3, bv, cv):
    """The 3x3 block of J^-1 (= d x / d x_tr), (3, 3, k)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        Ai, det = _inv3(A3)
        w = _matvec(Ai, bv)
        cw = cv[0] * w[0] + cv[1] * w[1] + cv[2] * w[2]
        cA = cv[0] * Ai[0] + cv[1] * Ai[1] + cv[2] * Ai[2]  # (c^T A^-1)_j
        Ai -= w[:, None, :] * (cA / cw)[None, :, :]
    bad = _ill(A3, det, Ai)
    if bad.any():
        Ai[:, :, bad] = np.linalg.inv(_J4(A3[:, :, bad], bv[:, bad], cv[:, bad]))[:, :3, :3].transpose(1, 2, 0)
    return Ai


def _norm4(R):
    return np.sqrt(R[0] * R[0] + R[1] * R[1] + R[2] * R[2] + R[3] * R[3])


def _local_newton(x_tr, alpha_phi, psi, E, G, K, lam):
    """Batched local Newton on (x, E dlam), component-major. x_tr (3, n) compressive principal.

    Returns x (3, n), dlam (n,), d x / d x_tr at the solution (3, 3, n), iterations, failed mask.
    """
    n = x_tr.shape[1]
    c = _Ctx(x_tr, alpha_phi, psi, E, G, lam)
    # predictor: the Drucker-Prager-like closed form with the cone radius and the flow of the trial
    # Lode direction (exact when the return keeps the Lode angle, as on both meridians)
    R0, st = _evaluate(x_tr, np.zeros(n), c)
    d, P = st["d"], (x_tr[0] + x_tr[1] + x_tr[2]) * (1.0 / 3.0)
    ns = st["ns"]
    rho, rho_psi = st["rho_p"], st["rho_q"]
    mu_n = st["nm"]
    sgn = np.where(psi < 0, -1.0, 1.0)
    dl = R0[3] / (2.0 * G + sgn * K * rho * rho_psi)
    P0 = P + sgn * K * rho_psi * dl
    r0 = np.maximum(ns - 2.0 * G * dl, 0.0)
    x = P0 + r0 * d
    z = dl * mu_n * E                                      # E * dlam
    ref = np.sqrt(x_tr[0] * x_tr[0] + x_tr[1] * x_tr[1] + x_tr[2] * x_tr[2]) + 1e-300

    R, st = _evaluate(x, z, c, st["rho_p"], st["rho_q"])
    live = np.ones(n, bool)
    fin = {}                                               # the state at the solution, per point
    it = 0
    idx = np.arange(n)                                     # live points, in the order of st / R
    for it in range(1, LOCAL_MAXIT + 1):
        cl = c if idx.size == n else c.sub(idx)
        A3, bv, cv = _jacobian_blocks(st, z[idx], cl)
        dx, dz = _newton_step(R, A3, bv, cv)
        xl, zl, Rl = x[:, idx], z[idx], R
        r0 = _norm4(Rl)
        rp0, rq0 = st["rho_p"], st["rho_q"]
        t = np.ones(idx.size)
        todo = np.arange(idx.size)                         # (local) points whose step is not accepted
        xn, zn, Rn, stn = xl + dx, zl + dz, None, None
        acc_R = np.empty_like(Rl)
        acc_x = np.empty_like(xl)
        acc_z = np.empty_like(zl)
        acc_st = {}
        first = True
        for _ in range(12):
            ct = cl if todo.size == idx.size else cl.sub(todo)
            if not first:
                xn = xl[:, todo] + t[todo] * dx[:, todo]
                zn = zl[todo] + t[todo] * dz[todo]
            Rn, stn = _evaluate(xn, zn, ct, rp0[todo], rq0[todo])
            rn = _norm4(Rn)
            worse = ~(rn < r0[todo] * (1 - 1e-4 * t[todo])) & (rn > 1e-10 * ref[idx[todo]])
            ok = ~worse
            prev = todo
            _store(acc_x, acc_z, acc_R, acc_st, todo, ok, xn, zn, Rn, stn, first and ok.all())
            first = False
            todo = todo[worse]
            if todo.size == 0:
                break
            t[todo] *= 0.5
        if todo.size:  # line search exhausted: take the last (smallest) step anyway
            _store(acc_x, acc_z, acc_R, acc_st, prev, worse, xn, zn, Rn, stn, False)
        x[:, idx], z[idx] = acc_x, acc_z
        R, st = acc_R, acc_st
        conv = (_norm4(R) <= LOCAL_TOL * ref[idx]) & \
               (np.abs(t * dx).max(axis=0) <= 1e-8 * ref[idx])
        live[idx[conv]] = False
        _keep_final(fin, st, idx, conv, n)
        if conv.all():
            idx = idx[:0]
            break
        keep = np.nonzero(~conv)[0]
        idx = idx[keep]
        R = R.take(keep, axis=1)
        st = {k_: v.take(keep, axis=-1) for k_, v in st.items()}
    if idx.size:
        _keep_final(fin, st, idx, np.ones(idx.size, bool), n)
    # Jacobian at the solution, for the consistent tangent: d x / d x_tr = [J^-1]_11
    A3, bv, cv = _jacobian_blocks(fin, z, c)
    return x, z / E, _dx_dxtr(A3, bv, cv), it, live


def _keep_final(fin, st, idx, sel, n):
    """Copy the evaluated state of the local points sel (global indices idx[sel]) into fin."""
    if not sel.any():
        return
    whole = sel.all()
    loc = None if whole else np.nonzero(sel)[0]
    dst = idx if whole else idx[loc]
    for k_, v in st.items():
        if k_ not in fin:
            if whole and dst.size == n:
                fin[k_] = v
                continue
            fin[k_] = np.empty(v.shape[:-1] + (n,))
        fin[k_][..., dst] = v if whole else v.take(loc, axis=-1)


def _store(ax, az, aR, ast, todo, ok, xn, zn, Rn, stn, whole):
    """Accepted trial states into the accumulators (local indices todo[ok])."""
    if whole:
        ax[...] = xn
        az[...] = zn
        aR[...] = Rn
        ast.update(stn)
        return
    dst = todo[ok]
    ax[:, dst] = xn[:, ok]
    az[dst] = zn[ok]
    aR[:, dst] = Rn[:, ok]
    for k_, v in stn.items():
        if k_ not in ast:
            ast[k_] = np.empty(v.shape[:-1] + (aR.shape[1],))
        ast[k_][..., dst] = v[..., ok]


def _spectral_tangent_cm(a, sig, sig_tr, M, N, twoG):
    """Component-major spectral tangent (6, 6, k): sum a_ij M_i (x) M_j + sum_q ratio_q N_q (x) N_q."""
    scale = np.abs(sig_tr).max(axis=0) + 1e-300
    Y = np.einsum("ijk,jlk->ilk", a, M)                     # (3, 6, k)
    C = M[0][:, None, :] * Y[0][None, :, :]
    C += M[1][:, None, :] * Y[1][None, :, :]
    C += M[2][:, None, :] * Y[2][None, :, :]
    for q, (i, j) in enumerate(((0, 1), (0, 2), (1, 2))):
        gap = sig_tr[i] - sig_tr[j]
        close = np.abs(gap) <= 1e-9 * scale
        ratio = np.where(close, 0.5 * (a[i, i] - a[i, j] + a[j, j] - a[j, i]),
                         twoG * (sig[i] - sig[j]) / np.where(close, 1.0, gap))
        C += N[q][:, None, :] * (ratio * N[q])[None, :, :]
    return C


def _yield_cm(x, alpha):
    """F = |s| - rho_phi(d) P on compressive principal values (3, k)."""
    P = (x[0] + x[1] + x[2]) * (1.0 / 3.0)
    s = x - P
    ns = np.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2])
    pos = ns > 0
    d = s / np.where(pos, ns, 1.0)
    if not pos.all():
        d[:, ~pos] = _AXIS_DIR[:, None]
    rho = _rho(d[0] * d[1] * d[2], alpha, 0.5 * (alpha - 3.0), alpha - 9.0)
    return ns - rho * P
