"""multiscale.lab.dem_calibrate: features, objective and the search on a surrogate of known form, and one
real small DEM DNS through the evaluator (resume, the lab-format round trip).

The surrogate stands in for the DEM only in the search tests: it is a smooth map (mu, rolling, E) ->
features of the qualitative form the DEM shows (E50 ~ E^(2/3) as Hertz contacts give; peak and late
stress ratio rising with mu and rolling; dilatancy with mu), so the fit has a known answer. The real DEM
is exercised by ``test_dem_evaluator_real_run``."""
from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest

from multiscale.lab import dem_calibrate as dc
from multiscale.lab.data import read_test

HAVE_LIGGGHTS = shutil.which("liggghts") is not None
TRUE = {"mu": 0.42, "rolling": 0.23, "E": 3.1e8}


def surrogate(p):
    mu, mr, E = p["mu"], p["rolling"], p["E"]
    return {"E50": 40.0 * E ** (2.0 / 3.0) * (1 + 0.2 * mu), "sr_peak": 1.0 + 2.4 * mu ** 0.5 + 2.0 * mr ** 0.7,
            "axial_peak": 0.05, "sr_cv": 1.0 + 1.2 * mu ** 0.3 + 2.6 * mr ** 0.8,
            "dilatancy": 0.1 + 0.8 * mu + 0.3 * mr}


def synthetic_curve(E50=5e7, sr_peak=4.0, sr_cv=3.2, confining=1e5, n=301, top=0.15):
    """A curve whose features are known in closed form: sr rises on a straight line to sr_peak at
    a_pk = q_peak/E50 (so the secant at q_peak/2 is E50), falls linearly to sr_cv at a third of the
    range and stays there; eps_v dilates at the constant rate 0.4 from 2 %."""
    ax = np.linspace(0, top, n)
    qpk = confining * (sr_peak - 1)
    a_pk = qpk / E50                        # secant E50 = q50/a50 with a50 = a_pk/2 on the straight rise
    sr = np.where(ax <= a_pk, 1 + (sr_peak - 1) * ax / a_pk,
                  np.interp(ax, [a_pk, top / 3, top], [sr_peak, sr_cv, sr_cv]))
    ev = np.where(ax < 0.02, -0.1 * ax, -0.002 + 0.4 * (ax - 0.02))
    return dc.Curve(ax, sr, ev, confining)


def test_features_closed_form():
    """Every feature of a piecewise-linear curve against its closed form. Tolerances: E50 is exact up
    to the grid (the rise is linear, interpolation is exact): 1e-9; sr_peak is a grid value (the peak
    lies on a node to 1e-3 of its value here); sr_cv is constant over the last third: 1e-12; the
    dilatancy rate of a straight line is exact: 1e-9."""
    c = synthetic_curve()
    f = dc.features(c)
    assert f["E50"] == pytest.approx(5e7, rel=1e-9)
    assert f["sr_peak"] == pytest.approx(4.0, rel=1e-3)
    assert f["sr_cv"] == pytest.approx(3.2, rel=1e-12)
    assert f["dilatancy"] == pytest.approx(0.4, rel=1e-9)
    assert dc.objective(f, f) == 0.0
    g = dict(f, E50=f["E50"] * math.e, sr_peak=f["sr_peak"] * 1.1)
    assert dc.objective(g, f) == pytest.approx(1.0 + 0.01, rel=1e-12)


def test_fit_recovers_surrogate_parameters():
    """The search recovers the parameters of a surrogate whose target was made with them, from a start a
    factor ~2-3 away in each parameter. Tolerance 2 %: the search stops when J < 1e-3 or its step is
    below 1 % in every ln(parameter); with a Jacobian of order one (see the printed one) that leaves a
    parameter error of about that size. Measured: 0.31 % (mu), 0.16 % (rolling), 0.007 % (E) after 10 runs."""
    target = surrogate(TRUE)
    calls = []

    def ev(p):
        calls.append(p)
        return surrogate(p)
    res = dc.fit(ev, {"mu": 0.9, "rolling": 0.08, "E": 1e8}, target, max_runs=14, objective_tol=1e-8)
    best = res["best"]["params"]
    for k in dc.PARAMS:
        assert best[k] == pytest.approx(TRUE[k], rel=0.02), (k, best, res["stop"])
    assert len(calls) == len(res["runs"]) <= 14
    assert [r["role"] for r in res["runs"][:5]] == ["start", "stiffness", "jacobian mu", "jacobian rolling",
                                                    "jacobian E"]


def test_fit_is_deterministic_so_resume_replays():
    """A resumed search asks for the same parameters: two searches on the same results are identical."""
    target = surrogate(TRUE)
    a = dc.fit(surrogate, {"mu": 0.5, "rolling": 0.1, "E": 1e8}, target, max_runs=7)
    b = dc.fit(surrogate, {"mu": 0.5, "rolling": 0.1, "E": 1e8}, target, max_runs=7)
    assert [r["params"] for r in a["runs"]] == [r["params"] for r in b["runs"]]


def test_bad_input_refused(tmp_path):
    with pytest.raises(dc.CalibrationError, match="start value of mu"):
        dc.check_start({"mu": 3.0, "rolling": 0.1, "E": 1e8})
    with pytest.raises(dc.CalibrationError, match="max_runs"):
        dc.fit(surrogate, {"mu": 0.5, "rolling": 0.1, "E": 1e8}, surrogate(TRUE), max_runs=4)
    test = tmp_path / "t.csv"
    dc.write_curve(test, synthetic_curve(), "synthetic")
    with pytest.raises(dc.CalibrationError, match="refused"):     # the unstable rolling law, before any run
        dc.calibrate(test, 1e5, tmp_path / "out", base={"rolling_model": "epsd2", "rolling_torsion": False},
                     progress=None)
    assert not (tmp_path / "out").exists()
    with pytest.raises(dc.CalibrationError, match="--resume"):
        dc.calibrate(test, 1e5, tmp_path / "out2", resume=True, progress=None)


