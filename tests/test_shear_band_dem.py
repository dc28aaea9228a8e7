"""The plane-strain band specimen with its material from DEM cells (kind shear_band with [dem], issue 6).

One tiny run (20 elements, 150-grain cells, 3 load steps of 2e-4 with smooth platens) through the CLI:
the cell count and their mapping to elements, the parameters the FE state carries against what the cells
reported, the consolidated cell state, the continuum elasticity taken from the cell and the elastic first
step against its closed form. Without DEM: the unloading-probe gate of the dilatancy (on a probe recorded
in the demo) and the dilatancy-above-friction guard."""
import json

import numpy as np
import pytest

from multiscale.output import read_csv

from conftest import run_cli

pytestmark = pytest.mark.dem

E, NU = 4.0e7, 0.2     # [material]: the tables reference's (the DEM run takes the cells' by default)
SA, SL = -210e3, -105e3
STEP = 2e-4            # nominal axial strain of one load step (E, nu of the cells: step 1 elastic, 3 plastic)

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
    # the tiny run's cells give beta ~ -0.5 against eta ~ 0.77: no point needs the beta > eta guard
    assert np.all(c["inadmissible_kept"] == 0) and run["inadmissible_kept"] == 0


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


def test_continuum_elasticity_is_the_cells(tiny, tmp_path):
    """E = nu = "cell" (the default): the DEM run's E, nu are those of an all-strain-controlled -1e-5 probe
    along y of the consolidated cell, checked here from the raw stress increments of that probe, re-run
    on a clone (deterministic: the same deck from the same restart), with formulas other than the
    code's K, G route: uniaxial strain gives M = d sig_yy/d eps and lam = d sig_lat/d eps, so
    nu = lam/(M + lam) and E = M (1 + nu)(1 - 2 nu)/(1 - nu). Round-off only: 1e-9.
    The probe is in the linear range: the three uniaxial probes add up to the isotropic one (measured
    within 2.5 % on every diagonal component, 150 grains; 5 % allowed), while at 1e-4 (plastic: M 46 %
    lower) the same sum is off by 9.4 % (measured on this cell). The cells are far softer than the
    tables version's 40 MPa."""
    from multiscale.dem.cell import DEMCell
    s = json.loads((tiny / "summary.json").read_text())
    el = s["elasticity"]
    assert el["source"] == "cell" and el["probe"] == -1e-5
    assert s["tables_elasticity"] == {"E": E, "nu": NU}
    base = DEMCell.load(tiny / "cells" / "base")
    ds = {}
    for name, de in (("y", [0.0, -1e-5, 0.0]), ("x", [-1e-5, 0.0, 0.0]), ("z", [0.0, 0.0, -1e-5]),
                     ("iso", [-1e-5] * 3)):
        rec = base.clone(tmp_path / name).probe(de, (False, False, False))
        ds[name] = np.diag(np.asarray(rec["dsigma"], float))
        if name == "y":
            d = float(rec["deps"][1])
    M, lam = ds["y"][1] / d, 0.5 * (ds["y"][0] + ds["y"][2]) / d
    nu = lam / (M + lam)
    assert el["nu"] == pytest.approx(nu, rel=1e-9)
    assert el["E"] == pytest.approx(M * (1 + nu) * (1 - 2 * nu) / (1 - nu), rel=1e-9)
    assert np.allclose(ds["x"] + ds["y"] + ds["z"], ds["iso"], rtol=0.05, atol=0)
    assert 0.5e6 < el["E"] < 0.5 * E and 0.0 <= el["nu"] < 0.5


