"""Plane-strain shear band of paper section 5.3 (multiscale.shear_band): meshes, load curves, LVDT strains,
acoustic-tensor onset detection, scenario errors."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from mpi4py import MPI

from multiscale.errors import ScenarioError
from multiscale.output import read_csv
from multiscale.runners import runner
from multiscale.scenario import load
from multiscale.shear_band.mesh import BAND, BandGeometry, band_arrays, band_mesh
from multiscale.shear_band.run import Loading, run_case
from multiscale.shear_band.tables import DATA, psi_table_law, read_table

ROOT = Path(__file__).resolve().parents[1]
G = BandGeometry()


def _laws(clock, crit=1.15, inside=None, outside=None, dilatancy_map="triaxial"):
    inside = inside or read_table(DATA / "dilatancy_inside.csv")
    outside = outside or read_table(DATA / "dilatancy_outside.csv")
    ck = (lambda: clock[0])
    # default: the triaxial psi -> beta map, with which the values asserted on these runs were measured
    # (regression values); the shipped demo uses the plane-strain map (test_shipped_demo_one_command)
    return {1: psi_table_law(*inside, crit, clock=ck, dilatancy_map=dilatancy_map),
            0: psi_table_law(*outside, crit, clock=ck, dilatancy_map=dilatancy_map)}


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
    ~21 % the mesh-dependent imperfection variant shows (demos/shear_band_imperfection.toml). The
    coarse/fine agreement is a mesh-convergence check; the peak band (0.44, 0.48) is a regression check."""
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


def _rudnicki_rice(S, eta, beta, E, nu):
    """Closed form (Rudnicki & Rice 1975, verification.md) for the cohesionless DP of this package at the
    3x3 tension-positive stress S, with the band containing the intermediate principal axis: the
    critical hardening H_cr [Pa] and the band normal's angle theta0 [rad] from the most compressive axis.
    With H = 0 the minimum over such bands of det A/det A_el is 1 - (A + H_cr)/A = -H_cr/A,
    A = 3G + K eta beta (rank-one update of the elastic acoustic tensor, its maximum at theta0)."""
    G, K = E / (2 * (1 + nu)), E / (3 * (1 - 2 * nu))
    w = np.linalg.eigvalsh(S)
    s = w - w.mean()
    N = s[1] / np.sqrt(0.5 * np.sum(s * s))
    mu, b = eta / np.sqrt(3), beta / np.sqrt(3)
    h_cr = G * ((1 + nu) / (9 * (1 - nu)) * (b - mu) ** 2 - (1 + nu) / 2 * (N + (b + mu) / 3) ** 2)
    alpha = ((2 / 3) * (1 + nu) * (b + mu) - N * (1 - 2 * nu)) / np.sqrt(4 - 3 * N ** 2)
    assert abs(alpha) < 1     # an interior critical angle, where the formula holds
    H_cr = 3 * h_cr
    return H_cr, -H_cr / (3 * G + K * eta * beta), np.pi / 4 + np.arcsin(alpha) / 2


