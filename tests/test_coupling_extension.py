"""Triaxial extension in the coupled triaxial kind (issue 17): the continuum of ``dem_multiscale_triaxial``
on the extension path against its closed forms, the path key refused before any work, and one small
coupled extension run (200 grains, 4 steps) through ``multiscale.lab.dem_predict``: radial stress held,
z stretched, and the lab-format round trip of an extension curve.

SI units, tension positive: in extension eps_zz > 0 and the axial compression falls below the radial one,
sigma1/sigma3 = sigma_xx/sigma_zz.
"""
import json
import shutil

import numpy as np
import pytest

from multiscale import parameters as par
from multiscale.coupling.triaxial import (axial_sign, critical_friction_from, run_coupled, triaxial_stepper)
from multiscale.errors import ScenarioError

K, G = 30e6, 20e6
P0 = 1e5


def _run(tmp_path, model_name, law, element="point", steps=60, axial=0.03):
    _, st = triaxial_stepper(model_name, K, G, P0, axial, steps, element, path="extension")
    return run_coupled(st, law, steps, tmp_path / element, model_name, progress=False)


@pytest.mark.parametrize("phi_deg", [30.0, 38.66])
def test_matsuoka_nakai_extension_peak_ratio_is_mohr_coulomb(tmp_path, phi_deg):
    """MN equals Mohr-Coulomb on the extension meridian (verification.md): with constant phi the coupled
    kind's point ends at sigma1/sigma3 = (1 + sin phi)/(1 - sin phi), sigma1 radial (held at P0), eps_zz
    = +3 %. Measured: relative error 5.6e-16 (30 deg) and 0 (38.66 deg = atan 0.8), radial stress off by
    <= 4.4e-11 Pa; the point's Newton tolerance 1e-12 bounds them, so 1e-10."""
    phi = np.radians(phi_deg)
    h = _run(tmp_path, "matsuoka_nakai", par.Constant(phi, np.radians(5.0)))
    assert h["eps_zz"][-1] == pytest.approx(0.03, rel=1e-12) and np.all(np.diff(h["eps_zz"]) > 0)
    assert np.abs(h["sig_xx"] + P0).max() < 1e-6 * P0 and np.abs(h["sig_yy"] + P0).max() < 1e-6 * P0
    R = h["sig_xx"][-1] / h["sig_zz"][-1]
    assert R == pytest.approx((1 + np.sin(phi)) / (1 - np.sin(phi)), rel=1e-10)
    assert h["sig_zz"][-1] > -P0      # the axial compression fell below the radial one


@pytest.mark.parametrize("element", ["point", "brick"])
def test_drucker_prager_extension_limit_in_point_and_brick(tmp_path, element):
    """DP cone on the extension path with the radial stress held: q = eta p gives sigma_zz = -P0 (3 - 2 eta)
    /(3 + eta), i.e. sigma1/sigma3 = (3 + eta)/(3 - 2 eta) (= (1 + sin phi)/(1 - sin phi) for the
    extension-meridian eta = 6 sin phi/(3 + sin phi)); the one 8-node brick is homogeneous, so the same.
    After yield with constant eta, beta the stress is constant and the whole increment plastic:
    d eps_v = beta d eps_s with d eps_s = (2/3)(d eps_zz - d eps_rr) gives d eps_v/d eps_zz =
    3 beta/(3 + beta) (dilation and stretching positive; compression: 3 beta/(3 - beta) against the
    shortening, verification.md). Measured: the limit to 2.2e-16 (point) and 1.1e-16 (brick), the slope
    to 6.6e-15 and 1.4e-15; Newton tolerances 1e-12 (point) and the FE solver's, so 1e-9."""
    eta, beta = 0.8, 0.2
    h = _run(tmp_path, "drucker_prager", par.Constant(eta, beta), element, steps=40)
    R = h["sig_xx"][-1] / h["sig_zz"][-1]
    assert R == pytest.approx((3 + eta) / (3 - 2 * eta), rel=1e-9)
    s = np.sin(np.arcsin(3 * eta / (6 - eta)))      # phi of the extension meridian: eta = 6 s/(3 + s)
    assert R == pytest.approx((1 + s) / (1 - s), rel=1e-9)
    post = slice(-10, None)
    slope = np.polyfit(h["eps_zz"][post], h["eps_v"][post], 1)[0]
    assert slope == pytest.approx(3 * beta / (3 + beta), rel=1e-9)