def test_elastic_first_step_matches_the_closed_form(tiny):
    """Smooth platens, every point elastic in step 1 (the cells' friction, from a 1e-3 probe, is above the
    FE's q/p after a 2e-4 step): plane strain gives sigma_yy = sigma_a - E/(1 - nu^2) eps,
    sigma_zz = sigma_l + nu d sigma_yy, and the global -I2/I1 of diag(sigma_l, sigma_yy, sigma_zz), with
    the cells' E and nu (summary elasticity). The Newton tolerance is 1e-10 relative: 1e-8."""
    h = read_csv(tiny / "history_20_elements.csv")
    el = json.loads((tiny / "summary.json").read_text())["elasticity"]
    e, nu = el["E"], el["nu"]
    assert h["plastic_points"][1] == 0
    dsy = -e / (1 - nu ** 2) * STEP
    syy, szz = SA + dsy, SL + nu * dsy
    assert h["sig_yy"][1] == pytest.approx(syy, rel=1e-8)
    assert h["sig_zz"][1] == pytest.approx(szz, rel=1e-8)
    # the paper's ratio -I2/I1 with I1 = tr sigma, I2 = |dev sigma| (multiscale.constitutive.invariants)
    sig = np.array([SL, syy, szz])
    I1 = sig.sum()
    I2 = np.linalg.norm(sig - I1 / 3)
    assert h["stress_ratio"][1] == pytest.approx(-I2 / I1, rel=1e-8)
    # the later steps are plastic: the cells' friction governs them
    assert h["plastic_points"][-1] > 0


def test_region_laws_correct_the_dilatancy_with_the_continuum_moduli(tiny):
    """The elastic correction of the cells' plastic dilatancy uses the model's K, G, i.e. the cells' own
    when E = nu = "cell" (exact: the same floats through Elasticity)."""
    from multiscale.constitutive.drucker_prager import DruckerPrager
    from multiscale.shear_band.dem_source import DEMSource, make_laws
    from multiscale.scenario import Table
    from mpi4py import MPI
    el = json.loads((tiny / "summary.json").read_text())["elasticity"]
    src = DEMSource.from_table(Table({}, "dem"), tiny, SL)
    assert src.E is None and src.nu is None          # "cell" is the default
    laws = make_laws(src, np.array([1] * 4 + [0] * 16), DruckerPrager(el["E"], el["nu"]), "drucker_prager",
                     tiny / "cells" / "base", tiny / "unused", MPI.COMM_WORLD)
    for law in laws.values():
        assert law.cfg.elastic == pytest.approx((el["K"], el["G"]), rel=1e-12)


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
    ('E = "soft"', 'must be "cell"'),
    ('nu = -0.1', "nu"),
    ('tolerance = 0.1', "only used with an \"adaptive\" mapping"),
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
    from multiscale.scenarios.shear_band import read_scenario
    sc = read_scenario(load(ROOT / "demos" / "shear_band_dem.toml"))
    dem = sc.dem
    assert sc.mode == "band" and sc.refinements == [1] and sc.geometry.nx * sc.geometry.ny == 20
    assert dem.inside == "element" and dem.outside == "region" and dem.stress_axes == ("x",)
    assert dem.params().confining == -sc.loading.sigma_lateral == 105e3
    assert sc.inside is not None        # the tables reference curve


def test_explicit_elasticity_does_not_probe():
    """Numbers in [dem] replace the cell's: no cell is touched (None stands for it)."""
    from multiscale.scenario import Table
    from multiscale.shear_band.dem_source import DEMSource, continuum_elasticity
    src = DEMSource.from_table(Table({"E": 4.0e7, "nu": 0.2}, "dem"), ".", SL)
    assert continuum_elasticity(src, None) == {"source": "explicit", "E": 4.0e7, "nu": 0.2}


# The outside cell's last two probes in the demo with the tables' E = 40 MPa (it stopped at 4.23 %): step 42
# loads the cell (y shortened), step 43 is the outside region's elastic rebound (y lengthened by 2.1e-4,
# 52 of its 64 points unloading, 10 still plastic by the band). deps principal, dsigma and stress 3x3 [Pa].
PROBE_LOADING = dict(deps=[8.172724355702054e-05, -0.00025044045547029017, 0.0],
                     dsigma=np.diag([-468.97101016498345, -928.6452757880907, -399.624541049503]),
                     stress=np.diag([-112960.34792325323, -300573.71932810533, -154982.2458390818]))
PROBE_REBOUND = dict(deps=[-9.17011673531565e-06, 0.0002116493324029203, 0.0],
                     dsigma=np.diag([275.22034285924747, 1559.6805850847159, 279.92293147018063]),
                     stress=np.diag([-112315.61624532143, -296114.11322564154, -154027.3272386558]))
K_FE, G_FE = 4.0e7 / (3 * (1 - 2 * 0.2)), 4.0e7 / (2 * 1.2)
K_CELL, G_CELL = 4.326e6, 5.926e6        # the demo's consolidated cell (elastic probe -1e-5 along y)


