"""Kinematics of a periodic cell driven by a velocity gradient: pure numpy, no YADE.

A periodic cell is the matrix ``h`` (3x3, m) whose columns are the cell's base vectors (YADE's
``O.cell.hSize``). YADE integrates a constant velocity gradient ``L`` (1/s) by forward Euler, one
step ``h <- (I + dt L) h`` per time step (checked against YADE in ``tests/test_yade_cell.py``). To
impose the displacement gradient increment ``H`` (the cell goes from ``h0`` to ``(I + H) h0``) in
``n`` equal steps we need ``(I + dt L)^n = I + H``, i.e. ``L = ((I + H)^(1/n) - I) / dt`` with the
principal matrix n-th root, computed here from the series of ``log(I + H)`` and ``exp`` (valid for
``|H| < 1``, which any strain increment of a unit cell is). Round-off: the product of ``n`` steps
reproduces ``I + H`` to about ``n`` machine epsilons.

Conventions: tension positive, small strain ``eps = sym(H)``, rotation ``omega = skew(H)`` of the
increment ``H = F - I`` with ``F = h1 h0^-1``.
"""
from __future__ import annotations

import numpy as np

from ..errors import DEMError


def _logm_near_identity(F: np.ndarray, tol: float = 1e-17, kmax: int = 400) -> np.ndarray:
    """log(F) for |F - I| < 1 (series of log(I + H)); via square roots first for speed of convergence."""
    H = F - np.eye(3)
    nrm = np.linalg.norm(H, 2)
    if nrm >= 0.5:
        raise DEMError(f"displacement gradient increment too large for one cell increment: |H|_2 = {nrm:.3g} "
                       "(must be < 0.5); split it into smaller increments")
    out = np.zeros((3, 3))
    term = np.eye(3)
    for k in range(1, kmax):
        term = term @ H
        add = ((-1.0) ** (k + 1)) * term / k
        out += add
        if np.abs(add).max() < tol:
            break
    return out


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
