"""The stress servo's gain follows the rate (multiscale.dem.measures.servo_gain).

One 200-grain wall cell (100 kPa, seed 1) is prepared once; each probe is a clone's triaxial-like probe
(x, y servo-controlled at their committed stresses, z shortened by 2e-3, then relaxed), a few hundred
steps. Measured on this cell (benchmarks/bench_servo_rate.py --n 200): at I = 1e-3 the gain tuned at
2.5e-4 (kp = 10) chatters, chatter index 1.19, 11.9 % RMS stress error; the scaled gain (2.5) runs at
index 0.0076, 0.30 % RMS, 0.025 % at the end. The tolerances below sit between those (reasons at each).
"""
import re
import shutil

import numpy as np
import pytest

from multiscale.dem import DEMCell, DEMParams
from multiscale.dem import measures as M
from multiscale.errors import DEMError

pytestmark = pytest.mark.dem

HAVE_LIGGGHTS = shutil.which("liggghts") is not None
DEPS = [0.0, 0.0, -2e-3]
SC = (True, True, False)


def test_servo_gain_rule():
    """The rule itself: the tuned gain up to the reference I (the very object, so decks at the default
    are the same text), kp * I_ref / I above it, i.e. kp * vel_max (vel_max = 10 rate L, rate ~ I) held
    at its tuned value."""
    assert M.SERVO_I_REF == DEMParams().inertial_target      # the gain is tuned at the default rate
    kp = 10.0
    assert M.servo_gain(kp, 2.5e-4) is kp
    assert M.servo_gain(kp, 1e-4) is kp                      # never raised above the tuned gain
    for inertial in (5e-4, 1e-3):
        # rate, hence vel_max, is proportional to I: the product kp_run * I is the tuned one (round-off)
        assert M.servo_gain(kp, inertial) * inertial == pytest.approx(kp * 2.5e-4, rel=1e-15)


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    if not HAVE_LIGGGHTS:
        pytest.skip("liggghts binary not installed")
    return DEMCell.prepare(tmp_path_factory.mktemp("servo") / "cell", DEMParams(n_particles=200), seed=1)


def _gain_in_deck(rundir) -> float:
    """The gain written into the x servo's error variable of the run's deck."""
    text = (rundir / "in.lmp").read_text()
    m = re.search(r"^variable ex equal ([0-9.eE+-]+)\*\(0\.5\*\(f_xhi\[1\]-f_xlo\[1\]\)-v_Fx\)/v_Fx$", text, re.M)
    assert m, "no x servo in the deck"
    return float(m.group(1))


def test_default_deck_keeps_the_tuned_gain(cell, tmp_path):
    """Regression check (a value the code produced before the rate scaling): at the default I the probe's
    deck holds the servo line with kp = 10 exactly as before (tools/compare_dem_outputs.py shows every
    deck and history bit-identical to the previous commit)."""
    c = cell.clone(tmp_path / "c")
    rec = c.probe(DEPS, stress_controlled=SC)
    text = (rec["rundir"] / "in.lmp").read_text()
    assert "variable ex equal 10.0*(0.5*(f_xhi[1]-f_xlo[1])-v_Fx)/v_Fx\n" in text
    assert "variable ey equal 10.0*(0.5*(f_yhi[2]-f_ylo[2])-v_Fy)/v_Fy\n" in text


def test_scaled_gain_holds_the_stress_at_1e_3(cell, tmp_path):
    """At I = 1e-3 the scaled gain holds the lateral stresses; the tuned gain does not (the reference
    that makes the check discriminate: the same probe on the same cell with kp 10 chatters)."""
    c = cell.clone(tmp_path / "scaled")
    c.update_params(inertial_target=1e-3)
    rec = c.probe(DEPS, stress_controlled=SC)
    assert _gain_in_deck(rec["rundir"]) == pytest.approx(2.5, rel=1e-12)
    # chatter index: measured 0.0076; 0.048 is the top of the chatter-free range of the calibration sweep
    # (measures.SERVO_CHATTER_LIMIT's notes), 0.5 the limit, a chattering axis >= 1
    assert max(rec["servo_chatter"][:2]) < 0.048
    # end error: measured 2.5e-4; the cell's own equilibrium tolerance stress_tol = 0.5 % must hold
    assert rec["converged"]
    assert max(rec["servo_error"][:2]) < c.params.stress_tol
    # the motion ran at the target rate (the measured I is the rate's at the state's pressure: within 10 %)
    assert rec["inertial_number"] == pytest.approx(1e-3, rel=0.1)

    old = cell.clone(tmp_path / "old")
    old.update_params(inertial_target=1e-3, kp=40.0)      # servo_gain(40, 1e-3) = 10: the gain before
    with pytest.raises(DEMError, match=r"servo on axis [xy] chatters: chatter index") as e:
        old.probe(DEPS, stress_controlled=SC)
    index = float(re.search(r"chatter index ([0-9.eE+-]+)", str(e.value)).group(1))
    assert index > 1.0                                     # measured 1.19: the limit cycle, saturated


def test_fused_probe_uses_the_scaled_gain(cell, tmp_path):
    """advance_and_probe writes its probe's servo in the deck itself: the same scaled gain, and the driver
    judges the probe's chatter with it."""
    c = cell.clone(tmp_path / "fused")
    c.update_params(inertial_target=1e-3)
    rec_a, rec_p = c.advance_and_probe([0.0, 0.0, -1e-3], DEPS, stress_controlled=SC)
    assert _gain_in_deck(rec_p["rundir"]) == pytest.approx(2.5, rel=1e-12)
    assert max(rec_p["servo_chatter"][:2]) < 0.048
    assert np.all(np.isfinite(rec_p["stress"]))
