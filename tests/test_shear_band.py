"""Plane-strain shear band of paper section 5.3 (multiscale.shear_band): meshes, load curves, LVDT strains,
acoustic-tensor onset detection, scenario errors."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from multiscale.constitutive.drucker_prager import DruckerPrager
from multiscale.errors import ScenarioError
from multiscale.localization import continuum_tangent, min_det
from multiscale.runners import runner
from multiscale.scenario import load
from multiscale.shear_band.mesh import BAND, BandGeometry, band_arrays, band_mesh
from multiscale.shear_band.run import Loading, run_case
from multiscale.shear_band.tables import DATA, DilatancyTable, read_table

ROOT = Path(__file__).resolve().parents[1]
G = BandGeometry()


def _laws(clock, crit=1.15, inside=None, outside=None):
    inside = inside or read_table(DATA / "dilatancy_inside.csv")
    outside = outside or read_table(DATA / "dilatancy_outside.csv")
    ck = (lambda: clock[0])
    return {1: DilatancyTable(*inside, crit, clock=ck), 0: DilatancyTable(*outside, crit, clock=ck)}


def test_band_mesh_geometry_and_nested_refinement():
    pts, cells, tags = band_arrays(G, 1)
    assert cells.shape == (20, 4) and int((tags == BAND).sum()) == 4
    P = pts[cells]
    # band cells: lower/upper edges inclined at 63 degrees, perpendicular thickness 5 mm
    band = P[tags == BAND]
    ang = np.degrees(np.arctan2(band[:, 1, 1] - band[:, 0, 1], band[:, 1, 0] - band[:, 0, 0]))
    assert np.allclose(ang, 63.0, atol=1e-9)
    vert = band[:, 2, 1] - band[:, 0, 1]
    assert np.allclose(vert * np.cos(np.radians(63.0)), 0.005, rtol=1e-12)
    # area is conserved and every coarse node is a fine node (nested 2x2 refinement)
    pf, cf, tf = band_arrays(G, 2)
    assert cf.shape == (80, 4) and int((tf == BAND).sum()) == 16

    def area(p, c):
        q = p[c][:, [0, 1, 3, 2]]
        x, y = q[..., 0], q[..., 1]
        return 0.5 * np.abs(np.sum(x * np.roll(y, -1, 1) - np.roll(x, -1, 1) * y, axis=1))
    assert abs(area(pts, cells).sum() - G.width * G.height) < 1e-15
    assert abs(area(pf, cf)[tf == BAND].sum() - area(pts, cells)[tags == BAND].sum()) < 1e-15
    d = np.min(np.linalg.norm(pts[:, None] - pf[None], axis=2), axis=1)
    assert d.max() < 1e-15


@pytest.fixture(scope="module")
def band_runs():
    """20 and 80 elements to 3.5 % axial strain (before the run stops at the band's loss of ellipticity)."""
    out = {}
    for r in (1, 2):
        mesh, tags = band_mesh(MPI.COMM_WORLD, G, r)
        clock = [0.0]
        out[r] = run_case(mesh, tags, G.width, G.height, _laws(clock), Loading(axial_strain=0.035, steps=35),
                          lvdt_heights=G.lvdt_heights(), clock_ref=clock)
    return out


def test_coarse_and_fine_load_curves_agree(band_runs):
    """The nested refinement keeps the band's physical width, so the global curves agree: measured
    max relative difference 0.38 % of -I2/I1 over 0-3.5 %; the assertion allows 2 %, well below the
    ~21 % the mesh-dependent imperfection variant shows (demos/shear_band_imperfection.toml)."""
    a, b = band_runs[1].columns, band_runs[2].columns
    assert np.allclose(a["axial_strain"], b["axial_strain"])
    rel = np.max(np.abs(a["stress_ratio"] - b["stress_ratio"]) / a["stress_ratio"])
    assert rel < 0.02
    assert 0.44 < a["stress_ratio"].max() < 0.48       # measured 0.4623 (peak near 3.1 %)


def test_lvdt_strains_homogeneous_elastic_hand_computation():
    """Smooth platens (symmetry on the left face) and a friction too high to yield: homogeneous plane-strain
    elasticity with constant lateral stress gives eps_xx = nu/(1 - nu) * eps_a at every height."""
    mesh, tags = band_mesh(MPI.COMM_WORLD, G, 1)
    clock = [0.0]
    flat = (np.array([0.0, 1.0]), np.array([0.0, 0.0]))
    res = run_case(mesh, tags, G.width, G.height, _laws(clock, crit=3.0, inside=flat, outside=flat),
                   Loading(axial_strain=0.002, steps=2, platens="smooth"), lvdt_heights=(0.01, 0.13),
                   clock_ref=clock)
    c = res.columns
    assert c["plastic_points"][-1] == 0
    hand = 0.2 / 0.8 * 0.002
    assert abs(c["lvdt_lower"][-1] - hand) < 1e-10 * hand + 1e-15
    assert abs(c["lvdt_upper"][-1] - hand) < 1e-10 * hand + 1e-15
    # global axial stress from the top reaction: sigma_a0 - E' eps_a with E' = E/(1 - nu^2) (sigma_xx held)
    assert abs(c["sig_yy"][-1] - (-210e3 - 4e7 / (1 - 0.04) * 0.002)) < 1e-6 * 210e3


def test_lvdt_strains_rough_band_case_differ_between_blocks(band_runs):
    """With a rough bottom the lower LVDT pair sees less expansion than the upper one (the band shifts
    the upper block): a qualitative check of Fig. 21 with numbers: measured 0.75 % vs 1.75 % at 3.5 % (coarse)."""
    c = band_runs[1].columns
    assert 0.0 < c["lvdt_lower"][-1] < 0.7 * c["lvdt_upper"][-1]


def test_localization_detection_matches_min_det(band_runs):
    """det_probe of the last step equals min_det of the continuum tangent recomputed from the converged
    stress at the probe point with the parameters in force during that step (the tables at the previous
    step's axial strain); and the detected onset is the first step with det <= 0 (or None)."""
    res = band_runs[1]
    c = res.columns
    pb = res.problem
    q = pb.qmap
    xyz = q.coordinates()
    k = int(np.argmin(np.linalg.norm(xyz - np.asarray(res.info["probe_point"]), axis=1)))
    law = _laws([0.0])[1]
    f, d = law.at(np.array([c["axial_strain"][-2]]))
    model = DruckerPrager(4e7, 0.2)
    C = continuum_tangent(model, q.committed["stress"][k:k + 1], f, d, plastic=[bool(c["plastic_probe"][-1])])
    dm, _ = min_det(C, model.elastic, dim=2)
    assert abs(dm[0] - c["det_probe"][-1]) < 1e-9
    assert 0.0 < c["det_probe"][-1] < 0.1       # measured 0.056 at 3.5 %, heading for 0
    # the critical band orientation is close to the prescribed 63 deg (or its conjugate): measured 60.7 deg (20) and 60.0 deg (80) at 3.5 %
    assert 52.0 < abs(res.info["critical_band_angle_deg_last_step"]) < 66.0
    hit = np.nonzero(c["det_probe"] <= 0)[0]
    exp = None if hit.size == 0 else float(c["axial_strain"][hit[0]])
    assert res.info["localization_onset_axial_strain"] == exp


def _write(tmp_path, text):
    base = (ROOT / "demos" / "shear_band.toml").read_text()
    p = tmp_path / "demos" / "s.toml"
    p.parent.mkdir(parents=True, exist_ok=True)
    (tmp_path / "demos" / "data").symlink_to(ROOT / "demos" / "data")
    p.write_text(text(base))
    return p


@pytest.mark.parametrize("edit, msg", [
    (lambda s: s.replace('mode = "band"', 'mode = "bands"'), "mode"),
    (lambda s: s.replace("dilatancy_inside.csv", "nope.csv"), "nope.csv"),
    (lambda s: s.replace("height = 0.14", "height = 0.08"), "does not fit"),
    (lambda s: s.replace("cells = [4, 5]", "cells = [4]"), "cells"),
    (lambda s: s.replace("sigma_axial = -210e3", "sigma_axial = 210e3"), "compressive"),
    (lambda s: s.replace("steps = 70", "steps = 70\nfoo = 1"), "foo"),
])
def test_bad_scenarios_fail_clearly(tmp_path, edit, msg):
    p = _write(tmp_path, edit)
    with pytest.raises(ScenarioError, match=msg):
        root = load(p)
        runner(root.string("kind"))(root, tmp_path / "out")


def test_resume_is_refused(tmp_path):
    p = _write(tmp_path, lambda s: s)
    root = load(p)
    with pytest.raises(ScenarioError, match="resume"):
        runner("shear_band")(root, tmp_path / "out", resume=tmp_path)


def test_table_hardening_onset_at_the_peak(band_runs):
    """With the hardening modulus implied by the tables (H = pressure * d eta/d gamma_p, negative once the
    band's dilatancy decays) the band point loses ellipticity at the first post-peak step: measured 3.1 %
    (peak of -I2/I1 at 3.1 %), the H = 0 determinant is still 0.14 there."""
    for r in (1, 2):
        c, info = band_runs[r].columns, band_runs[r].info
        a = info["localization_onset_axial_strain_table_H"]
        assert a is not None and abs(a - info["peak_axial_strain"]) <= 0.0015
        k = int(np.nonzero(np.isclose(c["axial_strain"], a))[0][0])
        assert c["det_probe_table_H"][k] <= 0.0 < c["det_probe_table_H"][k - 1]
        assert c["H_table"][k] < 0.0 < c["H_table"][k - 2]
        assert c["det_probe"][k] > 0.05


def test_shipped_demo_one_command(tmp_path):
    """demos/shear_band.toml through the runner: every figure as PNG + CSV, XDMF, and the summary keys
    (measured: peak 0.4623, onset 3.1 %, coarse/fine 0.38 %)."""
    out = tmp_path / "out"
    s = runner("shear_band")(load(ROOT / "demos" / "shear_band.toml"), out)
    for f in ("stress_ratio", "lvdt_lateral_strains", "acoustic_determinant", "deviatoric_strain_deformed"):
        assert (out / f"{f}.png").stat().st_size > 1000 and (out / f"{f}.csv").exists()
    assert (out / "deviatoric_strain_80_elements.xdmf").exists()
    assert abs(s["peak_stress_ratio"] - 0.4623) < 0.002
    assert abs(s["localization_onset_axial_strain"] - 0.031) < 0.0015
    assert s["coarse_fine_max_relative_difference"] < 0.02
