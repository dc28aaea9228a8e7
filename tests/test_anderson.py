"""multiscale.fem.anderson: Anderson acceleration of a fixed-point iteration, against exact solutions of
linear fixed-point problems (np.linalg.solve). Pure numpy; the FE use is tested in
tests/test_band_path_following.py (the softening bar's closed form with and without it)."""
import numpy as np
import pytest

from multiscale.fem.anderson import Anderson


def _problem(n=60, rho=0.995, seed=0):
    """x = M x + b with M symmetric, spectrum in [-0.3, rho]: the plain iteration contracts by rho (the
    initial-stiffness iteration near a limit point: ~0.994 measured on the biaxial DEM scene)."""
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    lam = np.linspace(-0.3, rho, n)
    M = (Q * lam) @ Q.T
    b = rng.standard_normal(n)
    return M, b, np.linalg.solve(np.eye(n) - M, b)


def _iterate(M, b, aa=None, tol=1e-10, maxit=20000):
    x = np.zeros(len(b))
    for k in range(maxit):
        f = M @ x + b - x
        if np.linalg.norm(f) <= tol * np.linalg.norm(b):
            return x, k
        x = x + f if aa is None else aa.step(x, f)
    return x, maxit


def test_plain_and_accelerated_iterations_reach_the_exact_fixed_point():
    M, b, xs = _problem()
    xp, kp = _iterate(M, b)
    xa, ka = _iterate(M, b, Anderson(5, len(b)))
    # both stop at |f| <= 1e-10 |b|; the error is |f| / (1 - rho) at most: 2e-8 |b| relative
    for x in (xp, xa):
        assert np.linalg.norm(x - xs) <= 2e-8 * np.linalg.norm(b)
    # measured: plain 4056 iterations, depth 5: 322 (12.6x fewer); asserted 8x (iteration counts of a
    # deterministic problem; the margin covers another BLAS's round-off in the least squares)
    assert kp > 4000 and ka * 8 < kp


def test_full_depth_on_a_linear_map_is_a_krylov_method():
    """With depth >= the dimension, Anderson mixing on a linear map is GMRES (Walker & Ni 2011): the
    fixed point of an n-dimensional problem within n + 2 steps (measured 13 for n = 12, error 3.3e-13
    relative; asserted 1e-6, the tolerance 1e-9 |b| over 1 - rho = 1e-3)."""
    n = 12
    M, b, xs = _problem(n=n, rho=0.999, seed=3)
    xa, ka = _iterate(M, b, Anderson(n + 2, n), tol=1e-9)
    assert ka <= n + 2 and np.linalg.norm(xa - xs) <= 1e-6 * np.linalg.norm(xs)


def test_entries_outside_the_norm_are_combined_not_measured():
    """An extra entry after the first n_norm (the load factor of a controlled step) follows the
    combination but does not change it: the first n entries are those of the run without it."""
    M, b, _ = _problem(n=30)
    a1, a2 = Anderson(4, 30), Anderson(4, 30)
    x, y = np.zeros(30), np.zeros(31)
    for _ in range(15):
        f = M @ x + b - x
        x = a1.step(x, f)
        fy = np.append(M @ y[:30] + b - y[:30], 1.0 - y[30])     # the extra entry's own fixed point 1
        y = a2.step(y, fy)
    assert np.array_equal(x, y[:30])


def test_reset_gives_a_plain_step_and_depth_is_checked():
    a = Anderson(3, 2)
    a.step(np.zeros(2), np.ones(2))
    a.reset()
    assert np.array_equal(a.step(np.array([1.0, 2.0]), np.array([0.5, 0.5])), np.array([1.5, 2.5]))
    with pytest.raises(ValueError, match="at least 1"):
        Anderson(0, 2)
