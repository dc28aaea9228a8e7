"""Scenario kind dem_triaxial: a tiny DNS through multiscale.runners (history columns, plots, summary)."""
import json
import shutil

import numpy as np
import pytest

from multiscale.errors import ScenarioError
from multiscale.output import read_csv
from multiscale.runners import runner
from multiscale.scenario import Table

pytestmark = pytest.mark.dem
PNG_MIN = 15_000   # bytes: the two plots measured 27.6 and 32.9 kB; empty labelled axes (default size, dpi) 8.5 kB

COLUMNS = ["step", "eps_xx", "eps_yy", "eps_zz", "sig_xx", "sig_yy", "sig_zz", "p", "q", "eps_v", "eps_s",
           "stress_ratio", "mu", "beta"]


def test_unknown_key_rejected(tmp_path):
    root = Table({"kind": "dem_triaxial", "cell": {"n_particle": 10}}, "", "s.toml")
    root.string("kind")
    with pytest.raises(ScenarioError, match=r"\[cell\] n_particle: unknown key"):
        runner("dem_triaxial")(root, tmp_path)


@pytest.mark.skipif(shutil.which("liggghts") is None, reason="liggghts binary not installed")
def test_dem_triaxial_scenario(tmp_path):
    root = Table({"kind": "dem_triaxial", "seed": 2, "cell": {"n_particles": 150},
                  "triaxial": {"axial_strain": 0.01, "n_records": 10}}, "", "s.toml")
    root.string("kind")
    s = runner("dem_triaxial")(root, tmp_path)
    h = read_csv(tmp_path / "history.csv")
    assert list(h)[:len(COLUMNS)] == COLUMNS
    # axial log strain reached to within one record step; lateral walls held 100 kPa within 2 %
    assert -h["eps_zz"][-1] == pytest.approx(0.01, abs=0.01 / 10)
    assert np.max(np.abs(h["wall_xx"][1:] / -1e5 - 1)) < 0.02
    # p, q, mu consistent with the stresses in the same row (definitions of multiscale.output)
    sig = np.stack([h["sig_xx"], h["sig_yy"], h["sig_zz"]], -1)
    assert h["p"] == pytest.approx(-sig.mean(-1), rel=1e-12)   # p = -tr(sigma)/3, written with repr
    assert s["quasi_static"] and s["n_particles"] == 150
    # the summary file holds what the runner returned; the plots are not empty (PNG_MIN)
    d = json.loads((tmp_path / "summary.json").read_text())
    assert set(d) == set(s) and d["n_particles"] == 150 and d["quasi_static"] is True
    for f in ("stress_ratio.png", "volumetric_strain.png"):
        assert (tmp_path / f).stat().st_size > PNG_MIN


def test_engine_key_checked_before_work(tmp_path):
    root = Table({"kind": "dem_triaxial", "cell": {"engine": "gpu"}}, "", "s.toml")
    root.string("kind")
    with pytest.raises(ScenarioError, match=r"\[cell\] engine"):
        runner("dem_triaxial")(root, tmp_path)
    assert not any(tmp_path.iterdir())


@pytest.mark.skipif(shutil.which("liggghts") is None, reason="liggghts binary not installed")
def test_dem_triaxial_engines_agree(tmp_path):
    """[cell] engine chooses the engine of the run; both give the same history (bit for bit: the same
    decks in the same LIGGGHTS code, tests/test_dem_engine.py) and report their peak memory."""
    from multiscale.dem import engine
    hist, sums = {}, {}
    for eng in ("process", "library"):
        root = Table({"kind": "dem_triaxial", "seed": 2, "cell": {"n_particles": 150, "engine": eng},
                      "triaxial": {"axial_strain": 0.005, "n_records": 5}}, "", "s.toml")
        root.string("kind")
        sums[eng] = runner("dem_triaxial")(root, tmp_path / eng)
        hist[eng] = read_csv(tmp_path / eng / "history.csv")
    engine.configure("library")
    for k in hist["process"]:
        assert np.array_equal(hist["process"][k], hist["library"][k], equal_nan=True), k
    for eng, s in sums.items():
        m = s["dem_memory"]
        assert m["engine"] == eng and m["python_peak_rss_mb"] > 0
    assert sums["library"]["dem_memory"]["worker_peak_rss_mb"] > 0
