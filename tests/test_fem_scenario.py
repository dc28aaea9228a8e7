"""Scenario files of kind ``fem``: the shipped single-element demo equals the material point, resume
continues an interrupted run exactly, and bad files fail before any work with a message naming the key."""
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from multiscale.errors import ScenarioError
from multiscale.material_point import drive
from multiscale.materials import build_law, build_model
from multiscale.output import read_csv
from multiscale.runners import runner
from multiscale.scenario import Table, load

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "demos" / "single_element_triaxial.toml"

BASE = """
kind = "fem"
[mesh]
type = "box"
upper = [1.0, 1.0, 1.0]
cells = [1, 1, 1]
[material]
model = "drucker_prager"
E = 40e6
nu = 0.2
friction = 1.1
dilatancy = 0.3
[initial_stress]
type = "isotropic"
pressure = 100e3
[[dirichlet]]
boundary = "zmin"
component = "z"
[[dirichlet]]
boundary = "xmin"
component = "x"
[[dirichlet]]
boundary = "ymin"
component = "y"
[[dirichlet]]
boundary = "zmax"
component = "z"
value = -0.02
[[traction]]
boundary = "xmax"
pressure = 100e3
[[traction]]
boundary = "ymax"
pressure = 100e3
[stepping]
steps = 10
[output]
xdmf = false
"""


def _run(text, tmp_path, name="s.toml", resume=None):
    p = tmp_path / name
    p.write_text(text)
    root = load(p)
    return runner(root.string("kind"))(root, tmp_path / "out", resume=resume)


def test_demo_single_element_equals_material_point(tmp_path):
    """The shipped demo (MN, stress-dilatancy table) through the scenario runner: history.csv columns
    equal the material-point driver to 1e-8 relative (see test_fem_single_element for the tolerance)."""
    root = load(DEMO)
    s = runner("fem")(root, tmp_path / "out")
    h = read_csv(tmp_path / "out" / "history.csv")
    d = tomllib.loads(DEMO.read_text())
    name, model = build_model(Table(d["material"], "material", str(DEMO)))
    law = build_law(Table(d["material"], "material", str(DEMO)), name, DEMO.parent)
    mp = drive(model, law, "triaxial_compression", 100e3, -0.10, d["stepping"]["steps"])
    for k in ("sig_xx", "sig_zz", "eps_xx", "eps_v", "stress_ratio", "mu", "beta"):
        err = np.abs(h[k] - mp[k]).max() / np.abs(mp[k]).max()
        assert err < 1e-8, (k, err)
    assert s["cutbacks"] == 0
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["kind"] == "fem"
    assert (tmp_path / "out" / "results.xdmf").exists()
    # boundary forces: the top reaction is sigma_zz times the unit area
    assert np.allclose(h["Fz_zmax"], h["sig_zz"], rtol=1e-10, atol=1e-6)


def test_resume_continues_exactly(tmp_path, monkeypatch):
    """Interrupt a run at step 5 (after the step-4 checkpoint), resume it: same history as uninterrupted."""
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    full = _run(BASE, tmp_path / "a")
    ref = read_csv(tmp_path / "a" / "out" / "history.csv")
    import multiscale.fem.output as fo
    orig = fo.history_row

    def crash(pb, step, *a, **k):
        if step == 5:
            raise KeyboardInterrupt("simulated interruption")
        return orig(pb, step, *a, **k)
    monkeypatch.setattr(fo, "history_row", crash)
    with pytest.raises(KeyboardInterrupt):
        _run(BASE, tmp_path / "b")
    monkeypatch.setattr(fo, "history_row", orig)
    assert int(np.load(tmp_path / "b" / "out" / "checkpoint_1ranks_rank0.npz")["step"]) == 4
    res = _run(BASE, tmp_path / "b", resume=tmp_path / "b" / "out")
    h = read_csv(tmp_path / "b" / "out" / "history.csv")
    assert list(h["step"]) == list(ref["step"])
    for k in ("sig_zz", "sig_xx", "eps_v", "mu", "gamma_p"):
        assert np.allclose(h[k], ref[k], rtol=1e-12, atol=1e-300), k
    assert full["steps"] == res["steps"] == 10


