"""multiscale.overrides: dotted overrides of a scenario, the sweep, and TOML dumping.

References: ``tomllib`` (the reader the scenarios use) reads :func:`dump_toml`'s text back to the same
dicts; the sweep's copies differ from the scenario in the swept key only."""
import tomllib

import pytest

from multiscale.errors import ScenarioError
from multiscale.overrides import apply, dump_toml, sweep

SC = {"kind": "fem", "title": "t \"q\"", "material": {"E": 1e6, "nu": 0.3, "table": {"x": [0.0, 0.1]}},
      "traction": [{"face": "top", "value": -1e5}, {"face": "right", "follow": {"b": 0.5, "of": "top"}}],
      "sweep": {"b": [0.0, 1.0]}, "flag": True, "n": 3}


def test_apply_sets_nested_keys_and_list_entries_on_a_copy():
    out = apply(SC, {"material.nu": 0.25, "dem.cell.n_particles": 200, "traction.1.follow.b": 1.0},
                drop=("sweep",))
    assert out["material"]["nu"] == 0.25 and out["dem"] == {"cell": {"n_particles": 200}}
    assert out["traction"][1]["follow"]["b"] == 1.0 and "sweep" not in out
    assert SC["material"]["nu"] == 0.3 and SC["traction"][1]["follow"]["b"] == 0.5 and "sweep" in SC


def test_bad_overrides_name_the_path():
    with pytest.raises(ScenarioError, match="traction.5.follow.b"):
        apply(SC, {"traction.5.follow.b": 1.0})
    with pytest.raises(ScenarioError, match="'material.E.x'"):
        apply(SC, {"material.E.x": 1.0})
    with pytest.raises(ScenarioError, match="no table 'dem'"):
        apply(SC, {"dem.seed": 1}, create=False)


def test_sweep_changes_the_swept_key_only():
    runs = sweep(SC, "traction.1.follow.b", [0.0, 0.25, 1.0], lambda b: f"b_{b:g}", drop=("sweep",))
    assert [n for n, _ in runs] == ["b_0", "b_0.25", "b_1"]
    for (_, d), b in zip(runs, (0.0, 0.25, 1.0)):
        ref = {k: v for k, v in SC.items() if k != "sweep"}
        assert d["traction"][1]["follow"].pop("b") == b
        ref = apply(ref, {})
        ref["traction"][1]["follow"].pop("b")
        assert d == ref


def test_dump_toml_reads_back():
    d = {k: v for k, v in SC.items() if k not in ("traction",)}
    assert tomllib.loads(dump_toml(d)) == d
    with pytest.raises(TypeError, match="cannot write"):
        dump_toml({"a": None})
