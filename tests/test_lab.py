"""Laboratory data: reader, calibration (against hand calculations), dilatancy, prediction, scenario.

The hand calculations read the CSVs with the csv module only and use the closed forms of
verification.md (drained triaxial compression, Mohr-Coulomb/MN and DP in triaxial states), not the
package's code.
"""
import csv
import json
import math

import numpy as np
import pytest

from conftest import ROOT, run_cli

DATA = ROOT / "demos" / "data" / "ottawa_f65"
TC100, TC200, TE200 = DATA / "TC_e604_s100.csv", DATA / "TC_e604_s200.csv", DATA / "TE_e604_s200.csv"


def raw(path):
    """(eps_a, sr, eps_v) as plain lists, compression positive, strains as fractions (not percent)."""
    with open(path) as f:
        rows = list(csv.reader(line for line in f if not line.startswith("#")))
    assert rows[0] == ["eps_a_pct", "sr", "eps_v_pct"]
    data = [[float(x) for x in r] for r in rows[1:]]
    return [r[0] / 100 for r in data], [r[1] for r in data], [r[2] / 100 for r in data]


def hand_elastic(path, confining):
    """E, nu: least squares through the origin over the first three points after the origin
    (0-0.3 % axial strain; q <= 0.5 q_max there), q = (sr - sr_0) sigma3, eps_v = (1 - 2 nu) eps_a."""
    ea, sr, ev = raw(path)
    x, q, v = ea[:4], [(s - sr[0]) * confining for s in sr[:4]], ev[:4]
    xx = sum(a * a for a in x)
    E = sum(a * b for a, b in zip(x, q)) / xx
    nu = (1 - sum(a * b for a, b in zip(x, v)) / xx) / 2
    chords = [qq / xi for qq, xi in zip(q[1:], x[1:])]
    return E, nu, chords


def hand_critical_state(path, k=7):
    """Mobilised friction and dilatancy over the last k points (last 0.6 % of axial strain), corrected
    to zero dilatancy. Elastic strains are constant there (the stress barely changes), so total strain
    increments are plastic. TC: beta = -d eps_v/d eps_s, MN flow in compression sin psi = 3 beta/(6 + beta),
    tan phi_cv = tan phi - tan psi (eq. 2.14); DP eta_cv = eta - beta (eq. 2.9)."""
    ea, sr, ev = raw(path)
    dea, dev = ea[-1] - ea[-k], ev[-1] - ev[-k]
    der = (dev - dea) / 2
    beta = -dev / ((2 / 3) * (dea - der))
    s = sum(sr[-k:]) / k
    phi = math.asin((s - 1) / (s + 1))
    psi = math.asin(3 * beta / (6 + beta))
    return {"phi_end": math.degrees(phi), "beta": beta,
            "phi_cv": math.degrees(math.atan(math.tan(phi) - math.tan(psi))),
            "eta_cv": 3 * (s - 1) / (s + 2) - beta}


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    out = tmp_path_factory.mktemp("lab") / "calib.json"
    p = run_cli("lab-calibrate", TC100, "--confining", "100e3", "--out", out)
    assert "calibration written" in p.stdout
    return out, json.loads(out.read_text())


# -- reader --------------------------------------------------------------------------------------

def test_reader_converts_to_tension_positive_si():
    from multiscale.lab.data import read_test
    tc, te = read_test(TC100, 100e3), read_test(TE200, 200e3)
    assert tc.path_kind == "triaxial_compression" and te.path_kind == "triaxial_extension"
    ea, sr, ev = raw(TC100)
    # TC: axial shortening -> eps_zz < 0; dilation (eps_v_pct < 0) -> eps_v > 0; sigma1 axial
    assert tc.eps_zz[-1] == pytest.approx(-ea[-1], rel=1e-12) and tc.eps_zz[-1] < -0.14
    assert tc.eps_v[-1] == pytest.approx(-ev[-1], rel=1e-12) and tc.eps_v[-1] > 0.05
    assert tc.sig_zz[-1] == pytest.approx(-100e3 * sr[-1], rel=1e-12)
    assert tc.sig_rr[-1] == pytest.approx(-100e3)
    ea, sr, ev = raw(TE200)
    # TE: axial lengthening -> eps_zz > 0; sigma1 is radial, the axial stress is sigma3 = sigma1/sr
    assert te.eps_zz[-1] == pytest.approx(-ea[-1], rel=1e-12) and te.eps_zz[-1] > 0.09
    assert te.sig_zz[-1] == pytest.approx(-200e3 / sr[-1], rel=1e-12)
    # volumetric strain is the trace of the Mandel strain; q = |sig_zz - sig_rr|
    assert te.strain()[:, :3].sum(1) == pytest.approx(te.eps_v, abs=1e-15)
    assert te.q[-1] == pytest.approx(200e3 * (1 - 1 / sr[-1]), rel=1e-12)