@pytest.mark.parametrize("r", [1, 2])
def test_localization_detection_matches_rudnicki_rice(band_runs, r):
    """det_probe of the last step and the critical band angle against the Rudnicki-Rice closed form at the
    converged probe-point stress, with the parameters in force during that step (the tables at the
    previous step's axial strain). The out-of-plane stress is the intermediate one, so the plane-strain
    search (normals in x-y) is the closed form's. Measured: det 0.0564658 (20 elements) and 0.0488032 (80)
    agree to 9e-16 and 6e-15 relative (1e-12 allowed); the band inclination (the normal at theta0 from
    the most compressive in-plane axis, rotated by that axis' tilt of 2.58 and 1.75 deg) to 1e-4 deg
    (the search's 1e-6 rad: 1e-3 deg allowed). The detected onset is the first step with det <= 0."""
    from multiscale.constitutive.tensors import from_mandel
    res = band_runs[r]
    c = res.columns
    q = res.problem.qmap
    k = int(np.argmin(np.linalg.norm(q.coordinates() - np.asarray(res.info["probe_point"]), axis=1)))
    eta, beta = (float(v[0]) for v in _laws([0.0])[1].at(np.array([c["axial_strain"][-2]])))
    S = from_mandel(q.committed["stress"][k:k + 1])[0]
    w, V = np.linalg.eigh(S)
    assert w[0] < S[2, 2] < w[2] and abs(S[0, 2]) + abs(S[1, 2]) == 0.0   # z principal and intermediate
    assert c["plastic_probe"][-1]
    H_cr, det_ref, theta0 = _rudnicki_rice(S, eta, beta, 4e7, 0.2)
    assert c["det_probe"][-1] == pytest.approx(det_ref, rel=1e-12)
    assert 0.0 < c["det_probe"][-1] < 0.1       # measured 0.056 at 3.5 %, heading for 0
    # band inclination from the horizontal of the two conjugate normals at +-theta0 from the compressive axis
    a = np.degrees(np.arctan2(V[1, 0], V[0, 0]))
    incl = [((a + sgn * np.degrees(theta0)) - 90.0 + 90.0) % 180.0 - 90.0 for sgn in (1, -1)]
    got = res.info["critical_band_angle_deg_last_step"]
    assert min(abs(got - i) for i in incl) < 1e-3, (got, incl)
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
    (lambda s: s.replace('control = "band_slip"', 'control = "arc_length"'), "control"),
    (lambda s: s.replace("steps = 70", "steps = 70\nmax_strain_increment = -0.01"), "max_strain_increment"),
])
def test_bad_scenarios_fail_clearly(tmp_path, edit, msg):
    p = _write(tmp_path, edit)
    with pytest.raises(ScenarioError, match=msg):
        root = load(p)
        runner(root.string("kind"))(root, tmp_path / "out")


def test_resume_reruns_from_the_start(tmp_path, capsys):
    """The kind keeps no checkpoints: --resume into an interrupted folder runs the band again and gives
    the history of a fresh run (the solver is deterministic: compared exactly)."""
    p = _write(tmp_path, lambda s: s.replace("steps = 70", "steps = 6"))
    runner("shear_band")(load(p), tmp_path / "fresh")
    (tmp_path / "cut").mkdir()
    (tmp_path / "cut" / "history_20_elements.csv").write_text("# left by an interrupted run\nstep\n0\n")
    runner("shear_band")(load(p), tmp_path / "cut", resume=tmp_path / "cut")
    assert "reruns the band from the start" in capsys.readouterr().out
    for f in sorted((tmp_path / "fresh").glob("history_*.csv")):
        a, b = read_csv(f), read_csv(tmp_path / "cut" / f.name)
        for k in a:
            if not k.endswith("_s"):     # wall and CPU clocks differ
                assert np.array_equal(a[k], b[k]), (f.name, k)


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


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """demos/shear_band.toml through the runner (20 and 80 elements to 7 %, band-slip control past 3.6 %)."""
    from multiscale.output import read_csv
    out = tmp_path_factory.mktemp("shear_band_demo")
    s = runner("shear_band")(load(ROOT / "demos" / "shear_band.toml"), out)
    hist = {n: read_csv(out / f"history_{n}.csv") for n in s["runs"]}
    return out, s, hist


def test_shipped_demo_one_command(demo):
    """Every figure as PNG + CSV, XDMF, and the summary keys. Regression values of the plane-strain psi ->
    beta map (issue 16; measured: peak 0.4343 at 3.1 %; onset with H = 0 at 3.425 %, the last
    displacement-controlled step before the switch; with the tables' H at 3.1 %; coarse/fine 8.5 % along the
    band slip, largest inside the snap-back. With the triaxial map they were 0.4623, 3.58 %, 3.1 %, 6.5 %)."""
    out, s, _ = demo
    for f in ("stress_ratio", "lvdt_lateral_strains", "acoustic_determinant", "deviatoric_strain_deformed"):
        assert (out / f"{f}.png").stat().st_size > 1000 and (out / f"{f}.csv").exists()
    assert (out / "deviatoric_strain_80_elements.xdmf").exists()
    assert s["dilatancy_map"] == "plane_strain"
    assert abs(s["peak_stress_ratio"] - 0.4343) < 0.002
    assert 0.034 <= s["localization_onset_axial_strain"] <= 0.0345
    assert abs(s["localization_onset_axial_strain_table_H"] - 0.031) < 0.0015
    # the 20/80 curves along the band slip: 8.5 % at most (6.5 % with the triaxial map) (inside the snap-back, where the finer band drops
    # faster), the bound 10 % is well below the ~21 % of the mesh-dependent imperfection variant
    assert s["comparisons"]["80_elements"]["compared_along"] == "band_slip"
    assert s["coarse_fine_max_relative_difference"] < 0.10


