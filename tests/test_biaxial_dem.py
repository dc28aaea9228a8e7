"""The biaxial DEM scene (demos/biaxial_dem.toml) reduced to 2 elements, 150-grain cells, 3 steps: stopped
after the checkpoint of step 1 and resumed, it gives the uninterrupted history exactly (every non-timing
column), with the localization columns and fields, the band report, and the adaptive stop rule's budget
(max_cells) honoured and logged. Serial against 2 ranks: tests/test_demos_mpi.py (the same reduction
with 4 elements)."""
import json
import re
import shutil

import numpy as np
import pytest

from conftest import ROOT
from multiscale.output import read_csv

pytestmark = pytest.mark.dem
TIMING = re.compile(r"(wall|_s$|seconds|cpu|imbalance)")


def reduced(tmp_path):
    text = (ROOT / "demos" / "biaxial_dem.toml").read_text()
    for pat, rep in [(r"cells = \[8, 16\]", "cells = [1, 2]"),
                     (r"box = \[\[0.0, 0.0375\], \[0.00625, 0.04375\]\]", "box = [[0.0, 0.0], [0.05, 0.05]]"),
                     (r"n_particles = 400", "n_particles = 150"), (r"steps = 24 ", "steps = 3 "),
                     (r"value = -0.008 ", "value = -0.00075 "),
                     (r"tolerance = 0.05\n", "tolerance = 0.0\n"), (r"split_growth = 0.25 ", "# split_growth = 0.25 "), (r"max_cells = 64 ", "max_cells = 2 ")]:
        text, n = re.subn(pat, rep, text)
        assert n >= 1, pat
    f = tmp_path / "biaxial_dem.toml"
    f.write_text(text)
    return f


def test_reduced_biaxial_dem_resumes_exactly(tmp_path):
    if shutil.which("liggghts") is None:
        pytest.skip("liggghts binary not installed")
    from multiscale.scenarios.fem import StoppedAfter
    from multiscale.runners import runner
    from multiscale.scenario import load
    f = reduced(tmp_path)
    run = runner("fem")
    s_full = run(load(f), tmp_path / "full")
    with pytest.raises(StoppedAfter):
        run(load(f), tmp_path / "cut", stop_after=1)
    s = run(load(f), tmp_path / "cut", resume=tmp_path / "cut")
    a, b = read_csv(tmp_path / "full" / "history.csv"), read_csv(tmp_path / "cut" / "history.csv")
    assert list(a) == list(b) and len(a["step"]) == 4
    for k in a:
        if not TIMING.search(k):
            assert np.array_equal(a[k], b[k], equal_nan=True), k
    assert s["segments"] == 2 and s_full["segments"] == 1
    # localization: history columns, per-element fields, summary; the band report
    for k in ("acoustic_det_min", "localized_points", "det_min_x", "det_min_y", "det_min_band_inclination_deg"):
        assert k in a
    assert a["acoustic_det_min"][0] == 1.0 and a["acoustic_det_min"].min() < 0.5   # elastic at the start, then plastic
    import meshio
    with meshio.xdmf.TimeSeriesReader(str(tmp_path / "cut" / "results.xdmf")) as r:
        r.read_points_cells()
        assert r.num_steps == 4
        _, _, cd = r.read_data(r.num_steps - 1)
    assert cd["acoustic_det_min"][0].shape == (2,) and np.all(cd["acoustic_det_min"][0] <= 1.0)
    assert "localization_onset" in s
    rep = json.loads((tmp_path / "cut" / "band.json").read_text())
    assert rep == json.loads((tmp_path / "full" / "band.json").read_text())
    assert (tmp_path / "cut" / "band.png").exists()
    assert rep["reaction"]["force_N_per_m"] == pytest.approx(list(a["Fy_ymax"]), rel=1e-15)
    # the budget: tolerance 0 wants one cell per point (4), max_cells = 2 allows 2; the holds are logged
    log = read_csv(tmp_path / "cut" / "cells" / "sand" / "cells.csv")
    assert log["cells"].max() == 2 and log["held_by_budget"].sum() >= 1
    assert np.array_equal(log["cells"], read_csv(tmp_path / "full" / "cells" / "sand" / "cells.csv")["cells"])
