"""Dilatancy tables of the shear-band specimen and the per-point laws they drive.

A table is a CSV with columns ``axial_strain`` (compression positive, [-]) and ``dilatancy_deg`` (dilatancy
angle psi [deg]); the Drucker-Prager dilatancy is the compression-meridian match
``beta = 6 sin psi / (3 - sin psi)`` and the friction follows from stress-dilatancy, eq. 2.9:
``eta = eta_cv + beta``.

Abscissa (``measure``):

* ``"global_axial"`` (default): the specimen's nominal axial strain, as the paper's tables are given
  (``-u_top / H``), supplied by the driver through ``clock``; every point of a region gets the same values;
* ``"gamma_p"``: the point's own accumulated plastic deviatoric strain (a local softening law, used by the
  imperfection demo to show the mesh dependence of Remark 8).

Note: :class:`multiscale.parameters.Table` with ``measure = "axial"`` reads ``-eps_zz``, which is zero in
plane strain (the FE axial direction is y in 2D); hence this module's laws.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..constitutive import invariants as inv
from ..errors import ScenarioError
from ..parameters import stress_dilatancy_friction

DATA = Path(__file__).resolve().parents[2] / "demos" / "data" / "shear_band"
MEASURES = ("global_axial", "gamma_p")


def read_table(path) -> tuple[np.ndarray, np.ndarray]:
    """(axial_strain, dilatancy_deg) of a table CSV; ScenarioError naming the file on any problem."""
    from ..output import read_csv
    path = Path(path)
    if not path.exists():
        raise ScenarioError(f"dilatancy table {path}: no such file")
    try:
        cols = read_csv(path)
    except Exception as e:  # malformed numbers
        raise ScenarioError(f"dilatancy table {path}: cannot read ({e})") from None
    for k in ("axial_strain", "dilatancy_deg"):
        if k not in cols:
            raise ScenarioError(f"dilatancy table {path}: no column {k!r} (columns: {', '.join(cols)})")
    x, d = cols["axial_strain"], cols["dilatancy_deg"]
    if x.size < 1 or np.any(np.diff(x) <= 0):
        raise ScenarioError(f"dilatancy table {path}: axial_strain must increase strictly")
    if np.any(np.abs(d) >= 90.0):
        raise ScenarioError(f"dilatancy table {path}: dilatancy angles must lie in (-90, 90) degrees")
    return x, d


class DilatancyTable:
    """Per-point law (``initial``/``update``) from a psi(measure) table with eq. 2.9 friction."""

    def __init__(self, x, psi_deg, critical_friction=1.15, measure="global_axial", clock=None):
        if measure not in MEASURES:
            raise ValueError(f"measure must be one of {MEASURES}, got {measure!r}")
        self.x = np.asarray(x, float)
        self.psi = np.asarray(psi_deg, float)
        self.critical = float(critical_friction)
        self.measure = measure
        self.clock = clock or (lambda: 0.0)

    def beta(self, s):
        psi = np.radians(np.interp(s, self.x, self.psi))
        return inv.eta_from_phi(psi)

    def at(self, s):
        b = self.beta(s)
        return stress_dilatancy_friction("drucker_prager", b, self.critical), b

    def initial(self, n):
        f, d = self.at(np.zeros(n))
        return np.broadcast_to(f, (n,)).copy(), np.broadcast_to(d, (n,)).copy()

    def update(self, strain, stress, gamma_p, friction, dilatancy):
        n = np.asarray(gamma_p).shape[0]
        s = np.full(n, float(self.clock())) if self.measure == "global_axial" else np.asarray(gamma_p, float)
        f, d = self.at(s)
        return np.broadcast_to(f, (n,)).copy(), np.broadcast_to(d, (n,)).copy()
