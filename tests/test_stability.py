"""Stability guards (issue 7, part 3): servo chatter detection, refusal of non-quasi-static motions, and
return-map / Newton limit cases not covered by test_return_maps.py and test_fem_newton.py.

The full sweep that calibrated the chatter limit is benchmarks/stability_suite.py (docs/stability.md).
Units SI, stresses tension positive, Mandel 6-vectors.
"""
import math
import shutil

import numpy as np
import pytest

from multiscale import parameters as par
from multiscale.constitutive import invariants as inv
from multiscale.constitutive.drucker_prager import DruckerPrager
from multiscale.constitutive.matsuoka_nakai import MatsuokaNakai
from multiscale.dem.measures import SERVO_CHATTER_LIMIT, servo_chatter
from multiscale.errors import ConvergenceError, DEMError, ScenarioError, ServoError

HAVE_LIGGGHTS = shutil.which("liggghts") is not None
needs_liggghts = pytest.mark.skipif(not HAVE_LIGGGHTS, reason="liggghts binary not installed")

E, NU, P0 = 300e6, 0.25, 1e5


# --- servo chatter on constructed series (pure numpy) ---------------------------------------------

def _limit_cycle(a, vmax, dt, n_steps, every):
    """The period-2 cycle seen step by step in LIGGGHTS: e = +-a and the wall moving +-vmax dt on
    alternate steps, printed every ``every`` steps."""
    k = np.arange(n_steps + 1)
    e = a * (-1.0) ** k
    x = 0.01 + vmax * dt * (k % 2)
    return e[::every], x[::every], (k * dt)[::every]


@pytest.mark.parametrize("every", [38, 37, 1])   # even: aliased to a constant; odd: alternating rows
def test_chatter_index_of_a_limit_cycle_is_kp_times_amplitude(every):
    e, x, t = _limit_cycle(0.04, 0.1, 1.7e-6, 3800, every)
    ch = servo_chatter(e, x, t, vel_max=0.1, kp=100.0)
    # RMS of +-a is a exactly, whatever the aliasing
    assert ch["amplitude"] == pytest.approx(0.04, rel=1e-12)
    assert ch["index"] == pytest.approx(4.0, rel=1e-12)
    # the alternate steps cancel: the net displacement is at most one step, vmax dt, over >= 99 steps
    assert ch["drift"] <= 1.0 / 99
    assert ch["chatter"]


def test_lagging_servo_is_not_chatter():
    # a saturated servo that moves steadily at vel_max (too slow a cap, not an oscillation): e decays
    # slowly from 50 %, the wall drifts at the cap -> index above the limit but drift ~ 1
    n = 200
    t = np.arange(n) * 1e-4
    e = 0.5 * np.exp(-t / 0.1)
    x = 0.01 + 0.05 * t
    ch = servo_chatter(e, x, t, vel_max=0.05, kp=10.0)
    assert ch["index"] > SERVO_CHATTER_LIMIT and ch["drift"] == pytest.approx(1.0, rel=1e-9)
    assert not ch["chatter"]


def test_quiet_servo_index_is_its_demand():
    # a servo following smoothly with a 0.1 % error at kp = 10: index = 0.01 (the measured default)
    t = np.arange(50) * 1e-4
    ch = servo_chatter(np.full(50, 1e-3), 0.01 + 1e-3 * t, t, vel_max=0.1, kp=10.0)
    assert ch["index"] == pytest.approx(0.01, rel=1e-12) and not ch["chatter"]


# --- on a 300-grain cell --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    if not HAVE_LIGGGHTS:
        pytest.skip("liggghts binary not installed")
    from multiscale.dem import DEMCell, DEMParams
    return DEMCell.prepare(tmp_path_factory.mktemp("stab") / "cell", DEMParams(n_particles=300), seed=3)


