"""The ``[cell]`` table of YADE cells (``cell_engine = "yade"``, kinds shear_band and fem): the keys of
LIGGGHTS cells alone are refused by name (a YADE cell would ignore them), YADE's own keys reach the YADE
cell's parameters (:class:`multiscale.yade.YadeParams`), the shared keys are copied from DEMParams.
Reading only (no DEM run)."""
from pathlib import Path

import pytest

from multiscale.errors import ScenarioError
from multiscale.scenario import Table

SL = -105e3


def _source(data):
    from multiscale.shear_band.dem_source import DEMSource
    return DEMSource.from_table(Table(dict(data), "dem", "s.toml"), Path("."), SL)


@pytest.mark.parametrize("key, value", [("rolling", 0.0), ("boundary", "periodic"), ("rolling_model", "epsd3"),
                                        ("target_solid_fraction", 0.6), ("ke_tol", 1e-4)])
def test_a_liggghts_only_key_is_refused_for_yade_cells(key, value):
    with pytest.raises(ScenarioError, match=rf"\[dem\.cell\] {key}: a key of LIGGGHTS cells only.*servo_every"):
        _source({"cell_engine": "yade", "cell": {key: value}})
    _source({"cell": {key: value}})            # the same key is a LIGGGHTS cell's: accepted


def test_yade_keys_reach_the_yade_cell_and_shared_keys_are_copied():
    from multiscale.coupling.sheared_law import CellEngine
    from multiscale.yade import YadeParams
    src = _source({"cell_engine": "yade", "cell": {"servo_every": 5, "avoid_ratcheting": False,
                                                   "prep_shear_servo": True, "mu": 0.4, "n_particles": 150}})
    c = src.coupling
    assert c.yade_cell == {"servo_every": 5, "avoid_ratcheting": False, "prep_shear_servo": True}
    p = YadeParams.from_dem(src.params(), **CellEngine(c.cell_engine, yade_cell=c.yade_cell).yade_cell)
    assert (p.servo_every, p.avoid_ratcheting, p.prep_shear_servo) == (5, False, True)
    assert (p.mu, p.n_particles) == (0.4, 150)               # shared: read as DEMParams, copied
    assert YadeParams.from_dem(src.params()).servo_every == YadeParams().servo_every   # not set: YADE's default


@pytest.mark.parametrize("cell, match", [({"servo_every": 0}, r"servo_every: .*>= 1"),
                                         ({"avoid_ratcheting": 1}, r"avoid_ratcheting"),
                                         ({"servo_rate_factor": -1.0}, r"servo_rate_factor")])
def test_yade_keys_are_checked(cell, match):
    with pytest.raises(ScenarioError, match=match):
        _source({"cell_engine": "yade", "cell": cell})


def test_a_yade_key_is_refused_for_liggghts_cells():
    with pytest.raises(ScenarioError, match=r"servo_every"):
        _source({"cell": {"servo_every": 5}})