def test_band_slip_control_reaches_7_percent_through_a_snap_back(demo):
    """Past the switch (plane-strain map: 3.425 % / 3.4 %, 20 / 80 elements; 3.6 % with the triaxial map) the
    band-slip control follows the equilibrium path to the prescribed 7 %: the top first moves back
    (measured: to 2.85 % / 2.83 % axial strain) while the band slip grows and -I2/I1 drops 0.43 -> 0.33 /
    0.36 (the snap-back displacement control cannot follow), then the band slides with the tables'
    decaying dilatancy to -I2/I1 = 0.2485 at 7 % (20 and 80 within 0.2 %; asserted 1 %). Regression
    values of the shipped demo."""
    _, s, hist = demo
    for n, c in hist.items():
        info = s["runs"][n]
        switch = {"20_elements": 0.03425, "80_elements": 0.034}[n]
        assert info["stopped"] is None and info["switched_to_band_slip"]["axial_strain"] == pytest.approx(switch)
        # the last step ends within the follower's end tolerance (1e-3 of a step) of t = 1
        assert abs(info["final_axial_strain"] - 0.07) <= 0.07 * 1e-3 / 70 * (1 + 1e-9)
        ctl = c["control"] == 1
        assert np.all(np.diff(c["band_slip"]) > 0)
        assert c["axial_strain"][ctl].min() < 0.031 and c["stress_ratio"][ctl][:30].min() < 0.42
        # the H = 0 determinant at the band point is <= 0 from the first controlled steps on, not before
        # the switch (the displacement-controlled step at the switch, 20 elements: -0.0005, at zero)
        assert np.all(c["det_probe"][~ctl][:-1] > 0) and c["det_probe"][~ctl][-1] > -2e-3
        # ... and so is the smallest over all points (measured: <= -0.036 / -0.042, 20 / 80 elements)
        assert np.all(c["det_min_all"][ctl][5:] < 0)
        # On 20 elements the band is one element row and holds the probe point. On 80 it is two rows, and
        # the band localises into one of them: which one is set by round-off (measured: on the machine of
        # session 5 the probe's row, det_probe <= 0 throughout; on an AMD EPYC VM (OpenBLAS 0.3.21) the
        # other row, where the probe point unloads elastically after two controlled steps: det_probe = 1,
        # plastic_probe = 0 in 67 of 69 controlled steps; every other assertion of this test holds on
        # both). So the probe is either plastic with det <= 0 or elastic, never plastic with det > 0.
        probe_plastic = c["plastic_probe"][ctl][5:] == 1
        if n == "20_elements":
            assert np.all(probe_plastic)
        assert np.all(c["det_probe"][ctl][5:][probe_plastic] < 0)
        assert np.all(c["det_probe"][ctl][5:][~probe_plastic] == pytest.approx(1.0, abs=1e-5))
    r20, r80 = hist["20_elements"]["stress_ratio"][-1], hist["80_elements"]["stress_ratio"][-1]
    assert 0.24 < r20 < 0.26 and abs(r80 - r20) < 0.01 * r20