@pytest.mark.dem
@needs_liggghts
def test_chatter_index_low_at_defaults(cell, tmp_path):
    """Regression check (the index this code measured at the default gains, not a reference): a quiet
    servo stays far below the chatter limit."""
    rec = cell.clone(tmp_path / "c").probe([0, 0, -1e-3], (True, True, False))
    idx = max(rec["servo_chatter"][:2])
    assert rec["servo_chatter"][2] == 0.0          # z is strain controlled: no index
    # measured 0.010 (seed 3) in the stability suite; 0.05 leaves 5x for other seeds/platforms and is
    # still 10x below the limit
    assert 0.0 < idx < 0.05, idx


@pytest.mark.dem
@needs_liggghts
def test_probe_velocity_cap_factor(cell, tmp_path):
    """The servo velocity cap of a probe follows the strain rate; ``vel_max_factor`` scales it exactly
    (the stability suite's knob, on the public probe), commits nothing, and a non-positive factor is
    refused before any run."""
    c = cell.clone(tmp_path / "c")
    before, n_runs = c.digest(), len(list((c.workdir / "runs").iterdir()))
    with pytest.raises(DEMError, match="vel_max_factor must be a positive number"):
        c.probe([0, 0, -1e-3], (True, True, False), vel_max_factor=0.0)
    assert len(list((c.workdir / "runs").iterdir())) == n_runs          # refused before any run
    a = c.probe([0, 0, -1e-3], (True, True, False))
    b = c.probe([0, 0, -1e-3], (True, True, False), vel_max_factor=0.25)
    # the cap: 10 x rate x the longest side, bounded by 0.4 skin / (2 dt); the factor multiplies it
    st = c.state
    L = max(h - l for h, l in zip(st["hi"], st["lo"]))
    cap = min(max(10.0 * c.strain_rate() * L, 1e-4), 0.4 * c.meta["skin"] / (2 * c.meta["dt"]))
    assert c.servo_velocity_cap(c.strain_rate(), [L]) == cap
    assert a["vel_max"] == pytest.approx(cap, rel=1e-12)
    assert b["vel_max"] == 0.25 * a["vel_max"]                            # exact: one multiplication
    assert b["servo_gain"] == a["servo_gain"]
    assert c.digest() == before                                             # probes commit nothing


@pytest.mark.dem
@needs_liggghts
def test_collapsed_cell_motion_is_bounded(cell):
    """A cell whose confinement collapsed (p -> 0, a band cell past the peak) gets its strain rate at the
    floor RATE_PRESSURE_FLOOR x confining, not at 1 Pa: its motion is at most sqrt(1 / 0.01) = 10 times
    longer than at the consolidation pressure (the biaxial scene measured a 12.1 M-step probe at 1 Pa).
    The floor is the same in the Python plan and in the fused deck; states above it are unchanged."""
    import copy
    from multiscale.dem import deck
    from multiscale.dem.cell import RATE_PRESSURE_FLOOR
    floor = RATE_PRESSURE_FLOOR * cell.params.confining
    assert cell.rate_pressure(0.0) == floor and cell.rate_pressure(-5.0) == floor
    assert cell.rate_pressure(2 * floor) == 2 * floor
    st = cell.state
    collapsed = copy.deepcopy(st)
    collapsed["stress"] = (1e-3 * np.asarray(st["stress"])).tolist()      # p ~ 100 Pa, below the floor
    at_c = copy.deepcopy(st)
    at_c["stress"] = (-cell.params.confining * np.eye(3)).tolist()
    n_c = cell._increment_setup([0, 0, -1e-3], (True, True, False), at_c)["n_move"]
    n_0 = cell._increment_setup([0, 0, -1e-3], (True, True, False), collapsed)["n_move"]
    # both step counts are ceilings (measured 385 and 3850 on this cell): 10 n_c - n_0 within 10 steps
    assert abs(n_0 - math.sqrt(1.0 / RATE_PRESSURE_FLOOR) * n_c) <= 10, (n_0, n_c)
    text = "\n".join(deck.fused_probe(deps=[0, 0, -1e-3], stress_controlled=(True, True, False), rate=None,
                                      inertial_target=2.5e-4, d_mean=1e-3, density=2650.0, dt=1e-7, skin=1e-4,
                                      kp=10.0, thermo_every=100, chunk=1000, relax_chunks=5, stress_tol=1e-3,
                                      ufr_tol=1e-3, ke_tol=1e-5, pressure_floor=floor))
    assert f"sqrt(2650.0/{deck._dmax('v_pP', deck.g(floor))})" in text        # the deck's floor is the plan's


