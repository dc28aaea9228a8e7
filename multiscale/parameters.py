"""Per-point friction and dilatancy laws: the hook through which tables, stress-dilatancy and DEM
cells drive the plasticity models.

The scheme is semi-implicit (Andrade & Tu 2009, section 3): parameters are frozen within a load step
and updated after it converges. A law is any object with

    initial(n)                                   -> (friction (n,), dilatancy (n,))
    update(strain, stress, gamma_p, friction, dilatancy) -> (friction (n,), dilatancy (n,))

called with the *converged* state at every point: ``strain`` and ``stress`` (n, 6) Mandel, tension
positive [Pa]; ``gamma_p`` (n,) the accumulated plastic deviatoric strain; and the current parameters.

Units of the parameters are the model's: Drucker-Prager takes eta and beta (dimensionless),
Matsuoka-Nakai takes phi and psi in **radians** (scenario files give degrees; readers convert).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .constitutive import invariants as inv
from .errors import ParameterError


def stress_dilatancy_friction(model: str, dilatancy, critical_friction):
    """Friction from dilatancy: DP eq. 2.9 (eta = eta_cv + beta), MN eq. 2.14 (tan phi = tan phi_cv + tan psi)."""
    if model == "drucker_prager":
        return inv.eta_from_beta(dilatancy, critical_friction)
    if model == "matsuoka_nakai":
        return inv.phi_from_psi(dilatancy, critical_friction)
    raise ParameterError(f"unknown model {model!r}")


@dataclass
class Constant:
    """Constant friction and dilatancy."""

    friction: float
    dilatancy: float

    def initial(self, n):
        return np.full(n, float(self.friction)), np.full(n, float(self.dilatancy))

    def update(self, strain, stress, gamma_p, friction, dilatancy):
        return friction, dilatancy


class TableLaw:
    """The table-driven parameter law: piecewise-linear tables against a strain measure, held constant
    beyond the ends (the one class behind the ``[material] law = "table"`` of the FE and material-point
    kinds, the shear-band specimen's dilatancy tables and the lab tests' dilatancy tables).

    ``x`` is the abscissa; ``measure`` says which:

    * ``"eps_s"``: deviatoric strain of the total strain, sqrt(2/3)|dev eps|;
    * ``"gamma_p"``: accumulated plastic deviatoric strain;
    * ``"axial"``: -eps_zz, axial shortening positive;
    * ``"abs_axial"``: |eps_zz|, increasing in compression and in extension (the lab tests' tables);
    * ``"global_axial"``: one number for every point, ``clock()`` (the shear-band specimen's nominal axial
      strain, supplied by its driver).

    ``dilatancy`` is tabulated; ``dilatancy_of`` (optional) maps the interpolated tabulated value to the
    model's dilatancy (the shear band tabulates angles in degrees and maps them to the DP beta).
    ``friction`` is either tabulated too or follows from stress-dilatancy with ``critical_friction`` for
    ``model``. Units: the model's (module docstring).
    """

    MEASURES = ("eps_s", "gamma_p", "axial", "abs_axial", "global_axial")
    #: the measures of a point's own state: those a scenario's ``[material]`` table may name
    POINT_MEASURES = ("eps_s", "gamma_p", "axial")

    def __init__(self, x, dilatancy, friction=None, *, model=None, critical_friction=None,
                 measure="eps_s", dilatancy_of=None, clock=None):
        self.x = np.asarray(x, float)
        self.dil = np.asarray(dilatancy, float)
        if self.x.ndim != 1 or self.x.size < 1 or self.dil.shape != self.x.shape:
            raise ParameterError("table columns must be 1-D and of equal length")
        if np.any(np.diff(self.x) <= 0):
            raise ParameterError("table abscissa must increase strictly")
        if measure not in self.MEASURES:
            raise ParameterError(f"table measure must be one of {self.MEASURES}, got {measure!r}")
        self.measure = measure
        if friction is None:
            if critical_friction is None or model is None:
                raise ParameterError("a table without friction needs model and critical_friction "
                                     "(stress-dilatancy)")
            self.fri = None
        else:
            self.fri = np.asarray(friction, float)
            if self.fri.shape != self.x.shape:
                raise ParameterError("friction column must match the table length")
        self.model, self.critical = model, critical_friction
        self.dilatancy_of = dilatancy_of
        self.clock = clock or (lambda: 0.0)

    def _at(self, s):
        d = np.interp(s, self.x, self.dil)
        if self.dilatancy_of is not None:
            d = self.dilatancy_of(d)
        if self.fri is None:
            f = stress_dilatancy_friction(self.model, d, self.critical)
        else:
            f = np.interp(s, self.x, self.fri)
        return f, d

    def at(self, s):
        """``(friction, dilatancy)`` at abscissa values ``s`` (of this table's measure)."""
        return self._at(s)

    def abscissa(self, strain, gamma_p):
        if self.measure == "eps_s":
            return inv.deviatoric_strain(strain)
        if self.measure == "gamma_p":
            return np.asarray(gamma_p, float)
        if self.measure == "global_axial":
            return np.full(np.asarray(gamma_p).shape[0], float(self.clock()))
        if self.measure == "abs_axial":
            return np.abs(np.asarray(strain, float)[:, 2])
        return -np.asarray(strain, float)[:, 2]

    def initial(self, n):
        f, d = self._at(np.zeros(n))
        return np.broadcast_to(f, (n,)).copy(), np.broadcast_to(d, (n,)).copy()

    def update(self, strain, stress, gamma_p, friction, dilatancy):
        return self._at(self.abscissa(strain, gamma_p))


class StressDilatancy:
    """Wraps a law that provides dilatancy; friction follows from stress-dilatancy (eq. 2.9 / 2.14)."""

    def __init__(self, inner, model, critical_friction):
        self.inner, self.model, self.critical = inner, model, critical_friction

    def initial(self, n):
        _, d = self.inner.initial(n)
        return stress_dilatancy_friction(self.model, d, self.critical), d

    def update(self, strain, stress, gamma_p, friction, dilatancy):
        _, d = self.inner.update(strain, stress, gamma_p, friction, dilatancy)
        return stress_dilatancy_friction(self.model, d, self.critical), d