@pytest.mark.parametrize("K, G", [(K_FE, G_FE), (K_CELL, G_CELL)])
def test_an_unloading_probe_gives_no_dilatancy(K, G):
    """The rebound probe reported beta = 1.44 > eta = 0.89 (the DP return map refused it). Its plastic
    fraction passes the 0.1 gate with either moduli (0.82 with the FE's, 0.50 with the cell's), so the
    gate alone does not catch it; its "plastic" shear runs against the stress deviator (cosine -0.98,
    -0.99), so it is not measurable, while the loading probe before it is (cosine 0.999, 0.997; all 217 probes
    of that run that loaded their cell had >= 0.936). Margins: 0.5 on either side."""
    from multiscale.coupling.upscaling import measurable, plastic_alignment
    from multiscale.dem.measures import plastic_increments
    for probe, loading in ((PROBE_LOADING, True), (PROBE_REBOUND, False)):
        evp, esp, es = plastic_increments(probe["deps"], probe["dsigma"], K, G)
        a = plastic_alignment(probe["deps"], probe["dsigma"], probe["stress"], K, G)
        assert measurable(esp, es, 0.1)                  # the fraction gate lets both through
        assert (a > 0.5) if loading else (a < -0.5)
        assert measurable(esp, es, 0.1, a) == loading


def test_plastic_alignment_closed_forms():
    """Exact elastic increment: no plastic part, cosine 0 (not measurable); a plastic increment along the
    stress deviator added: +1; against it: -1 (to round-off)."""
    from multiscale.coupling.upscaling import measurable, plastic_alignment
    K, G = 4e6, 6e6
    s = np.diag([-100e3, -200e3, -120e3])
    ds = np.array([-100.0, -500.0, -150.0])
    m = ds.mean()
    de_el = m / (3 * K) + (ds - m) / (2 * G)
    n = np.diag(s) - np.trace(s) / 3
    assert plastic_alignment(de_el, np.diag(ds), s, K, G) == pytest.approx(0.0, abs=1e-9)
    dp = 1e-4 * n / np.linalg.norm(n)
    assert plastic_alignment(de_el + dp, np.diag(ds), s, K, G) == pytest.approx(1.0, abs=1e-12)
    assert plastic_alignment(de_el - dp, np.diag(ds), s, K, G) == pytest.approx(-1.0, abs=1e-12)
    assert not measurable(1.0, 1.0, 0.1, 0.0) and measurable(1.0, 1.0, 0.1, 0.3)


def test_dilatancy_above_friction_keeps_the_previous_parameters(capsys):
    """The guard of TimedRegionLaw: a point whose cell gives beta > eta (DP) keeps its previous pair,
    the others take the new one, and the step is printed."""
    from multiscale.shear_band.dem_source import TimedRegionLaw
    law = TimedRegionLaw.__new__(TimedRegionLaw)        # only the guard's attributes are needed
    law.name, law.model_name, law.steps = "outside", "drucker_prager", [{}]
    f, d, kept = law._admissible([0.90, 0.89, 0.95], [0.10, 1.44, 0.95], [0.88, 0.88, 0.80], [0.05, -0.74, 0.02])
    assert kept == 1
    assert f.tolist() == [0.90, 0.88, 0.95] and d.tolist() == [0.10, -0.74, 0.95]   # beta = eta is admissible
    assert "dilatancy above friction" in capsys.readouterr().out
    law.model_name = "matsuoka_nakai"                    # MN has no such restriction here
    assert law._admissible([0.5], [0.9], [0.4], [0.1])[2] == 0


def test_adaptive_tolerance_reaches_the_region_law():
    """``[dem] tolerance`` is the adaptive mapping's single knob: it must be what the band's
    DEMRegionLaw config carries (and no other region's)."""
    from multiscale.scenario import Table
    from multiscale.shear_band.dem_source import DEMSource
    src = DEMSource.from_table(Table({"inside": "adaptive", "tolerance": 0.2}, "dem"), ".", SL)
    assert src.region_config(1, ".").tolerance == 0.2 and src.region_config(1, ".").mapping == "adaptive"
    assert src.region_config(0, ".").tolerance is None