def test_servo_error_carries_its_numbers_through_pickle():
    """ServoError keeps its fields across pickling (MPI ranks and the cell pool pass errors on), is a
    DEMError, and refuses a field it does not know."""
    import pickle
    e = ServoError("servo on axis y chatters", kind="chatter", axis="y", chatter_index=3.64, kp=100.0,
                   vel_max=0.25)
    f = pickle.loads(pickle.dumps(e))
    assert isinstance(f, DEMError) and str(f) == str(e)
    assert (f.kind, f.axis, f.chatter_index, f.kp, f.vel_max, f.target) == ("chatter", "y", 3.64, 100.0, 0.25, None)
    with pytest.raises(TypeError, match="chatter_idx"):
        ServoError("x", chatter_idx=1.0)


@pytest.mark.dem
@needs_liggghts
def test_chatter_detected_when_forced(cell, tmp_path):
    c = cell.clone(tmp_path / "c")
    before = c.digest()
    c.params.kp = 100.0          # 10x the default gain: period-2 limit cycle (index 3.6 in the sweep)
    c.params.relax_chunks = 1    # the chatter is there from the first rows; no need to relax long
    with pytest.raises(ServoError, match=r"chatters: chatter index .*lower kp \(now 100\) or vel_max") as e:
        c.probe([0, 0, -1e-3], (True, True, False))
    # the numbers are fields of the error (the stability suite reads them), the same as the message's
    assert e.value.kind == "chatter" and e.value.axis in ("x", "y") and e.value.kp == 100.0
    assert f"chatter index {e.value.chatter_index:.3g} " in str(e.value)
    assert f"(now {e.value.vel_max:.3g} m/s)" in str(e.value)
    idx = e.value.chatter_index
    # the cycle amplitude is ~k vel_max dt / F ~ 3.6 % here, so the index kp * amplitude ~ 3.6 (measured
    # 3.64); any saturated cycle has index >= 1; assert > 2 (4x the limit), well clear of both
    assert idx > 4 * SERVO_CHATTER_LIMIT
    assert c.digest() == before               # nothing committed


@pytest.mark.dem
@needs_liggghts
def test_dns_flags_a_chattering_lateral_servo(cell, tmp_path):
    """A triaxial DNS is a measurement (not committed, not refused), so a chattering lateral servo is flagged:
    index per axis in ``_meta``, a WARNING line in the history's header. Found on the 1000-grain TC 100
    calibration (stiff grains, E 5.5-10 GPa at kp 10: lateral walls 40 % from the Love-Weber stress, index
    0.9-1.5). Same forcing as above (kp 100: index 3.6 in a probe); at the default gain no flag and no line."""
    c = cell.clone(tmp_path / "c")
    quiet = c.triaxial(0.002, n_records=40, history=tmp_path / "quiet.csv")["_meta"]
    assert not quiet["servo_chatters"]
    # the index is recorded as measured, flagged or not: 0.0143 / 0.0150 here (seed 3; a regression check of
    # this code's value, like the probes' 0.010 above); 0.05 leaves 3x for other platforms, 10x below the limit
    assert 0.0 < max(quiet["servo_chatter"]) < 0.1 * SERVO_CHATTER_LIMIT, quiet["servo_chatter"]
    assert "WARNING" not in (tmp_path / "quiet.csv").read_text()
    c.params.kp = 100.0
    loud = c.triaxial(0.002, n_records=40, history=tmp_path / "loud.csv")["_meta"]
    # measured 3.91 / 3.90 (x / y, seed 3), as the probe's 3.6 above; > 2 is 4x the limit, well clear of both
    assert loud["servo_chatters"] and max(loud["servo_chatter"]) > 4 * SERVO_CHATTER_LIMIT, loud["servo_chatter"]
    head = [ln for ln in (tmp_path / "loud.csv").read_text().splitlines() if ln.startswith("#")]
    assert any("WARNING: the lateral servo chatters" in ln and "lower kp (now 100," in ln for ln in head)