@pytest.mark.skipif(not HAVE_LIGGGHTS, reason="liggghts binary not installed")
def test_dem_evaluator_real_run(tmp_path):
    """One real DEM triaxial DNS (120 grains to 3 %) through the evaluator: the DNS written in the lab
    format and read back by the lab reader gives the same features as the DNS itself (the CSV keeps 15
    significant digits: 1e-9), so a DNS with known parameters is a valid synthetic test and its own
    parameters give an objective of 0; a second call (a resume) reuses the finished run."""
    ev = dc.DEMEvaluator(tmp_path, {"n_particles": 120, "rolling_model": "epsd2", "rolling_torsion": True},
                         seed=1, confining=1e5, axial_strain=0.03, n_records=120, cv_fraction=2 / 3, window=0.005)
    p = {"mu": 0.5, "rolling": 0.1, "E": 1e8}
    f = ev(p)
    d, done = ev.folder(p)
    assert done and (d / "cell" / "cell.json").exists()
    test = read_test(d / "curve.csv", 1e5)
    g = dc.features(dc.curve_of_test(test), window=0.005)
    for k in dc.FEATURES:
        assert g[k] == pytest.approx(f[k], rel=1e-9, abs=1e-12), k
    assert dc.objective(g, f) < 1e-16
    assert f["E50"] > 0 and 1.5 < f["sr_peak"] < 6
    info = json.loads((d / "features.json").read_text())
    assert info["ke_rot_over_trans_max"] < 1.0      # the stable rolling law (docs/dem.md)
    assert ev(p) == f and ev.reused == 1


def test_a_failed_gauss_newton_run_halves_the_step():
    """A DEM run that fails (e.g. a preparation out of chunks) during the Gauss-Newton steps is recorded
    with an infinite objective and the search goes on from the best point with half the step; it still
    recovers the surrogate's parameters (same tolerance as above)."""
    n = [0]

    def ev(p):
        n[0] += 1
        if n[0] == 7:
            raise dc.RunFailed("run_06: consolidation stage A did not reach equilibrium")
        return surrogate(p)
    res = dc.fit(ev, {"mu": 0.9, "rolling": 0.08, "E": 1e8}, surrogate(TRUE), max_runs=14, objective_tol=1e-8)
    assert res["runs"][6]["role"] == "gauss-newton (failed)" and res["runs"][6]["objective"] == float("inf")
    for k in dc.PARAMS:
        assert res["best"]["params"][k] == pytest.approx(TRUE[k], rel=0.02), k


def test_cell_table_reads_back_as_the_calibrated_params(tmp_path):
    """cell.toml (the [cell] table of the calibrated cell) read by the scenario reader gives the same
    DEMParams as the calibration (confining aside, which a scenario sets)."""
    from multiscale.dem.params import DEMParams
    from multiscale.scenario import Table
    import tomllib
    p = DEMParams(n_particles=200, E=5.5e9, mu=0.31, rolling=0.15, rolling_torsion=True, chunk=14836,
                  inertial_target=1e-3).to_dict()
    f = dc.write_cell_table(tmp_path / "cell.toml", p, "TC.csv", {"k": 8, "objective": 0.1})
    got = DEMParams.from_table(Table(tomllib.loads(f.read_text())["cell"], "cell", str(f))).to_dict()
    assert got == dict(p, confining=DEMParams().confining)
    assert 'rolling_model = "epsd2"' in f.read_text()




@pytest.mark.skipif(not HAVE_LIGGGHTS, reason="liggghts not installed")
def test_a_chattering_dns_is_reported_once(tmp_path, capsys):
    """dem-calibrate said a chattering DNS twice (review s5): the cell's stderr line and its own progress
    line. Its evaluator now asks the DNS not to print (``warn_chatter = False``) and says it once. Checked
    on a real chattering DNS: 120 grains at kp = 50 (chatter index x 1.55, y 0.99 > 0.5, measured; at
    kp = 100 the preparation does not converge): once in the progress, nothing on stderr, flagged in
    features.json and the history's header; the same DNS run directly prints its stderr line once."""
    from multiscale.dem.cell import DEMCell
    said = []
    ev = dc.DEMEvaluator(tmp_path / "cal", {"n_particles": 120, "rolling_model": "epsd2", "rolling_torsion": True,
                                            "kp": 50.0},
                         seed=1, confining=1e5, axial_strain=0.03, n_records=60, cv_fraction=2 / 3, window=0.005,
                         progress=said.append)
    ev({"mu": 0.5, "rolling": 0.1, "E": 1e8})
    out = capsys.readouterr()
    assert (out.out + out.err + "\n".join(said)).count("chatters") == 1, (out, said)
    assert "WARNING: its lateral servo chatters (chatter index x" in said[-1] and "(now 50; --cell kp=2.5)" in said[-1]
    run = tmp_path / "cal" / "runs" / "run_00"
    info = json.loads((run / "features.json").read_text())
    assert info["servo_chatters"] and max(info["servo_chatter"]) > 0.5
    assert "WARNING: the lateral servo chatters" in (run / "history.csv").read_text()
    h = DEMCell.load(run / "cell").clone(tmp_path / "again").triaxial(0.03, confining=1e5, n_records=60)
    assert h["_meta"]["servo_chatter"] == info["servo_chatter"]          # the same DNS, bit for bit
    assert capsys.readouterr().err.count("WARNING: the lateral servo chatters") == 1
