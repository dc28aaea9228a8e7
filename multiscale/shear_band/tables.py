"""Dilatancy tables of the shear-band specimen and the per-point laws they drive.

A table is a CSV with columns ``axial_strain`` (compression positive, [-]) and ``dilatancy_deg`` (dilatancy
angle psi [deg]); the friction follows from stress-dilatancy, eq. 2.9: ``eta = eta_cv + beta``.

The Drucker-Prager dilatancy beta (= d eps_v^p / d eps_s^p, dilation positive) of an angle psi depends on
the deformation the match is made for (``dilatancy_map``, :func:`beta_from_psi`):

* ``"plane_strain"`` (the default of the shear-band kind): ``beta = sqrt(3) sin psi / sqrt(1 + sin^2 psi/3)``,
  the beta whose flow has zero out-of-plane plastic strain and ``sin psi = -(d eps_1^p + d eps_3^p) /
  (d eps_1^p - d eps_3^p)`` in the plane. Derivation: DP flow ``d eps^p = dgamma (sqrt(3/2) n + beta/3 1)``
  with ``n`` the unit stress deviator; ``d eps_2^p = 0`` gives ``n_2 = -sqrt(2/27) beta``, then
  ``n_1 - n_3 = sqrt(2 - 3 n_2^2)`` and ``sin psi = beta / sqrt(3 - beta^2/3)``, inverted;
* ``"triaxial"``: the compression-meridian match ``beta = 6 sin psi / (3 - sin psi)`` (what this module
  used before; in plane strain it realises a larger angle, 17.98 deg for a table's 14 deg);
* ``"paper"``: ``beta = 2 sin psi`` (Andrade & Tu 2009, section 5.3; 16.44 deg for 14 deg).

Abscissa (``measure``):

* ``"global_axial"`` (default): the specimen's nominal axial strain, as the paper's tables are given
  (``-u_top / H``), supplied by the driver through ``clock``; every point of a region gets the same values;
* ``"gamma_p"``: the point's own accumulated plastic deviatoric strain (a local softening law, used by the
  imperfection demo to show the mesh dependence of Remark 8).

The law is a :class:`multiscale.parameters.TableLaw` (:func:`psi_table_law`); its ``measure = "axial"`` reads
``-eps_zz``, which is zero in plane strain (the FE axial direction is y in 2D), hence the measures above.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..constitutive import invariants as inv
from ..errors import ScenarioError
from ..parameters import TableLaw

DATA = Path(__file__).resolve().parents[2] / "demos" / "data" / "shear_band"
MEASURES = ("global_axial", "gamma_p")
DILATANCY_MAPS = ("plane_strain", "triaxial", "paper")


def beta_from_psi(psi, dilatancy_map: str):
    """Drucker-Prager dilatancy beta [-] of dilatancy angles ``psi`` [rad] under ``dilatancy_map``
    (one of :data:`DILATANCY_MAPS`, see the module doc)."""
    s = np.sin(np.asarray(psi, float))
    if dilatancy_map == "plane_strain":
        return np.sqrt(3.0) * s / np.sqrt(1.0 + s * s / 3.0)
    if dilatancy_map == "triaxial":
        return inv.eta_from_phi(np.asarray(psi, float))
    if dilatancy_map == "paper":
        return 2.0 * s
    raise ValueError(f"dilatancy_map must be one of {DILATANCY_MAPS}, got {dilatancy_map!r}")


def plane_strain_psi(beta):
    """Dilatancy angle [rad] that a Drucker-Prager flow with dilatancy ``beta`` realises in plane strain
    (zero out-of-plane plastic strain): ``sin psi = beta / sqrt(3 - beta^2/3)``, the inverse of the
    ``"plane_strain"`` map; |beta| < 3/sqrt(2) (sin psi = +-1 at the bound)."""
    b = np.asarray(beta, float)
    return np.arcsin(np.clip(b / np.sqrt(3.0 - b * b / 3.0), -1.0, 1.0))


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


def psi_table_law(x, psi_deg, critical_friction=1.15, measure="global_axial", clock=None,
                  dilatancy_map="plane_strain") -> TableLaw:
    """Per-point law (``initial``/``update``) from a psi(measure) table [deg] with eq. 2.9 friction
    (``eta = eta_cv + beta``); beta from the interpolated psi by ``dilatancy_map`` (:func:`beta_from_psi`).
    ``measure``: one of :data:`MEASURES`; ``clock()`` gives the specimen's nominal axial strain."""
    if measure not in MEASURES:
        raise ValueError(f"measure must be one of {MEASURES}, got {measure!r}")
    if dilatancy_map not in DILATANCY_MAPS:
        raise ValueError(f"dilatancy_map must be one of {DILATANCY_MAPS}, got {dilatancy_map!r}")
    return TableLaw(x, psi_deg, model="drucker_prager", critical_friction=float(critical_friction),
                    measure=measure, clock=clock,
                    dilatancy_of=lambda psi: beta_from_psi(np.radians(psi), dilatancy_map))
