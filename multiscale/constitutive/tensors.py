"""Storage conventions for symmetric second-order tensors, batched over points.

Every stress and strain in multiscale is **tension-positive** and in **SI units** (Pa, m/m).

A batch of symmetric tensors is stored as an array of shape ``(n, 6)`` in **Mandel** notation,
component order ``(xx, yy, zz, yz, xz, xy)`` with the shear components multiplied by sqrt(2):

    v = [t_xx, t_yy, t_zz, sqrt2 t_yz, sqrt2 t_xz, sqrt2 t_xy]

so that the tensor inner product is the plain dot product (``a:b == v_a . v_b``) and a fourth-order
tangent with minor symmetries is a plain ``(6, 6)`` matrix acting on these vectors. Strains use the
same factor (sqrt2 eps_ij, *not* engineering shear 2 eps_ij).
"""
from __future__ import annotations

import numpy as np

SQ2 = np.sqrt(2.0)
#: Mandel index -> (i, j) of the 3x3 tensor.
MANDEL_PAIRS = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))
_FACT = np.array([1.0, 1.0, 1.0, SQ2, SQ2, SQ2])

#: Second-order identity as a Mandel vector.
ONE = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
#: Fourth-order symmetric identity and its deviatoric projector (6x6 Mandel).
I4 = np.eye(6)
ONE_ONE = np.outer(ONE, ONE)
I_DEV = I4 - ONE_ONE / 3.0


def to_mandel(t: np.ndarray) -> np.ndarray:
    """(..., 3, 3) symmetric tensors -> (..., 6) Mandel vectors (the symmetric part is used)."""
    t = np.asarray(t, dtype=float)
    out = np.empty(t.shape[:-2] + (6,))
    for k, (i, j) in enumerate(MANDEL_PAIRS):
        out[..., k] = 0.5 * (t[..., i, j] + t[..., j, i]) * _FACT[k]
    return out


def from_mandel(v: np.ndarray) -> np.ndarray:
    """(..., 6) Mandel vectors -> (..., 3, 3) symmetric tensors."""
    v = np.asarray(v, dtype=float)
    out = np.empty(v.shape[:-1] + (3, 3))
    for k, (i, j) in enumerate(MANDEL_PAIRS):
        out[..., i, j] = v[..., k] / _FACT[k]
        out[..., j, i] = v[..., k] / _FACT[k]
    return out


def trace(v: np.ndarray) -> np.ndarray:
    """Trace of Mandel vectors, shape (...)."""
    return v[..., 0] + v[..., 1] + v[..., 2]


def dev(v: np.ndarray) -> np.ndarray:
    """Deviatoric part of Mandel vectors."""
    out = np.array(v, dtype=float, copy=True)
    out[..., :3] -= trace(v)[..., None] / 3.0
    return out


def norm(v: np.ndarray) -> np.ndarray:
    """Frobenius norm |t| = sqrt(t:t) of Mandel vectors."""
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def outer_mandel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched dyadic product a (x) b of Mandel vectors: (n,6),(n,6) -> (n,6,6)."""
    return a[..., :, None] * b[..., None, :]


def principal(v: np.ndarray):
    """Eigen-decomposition of Mandel vectors: values ascending (n,3) and vectors (n,3,3), columns."""
    return np.linalg.eigh(from_mandel(v))


def eigenprojector_mandel(vecs: np.ndarray) -> np.ndarray:
    """Eigenprojectors M_a = n_a (x) n_a as Mandel vectors, shape (n, 3, 6) from eigenvectors (n,3,3)."""
    out = np.empty(vecs.shape[:-2] + (3, 6))
    for a in range(3):
        na = vecs[..., :, a]
        for k, (i, j) in enumerate(MANDEL_PAIRS):
            out[..., a, k] = na[..., i] * na[..., j] * _FACT[k]
    return out
