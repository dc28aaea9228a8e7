"""The TOMLs that benchmarks/biaxial_ensemble.py writes from demos/biaxial_dem.toml (no DEM, under 2 s):
each is a valid fem scenario (``multiscale check``), and each variant changes exactly what it names."""
from __future__ import annotations

import importlib.util
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ens():
    spec = importlib.util.spec_from_file_location("biaxial_ensemble", ROOT / "benchmarks" / "biaxial_ensemble.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["biaxial_ensemble"] = mod
    spec.loader.exec_module(mod)
    return mod


def _checked(tmp_path, text: str) -> dict:
    from multiscale import cli
    p = tmp_path / "scene.toml"
    p.write_text(text)
    assert cli.main(["check", str(p)]) == 0
    return tomllib.loads(text)


def test_reference_member(ens, tmp_path):
    demo = tomllib.loads((ROOT / "demos" / "biaxial_dem.toml").read_text())
    t = _checked(tmp_path, ens.scene("reference", member=2))
    top = [d for d in t["dirichlet"] if d.get("value") is not None][0]["value"]
    assert top == -0.008 * (1 + 2e-6)                                   # every increment x (1 + k 1e-6)
    sand = t["material"]["sand"]["dem"]
    assert sand["mapping"] == "gauss" and "max_cells" not in sand and "split_growth" not in sand
    assert t["stepping"] == demo["stepping"] and t["mesh"] == demo["mesh"]


def test_adaptive_mesh_and_rules(ens, tmp_path):
    t = _checked(tmp_path, ens.scene("adaptive", tolerance=0.05, max_cells=64, split_growth=0.25, mesh=(16, 32)))
    sand = t["material"]["sand"]["dem"]
    assert (sand["mapping"], sand["tolerance"], sand["max_cells"], sand["split_growth"]) == ("adaptive", 0.05, 64, 0.25)
    assert t["mesh"]["cells"] == [16, 32]
    assert t["regions"]["loose"]["box"] == [[0.0, 0.0375], [0.00625, 0.04375]]   # the same imperfection patch


def test_yade_cells(ens, tmp_path):
    base = tomllib.loads(ens.scene("adaptive", max_cells=64, split_growth=0.25))
    t = _checked(tmp_path, ens.scene("adaptive", max_cells=64, split_growth=0.25, cell_engine="yade"))
    for region in ("sand", "loose"):
        dem, ref = t["material"][region]["dem"], base["material"][region]["dem"]
        assert dem.pop("cell_engine") == "yade" and "grains" in ref and "grains" not in dem
        ref.pop("grains")
        assert dem == ref                      # nothing else differs: same cells, grains counts, rules, probes
    assert {k: v for k, v in t.items() if k != "material"} == {k: v for k, v in base.items() if k != "material"}


def test_yade_principal_cells(ens, tmp_path):
    full = tomllib.loads(ens.scene("adaptive", max_cells=64, split_growth=0.25, cell_engine="yade"))
    t = _checked(tmp_path, ens.scene("adaptive", max_cells=64, split_growth=0.25, cell_engine="yade",
                                     cell_kinematics="principal"))
    for region in ("sand", "loose"):
        assert t["material"][region]["dem"].pop("cell_kinematics") == "principal"
    assert t == full                            # the same YADE cells, only their kinematics named
    with pytest.raises(SystemExit, match="YADE cells only"):
        ens.scene("adaptive", cell_kinematics="principal")
