"""The plane-strain band specimen with its material from DEM cells (kind shear_band with [dem], issue 6).

One tiny run (20 elements, 150-grain cells, 3 load steps of 5e-5 with smooth platens) through the CLI:
the cell count and their mapping to elements, the parameters the FE state carries against what the cells
reported, the consolidated cell state, and the elastic first step against its closed form."""
import json

import numpy as np
import pytest

from multiscale.output import read_csv

from conftest import run_cli

pytestmark = pytest.mark.dem

E, NU = 4.0e7, 0.2
SA, SL = -210e3, -105e3
STEP = 5e-5            # nominal axial strain of one load step

SCENARIO = """kind = "shear_band"
mode = "band"
[specimen]
cells = [4, 5]
band_row = 2
refinements = [1]
[material]
E = {E!r}
nu = {NU!r}
critical_friction = 1.15
[dem]
seed = 3
initial_probe = [0.0, -1e-3, 0.0]
workers = 2
{extra}
[dem.cell]
n_particles = 150
[loading]
sigma_axial = {SA!r}
sigma_lateral = {SL!r}
axial_strain = {total!r}
steps = 3
platens = "smooth"
[output]
xdmf = false
png = false
"""


def scenario_text(extra=""):
    return SCENARIO.format(E=E, NU=NU, SA=SA, SL=SL, total=3 * STEP, extra=extra)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    import shutil
    if shutil.which("liggghts") is None:
        pytest.skip("liggghts binary not installed")
    d = tmp_path_factory.mktemp("band_dem")
    f = d / "tiny.toml"
    f.write_text(scenario_text())
    run_cli("run", f, "--out", d / "out")
    return d / "out"


def test_one_cell_per_band_element_and_one_outside(tiny):
    s = json.loads((tiny / "summary.json").read_text())
    run = s["runs"]["20_elements"]
    assert run["band_elements"] == 4 and run["outside_elements"] == 16
    assert run["cells_per_region"] == {"band": 4, "outside": 1}
    assert s["n_cells"] == run["band_elements"] + 1 == 5
    # the cells on disk: exactly these working directories
    assert len(list((tiny / "20_elements" / "cells" / "band" / "rank0").glob("g*"))) == 4
    assert len(list((tiny / "20_elements" / "cells" / "outside" / "rank0").glob("g*"))) == 1
    c = read_csv(tiny / "cells.csv")
    assert np.all(c["cells"][c["region"] == 0] == 1) and np.all(c["cells"][c["region"] == 1] == 4)
    for k in ("dem_wall_time_s", "dem_cpu_time_s", "wall_time_s", "cpu_time_s", "peak_stress_ratio"):
        assert np.isfinite(s[k]), k
    assert s["dem_wall_time_s"] <= s["wall_time_s"]     # a part of the whole (consistency, not speed)


def test_fe_parameters_are_what_the_cells_reported(tiny):
    """The FE quadrature state at the end (element averages) against the last record of every cell: each
    band element carries its own cell's (eta, beta), every outside element the one outside cell's. Both
    are the same float64 numbers passed through averaging of 4 equal Gauss-point values: 1e-12."""
    p = read_csv(tiny / "cell_parameters.csv")
    el = read_csv(tiny / "element_parameters.csv")
    last = p["step"] == p["step"].max()
    assert last.sum() == 5
    band = last & (p["region"] == 1)
    assert sorted(p["mesh_element"][band].astype(int)) == sorted(np.nonzero(el["region"] == 1)[0])
    for e, f, d in zip(p["mesh_element"][band].astype(int), p["friction"][band], p["dilatancy"][band]):
        assert el["region"][e] == 1
        assert el["friction"][e] == pytest.approx(f, rel=1e-12)
        assert el["dilatancy"][e] == pytest.approx(d, rel=1e-12)
    out = last & (p["region"] == 0)
    assert p["mesh_element"][out][0] == -1          # the outside cell serves all 16 elements
    o = el["region"] == 0
    assert np.allclose(el["friction"][o], p["friction"][out][0], rtol=1e-12, atol=0)
    assert np.allclose(el["dilatancy"][o], p["dilatancy"][out][0], rtol=1e-12, atol=0)
    # the parameters did change from the initial probe's (the cells were run at every step)
    first = (p["step"] == 0) & (p["region"] == 1)
    assert np.all(np.abs(p["friction"][band] - p["friction"][first][0]) > 1e-6)