def test_displacement_control_stops_at_a_snap_back():
    """The diagnosis of the 3.6 % stop (docs/shear_band.md): from the last converged state, with the
    parameters the tables give for the next step, equilibrium exists for the top moved back by one step
    but not for it moved on by one step (no convergence in 120 iterations, any step size); with the
    previous step's (higher) parameters the forward step converges in a few iterations."""
    from multiscale.fem.newton import newton_step
    from multiscale.shear_band.run import newton_options
    mesh, tags = band_mesh(MPI.COMM_WORLD, G, 1)
    clock = [0.0]
    laws = _laws(clock)
    res = run_case(mesh, tags, G.width, G.height, laws, Loading(), lvdt_heights=G.lvdt_heights(), clock_ref=clock)
    assert res.info["stopped"] and abs(res.info["final_axial_strain"] - 0.036) < 1e-12
    pb = res.problem
    q = pb.qmap
    ck = pb.checkpoint()
    dt = 1.0 / 70

    def attempt(t, at_strain=None):
        pb.restore(ck)
        if at_strain is not None:
            for tag, pts in ((1, "band"), (0, "outside")):
                p = next(r.points for r in q.regions if r.name == pts)
                f, d = laws[tag].at(np.full(p.size, at_strain))
                q.set_parameters(f, d, points=p)
        pb.set_time(t)
        return newton_step(pb, newton_options()).converged
    assert attempt(ck["t"] - dt)                 # the top moved back one step: equilibrium
    assert not attempt(ck["t"] + dt)             # moved on: none
    assert attempt(ck["t"] + dt, at_strain=0.035)  # the previous parameters: no snap-back yet


def test_strain_increment_limit_resolves_the_snap_back(demo):
    """[loading] max_strain_increment = 0.008 on the coarse tables specimen to 4 %: the steps of the snap-back
    that strain a band point by more are redone smaller (triaxial map, measured to 7 %: 37 redone, 239 steps
    instead of 105), and the curve along the band slip stays that of the unbounded run (measured 1.6 % at
    most to 7 % with the triaxial map; with the demo's plane-strain map to 4 %: 12 redone, 1.4 %; the
    bounded run's tables see their global-axial abscissa in finer steps; asserted 3 %)."""
    from multiscale.curves import compare_curves
    _, _, hist = demo
    mesh, tags = band_mesh(MPI.COMM_WORLD, G, 1)
    clock = [0.0]
    res = run_case(mesh, tags, G.width, G.height, _laws(clock, dilatancy_map="plane_strain"),   # the demo's map
                   Loading(axial_strain=0.04, steps=40, control="band_slip", max_strain_increment=0.008),
                   lvdt_heights=G.lvdt_heights(), clock_ref=clock)
    info = res.info
    assert info["stopped"] is None and info["increment_cutbacks"] > 0
    assert info["switched_to_band_slip"]["axial_strain"] == pytest.approx(0.03425)   # the demo's 20 elements
    d = compare_curves(hist["20_elements"], res.columns)
    assert d["compared_along"] == "band_slip" and d["max_relative_difference"] < 0.03, d


def test_a_failing_cell_stops_the_run_at_its_last_committed_step():
    """A law whose cells fail a step (here the band's table raising DEMError at its 4th update, as a DEM
    cell that lost particles does after its retries) ends the run at the last step every law committed:
    the history holds exactly the steps before, the FE state is that step's (its stress is the recorded
    one), and info["stopped"] names the failure; no band-slip switch is tried for a DEM failure."""
    from multiscale.errors import DEMError
    clock = [0.0]
    laws = _laws(clock)

    class Failing:
        def __init__(self, law, at):
            self.law, self.at, self.calls = law, at, 0

        def __getattr__(self, name):
            return getattr(self.law, name)

        def update(self, *a):
            self.calls += 1
            if self.calls == self.at:
                raise DEMError("cell 1 failed 2 times: LIGGGHTS failed: lost particles")
            return self.law.update(*a)

    laws[1] = Failing(laws[1], 4)
    mesh, tags = band_mesh(MPI.COMM_WORLD, G, 1)
    res = run_case(mesh, tags, G.width, G.height, laws, Loading(axial_strain=0.01, steps=10, control="band_slip"),
                   lvdt_heights=G.lvdt_heights(), clock_ref=clock)
    c, info = res.columns, res.info
    assert "DEM cells failed" in info["stopped"] and "lost particles" in info["stopped"]
    assert info["switched_to_band_slip"] is None
    assert list(c["step"]) == [0, 1, 2, 3] and info["final_axial_strain"] == pytest.approx(0.003)
    pb = res.problem
    assert pb.t == pytest.approx(0.3)
    F = pb.boundary_forces()["ymax"]
    assert F[1] / G.width == pytest.approx(c["sig_yy"][-1], rel=1e-12)


