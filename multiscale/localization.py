"""Localization analysis: acoustic tensor of the continuum elastoplastic tangent (pure numpy).

A band with unit normal ``n`` can form when the acoustic tensor ``A_jk(n) = n_i C_ijkl n_l`` of the
*continuum* (rate) tangent is singular, ``det A(n) <= 0`` (Rudnicki & Rice 1975). This module gives

* :func:`continuum_tangent`: ``C_ep = C - (C:g)(x)(f:C)/(f:C:g + H)`` for Drucker-Prager and
  Matsuoka-Nakai, with yield gradient ``f``, flow direction ``g`` and hardening modulus ``H`` [Pa]
  (0 for the perfect plasticity of this package; H is the modulus of the yield function in stress
  units per unit plastic multiplier, i.e. per unit ``d eps_s^p`` for Drucker-Prager);
* :func:`acoustic_tensor` for many normals at once;
* :func:`min_det` : the minimum of ``det A(n) / det A_el(n)`` over band orientations, with the critical
  normal, by a coarse search refined locally; in 2D (plane strain) the normals lie in the x-y plane, in
  3D on the unit sphere.

Conventions: Mandel 6x6 tangents (see :mod:`multiscale.constitutive.tensors`), tension positive, Pa.
The determinant is returned normalised by that of the elastic acoustic tensor ``G^2 (lambda + 2G)``, so it
is 1 for an elastic point and <= 0 where a band may form.
"""
from __future__ import annotations

import numpy as np

from .constitutive.tensors import MANDEL_PAIRS, ONE, SQ2, from_mandel

_FACT = np.array([1.0, 1.0, 1.0, SQ2, SQ2, SQ2])
_IDX = np.zeros((3, 3), int)
for _k, (_i, _j) in enumerate(MANDEL_PAIRS):
    _IDX[_i, _j] = _IDX[_j, _i] = _k
_SCALE = np.array([[1.0 / _FACT[_IDX[i, j]] for j in range(3)] for i in range(3)])


def full_tensor(C: np.ndarray) -> np.ndarray:
    """(n, 6, 6) Mandel tangent -> (n, 3, 3, 3, 3) Cartesian components C_ijkl."""
    C = np.asarray(C, float)
    A = C[:, _IDX[:, :, None, None], _IDX[None, None, :, :]]
    return A * (_SCALE[:, :, None, None] * _SCALE[None, None, :, :])


def acoustic_tensor(C: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """A_jk = n_i C_ijkl n_l for points (n,6,6) and normals (m,3): shape (n, m, 3, 3)."""
    T = full_tensor(C)
    return np.einsum("ai,pijkl,al->pajk", normals, T, normals, optimize=True)


def _dp_gradients(stress, friction, dilatancy):
    s = np.asarray(stress, float).copy()
    p = s[:, :3].mean(axis=1)
    s[:, :3] -= p[:, None]
    ns = np.linalg.norm(s, axis=1)
    nvec = s / np.where(ns > 0, ns, 1.0)[:, None]
    f = np.sqrt(1.5) * nvec + (np.asarray(friction, float)[:, None] / 3.0) * ONE
    g = np.sqrt(1.5) * nvec + (np.asarray(dilatancy, float)[:, None] / 3.0) * ONE
    return f, g


def _mn_gradients(model, stress, friction, dilatancy):
    """Yield gradient and flow direction of Matsuoka-Nakai, as tension-positive Mandel vectors."""
    from .constitutive.matsuoka_nakai import mn_alpha
    from .constitutive.tensors import eigenprojector_mandel
    w, V = np.linalg.eigh(from_mandel(np.asarray(stress, float)))
    x = -w
    _, gF = model._yield_and_grad(x, mn_alpha(np.asarray(friction, float)))
    m, _ = model.flow_direction(x, np.asarray(dilatancy, float))
    M = eigenprojector_mandel(V)
    # d/d sigma = - d/d x in the eigenbasis
    f = -np.einsum("na,nak->nk", gF, M)
    g = -np.einsum("na,nak->nk", m, M)
    return f, g


def continuum_tangent(model, stress, friction, dilatancy, H=0.0, plastic=None):
    """Continuum elastoplastic tangent (n,6,6) [Pa]; the elastic one where ``plastic`` is False."""
    from .constitutive.matsuoka_nakai import MatsuokaNakai
    stress = np.atleast_2d(np.asarray(stress, float))
    n = stress.shape[0]
    fr = np.broadcast_to(np.asarray(friction, float), (n,))
    di = np.broadcast_to(np.asarray(dilatancy, float), (n,))
    if isinstance(model, MatsuokaNakai):
        f, g = _mn_gradients(model, stress, fr, di)
    else:
        f, g = _dp_gradients(stress, fr, di)
    C = model.elastic.C
    Cg = g @ C.T
    fC = f @ C
    den = np.einsum("ni,ni->n", f, Cg) + np.broadcast_to(np.asarray(H, float), (n,))
    Cep = C[None] - Cg[:, :, None] * fC[:, None, :] / den[:, None, None]
    if plastic is not None:
        Cep[~np.asarray(plastic, bool)] = C
    return Cep


def _normals_2d(theta):
    return np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=-1)


