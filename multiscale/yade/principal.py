"""A YADE cell seen through the principal-axis interface of a LIGGGHTS cell, for the committed stress paths
and elastic probes written for :class:`multiscale.dem.cell.DEMCell` (the shear band's consolidation
:func:`multiscale.shear_band.dem_source.consolidate` and :func:`multiscale.dem.elastic.elastic_moduli`).

:class:`PrincipalView` takes principal logarithmic strain increments along the cell's fixed axes x, y, z
(3,) and gives the YADE cell the pure stretch ``H = diag(expm1(deps))``: the same increment, as a
displacement gradient without shear or spin. Its records add the principal-axis keys those callers read:

* ``deps`` (3,): the measured log strain increments of the axes, ``log1p(diag H)`` (``H`` is diagonal up to
  round-off here); ``eps`` (3,): the log strains from the prepared state, ``log1p(diag H_total)``, as a
  DEMCell record's;
* ``wall_stress`` (3,) [Pa, tension positive]: the diagonal of YADE's unsymmetrised Love-Weber stress, the
  measure its stress servo holds (a periodic cell has no walls);
* the YADE record's ``stress``, ``dsigma`` (3x3), ``eta``, ``solid_fraction`` unchanged.

``state`` is the committed state with ``wall_stress`` added the same way. ``temporary_params`` takes the
LIGGGHTS name ``advance_skip_relax`` for YADE's ``skip_relax``. SI units, tension positive. Only
:mod:`multiscale.yade.script` writes YADE script; this module only converts.
"""
from __future__ import annotations

import numpy as np

#: DEMParams names that have another name in YadeParams
PARAM_NAMES = {"advance_skip_relax": "skip_relax"}


class PrincipalView:
    """``view = PrincipalView(yade_cell)``: ``advance(deps, stress_controlled=...)``, ``probe(deps,
    stress_controlled)``, ``state``, ``stress``, ``workdir``, ``temporary_params`` as a DEMCell's (module
    docstring). ``view.cell`` is the YADE cell; its commits are the cell's own."""

    def __init__(self, cell):
        self.cell = cell

    workdir = property(lambda self: self.cell.workdir)
    params = property(lambda self: self.cell.params)
    meta = property(lambda self: self.cell.meta)
    stress = property(lambda self: self.cell.stress)

    @property
    def state(self) -> dict:
        st = self.cell.state
        return dict(st, wall_stress=np.diag(np.asarray(st["stress_raw"], float)).tolist())

    def temporary_params(self, **changes):
        return self.cell.temporary_params(**{PARAM_NAMES.get(k, k): v for k, v in changes.items()})

    @staticmethod
    def stretch(deps_principal) -> np.ndarray:
        """``H = diag(expm1(deps))`` (3x3) of a principal log-strain increment (3,)."""
        d = np.asarray(deps_principal, float)
        if d.shape != (3,):
            raise ValueError(f"a principal increment has 3 values (x, y, z), got shape {d.shape}")
        return np.diag(np.expm1(d))

    @staticmethod
    def _principal(rec: dict) -> dict:
        deps = np.log1p(np.diag(np.asarray(rec["H"], float)))          # this run's increment
        eps = np.log1p(np.diag(np.asarray(rec["H_total"], float)))     # from the prepared state, as DEMCell's
        return dict(rec, deps=deps, eps=eps, eps_tensor=rec["eps"],
                    wall_stress=np.diag(np.asarray(rec["stress_raw"], float)))

    def advance(self, deps_principal, *, stress_controlled=(False, False, False), rate=None) -> dict:
        """Commit the principal increment (axes in ``stress_controlled`` hold their committed stress)."""
        return self._principal(self.cell.advance(self.stretch(deps_principal), rate=rate,
                                                 stress_controlled=stress_controlled))

    def probe(self, deps_principal, stress_controlled=(False, False, False), *, rate=None) -> dict:
        """Probe the committed state by the principal increment; nothing committed."""
        return self._principal(self.cell.probe(self.stretch(deps_principal), stress_controlled, rate=rate))
