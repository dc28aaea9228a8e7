"""Kinematics of a periodic cell driven by a velocity gradient: pure numpy, no YADE.

A periodic cell is the matrix ``h`` (3x3, m) whose columns are the cell's base vectors (YADE's
``O.cell.hSize``). YADE integrates a constant velocity gradient ``L`` (1/s) by forward Euler, one
step ``h <- (I + dt L) h`` per time step (checked against YADE in ``tests/test_yade_cell.py``). To
impose the displacement gradient increment ``H`` (the cell goes from ``h0`` to ``(I + H) h0``) in
``n`` equal steps we need ``(I + dt L)^n = I + H``, i.e. ``L = ((I + H)^(1/n) - I) / dt`` with the
principal matrix n-th root, computed here from ``log(I + H)`` and ``exp``: for ``|H|_2 < 0.5`` the series
of ``log(I + H)``, above that square roots of ``I + H`` first (inverse scaling and squaring), up to
``|H|_2 < 1`` (``MAX_INCREMENT_NORM``: the principal root exists and the cell cannot collapse). One run with
this constant ``L`` is the same as ``m`` sub-runs of ``(I + H)^(1/m)`` each: the increment needs no split
into sub-advances. Round-off: the product of ``n`` steps reproduces ``I + H`` to about ``n`` machine
epsilons.

Conventions: tension positive, small strain ``eps = sym(H)``, rotation ``omega = skew(H)`` of the
increment ``H = F - I`` with ``F = h1 h0^-1``.
"""
from __future__ import annotations

import numpy as np

from ..errors import DEMError


#: the largest |H|_2 of one increment: below 1 every eigenvalue of F = I + H lies in the disc |z - 1| < 1
#: (Re z > 0: the principal logarithm and n-th root exist) and the smallest singular value of F is at least
#: 1 - |H|_2 > 0 (the cell keeps its orientation and cannot collapse). At |H|_2 >= 1 neither holds in general
#: (H = -I collapses the cell; H = -2 e1 e1 - 2 e2 e2 is a rotation by pi, whose real logarithm is not unique).
MAX_INCREMENT_NORM = 1.0

#: |F - I|_2 below which the series of log(I + H) is summed (it converges as |H|^k / k; 400 terms at 0.5
#: reach 1e-17); larger F are brought there by square roots first (inverse scaling and squaring)
_SERIES_NORM = 0.5


def _sqrtm(F: np.ndarray, tol: float = 1e-15, kmax: int = 60) -> np.ndarray:
    """Principal square root of F (no eigenvalue on the closed negative real axis): Denman-Beavers iteration,
    quadratically convergent; checked against Y @ Y = F in tests/test_yade_cell.py."""
    Y, Z = F.copy(), np.eye(3)
    for _ in range(kmax):
        Y, Z = 0.5 * (Y + np.linalg.inv(Z)), 0.5 * (Z + np.linalg.inv(Y))
        if np.abs(Y @ Y - F).max() <= tol * max(np.abs(F).max(), 1.0):
            return Y
    raise DEMError("matrix square root did not converge (cell increment with an eigenvalue near the negative "
                   "real axis?)")


def _log_series(H: np.ndarray, tol: float = 1e-17, kmax: int = 400) -> np.ndarray:
    out = np.zeros((3, 3))
    term = np.eye(3)
    for k in range(1, kmax):
        term = term @ H
        add = ((-1.0) ** (k + 1)) * term / k
        out += add
        if np.abs(add).max() < tol:
            break
    return out


def _logm_near_identity(F: np.ndarray) -> np.ndarray:
    """log(F) for |F - I|_2 < MAX_INCREMENT_NORM: k square roots until |F^(1/2^k) - I|_2 < 0.5, the series of
    log(I + H) there, times 2^k (k = 0 for every increment up to 0.5, so their L is unchanged)."""
    H = F - np.eye(3)
    nrm = np.linalg.norm(H, 2)
    if not nrm < MAX_INCREMENT_NORM:
        raise DEMError(f"displacement gradient increment too large for one cell increment: |H|_2 = {nrm:.3g} "
                       f"(must be < {MAX_INCREMENT_NORM:g}, else the cell may collapse or turn over); split it "
                       "into smaller increments (more load steps)")
    k = 0
    while np.linalg.norm(F - np.eye(3), 2) >= _SERIES_NORM:
        F, k = _sqrtm(F), k + 1
    return (2.0 ** k) * _log_series(F - np.eye(3))


def _expm_small(A: np.ndarray, tol: float = 1e-18, kmax: int = 60) -> np.ndarray:
    out = np.eye(3)
    term = np.eye(3)
    for k in range(1, kmax):
        term = term @ A / k
        out += term
        if np.abs(term).max() < tol:
            break
    return out


def step_velocity_gradient(H, n: int, dt: float) -> np.ndarray:
    """The constant velocity gradient L (3x3, 1/s) whose ``n`` forward-Euler steps of ``dt`` (s) give
    the displacement gradient increment ``H``: ``(I + dt L)^n = I + H``."""
    H = np.asarray(H, float).reshape(3, 3)
    if n < 1 or dt <= 0:
        raise DEMError(f"need n >= 1 steps and dt > 0, got n = {n}, dt = {dt!r}")
    A = _expm_small(_logm_near_identity(np.eye(3) + H) / n)
    return (A - np.eye(3)) / dt


def increment_of(h0, h1) -> np.ndarray:
    """Displacement gradient increment ``H = h1 h0^-1 - I`` between two cell matrices."""
    return np.asarray(h1, float) @ np.linalg.inv(np.asarray(h0, float)) - np.eye(3)


def sym(A) -> np.ndarray:
    """Symmetric part of a 3x3 tensor (or of a stack (..., 3, 3))."""
    A = np.asarray(A, float)
    return 0.5 * (A + np.swapaxes(A, -1, -2))


def skew(A) -> np.ndarray:
    """Skew part of a 3x3 tensor (or of a stack (..., 3, 3))."""
    A = np.asarray(A, float)
    return 0.5 * (A - np.swapaxes(A, -1, -2))


def strain_measures(H) -> dict:
    """Small strain ``eps = sym(H)``, rotation ``omega = skew(H)`` and the Green-Lagrange strain
    ``E = (F^T F - I)/2`` (3x3 each, tension positive) of an increment ``H``."""
    H = np.asarray(H, float)
    F = np.eye(3) + H
    return {"eps": sym(H), "omega": skew(H), "green": 0.5 * (F.T @ F - np.eye(3))}