def _normals_3d(theta, phi):
    st = np.sin(theta)
    return np.stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)], axis=-1)


def _det_norm(C, normals, el_det):
    A = acoustic_tensor(C, normals)
    return np.linalg.det(A) / el_det


def min_det(C, elastic, dim=3, coarse=None, chunk=2000):
    """Minimum over band normals of det A(n)/det A_el and the minimising normal.

    ``C`` (n,6,6) tangents, ``elastic`` an :class:`Elasticity` (for the normalisation
    ``G^2 (lambda + 2G)``), ``dim`` 2 (normals in the x-y plane, plane strain) or 3 (unit sphere).
    Returns ``(dmin (n,), normal (n,3))``. A coarse grid (1 degree in 2D; 3 degrees on the half sphere
    in 3D) is refined by golden-section (2D) or a shrinking local grid (3D) to about 1e-6 rad.
    """
    C = np.atleast_3d(np.asarray(C, float)).reshape(-1, 6, 6)
    G, lam = elastic.G, elastic.lame
    el_det = G * G * (lam + 2.0 * G)
    n = C.shape[0]
    dmin = np.empty(n)
    nrm = np.empty((n, 3))
    for s in range(0, n, chunk):
        Cc = C[s:s + chunk]
        if dim == 2:
            th = np.radians(np.arange(0.0, 180.0, coarse or 1.0))
            d = _det_norm(Cc, _normals_2d(th), el_det)
            k = np.argmin(d, axis=1)
            h = np.radians(coarse or 1.0)
            lo, hi = th[k] - h, th[k] + h
            gr = (np.sqrt(5.0) - 1.0) / 2.0
            a, b = lo, hi
            c, e = b - gr * (b - a), a + gr * (b - a)

            def f(t):
                return np.linalg.det(np.einsum("pi,pijkl,pl->pjk", _normals_2d(t), full_tensor(Cc),
                                               _normals_2d(t))) / el_det
            fc, fe = f(c), f(e)
            for _ in range(30):
                left = fc < fe
                b = np.where(left, e, b)
                a = np.where(left, a, c)
                c, e = b - gr * (b - a), a + gr * (b - a)
                fc, fe = f(c), f(e)
            t = np.where(fc < fe, c, e)
            dmin[s:s + chunk] = np.minimum(fc, fe)
            nrm[s:s + chunk] = _normals_2d(t)
        elif dim == 3:
            step = np.radians(coarse or 3.0)
            th = np.arange(0.0, np.pi / 2 + 1e-12, step)
            ph = np.arange(0.0, 2 * np.pi, step)
            TH, PH = np.meshgrid(th, ph, indexing="ij")
            N = _normals_3d(TH.ravel(), PH.ravel())
            d = _det_norm(Cc, N, el_det)
            k = np.argmin(d, axis=1)
            t0, p0 = TH.ravel()[k], PH.ravel()[k]
            T = full_tensor(Cc)
            best = d[np.arange(len(k)), k]
            off = np.array([-1.0, 0.0, 1.0])
            dt, dp = np.meshgrid(off, off, indexing="ij")
            dt, dp = dt.ravel(), dp.ravel()
            h = step
            while h > 1e-6:
                tt = t0[:, None] + h * dt[None]
                pp = p0[:, None] + h * dp[None]
                Nl = _normals_3d(tt, pp)                          # (p, 9, 3)
                A = np.einsum("pai,pijkl,pal->pajk", Nl, T, Nl, optimize=True)
                dl = np.linalg.det(A) / el_det
                j = np.argmin(dl, axis=1)
                r = np.arange(len(j))
                t0, p0, best = tt[r, j], pp[r, j], dl[r, j]
                h *= 0.6  # the stencil can still travel 1.5 h beyond the current point
            dmin[s:s + chunk] = best
            nrm[s:s + chunk] = _normals_3d(t0, p0)
        else:
            raise ValueError("dim must be 2 or 3")
    return dmin, nrm