@pytest.mark.dem
@needs_liggghts
def test_non_quasi_static_motions_refused(cell, tmp_path):
    c = cell.clone(tmp_path / "c")
    p = c.params
    pr = -np.trace(c.stress) / 3.0
    r_limit = 1e-3 / (p.d_mean * math.sqrt(p.density / pr))        # I = 1e-3 at the state's pressure
    runs = len(list((c.workdir / "runs").iterdir()))
    with pytest.raises(DEMError, match=r"inertial number I = 0.002 > 0.001: not quasi-static.*lower the rate"):
        c.probe([0, 0, -1e-3], rate=2 * r_limit)
    with pytest.raises(DEMError, match="inertial number"):
        c.advance([0, 0, -1e-3], rate=2 * r_limit)
    with pytest.raises(DEMError, match=r"triaxial: .*not quasi-static"):
        c.triaxial(0.01, rate=5 * r_limit)
    # refused before any LIGGGHTS run was started
    assert len(list((c.workdir / "runs").iterdir())) == runs
    # just below the limit the probe runs and reports the largest inertial number it imposed: at the
    # start, with the state's pressure; the step count is rounded up (101 steps: < 1 % slower), so 1 %
    rec = c.probe([0, 0, -1e-3], rate=0.95 * r_limit)
    assert rec["inertial_number"] == pytest.approx(0.95e-3, rel=0.01) and rec["quasi_static"]


def test_inertial_target_validated_in_scenarios():
    from multiscale.dem.params import DEMParams
    from multiscale.scenario import Table
    with pytest.raises(ScenarioError, match=r"inertial_target: must be <= 1e-3.*got 0.005"):
        DEMParams.from_table(Table({"inertial_target": 5e-3}, "x.toml", "cell"))
    assert DEMParams.from_table(Table({"inertial_target": 1e-3}, "x.toml", "cell")).inertial_target == 1e-3


# --- return maps at their limits (not in test_return_maps.py) ----------------------------------------

def _iso(n):
    s = np.zeros((n, 6))
    s[:, :3] = -P0
    return s


def test_mn_tension_far_beyond_apex_returns_exactly_to_zero():
    m = MatsuokaNakai(E, NU)
    de = np.array([[1e3, 1e3, 1e3, 0, 0, 0], [1.0, 0.2, -0.1, 0.3, 0, 0]])   # eps_v 3000 and 1.1
    r = m.integrate(_iso(2), de, np.radians(35), np.radians(10))
    assert r.apex.all() and np.abs(r.stress).max() == 0.0 and np.all(np.isfinite(r.tangent))


@pytest.mark.parametrize("mag", [1.0, 10.0])
def test_mn_huge_increment_lands_on_the_cone(mag):
    # a deviatoric increment 1e3-1e4 times the yield strain: the local Newton still converges (4 its
    # measured) and the stress is on the yield surface to round-off (|F| <= 1e-12 |sigma|; the local
    # tolerance is 1e-12 relative)
    m = MatsuokaNakai(E, NU)
    de = np.array([[0.5 * mag, 0.5 * mag, -mag, 0, 0, 0], [0.3 * mag, -0.1 * mag, -mag, 0.2 * mag, 0.1 * mag, 0]])
    phi = np.radians(35)
    r = m.integrate(_iso(2), de, phi, np.radians(10))
    assert r.plastic.all() and not r.apex.any() and r.iterations <= 10
    F = m.yield_function(r.stress, np.full(2, phi))
    assert np.max(np.abs(F)) <= 1e-12 * np.abs(r.stress).max()


