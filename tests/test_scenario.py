"""Scenario files: the CLI runs a material-point scenario; malformed files fail before any work with a
message naming the bad key (exit code 2, no traceback)."""
import json

import numpy as np
import pytest

from multiscale.output import read_csv

from conftest import ROOT, run_cli

BASE = """kind = "material_point"
[material]
model = "drucker_prager"
E = 300e6
nu = 0.25
friction = 0.6
dilatancy = 0.2
[loading]
path = "triaxial_compression"
confining = 860e3
axial_strain = -0.05
steps = 100
"""

COLUMNS = ["step", "eps_xx", "eps_yy", "eps_zz", "sig_xx", "sig_yy", "sig_zz", "p", "q", "eps_v", "eps_s",
           "stress_ratio", "mu", "beta"]


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_run_material_point_scenario_writes_contract_outputs(tmp_path):
    f = write(tmp_path, BASE)
    run_cli("run", f, "--out", tmp_path / "out")
    h = read_csv(tmp_path / "out" / "history.csv")
    assert list(h)[:len(COLUMNS)] == COLUMNS
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert (tmp_path / "out" / "stress_strain.png").stat().st_size > 10_000
    # DP limit state: eta = q/p; the stress ratio -I2/I1 = eta / (3 sqrt(3/2))
    assert h["q"][-1] / h["p"][-1] == pytest.approx(0.6, rel=1e-10)
    assert s["peak_stress_ratio"] == pytest.approx(0.6 / (3 * np.sqrt(1.5)), rel=1e-10)
    assert h["p"][0] == pytest.approx(860e3) and s["wall_time_s"] > 0


def test_shipped_material_point_demo_runs(tmp_path):
    run_cli("run", ROOT / "demos" / "material_point_triaxial.toml", "--out", tmp_path)
    h = read_csv(tmp_path / "history.csv")
    # friction from stress-dilatancy: tan phi = tan 30 deg + tan psi, psi back to 0 at the end
    c = -np.array([h["sig_xx"][-1], h["sig_yy"][-1], h["sig_zz"][-1]])
    assert c.max() / c.min() == pytest.approx(3.0, rel=1e-3)
    assert h["eps_v"][-1] > 0  # dilated


@pytest.mark.parametrize("edit,message", [
    (("E = 300e6", "E = -1"), "[material] E: must be > 0"),
    (("nu = 0.25", "nu = 0.7"), "[material] nu: must lie in (-1, 0.5)"),
    (("friction = 0.6", "friction = -0.1"), "[material] friction: must be >= 0"),
    (("dilatancy = 0.2", "dilatancy = 0.9"), "exceeds"),
    (("steps = 100", "steps = 0"), "[loading] steps: must be >= 1"),
    (("steps = 100", 'steps = "many"'), "[loading] steps: must be an integer"),
    (("axial_strain = -0.05", "axial_strain = 0.05"), "must be negative for triaxial compression"),
    (("path = \"triaxial_compression\"", "path = \"shear\""), "[loading] path: must be one of"),
    (("kind = \"material_point\"", "kind = \"nonsense\""), "kind: must be one of"),
    (("confining = 860e3\n", "confining = 860e3\nconfinig = 1\n"), "[loading] confinig: unknown key"),
    (("dilatancy = 0.2\n", ""), "[material] dilatancy: missing"),
    (("[loading]", "[loadin]"), "s.toml: loading: missing (required)"),
])
def test_bad_scenarios_fail_with_clear_messages(tmp_path, edit, message):
    f = write(tmp_path, BASE.replace(*edit))
    p = run_cli("run", f, "--out", tmp_path / "out", check=False)
    assert p.returncode == 2
    assert message in p.stderr
    assert "Traceback" not in p.stderr
    assert not (tmp_path / "out" / "history.csv").exists()


def test_not_toml_and_missing_file(tmp_path):
    p = run_cli("run", write(tmp_path, "kind = = 3"), check=False)
    assert p.returncode == 2 and "not valid TOML" in p.stderr
    p = run_cli("run", tmp_path / "absent.toml", check=False)
    assert p.returncode == 2 and "scenario file not found" in p.stderr
