"""Rolling resistance: the stable law over a long relaxation, and the refusal of the unstable ones.

Measured (docs/lab.md, "Stable rolling resistance"): with LIGGGHTS' epsd2 and its default ``torsionTorque off``
the rotational kinetic energy of a consolidated cell at rest grows steadily (200 grains, 100,000 steps:
E_rot x 1800, E_rot/E_trans 8 -> 3.8e5), while with ``torsionTorque on`` it stays bounded."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from multiscale.dem.cell import DEMCell
from multiscale.dem.params import DEMParams
from multiscale.errors import ParameterError, ScenarioError
from multiscale.scenario import Table

HAVE_LIGGGHTS = shutil.which("liggghts") is not None
N, STEPS = 200, 8000


def test_unstable_rolling_is_refused(tmp_path):
    """epsd2 without torsion and cdt are refused (the message says what to use instead), before any work;
    so is a time step above the rolling criterion, whose closed form is checked."""
    with pytest.raises(ParameterError, match="rolling_torsion = true with epsd2"):
        DEMParams(rolling=0.1, rolling_model="epsd2").check()
    with pytest.raises(ParameterError, match="'cdt'"):
        DEMParams(rolling=0.1, rolling_model="cdt").check()
    with pytest.raises(ParameterError, match="refused"):
        DEMCell.prepare(tmp_path / "c", DEMParams(n_particles=50, rolling=0.1, rolling_model="epsd2"))
    assert not (tmp_path / "c").exists()
    t = Table({"rolling": 0.1, "rolling_model": "epsd2"}, "cell", "s.toml")
    with pytest.raises(ScenarioError, match=r"s\.toml.*rolling_model"):
        DEMParams.from_table(t)
    # time-step criterion: w_r/w_n = sqrt(0.625 kappa), kappa = rolling_stiffness mu_r^2 (epsd3)
    p = DEMParams(rolling=0.2, rolling_model="epsd3", rolling_stiffness=100.0)
    assert p.rolling_kappa() == pytest.approx(4.0, rel=1e-12)
    assert p.rolling_dt_factor_max() == pytest.approx(0.15 / np.sqrt(2.5), rel=1e-12)
    with pytest.raises(ParameterError, match=r"above the rolling time-step criterion 0\.09487.*dt_factor <= 0\.09487"):
        p.check()
    DEMParams(rolling=0.2, rolling_model="epsd3", rolling_stiffness=100.0, dt_factor=0.09).check()
    DEMParams(rolling=0.1, rolling_model="epsd2", rolling_torsion=True).check()      # the stable law: accepted
    assert DEMParams(rolling=0.1, rolling_model="epsd2", rolling_torsion=True).rolling_dt_factor_max() == 0.15


def _relax(tmp_path, name, torsion):
    p = DEMParams(n_particles=N, rolling=0.1, rolling_model="epsd2", rolling_torsion=torsion)
    # the refused law is prepared through the constructor that skips DEMParams.check, to show that the
    # relaxation below tells the two apart
    cell = DEMCell.prepare(tmp_path / name, p, seed=1, check=torsion)
    s = cell.relax(STEPS, n_records=24)
    rot = s["ke_rot"]
    return rot.max() / rot[0], rot[-1] / rot[0], s["ke_ratio"][-1]


@pytest.mark.skipif(not HAVE_LIGGGHTS, reason="liggghts binary not installed")
def test_long_relaxation_rotational_energy_stays_bounded(tmp_path):
    """A consolidated 200-grain cell held at its stresses for 8,000 steps (about 3 times the steps of a 1e-3
    strain increment): with epsd2 + torsionTorque the rotational kinetic energy never exceeds 3 times
    its value at the start and the kinetic/elastic energy ratio ends below 1e-6 (the equilibrium test
    is 1e-3); the same cell without torsionTorque (the law DEMParams refuses) grows past both.
    Measured here: stable max E_rot/E_rot(0) = 1.0 (it only decays, to 3e-10 of its start), KE/E_el =
    5e-28; refused 17.4 and 2.8e-6 (12,000 steps: 34; 100,000 steps: E_rot x 1800, docs/lab.md). The
    bounds sit a factor 2.8-5.8 below the refused values and orders of magnitude above the stable ones."""
    growth, end, ker = _relax(tmp_path, "stable", True)
    growth_b, end_b, ker_b = _relax(tmp_path, "refused", False)
    print(f"stable: growth {growth:.3g}, end {end:.3g}, ke_ratio {ker:.3g}; "
          f"refused: growth {growth_b:.3g}, end {end_b:.3g}, ke_ratio {ker_b:.3g}")
    assert growth < 3 and ker < 1e-6
    assert growth_b > 3 and ker_b > 1e-6