def test_compare_curves_upto_takes_an_ensemble_members_record_at_the_cut():
    """A reference ensemble's member runs the same steps with increments x (1 + 1e-6): its record at the
    peak lies 1e-6 relative beyond the reference's. Cut at the reference's peak it is the same point (1e-4
    relative, as the common end): the distance is the curves' own difference (here 0.01 / 1.6 at the
    peak), not the member's previous record held against the peak (0.20 / 1.6, what a 1e-12 cut gave on the
    biaxial ensemble: 0.87 % against 0.01 % for the same two runs)."""
    from multiscale.curves import compare_curves
    a = np.array([0.0, 0.02, 0.04, 0.06, 0.08])
    ref = {"axial_strain": a, "stress_ratio": np.array([1.0, 1.2, 1.4, 1.6, 1.3])}
    member = {"axial_strain": a * (1 + 1e-6), "stress_ratio": np.array([1.0, 1.2, 1.4, 1.61, 1.3])}
    d = compare_curves(ref, member, "axial_strain", relative_to="peak", upto=0.06)
    assert d["max_relative_difference"] == pytest.approx(0.01 / 1.6, rel=1e-4)


def test_compare_curves_counts_a_drop_the_other_run_has_not_reached():
    """Two band curves (stress ratio 0.25 rising to a peak, then a drop to 0.18 at slip 1.0 -> 1.1 mm): a run
    that ends (at the same axial strain) before the drop, at slip 0.95 and stress ratio 0.26, differs from
    the reference by the drop, 0.26 - 0.18 = 0.08 (its last value held along the reference's further slip);
    a comparison over the common range only would give 0. Symmetric: swapping the runs gives the same
    value. Cut at the common axial strain: records of the longer run past it are not compared."""
    from multiscale.curves import compare_curves
    ref = {"band_slip": np.array([0.0, 0.5, 1.0, 1.1, 1.3]), "axial_strain": np.array([0.0, 0.02, 0.04, 0.05, 0.06]),
           "stress_ratio": np.array([0.25, 0.26, 0.26, 0.18, 0.18])}
    late = {"band_slip": np.array([0.0, 0.5, 0.95]), "axial_strain": np.array([0.0, 0.03, 0.06]),
            "stress_ratio": np.array([0.25, 0.26, 0.26])}
    d = compare_curves(ref, late, "band_slip", relative_to="peak")
    assert d["max_relative_difference"] == pytest.approx(0.08 / 0.26, rel=1e-12)
    assert d["coverage"] == pytest.approx(0.95 / 1.3) and d["common_axial_strain"] == 0.06
    assert compare_curves(late, ref, "band_slip", relative_to="peak")["max_relative_difference"] == \
        pytest.approx(0.08 / 0.26, rel=1e-12)
    assert compare_curves(ref, late, "band_slip", relative_to="peak", upto=0.9)["max_relative_difference"] == \
        pytest.approx(0.0, abs=1e-15)
    # pointwise relative (the default): over the reference's value where compared, 0.08 / 0.18
    assert compare_curves(ref, late)["max_relative_difference"] == pytest.approx(0.08 / 0.18, rel=1e-12)
    # the common end: a reference run on to 0.07 with a further drop is cut there
    longer = {k: np.append(v, x) for (k, v), x in zip(ref.items(), (1.5, 0.07, 0.05))}
    assert compare_curves(longer, late, "band_slip", relative_to="peak")["max_relative_difference"] == \
        pytest.approx(0.08 / 0.26, rel=1e-12)
    with pytest.raises(ValueError, match="relative_to"):
        compare_curves(ref, late, relative_to="mean")