@pytest.mark.parametrize("cls", [DruckerPrager, MatsuokaNakai])
def test_zero_friction_gives_a_deviator_free_state(cls):
    # friction 0: the cone degenerates to the hydrostatic axis; the return keeps p and removes q
    # (q/p at round-off, 1e-14) with a finite tangent
    m = cls(E, NU)
    r = m.integrate(_iso(1), np.array([[1e-3, 1e-3, -2e-3, 0, 0, 0]]), 0.0, 0.0)
    q, p = inv.q_invariant(r.stress)[0], abs(r.stress[0, :3].mean())
    assert r.plastic[0] and q / p < 1e-14 and np.all(np.isfinite(r.tangent))
    assert p == pytest.approx(P0, rel=1e-12)        # the increment is isochoric, beta = 0


def test_dp_contractive_beta_beyond_3G_over_K_eta_rejected():
    m = DruckerPrager(E, NU)
    beta = -3 * m.elastic.G / (m.elastic.K * 1.1) - 0.1
    from multiscale.errors import ParameterError
    with pytest.raises(ParameterError, match=r"3G \+ K eta beta must be positive"):
        m.integrate(_iso(1), np.zeros((1, 6)), 1.1, beta)


def test_mn_right_angle_friction_rejected():
    from multiscale.errors import ParameterError
    with pytest.raises(ParameterError, match="below pi/2"):
        MatsuokaNakai(E, NU).integrate(_iso(1), np.zeros((1, 6)), math.pi / 2, 0.0)


# --- FE Newton with post-peak softening (not in test_fem_newton.py) -----------------------------------

def _softening_biaxial(top=-0.04):
    """The biaxial specimen with a weak square (8 x 16 quads) with softening friction tables."""
    pytest.importorskip("dolfinx")
    from multiscale.fem.drivers import biaxial_weak_square
    soft = par.TableLaw([0.0, 0.002, 0.02], [0.3, 0.1, 0.0], [1.1, 1.1, 0.7], measure="gamma_p")
    soft_weak = par.TableLaw([0.0, 0.002, 0.02], [0.2, 0.1, 0.0], [0.8, 0.8, 0.5], measure="gamma_p")
    return biaxial_weak_square(8, top, law_weak=soft_weak, law_sand=soft)


def test_post_peak_softening_needs_no_cutback_with_frozen_parameters():
    """Friction falls from 1.1 to 0.7 with gamma_p; within a step the parameters are frozen, so Newton
    solves a perfectly plastic problem every step: no cut-back, yet the load passes a peak and drops
    (measured 26 %) while gamma_p concentrates in the weak zone (max/mean 3.3)."""
    from multiscale.fem.newton import LoadStepper, NewtonOptions, StepperOptions
    pb = _softening_biaxial()
    st = LoadStepper(pb, NewtonOptions(), StepperOptions(dt=1.0 / 40))
    s = []
    st.on_step = lambda k, t, r: s.append(-pb.qmap.average("stress")[1])
    st.run(1.0)
    s = np.array(s)
    assert st.cutbacks == 0 and abs(pb.t - 1.0) < 1e-14
    k = int(np.argmax(s))
    assert 0 < k < len(s) - 5                      # an interior peak
    assert s[-1] < 0.85 * s[k]                     # softening: > 15 % drop (26 % measured)
    gp = pb.qmap.committed["gamma_p"]
    assert gp.max() > 2.0 * gp.mean()              # localized plastic strain (3.3 measured)


def test_softening_without_room_to_cut_back_stops_with_the_cause():
    from multiscale.fem.newton import LoadStepper, NewtonOptions, StepperOptions
    pb = _softening_biaxial()
    st = LoadStepper(pb, NewtonOptions(max_iterations=5), StepperOptions(dt=0.1, dt_min=0.05))
    with pytest.raises(ConvergenceError, match=r"below the minimum step 0.05.*limit load"):
        st.run(1.0)
    assert 0.1 < pb.t < 1.0 and st.cutbacks >= 1    # failed mid-way, after a cut-back (t = 0.85 measured)