def test_reader_rejects_bad_files(tmp_path):
    from multiscale.lab.data import LabDataError, read_test
    bad = tmp_path / "bad.csv"
    bad.write_text("eps_a_pct,sr\n" + "\n".join(f"{i * 0.1},{1 + i * 0.1}" for i in range(12)) + "\n")
    with pytest.raises(LabDataError, match="eps_v_pct"):
        read_test(bad, 1e5)
    bad.write_text("eps_a_pct,sr,eps_v_pct\n" + "\n".join(
        f"{0.1 * i if i != 6 else 0.2},1.5,0" for i in range(12)) + "\n")
    with pytest.raises(LabDataError, match="monoton"):
        read_test(bad, 1e5)
    with pytest.raises(LabDataError, match="confining"):
        read_test(TC100, -1.0)
    p = run_cli("lab-calibrate", tmp_path / "missing.csv", "--confining", "1e5", "--out",
                tmp_path / "c.json", check=False)
    assert p.returncode == 2 and "not found" in p.stderr


# -- calibration ---------------------------------------------------------------------------------

def test_calibration_matches_hand_calculation(calibration):
    _, c = calibration
    E, nu, chords = hand_elastic(TC100, 100e3)
    # same window, independent arithmetic: 51.0 MPa, 0.372
    assert c["E"] == pytest.approx(E, rel=1e-6)
    assert c["nu"] == pytest.approx(nu, abs=1e-6)
    # physically: between the chord moduli of the initial points (29-53 MPa, bedding then stiffening)
    # and a sand's secant range at 100 kPa; nu of a loose-medium sand
    assert min(chords) < c["E"] < max(chords)
    assert 20e6 < c["E"] < 200e6
    assert 0.2 < c["nu"] < 0.45
    h = hand_critical_state(TC100)
    # the test still dilates at 15 %: phi_cv must lie below the uncorrected end-of-test friction
    # (37.3 deg), and agree with the hand correction over the last 0.6 % (34.6 deg) within 0.7 deg
    # (the package averages over 10-15 %)
    assert c["phi_cv_deg"] < h["phi_end"] - 2.0
    assert c["phi_cv_deg"] == pytest.approx(h["phi_cv"], abs=0.7)
    assert c["eta_cv"] == pytest.approx(h["eta_cv"], abs=0.04)
    assert c["critical_window"]["axial_strain"][0] == pytest.approx(0.101, abs=2e-3)


# -- prediction ----------------------------------------------------------------------------------

def test_lab_predict_cli_round_trip_mn(calibration, tmp_path):
    cal_path, c = calibration
    out = tmp_path / "pred"
    p = run_cli("lab-predict", TC100, "--confining", "100e3", "--calibration", cal_path,
                "--model", "matsuoka_nakai", "--out", out)
    assert "rms_stress_ratio_error" in p.stdout
    s = json.loads((out / "summary.json").read_text())
    assert (out / "prediction.png").stat().st_size > 10_000
    # recompute the error from history.csv: sigma1/sigma3 interpolated at the measured axial strains
    from multiscale.output import read_csv
    h = read_csv(out / "history.csv")
    for col in ("step", "eps_xx", "eps_yy", "eps_zz", "sig_xx", "sig_yy", "sig_zz", "p", "q", "eps_v",
                "eps_s", "stress_ratio", "mu", "beta"):
        assert col in h
    ea, sr, ev = raw(TC100)
    sr_h = h["sig_zz"] / h["sig_xx"]
    sr_p = np.interp(ea, -h["eps_zz"], sr_h)
    ev_p = np.interp(ea, -h["eps_zz"], h["eps_v"])
    rms = float(np.sqrt(np.mean((sr_p - np.array(sr)) ** 2)))
    rms_v = float(np.sqrt(np.mean((ev_p + np.array(ev)) ** 2)))
    assert s["rms_stress_ratio_error"] == pytest.approx(rms, rel=1e-9)
    assert s["rms_volumetric_strain_error"] == pytest.approx(rms_v, rel=1e-9)
    # Bound. Eq. 2.14 with the late-test phi_cv must overshoot the measured peak: at the largest
    # measured dilatancy (beta = 0.58 near 2 %, psi = 15.3 deg) it gives phi = 43.9 deg, sr = 5.53
    # against the measured 4.33 (hand calculation below). After the peak prediction and data converge
    # to the same critical state, so the RMS over the test must stay below that unavoidable peak error.
    hc = hand_critical_state(TC100)
    betas = []
    for i in range(5, len(ea) - 3):
        dea, dev = ea[i + 2] - ea[i - 2], ev[i + 2] - ev[i - 2]
        betas.append(-dev / ((2 / 3) * (dea - (dev - dea) / 2)))
    psi = math.asin(3 * max(betas) / (6 + max(betas)))
    phi = math.atan(math.tan(math.radians(c["phi_cv_deg"])) + math.tan(psi))
    sr_peak_hand = (1 + math.sin(phi)) / (1 - math.sin(phi))
    overshoot = sr_peak_hand - max(sr)
    assert overshoot == pytest.approx(1.2, abs=0.1)
    assert s["peak_sr_predicted"] == pytest.approx(sr_peak_hand, abs=0.1)
    assert s["rms_stress_ratio_error"] < overshoot
    # the end of the calibration test is where phi_cv came from: the prediction must land on it
    assert sr_p[-1] == pytest.approx(sr[-1], abs=0.1)
    assert hc["phi_cv"] > 30


