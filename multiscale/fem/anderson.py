"""Anderson acceleration of a fixed-point iteration ``x <- g(x) = x + f(x)`` (Walker & Ni, SIAM J. Numer.
Anal. 49, 2011, "Type II" / Anderson's original mixing with damping 1): the initial-stiffness iterations
of the FE Newton (:class:`multiscale.fem.newton.ElasticFallback` ``anderson``) and of the path follower's
controlled steps converge linearly, with a contraction that approaches 1 where the consistent tangent is
near singular (past a limit point: measured ~0.994 per iteration on the biaxial DEM scene). Anderson's
update keeps the last ``depth`` differences of the corrections ``f`` and iterates ``g`` and takes

    gamma = argmin || f_k - dF gamma ||,   x_{k+1} = g_k - dG gamma,

the combination of the last iterates whose linearised correction is smallest. For a linear map it is a
Krylov method (equivalent to GMRES on ``(I - M) x = b`` with ``depth`` >= the iteration count, Walker & Ni
2011, section 2): exact where the residual is linear. The same equations are solved; only the iterates
change. Where the equations have one solution (the tests' softening bar and column) both iterations reach
it; where they have several (past a limit point of a softening, non-associated material: which points load
plastically and which unload is then not unique) the accelerated and the plain iterations can converge to
different ones: measured on the biaxial DEM scene's step past its peak, 187 against 1380 iterations, top
reactions 15.23 and 12.02 kN/m (docs/biaxial.md).

The vectors are the flat local arrays of a rank (owned entries first, then ghosts, then any extra entries
such as a load factor); the least-squares products run over the first ``n_norm`` entries (the owned ones)
and are summed over ``comm``, so every rank gets the same ``gamma`` and ghost entries combine as their
owners do. Pure numpy (and mpi4py for the sums); no dolfinx. Units: those of the vectors (m, and the load
factor's 1).
"""
from __future__ import annotations

import numpy as np


class Anderson:
    """Anderson mixing of depth ``depth`` (>= 1) over vectors whose first ``n_norm`` entries enter the
    least-squares norm, summed over ``comm`` (None: this process alone)."""

    def __init__(self, depth: int, n_norm: int, comm=None, rcond: float = 1e-12):
        if depth < 1:
            raise ValueError(f"Anderson depth must be at least 1, got {depth}")
        self.depth, self.n_norm, self.comm, self.rcond = int(depth), int(n_norm), comm, float(rcond)
        self.reset()

    def reset(self) -> None:
        """Forget the history: the next :meth:`step` is a plain fixed-point step."""
        self._df: list[np.ndarray] = []
        self._dg: list[np.ndarray] = []
        self._f = self._g = None

    def _sum(self, a: np.ndarray) -> np.ndarray:
        return a if self.comm is None or self.comm.size == 1 else self.comm.allreduce(a)

    def step(self, x: np.ndarray, f: np.ndarray) -> np.ndarray:
        """The next iterate from the current one ``x`` and its correction ``f`` (the plain iteration's
        next iterate being ``x + f``)."""
        g = x + f
        if self._f is not None:
            self._df.append(f - self._f)
            self._dg.append(g - self._g)
            if len(self._df) > self.depth:
                self._df.pop(0)
                self._dg.pop(0)
        self._f, self._g = f.copy(), g.copy()
        if not self._df:
            return g
        n = self.n_norm
        dF = np.stack(self._df, axis=1)
        A = self._sum(dF[:n].T @ dF[:n])
        b = self._sum(dF[:n].T @ f[:n])
        scale = np.sqrt(np.maximum(np.diag(A), 1e-300))        # column scaling: A's condition, not its units
        gamma = np.linalg.lstsq(A / np.outer(scale, scale), b / scale, rcond=self.rcond)[0] / scale
        return g - np.stack(self._dg, axis=1) @ gamma