BAD = [
    ("[mesh]\ntype = \"box\"", "[mesh]\ntype = \"sphere\"", "[mesh] type: must be one of"),
    ("cells = [1, 1, 1]", "cells = [1, 1]", "[mesh] cells: must be a list of 3 positive integers"),
    ("boundary = \"zmin\"", "boundary = \"bottom\"", "[dirichlet.0] boundary: unknown boundary 'bottom'"),
    ("component = \"x\"", "component = \"w\"", "[dirichlet.1] component: must be one of"),
    ("E = 40e6", "E = -1", "[material] E: must be > 0"),
    ("friction = 1.1", "friction = 0.1", "exceeds friction"),
    ("steps = 10", "steps = 10\nstep_size = 3", "[stepping] step_size: unknown key"),
    ("pressure = 100e3\n[[dirichlet]]", "[[dirichlet]]", "[initial_stress] pressure: missing"),
    ("[[traction]]\nboundary = \"xmax\"\npressure = 100e3", "[[traction]]\nboundary = \"xmax\"",
     "[traction.0] pressure: missing"),
]


@pytest.mark.parametrize("old,new,msg", BAD, ids=[b[2][:30] for b in BAD])
def test_bad_scenarios_fail_clearly(tmp_path, old, new, msg):
    assert old in BASE
    with pytest.raises(ScenarioError, match=None) as e:
        _run(BASE.replace(old, new, 1), tmp_path)
    assert msg in str(e.value), str(e.value)
    assert "s.toml" in str(e.value)       # names the file


def test_region_without_material_is_named(tmp_path):
    text = BASE.replace("[material]", "[regions.left]\nbox = [[0, 0, 0], [0.5, 1, 1]]\n"
                        "[regions.rest]\nbox = [[0, 0, 0], [1, 1, 1]]\n[material.left]")
    with pytest.raises(ScenarioError) as e:
        _run(text, tmp_path)
    assert "[material] rest: missing: region 'rest' needs a [material.rest] table" in str(e.value)


def test_true_triaxial_demo_sweep(tmp_path):
    """The shipped true-triaxial demo (steps reduced to 32): one run per b, both plots, and the b = 0.5
    run equals the material-point true_triaxial path to 1e-8 (see test_fem_single_element)."""
    text = (ROOT / "demos" / "true_triaxial.toml").read_text().replace("steps = 160", "steps = 32")
    p = tmp_path / "tt.toml"
    p.write_text(text)
    s = runner("fem")(load(p), tmp_path / "out")
    assert sorted(s["runs"]) == ["b_0", "b_0.5", "b_1"]
    for f in ("deviatoric_plane.png", "meridian_plane.png", "summary.json"):
        assert (tmp_path / "out" / f).stat().st_size > 1000
    d = tomllib.loads(text)
    name, model = build_model(Table(d["material"], "material", str(p)))
    law = build_law(Table(d["material"], "material", str(p)), name, p.parent)
    mp = drive(model, law, "true_triaxial", 100e3, -0.08, 32, b=0.5)
    h = read_csv(tmp_path / "out" / "b_0.5" / "history.csv")
    for k in ("sig_xx", "sig_yy", "sig_zz", "eps_v"):
        assert np.abs(h[k] - mp[k]).max() / np.abs(mp[k]).max() < 1e-8, k


def test_a_run_that_stops_early_writes_its_committed_steps(tmp_path):
    """An axial pressure ramp 100 -> 400 kPa above the Drucker-Prager limit load (eta = 1.1: sigma_1 <=
    273.7 kPa at 100 kPa confinement, closed form as in test_fem_newton: reached at 100 + 300 t = 273.7 kPa,
    t = 0.579) stops the stepping with a ConvergenceError; the committed (sub-)steps up to there are still
    written: history.csv, history.png and summary.json with completed = false and the reason."""
    import re
    from multiscale.errors import ConvergenceError
    text = BASE.replace('''[[dirichlet]]
boundary = "zmax"
component = "z"
value = -0.02
''', '''[[traction]]
boundary = "zmax"
pressure = { times = [0, 1], values = [100e3, 400e3] }
''')
    assert text != BASE
    with pytest.raises(ConvergenceError, match=r"(?s)minimum step.*committed load step\(s\) are written") as e:
        _run(text, tmp_path)
    out = tmp_path / "out"
    h = read_csv(out / "history.csv")
    n = int(re.search(r"the (\d+) committed load step", str(e.value)).group(1))
    assert len(h["t"]) == n + 1 and h["t"][0] == 0.0
    assert 0.57 < h["t"][-1] < 0.5791          # the last committed state lies just below the limit load
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] is False and "minimum step" in s["stopped"] and s["final_t"] == pytest.approx(h["t"][-1])
    assert (out / "history.png").stat().st_size > 1000