def test_mn_beats_dp_with_compression_friction_in_extension(calibration, tmp_path):
    from multiscale.lab.predict import predict_file
    cal_path, c = calibration
    mn = predict_file(TE200, 200e3, cal_path, "matsuoka_nakai", tmp_path / "mn")
    dp = predict_file(TE200, 200e3, cal_path, "drucker_prager", tmp_path / "dp")
    # DP with eta_cv = 1.35 from compression: in extension at 200 kPa the cone q = eta p is reached
    # only for eta < 1.5 at sigma1/sigma3 = (3 + eta)/(3 - 2 eta) >= 14 (hand), so the prediction runs
    # away (axial stress to zero) while MN stays within about 1 of the data (measured 2.3-3.7).
    assert (3 + c["eta_cv"]) / (3 - 2 * c["eta_cv"]) > 10
    assert dp["peak_sr_predicted"] > 10
    assert mn["rms_stress_ratio_error"] < 1.2
    assert mn["rms_stress_ratio_error"] < 0.1 * dp["rms_stress_ratio_error"]
    assert mn["rms_volumetric_strain_error"] < dp["rms_volumetric_strain_error"]
    # MN's own limit in extension equals its compression limit (both (1 + sin)/(1 - sin)); the
    # extension test's ratio never exceeds it by more than the dilatancy contribution
    assert mn["peak_sr_predicted"] == pytest.approx(4.46, abs=0.15)


def test_scenario_triaxiality_point(tmp_path):
    """The lab_prediction scenario on the extension test alone (coarser steps, about 2 s): DP's
    critical friction fitted to extension is about half the compression one, closer to the
    Mohr-Coulomb/MN ratio (3 - sin phi)/(3 + sin phi) than to DP's own assumption (ratio 1)."""
    toml = tmp_path / "s.toml"
    toml.write_text(f"""kind = "lab_prediction"
[calibration]
test = "{TC100}"
confining = 100e3
[prediction]
step = 1e-3
[[tests]]
label = "TE200"
file = "{TE200}"
confining = 200e3
homogeneous_limit = 0.08
""")
    run_cli("run", toml, "--out", tmp_path / "out")
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert (tmp_path / "out" / "lab_prediction.png").stat().st_size > 20_000
    t = s["triaxiality"]
    r = t["eta_cv_extension_over_compression"]
    sphi = math.sin(math.radians(s["phi_cv_deg"]))
    mc = (3 - sphi) / (3 + sphi)
    assert r == pytest.approx(0.52, abs=0.05)
    assert abs(r - mc) < abs(r - 1.0) / 2
    own = s["tests"]["TE200"]["drucker_prager_own_eta_cv"]["rms_stress_ratio_error"]
    assert own < 0.5
    assert s["rms_stress_ratio_error_mn_TE200"] < 1.2
    # malformed scenario: the bad key is named before any work
    toml.write_text(toml.read_text().replace("step = 1e-3", "stepp = 1e-3"))
    p = run_cli("run", toml, "--out", tmp_path / "out2", check=False)
    assert p.returncode == 2 and "stepp" in p.stderr


def test_calibrate_cli_limit_excludes_the_necked_part(tmp_path):
    # the extension test necks beyond ~8 %: with --limit 0.08 the critical-state window ends there,
    # and phi_cv moves accordingly (window 5.3-8 % against 6.7-10 %)
    te = DATA / "TE_e604_s200.csv"
    run_cli("lab-calibrate", te, "--confining", 200e3, "--limit", 0.08, "--out", tmp_path / "a.json")
    run_cli("lab-calibrate", te, "--confining", 200e3, "--out", tmp_path / "b.json")
    a = json.loads((tmp_path / "a.json").read_text())
    b = json.loads((tmp_path / "b.json").read_text())
    assert a["settings"]["limit"] == 0.08 and b["settings"]["limit"] is None
    assert a["phi_cv_deg"] == pytest.approx(27.03, abs=0.05)
    assert abs(a["phi_cv_deg"] - b["phi_cv_deg"]) > 0.1
