"""Materials of a scenario: the plasticity models, their parameter laws and the reading of a ``[material]``
table (kinds ``material_point``, ``fem``; the DEM coupling through :data:`LAWS`).

* :data:`MODELS`: model name -> class; :func:`build_model` reads ``model``, ``E`` [Pa], ``nu``,
  ``allow_dilatancy_above_friction``;
* :func:`build_law`: the parameter law of the table (constants, stress-dilatancy, ``[material.table]``;
  :mod:`multiscale.parameters`); :func:`build_material` both, checked against each other;
* :data:`LAWS`: the parameter laws a ``[material]`` table names by a sub-table (``[material.REGION.dem]``:
  DEM cells), as :data:`multiscale.runners.KINDS` names the scenario kinds: ``"module:callable"``,
  imported only when a table has that key, so that a reader of materials never imports the coupling;
* :func:`dp_equivalent`: the Drucker-Prager (mu, beta) of a model's friction and dilatancy.

Units: Drucker-Prager friction and dilatancy are eta, beta [-]; Matsuoka-Nakai phi, psi are given in
degrees in the file and held in radians.
"""
from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np

from . import parameters as par
from .constitutive import invariants as inv
from .constitutive.drucker_prager import DruckerPrager
from .constitutive.matsuoka_nakai import MatsuokaNakai
from .errors import ScenarioError
from .scenario import Table

MODELS = {"drucker_prager": DruckerPrager, "matsuoka_nakai": MatsuokaNakai}

#: Parameter laws named by a sub-table of ``[material]`` (beside those of :func:`build_law`): key ->
#: ``"module:callable"``; the callable is ``(table, region, model_name, model, base) -> law`` and reads the
#: rest of the material table (:func:`registered_law`). Imports are lazy.
LAWS = {
    "dem": "multiscale.coupling.region_law:DEMRegionLaw.from_material",
}


def dp_equivalent(model_name, friction, dilatancy):
    """(mu, beta) on the compression meridian: identity for DP, 6 sin/(3 - sin) for MN angles."""
    if model_name == "matsuoka_nakai":
        return inv.eta_from_phi(friction), inv.eta_from_phi(dilatancy)
    return np.asarray(friction, float), np.asarray(dilatancy, float)


def _angle(model_name, v):
    """Scenario values: MN angles in degrees -> radians; DP values unchanged."""
    return np.radians(v) if model_name == "matsuoka_nakai" else v


def build_model(mat: Table):
    """The plasticity model of a ``[material]`` table (keys: model, E, nu, allow_dilatancy_above_friction)."""
    name = mat.string("model", choices=sorted(MODELS))
    E = mat.number("E", positive=True)
    nu = mat.number("nu", check=lambda v: None if -1 < v < 0.5 else "must lie in (-1, 0.5)")
    allow = mat.boolean("allow_dilatancy_above_friction", False)
    return name, MODELS[name](E, nu, allow_dilatancy_above_friction=allow)


def build_law(mat: Table, name: str, base: Path):
    """The parameter law of a ``[material]`` table.

    * ``friction``, ``dilatancy``: constants (DP eta, beta; MN phi, psi in degrees);
    * ``critical_friction``: turns on stress-dilatancy (friction from dilatancy, eq. 2.9 / 2.14);
    * ``[material.table]`` with ``measure`` ("eps_s", "gamma_p" or "axial"), ``x``, ``dilatancy`` and
      optionally ``friction`` lists, or ``file`` naming a CSV with those columns: evolving parameters.
    """
    crit = mat.number("critical_friction", None, nonnegative=True)
    crit = None if crit is None else _angle(name, crit)
    tab = mat.table("table", None)
    if tab is not None:
        measure = tab.string("measure", "eps_s", choices=par.TableLaw.POINT_MEASURES)
        f = tab.path_value("file", base, None)
        if f is not None:
            from .output import read_csv
            try:
                cols = read_csv(f)
            except UnicodeDecodeError as e:
                raise tab.error("file", f"{f} is not a text file (byte {e.start} is not UTF-8); give a CSV "
                                        "with the columns x, dilatancy (and friction)") from None
            except (ValueError, IndexError, OSError) as e:
                raise tab.error("file", f"cannot read {f} as a CSV: {e}") from None
            for key in ("x", "dilatancy"):
                if key not in cols:
                    raise tab.error("file", f"{f} has no column {key!r} (columns: {', '.join(cols)})")
            x, dil, fri = cols["x"], cols["dilatancy"], cols.get("friction")
        else:
            x = tab.numbers("x")
            dil = tab.numbers("dilatancy", length=len(x))
            fri = tab.numbers("friction", None, length=len(x))
        tab.finish()
        if fri is None and crit is None:
            raise mat.error("critical_friction", "a table without a friction column needs critical_friction "
                                                 "(stress-dilatancy)")
        try:
            return par.TableLaw(x, _angle(name, np.asarray(dil, float)),
                             None if fri is None else _angle(name, np.asarray(fri, float)),
                             model=name, critical_friction=crit, measure=measure)
        except ValueError as e:
            raise mat.error("table", str(e)) from None
    dil = _angle(name, mat.number("dilatancy"))
    if crit is not None:
        if mat.has("friction"):
            raise mat.error("friction", "give either friction or critical_friction (stress-dilatancy), not both")
        return par.StressDilatancy(par.Constant(0.0, dil), name, crit)
    return par.Constant(_angle(name, mat.number("friction", nonnegative=True)), dil)


def build_material(mat: Table, base: Path, where: str):
    """``(model name, model, law)`` of a ``[material]`` table, the law's initial parameters checked
    against the model (``where`` prefixes the error message). The table is finished."""
    name, model = build_model(mat)
    law = build_law(mat, name, base)
    try:
        model.check_parameters(*law.initial(1))
    except ValueError as e:
        raise ScenarioError(f"{where}: {e}") from None
    mat.finish()
    return name, model, law


def registered_law(mat: Table, region: str, model_name: str, model, base: Path):
    """The law of the first :data:`LAWS` key that ``mat`` has (built by its callable), or None."""
    for key, target in LAWS.items():
        if mat.has(key):
            mod, name = target.split(":")
            obj = importlib.import_module(mod)
            for part in name.split("."):
                obj = getattr(obj, part)
            return obj(mat, region, model_name, model, base)
    return None