def test_large_extension_step_of_stiff_grains_converges_on_the_limit():
    """The first coupled TE 200 step of the calibrated cell (K = 53.94 MPa, G = 77.63 MPa, 0.5 % in one
    step, phi and psi from its first probe): the elastic predictor puts the axial trial stress at about
    +0.59 MPa (tension), Matsuoka-Nakai returns that iterate to its apex (zero tangent: a singular system,
    which stopped the run with LinAlgError before the back-tracking of material_point.mixed_step). Now
    it converges, and the step is plastic, so the state is on the MN extension limit sigma1/sigma3 =
    (1 + sin phi)/(1 - sin phi) (measured 5.6e-16 relative, 4 iterations; 1e-10 as above), the radial stress held."""
    phi, psi = 0.5357925419375346, 0.03131172138196708
    _, st = triaxial_stepper("matsuoka_nakai", 53.94e6, 77.63e6, 2e5, 0.1, 20, "point", path="extension")
    _, sig, gp = st.step(1, np.array([phi]), np.array([psi]))
    assert gp[0] > 0 and sig[0, 0] == pytest.approx(-2e5, rel=1e-12) and sig[0, 1] == pytest.approx(-2e5, rel=1e-12)
    assert sig[0, 0] / sig[0, 2] == pytest.approx((1 + np.sin(phi)) / (1 - np.sin(phi)), rel=1e-10)


def test_path_sign_and_critical_friction_window():
    """The late window of critical_friction_from follows the path: in extension the records stretched to at
    least 2/3 of the largest eps_zz; the same history mirrored (eps_zz -> -eps_zz) in compression gives the
    same value (DP: the mean of mu - beta there, by hand)."""
    assert axial_sign("compression") == -1.0 and axial_sign("extension") == 1.0
    with pytest.raises(ValueError, match="compression, extension"):
        axial_sign("shear")
    e = np.linspace(0, 0.09, 10)
    mu, beta = np.linspace(0.2, 1.1, 10), np.linspace(0.5, 0.05, 10)
    late = e >= 0.06 - 1e-15
    want = np.mean(mu[late] - beta[late])
    ext = critical_friction_from({"eps_zz": e, "mu": mu, "beta": beta}, "drucker_prager", path="extension")
    com = critical_friction_from({"eps_zz": -e, "mu": mu, "beta": beta}, "drucker_prager")
    assert ext == pytest.approx(want, rel=1e-14) and com == ext