def test_cell_consolidated_to_the_specimen_stress(tiny):
    """Last state of the committed stress path: the y wall stress within the path's tolerance (0.5 %),
    x and z held by the servo (its equilibrium criterion is 0.5 %; 1 % leaves a margin)."""
    c = read_csv(tiny / "consolidation.csv")
    assert c["advance"].size >= 2
    assert c["wall_yy"][-1] == pytest.approx(SA, rel=5e-3)
    assert np.allclose(c["wall_xx"], SL, rtol=1e-2) and np.allclose(c["wall_zz"], SL, rtol=1e-2)
    s = json.loads((tiny / "summary.json").read_text())
    assert s["base_cell"]["consolidation_advances"] == c["advance"].size


def test_elastic_first_step_matches_the_closed_form(tiny):
    """Smooth platens, every point elastic in step 1 (the cells' friction, from a 1e-3 probe, is above the
    FE's q/p after a 5e-5 step): plane strain gives sigma_yy = sigma_a - E/(1 - nu^2) eps,
    sigma_zz = sigma_l + nu d sigma_yy, and the global -I2/I1 of diag(sigma_l, sigma_yy, sigma_zz).
    The Newton tolerance is 1e-10 relative: 1e-8."""
    h = read_csv(tiny / "history_20_elements.csv")
    assert h["plastic_points"][1] == 0
    dsy = -E / (1 - NU ** 2) * STEP
    syy, szz = SA + dsy, SL + NU * dsy
    assert h["sig_yy"][1] == pytest.approx(syy, rel=1e-8)
    assert h["sig_zz"][1] == pytest.approx(szz, rel=1e-8)
    # the paper's ratio -I2/I1 with I1 = tr sigma, I2 = |dev sigma| (multiscale.constitutive.invariants)
    sig = np.array([SL, syy, szz])
    I1 = sig.sum()
    I2 = np.linalg.norm(sig - I1 / 3)
    assert h["stress_ratio"][1] == pytest.approx(-I2 / I1, rel=1e-8)
    # the later steps are plastic: the cells' friction governs them
    assert h["plastic_points"][-1] > 0


def test_a_consolidated_cell_is_not_consolidated_again(tiny, tmp_path):
    from multiscale.dem.cell import DEMCell
    from multiscale.errors import ScenarioError
    from multiscale.shear_band.dem_source import consolidate
    cell = DEMCell.load(tiny / "cells" / "base").clone(tmp_path / "c")
    assert consolidate(cell, SA, SL, tol=5e-3) == []
    assert cell.meta["state"] == DEMCell.load(tiny / "cells" / "base").meta["state"]   # nothing committed
    with pytest.raises(ScenarioError, match="lateral stress"):
        consolidate(cell, SA, 2 * SL)


def run_inprocess(f, out):
    from multiscale.runners import runner
    from multiscale.scenario import load
    return runner("shear_band")(load(f), out)


@pytest.mark.parametrize("extra, message", [
    ('stress_axes = ["y"]', "axial"),
    ('prepared = "."', "not a DEM cell"),
    ('inside = "everything"', "must be one of"),
    ('typo = 1', "unknown key"),
])
def test_bad_dem_tables_are_refused_before_any_work(tmp_path, extra, message):
    from multiscale.errors import ScenarioError
    f = tmp_path / "bad.toml"
    f.write_text(scenario_text(extra))
    with pytest.raises(ScenarioError, match=message):
        run_inprocess(f, tmp_path / "out")
    assert not (tmp_path / "out" / "cells").exists()


def test_dem_needs_mode_band(tmp_path):
    from multiscale.errors import ScenarioError
    text = scenario_text().replace('mode = "band"', 'mode = "imperfection"')
    text += '[imperfection]\nmeshes = [[4, 14]]\nbox = [[0.0, 0.06], [0.01, 0.08]]\n'
    f = tmp_path / "imp.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError, match="mode = .band. only"):
        run_inprocess(f, tmp_path / "out")


def test_shipped_demo_reads():
    """demos/shear_band_dem.toml is valid (read only, nothing run): 20 elements, DEM band, tables reference."""
    from conftest import ROOT
    from multiscale.scenario import load
    from multiscale.shear_band import scenario as S
    mode, geom, refs, mat, inside, outside, measure, load_, imp, xdmf, png, dem = S._read(
        load(ROOT / "demos" / "shear_band_dem.toml"))
    assert mode == "band" and refs == [1] and geom.nx * geom.ny == 20
    assert dem.inside == "element" and dem.outside == "region" and dem.stress_axes == ["x"]
    assert dem.cell["confining"] == -load_.sigma_lateral == 105e3
    assert inside is not None        # the tables reference curve
