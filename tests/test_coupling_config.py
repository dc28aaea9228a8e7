"""The one DEM coupling configuration (multiscale.coupling.config): one reader for the three kinds that
couple, with each kind's defaults (those the kinds had before the reader was shared: regression values of
their old readers, written down in docs/coupling.md), messages naming file, table and key, and the object
the laws take. No DEM cell is run."""
import dataclasses
from pathlib import Path

import pytest

from multiscale.constitutive.drucker_prager import DruckerPrager
from multiscale.coupling.config import DEMCoupling, read_coupling
from multiscale.errors import ScenarioError
from multiscale.scenario import Table


def read(kind, data=None, path="dem", **kw):
    t = Table(dict(data or {}), path, "s.toml")
    c = read_coupling(t, kind, Path("."), **kw)
    t.finish()
    return c


def test_each_kind_keeps_its_defaults():
    fem = read("fem", path="material.band.dem", regions=("band",))
    band = read("shear_band", regions=("band", "outside"), cell_defaults={"confining": 105e3})
    tri = read("dem_multiscale_triaxial", path="coupling")
    assert fem.initial_probe == (0.0, 0.0, -1e-3) and band.initial_probe == (0.0, -1e-3, 0.0)
    assert tri.initial_probe is None                     # the first load step's increment
    assert fem.stress_axes == ("x", "y") and tri.stress_axes == ("x", "y") and band.stress_axes == ("x",)
    assert fem.mapping == "element" and band.mapping_of("inside") == "element" and band.mapping_of("outside") == "region"
    assert fem.tolerance is None and band.tolerance is None            # no adaptive mapping
    assert band.params.confining == 105e3 and fem.params.confining != 105e3
    for c in (fem, band, tri):
        assert c.mode == "independent" and c.probe_scale == 1.0 and c.workers == 1
        assert c.estimator() == {"dilatancy": "plastic", "moduli": "fixed", "unloading_probe": 1e-5,
                                 "elastic_pressure": None, "acceptance": "fraction", "modulus_uncertainty": 0.1,
                                 "beta_tolerance": 0.05, "min_plastic_fraction": 0.1}
    with pytest.raises(dataclasses.FrozenInstanceError):
        fem.mode = "stress_dilatancy"


def test_keys_of_another_kind_are_refused():
    """The triaxial kind's [coupling] has no cell keys (its cell is the DNS's [cell]); fem has no inside."""
    with pytest.raises(ScenarioError, match=r"s\.toml: \[coupling\] prepared: unknown key"):
        read("dem_multiscale_triaxial", {"prepared": "x"}, path="coupling")
    with pytest.raises(ScenarioError, match=r"\[material\.band\.dem\] inside: unknown key"):
        read("fem", {"inside": "element"}, path="material.band.dem")


@pytest.mark.parametrize("kind, data, message", [
    ("fem", {"stress_axes": ["w"]}, r"s\.toml: \[dem\] stress_axes: axes are 'x', 'y', 'z', got 'w'"),
    ("dem_multiscale_triaxial", {"stress_axes": ["w"]}, r"\[dem\] stress_axes: axes are"),
    ("shear_band", {"stress_axes": ["x", "y"]}, r"\[dem\] stress_axes: y is the axial \(driven\) axis"),
    ("fem", {"initial_probe": [0.0, 0.0, 0.0]}, r"\[dem\] initial_probe: must not be all zero"),
    ("fem", {"tolerance": 0.1}, r"\[dem\] tolerance: only used with mapping = \"adaptive\" \(mapping = 'element'\)"),
    ("shear_band", {"max_cells": 4}, r"\[dem\] max_cells: only used with an \"adaptive\" mapping \(inside = "),
    ("fem", {"prepared": "."}, r"\[dem\] prepared: .* is not a DEM cell directory"),
    ("fem", {"mapping": "cells"}, r"\[dem\] mapping: must be one of"),
    ("shear_band", {"probe_scale": -1.0}, r"\[dem\] probe_scale"),
])
def test_bad_keys_name_file_table_and_key(kind, data, message):
    with pytest.raises(ScenarioError, match=message):
        read(kind, data, regions=("band", "outside"))


def test_a_region_takes_its_mapping_and_the_adaptive_keys_only_if_adaptive():
    band = read("shear_band", {"inside": "adaptive", "tolerance": 0.2, "max_cells": 8}, regions=("band", "outside"))
    inside = band.for_region("inside", prepared=Path("/tmp/base"))
    outside = band.for_region("outside")
    assert (inside.mapping, inside.tolerance, inside.max_cells, inside.prepared) == ("adaptive", 0.2, 8, Path("/tmp/base"))
    assert (outside.mapping, outside.tolerance, outside.max_cells) == ("region", None, None)
    assert band.prepared is None                          # the original is unchanged


def test_the_region_law_takes_the_object_and_the_registry_builds_it():
    from multiscale import materials
    from multiscale.coupling.law import CellLawConfig
    from multiscale.coupling.region_law import DEMRegionLaw
    cfg = read("fem", {"mapping": "gauss", "stress_axes": ["x"], "probe_scale": 2.0, "moduli": "hertz"},
               path="material.band.dem", regions=("band",))
    model = DruckerPrager(5.6e6, 0.11)
    law = DEMRegionLaw("band", "drucker_prager", model, cfg)
    assert isinstance(law.cfg, CellLawConfig) and law.mapping == "gauss" and law.config is cfg
    assert (law.cfg.stress_axes, law.cfg.probe_scale, law.cfg.moduli) == (("x",), 2.0, "hertz")
    assert law.cfg.elastic == (model.elastic.K, model.elastic.G)
    with pytest.raises(ScenarioError, match=r"\[material\.band\.dem\] mode: stress_dilatancy needs critical_friction"):
        DEMRegionLaw("band", "drucker_prager", model, dataclasses.replace(cfg, mode="stress_dilatancy"))
    # [material.band] with a dem table: the registry (materials.LAWS) finds the law, fem never names it
    mat = Table({"model": "drucker_prager", "E": 5.6e6, "nu": 0.11, "critical_friction": 0.9,
                 "dem": {"mode": "stress_dilatancy"}}, "material.band", "s.toml")
    name, model = materials.build_model(mat)
    law = materials.registered_law(mat, "band", name, model, Path("."))
    mat.finish()
    assert isinstance(law, DEMRegionLaw) and law.critical == 0.9 and law.config.kind == "fem"
    assert isinstance(law.config, DEMCoupling)
    assert materials.registered_law(Table({}, "material", "s.toml"), "all", name, model, Path(".")) is None