def test_scenario_path_key_refused_before_any_work(tmp_path):
    from multiscale.runners import runner
    from multiscale.scenario import load
    f = tmp_path / "s.toml"
    f.write_text('kind = "dem_multiscale_triaxial"\n[cell]\nn_particles = 200\n[test]\npath = "torsion"\n')
    with pytest.raises(ScenarioError, match=r"\[test\] path: must be one of 'compression', 'extension'"):
        runner("dem_multiscale_triaxial")(load(f), tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_prediction_input_refused_before_any_work(tmp_path):
    from multiscale.lab.dem_predict import PredictionError, parse_test, predict
    with pytest.raises(PredictionError, match="FILE:PA"):
        parse_test("TE_e604_s200.csv")
    (tmp_path / "bad.json").write_text('{"setup": {}}')
    with pytest.raises(PredictionError, match="cell_params"):
        predict(tmp_path / "bad.json", [], tmp_path / "out")
    (tmp_path / "cell.toml").write_text("[cell]\nn_particles = 200\nrolling = 0.1\n")   # epsd2 without torsion
    with pytest.raises(PredictionError, match="refused"):
        predict(tmp_path / "cell.toml", [("demos/data/ottawa_f65/TE_e604_s200.csv", 2e5)], tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_coupled_curve_sigma1_over_sigma3_on_both_paths():
    """sigma1/sigma3 of a coupled history, tension positive: compression sig_zz/sig_rr, extension
    sig_rr/sig_zz (sigma1 radial); axial strain as a magnitude; eps_v kept (dilation positive)."""
    from multiscale.lab.dem_predict import curve_of_coupled
    h = {"eps_zz": np.array([0.0, 0.01, 0.02]), "eps_v": np.array([0.0, 1e-3, 3e-3]),
         "sig_xx": np.full(3, -2e5), "sig_yy": np.full(3, -2e5), "sig_zz": np.array([-2e5, -1e5, -5e4])}
    c = curve_of_coupled(h, 2e5, extension=True)
    assert np.array_equal(c.sr, [1.0, 2.0, 4.0]) and np.array_equal(c.axial, h["eps_zz"])
    assert np.array_equal(c.eps_v, h["eps_v"])
    hc = dict(h, eps_zz=-h["eps_zz"], sig_zz=np.array([-2e5, -4e5, -8e5]))
    c = curve_of_coupled(hc, 2e5, extension=False)
    assert np.array_equal(c.sr, [1.0, 2.0, 4.0]) and np.array_equal(c.axial, h["eps_zz"])


def _lab_extension_file(path, confining):
    """A synthetic drained extension test in the lab format (axial strain negative, compression positive)."""
    ea = -np.linspace(0, 2.0, 21)
    sr = 1 + 0.25 * (1 - np.exp(ea / 0.5))
    ev = 0.02 * ea
    rows = "\n".join(f"{a!r},{s!r},{v!r}" for a, s, v in zip(ea, sr, ev))
    path.write_text(f"# synthetic TE at {confining} Pa\neps_a_pct,sr,eps_v_pct\n{rows}\n")
    return path


@pytest.mark.dem
def test_small_coupled_extension_run_holds_the_radial_stress(tmp_path):
    """dem-predict on a synthetic extension test: 200 grains (E = 1e8), 2 % axial stretching in 4 coupled
    steps (Matsuoka-Nakai point, stress_dilatancy), twice (the second test shares the preparation; 76 s
    wall at load 9, 19 s CPU). Measured (seed 1): DNS servo error <= 0.38 % (so the check is the cell's
    own servo-converged criterion, 2 %), the point's radial stress -1e5 Pa to 1.5e-11 Pa, the cell's log
    z length against the point's eps_zz per step to 3.3e-9 (tests/test_coupling.py: 1.4e-9 in
    compression; 1e-8 both)."""
    if shutil.which("liggghts") is None:
        pytest.skip("liggghts binary not installed")
    from multiscale.lab import dem_calibrate as dc
    from multiscale.lab.data import read_test
    from multiscale.lab.dem_predict import predict
    from multiscale.output import read_csv
    lab = _lab_extension_file(tmp_path / "TE_synth.csv", P0)
    lab2 = tmp_path / "TE_again.csv"
    lab2.write_text(lab.read_text())
    (tmp_path / "cell.toml").write_text("[cell]\nn_particles = 200\n")
    s = predict(tmp_path / "cell.toml", [(lab, P0), (lab2, P0)], tmp_path / "out", step=0.005, kp=10.0,
                progress=None)
    r = s["tests"][0]
    assert r["path"] == "extension" and r["steps"] == 4
    # the second test at the same confining stress shares the first one's prepared cell (no second
    # preparation) and, the same scenario from the same state, gives the same histories bit for bit
    assert r["prepared_cell_shared_with"] is None and s["tests"][1]["prepared_cell_shared_with"].endswith(
        "TE_synth/run/prepared")
    from multiscale.output import read_csv as _rc
    for sub in ("dns", "stress_dilatancy"):
        h1, h2 = (_rc(tmp_path / "out" / n / "run" / sub / "history.csv") for n in ("TE_synth", "TE_again"))
        for k in ("eps_zz", "sig_xx", "sig_zz", "eps_v"):
            assert np.array_equal(h1[k], h2[k]), (sub, k)
    run = tmp_path / "out" / "TE_synth" / "run"
    assert 'path = "extension"' in (tmp_path / "out" / "TE_synth" / "scenario.toml").read_text()
    dns = read_csv(run / "dns" / "history.csv")
    cpl = read_csv(run / "stress_dilatancy" / "history.csv")
    # DNS: z stretched monotonically to +2 %, x and y walls held at the confining stress, the axial
    # compression below the radial one
    assert dns["eps_zz"][-1] == pytest.approx(0.02, rel=0.02) and np.all(np.diff(dns["eps_zz"]) > 0)
    assert max(dns["servo_error_x"].max(), dns["servo_error_y"].max()) <= 0.02
    assert dns["wall_zz"][-1] > -0.9 * P0
    # coupled: the continuum holds the radial stress exactly, stretches z; the cell followed (its box z
    # length grew every step by the point's increment) and was probed with x, y held
    assert np.abs(cpl["sig_xx"] + P0).max() < 1e-6 * P0 and np.abs(cpl["sig_yy"] + P0).max() < 1e-6 * P0
    assert cpl["eps_zz"][-1] == pytest.approx(0.02, rel=1e-12) and np.all(np.diff(cpl["eps_zz"]) > 0)
    assert np.all(cpl["sig_zz"][1:] > -P0)
    states = [json.loads(p.read_text()) for p in sorted((run / "stress_dilatancy" / "cell" / "states").glob("*.json"))]
    Lz = np.array([st["hi"][2] - st["lo"][2] for st in states])
    assert np.allclose(np.diff(np.log(Lz))[-4:], np.diff(cpl["eps_zz"]), rtol=0, atol=1e-8)
    # the records and their RMS: the DNS curve written in the lab format (extension: axial strain negative)
    # and read back by the lab reader is the same curve, so its RMS against the DNS is zero
    c = dc.curve_of_history(dns, P0, extension=True)
    assert np.all(c.sr[1:] > 1.0)
    ea = -100 * c.axial
    (tmp_path / "dns_as_lab.csv").write_text("eps_a_pct,sr,eps_v_pct\n" + "\n".join(
        f"{a!r},{x!r},{v!r}" for a, x, v in zip(ea, c.sr, -100 * c.eps_v)) + "\n")
    t = read_test(tmp_path / "dns_as_lab.csv", P0)
    assert t.is_extension and np.allclose(t.eps_zz, dns["eps_zz"] - dns["eps_zz"][0], rtol=0, atol=1e-15)
    assert dc.rms_stress_ratio(dc.curve_of_test(t), c) < 1e-12
    # the summary's RMS is the one of the written curves (an independent recomputation from curves.csv)
    cv = read_csv(tmp_path / "out" / "TE_synth" / "curves.csv")
    m = np.isfinite(cv["coupled_sr"])
    assert r["coupled"]["rms_stress_ratio"] == pytest.approx(
        np.sqrt(np.mean((cv["coupled_sr"][m] - cv["test_sr"][m]) ** 2)), rel=1e-9)
    for f in ("rms.csv", "prediction.png", "summary.json"):
        assert (tmp_path / "out" / f).exists()
    assert (tmp_path / "out" / "TE_synth" / "curves.png").exists()
    assert "tension positive" in (tmp_path / "out" / "rms.csv").read_text().splitlines()[1]
