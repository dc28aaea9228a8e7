"""The angle between a principal-axis cell's frame and the principal frame of its strain increment
(pure numpy; issue 16 §1).

A LIGGGHTS cell (:class:`multiscale.dem.cell.DEMCell`) only takes principal strains, in its fixed axes
x, y, z: :func:`multiscale.coupling.law.principal_frame` reorders (and signs) the principal directions
of the increment so that direction ``i`` is the one closest to global axis ``i``, and the cell is
strained by the principal values along its own axes. What the cell does not see is how far those
directions are from its axes. :func:`frame_angle` measures it:

    theta = max_i angle(e_i, E_i)   [degrees, 0 to 90]

``e_i`` the cell's axis i, ``E_i`` the eigenspace of the principal value matched to axis i (the
angle between a vector and a subspace: ``atan2(|e_i - P e_i|, |P e_i|)``, ``P`` the projection onto
``E_i``). So theta is the largest angle between a cell axis and the principal direction it stands for.
For a frame turned about one principal axis by ``a`` (distinct principal values) it is the rotation
angle of the frame change, ``min(a, 90 - a)`` (the matching takes the nearer axis once ``a`` passes
45 degrees). Principal values closer than ``rel_tol`` (relative to the largest magnitude) span one
eigenspace, any direction of which is principal: a coaxial triaxial increment (two equal lateral
values, round-off apart) gives 0, an isotropic one 0, and a simple shear increment 45.

Degrees in the records, since the threshold of the warning (``frame_warning_deg``) is in degrees.
"""
from __future__ import annotations

import numpy as np

DEGENERATE_TOL = 1e-6   # principal values this close (relative to the largest) share an eigenspace
#: angles below this [degrees] are round-off and reported as 0: an eigenvector of principal values at least
#: DEGENERATE_TOL apart (relative) is determined to ~1e-16 / 1e-6 = 1e-10 rad = 6e-9 degrees; the LAPACK
#: eigensolver's last bits vary with its threading (serial against mpirun: 8.2e-15 against 8.5e-15 degrees
#: on the coaxial triaxial element), which an exact comparison of two runs must not see
ROUNDOFF_DEG = 1e-6


def frame_angle(deps6, rel_tol: float = DEGENERATE_TOL) -> float:
    """The frame angle theta [degrees] of a Mandel strain increment (6,) (module docstring); 0 for a
    zero increment."""
    from .law import principal_frame
    w, V = principal_frame(np.asarray(deps6, float))
    scale = float(np.max(np.abs(w)))
    if not scale > 0:
        return 0.0
    worst = 0.0
    for i in range(3):
        same = np.abs(w - w[i]) <= rel_tol * scale
        along = float(np.linalg.norm(V[i, same]))     # |P e_i|: V is orthogonal, e_i = sum_j V[i, j] v_j
        across = float(np.linalg.norm(V[i, ~same]))   # |e_i - P e_i|
        worst = max(worst, float(np.degrees(np.arctan2(across, along))))
    return worst if worst >= ROUNDOFF_DEG else 0.0


def frame_angles(deps6_rows, rel_tol: float = DEGENERATE_TOL) -> np.ndarray:
    """:func:`frame_angle` of each row of (n, 6) Mandel increments [degrees]."""
    return np.array([frame_angle(r, rel_tol) for r in np.atleast_2d(np.asarray(deps6_rows, float))])
