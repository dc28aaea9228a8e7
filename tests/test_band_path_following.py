"""The fem kind's ``[path_following]`` switch (multiscale.fem.band_control, scenarios.fem._PathControl).

The cheap scene: a column of 20 plane-strain Q1 elements (0.05 m x 1 m), one of which (row 10, y in
[0.5, 0.55]) softens with a table law (DP friction 0.8 -> 0.3 over eps_s 2e-3 -> 6e-3, updated after each
committed step, staggered like DEM cells), the other 19 elastic-plastic with friction 1.4. Compressed by
1 cm from the top under 100 kPa lateral traction. Once the weak element softens the 19 others must unload,
so the top displacement has to decrease: a snap-back (measured over the first controlled step: the
top moves up by 3.4e-4 m while the weak element shortens by 4.5e-5 m more). Displacement control fails there (every cut-back strains the weak
element by more than max_strain_increment: the step runs away at fixed load); band-slip control on the
weak element's compression (direction = "increment") passes it with a load factor that first decreases.
"""
import json

import numpy as np
import pytest

from multiscale.errors import ConvergenceError
pytest.importorskip("dolfinx")

from multiscale.scenario import load as load_scenario
from multiscale.scenarios.fem import StoppedAfter, run_scenario

COLUMN = """
kind = "fem"
title = "softening column: one weak element, snap-back"
[mesh]
type = "rectangle"
lower = [0.0, 0.0]
upper = [0.05, 1.0]
cells = [1, 20]
cell = "quadrilateral"
[regions.weak]
box = [[0.0, 0.5], [0.05, 0.55]]
[regions.rest]
box = [[0.0, 0.0], [0.05, 1.0]]
[material.weak]
model = "drucker_prager"
E = 40e6
nu = 0.2
[material.weak.table]
measure = "eps_s"
x = [0.0, 0.002, 0.006]
friction = [0.8, 0.8, 0.3]
dilatancy = [0.0, 0.0, 0.0]
[material.rest]
model = "drucker_prager"
E = 40e6
nu = 0.2
friction = 1.4
dilatancy = 0.0
[initial_stress]
type = "isotropic"
pressure = 100e3
[[dirichlet]]
boundary = "xmin"
component = "x"
[[dirichlet]]
boundary = "ymin"
component = "y"
[[dirichlet]]
boundary = "ymax"
component = "y"
value = -0.01
[[traction]]
boundary = "xmax"
pressure = 100e3
[stepping]
steps = 10
max_strain_increment = 2e-3
[output]
xdmf = false
"""

PF = """
[path_following]
direction = "increment"
angle_deg = 0.0
max_steps = {max_steps}
"""


def _scene(tmp_path, name, extra=""):
    f = tmp_path / f"{name}.toml"
    f.write_text(COLUMN + extra)
    return load_scenario(f)


def _history(out):
    from multiscale.output import read_csv
    return read_csv(out / "history.csv")


def test_displacement_control_fails_at_the_snap_back_and_band_slip_control_passes(tmp_path):
    out = tmp_path / "dc"
    with pytest.raises(ConvergenceError, match="runs away at fixed load"):
        run_scenario(_scene(tmp_path, "dc"), out)
    dc = _history(out)
    assert dc["t"][-1] < 0.45                                  # measured: stops at t = 0.4233 (step 5)
    out = tmp_path / "pf"
    s = run_scenario(_scene(tmp_path, "pf", PF.format(max_steps=80)), out)
    h = _history(out)
    assert s["completed"] and abs(s["final_t"] - 1.0) < 1e-12
    pf = s["path_following"]
    sw = pf["switched"]
    # the switch at the last committed displacement step, the same state as the displacement-only run
    assert sw["switched_at_step"] == len(dc["t"]) - 1 and sw["t"] == dc["t"][-1]
    for k in ("t", "Fy_ymax", "eps_yy"):
        assert np.array_equal(h[k][:len(dc["t"])], dc[k]), k
    # the band is the weak element: the largest strain increment, one element at y in [0.5, 0.55]
    band = sw["band"]
    assert band["elements"] == 1 and np.allclose(band["centroid_m"], [0.025, 0.525], atol=1e-12)
    assert sw["functional"]["side_nodes"] == [2, 2]
    ctrl = np.asarray(h["control"])
    k0 = sw["switched_at_step"]
    assert np.all(ctrl[:k0 + 1] == 0) and np.all(ctrl[k0 + 1:] == 1)
    assert np.all(np.isnan(h["band_slip"][:k0])) and np.isfinite(h["band_slip"][k0])
    slip, t = np.asarray(h["band_slip"][k0:]), np.asarray(h["t"][k0:])
    assert np.all(np.diff(slip) > 0)                           # the controlled quantity grows every step
    assert t[1] < t[0]                                         # the snap-back: the load factor decreases
    # independent check of the functional: the slip is the weak element's shortening, the top edge's
    # u_y minus the bottom edge's (nodes at y = 0.55 and 0.5), with the sign that makes it grow; the
    # nodal u_y of a column under uniform sigma_yy: the checkpoint's u at the end
    d = np.load(out / "checkpoint_1ranks_rank0.npz")
    dofs, w = d["pf_dofs"], d["pf_weights"]
    assert np.isclose(np.abs(w).sum(), 2.0, rtol=1e-12)        # |d| = 1 on each side, mean of 2 nodes
    assert abs(float(np.dot(w, d["u"][dofs])) - slip[-1]) <= 1e-15 + 1e-12 * abs(slip[-1])
    # the equilibrium: the top reaction is sigma_yy x width within the solver tolerance (uniform column)
    assert abs(h["Fy_ymax"][-1] - 0.05 * h["sig_yy"][-1]) <= 1e-6 * abs(h["Fy_ymax"][-1])


def test_band_slip_budget_is_recorded(tmp_path):
    out = tmp_path / "pf"
    with pytest.raises(ConvergenceError, match="max_steps"):
        run_scenario(_scene(tmp_path, "pf", PF.format(max_steps=3)), out)
    s = json.loads((out / "summary.json").read_text())
    assert not s["completed"] and "budget of 3 controlled steps" in s["path_following"]["stopped"]
    assert s["path_following"]["controlled_steps"] == 3


def test_resume_across_the_switch_repeats_the_run(tmp_path):
    """Killed two controlled steps after the switch (step 5), resumed: the same history bit for bit
    (the checkpoint holds the functional's dofs and weights and the follower's increment and secant)."""
    ref = tmp_path / "ref"
    with pytest.raises(ConvergenceError):
        run_scenario(_scene(tmp_path, "ref", PF.format(max_steps=12)), ref)
    out = tmp_path / "cut"
    with pytest.raises(StoppedAfter):
        run_scenario(_scene(tmp_path, "cut", PF.format(max_steps=12)), out, stop_after=7)
    assert json.loads((out / "band_control.json").read_text())["switched_at_step"] == 5
    with pytest.raises(ConvergenceError):
        run_scenario(_scene(tmp_path, "cut", PF.format(max_steps=12)), out, resume=out)
    a, b = _history(ref), _history(out)
    assert len(a["t"]) == len(b["t"]) == 18
    for k in a:
        assert np.array_equal(np.asarray(a[k]), np.asarray(b[k]), equal_nan=True), k


def _serial_and_two_ranks(tmp_path, text: str) -> dict:
    """Run the scenario ``text`` serially and under ``mpirun -n 2`` (12 controlled steps, then the budget
    stops it); ``{1: out, 2: out}``."""
    import subprocess
    import sys
    from conftest import ROOT, mpirun_cmd, mpirun_env
    f = tmp_path / "pf.toml"
    f.write_text(text)
    outs = {}
    for n in (1, 2):
        out = tmp_path / f"n{n}"
        cmd = ([] if n == 1 else mpirun_cmd(2)) + [sys.executable, "-m", "multiscale", "run", str(f), "--out", str(out)]
        p = subprocess.run(cmd, cwd=ROOT, env=mpirun_env(), capture_output=True, text=True, timeout=600)
        assert "budget of 12 controlled steps" in p.stderr, p.stdout[-2000:] + p.stderr[-2000:]
        outs[n] = out
    return outs


def _same_histories(a: dict, b: dict) -> None:
    """Every history column of two runs (18 records) to 1e-8 of its largest magnitude; boundary forces
    against the largest force (a roller's shear resultant is ~0, its values round-off of the largest,
    measured 1e-10 N/m apart against 1.7e4 N/m)."""
    assert len(a["t"]) == len(b["t"]) == 18
    fmax = max(np.abs(np.asarray(a[k], float)).max() for k in a if k.startswith("F"))
    for k in a:
        x, y = np.asarray(a[k], float), np.asarray(b[k], float)
        assert np.array_equal(np.isnan(x), np.isnan(y)), k
        m = np.isfinite(x)
        scale = fmax if k.startswith("F") else max(np.abs(x[m]).max(initial=0.0), 1e-300)
        assert np.abs(x[m] - y[m]).max(initial=0.0) <= 1e-8 * scale, k


@pytest.mark.mpi
def test_two_ranks_give_the_serial_band_slip_path(tmp_path):
    """mpirun -n 2: the column is cut between ranks (rank 0 owns the weak element's lower nodes or not:
    the functional's weights sit on owned dofs, the side counts are global), so the switch, the band and
    the controlled path must be the serial ones: every history column to 1e-8 relative to its largest
    magnitude (the reductions' summation order and the distributed factorisation differ: ~1e-12
    measured on the fem kind, tests/test_fem_mpi.py), the same band and side nodes."""
    outs = _serial_and_two_ranks(tmp_path, COLUMN + PF.format(max_steps=12))   # 12 controlled steps, then the budget
    _same_histories(_history(outs[1]), _history(outs[2]))
    sa, sb = (json.loads((o / "band_control.json").read_text()) for o in (outs[1], outs[2]))
    assert sa["switched_at_step"] == sb["switched_at_step"]
    assert sa["band"]["elements"] == sb["band"]["elements"] and sa["functional"]["side_nodes"] == sb["functional"]["side_nodes"]
    assert np.allclose(sa["band"]["centroid_m"], sb["band"]["centroid_m"], rtol=0, atol=1e-12)


SQUARE = """
kind = "fem"
[mesh]
type = "rectangle"
lower = [0.0, 0.0]
upper = [1.0, 2.0]
cells = [4, 8]
cell = "quadrilateral"
[regions.weak]
box = [[0.0, 0.75], [0.25, 1.0]]
[regions.sand]
box = [[0.0, 0.0], [1.0, 2.0]]
[material.weak]
model = "drucker_prager"
E = 40e6
nu = 0.2
friction = 0.8
dilatancy = 0.0
[material.sand]
model = "drucker_prager"
E = 40e6
nu = 0.2
friction = 1.1
dilatancy = 0.0
[initial_stress]
type = "isotropic"
pressure = 100e3
[[dirichlet]]
boundary = "ymin"
component = "all"
[[dirichlet]]
boundary = "ymax"
component = "x"
[[dirichlet]]
boundary = "ymax"
component = "y"
value = -0.02
[[traction]]
boundary = "xmin"
pressure = 100e3
[[traction]]
boundary = "xmax"
pressure = 100e3
[stepping]
steps = 8
[path_following]
switch = "localization"
max_steps = 6
[output]
xdmf = false
localization = true
"""


def test_switch_at_localization(tmp_path):
    """switch = "localization": the biaxial specimen with a weak square (rough platens, non-associated DP)
    loses positive definiteness of the acoustic tensor first at step 7 (measured: det_min 0.018 at step 6,
    -0.0018 at step 7); the run switches right after that step and follows the band's slip to t = 1
    (a hardening path here: the load factor rises every step, the last one lands on t = 1 exactly)."""
    f = tmp_path / "sq.toml"
    f.write_text(SQUARE)
    out = tmp_path / "o"
    s = run_scenario(load_scenario(f), out)
    h = _history(out)
    loc = np.asarray(h["localized_points"])
    k = int(np.nonzero(loc > 0)[0][0])
    sw = s["path_following"]["switched"]
    assert sw["switched_at_step"] == k == 7 and sw["reason"].startswith("localization")
    assert np.all(np.asarray(h["control"])[:k + 1] == 0) and np.all(np.asarray(h["control"])[k + 1:] == 1)
    assert s["completed"] and h["t"][-1] == 1.0 and np.all(np.diff(h["t"][k:]) > 0)
    assert np.all(np.diff(h["band_slip"][k:]) > 0)
    assert sw["band"]["angle_source"].startswith("acoustic tensor")


def test_controlled_step_on_the_elastic_stiffness_reaches_the_prescribed_equilibrium():
    """controlled_step's elastic fallback (after = 0: both bordered solves with the elastic stiffness, the
    load rate through it too) against plain Newton under displacement control (a second method): the
    biaxial specimen with a weak square, two common plastic steps, then one step controlled on the bulging
    u_x(1, 1) to the value the prescribed step t = 0.6 reached. The step's equilibrium is unique (same
    committed state and return map), so t and u must agree; both converged to |R| <= 1e-10 of the step's
    force scale, the linear (initial-stiffness) iterations ending within ~1e-9 relative: asserted 1e-7
    (measured: t within 1.4e-10, u within 4.0e-10 relative, 90 iterations against 5; 333 of 512 points
    plastic)."""
    from multiscale.fem.drivers import biaxial_weak_square
    from multiscale.fem.newton import ElasticFallback, NewtonOptions, newton_step
    from multiscale.fem.path_following import DisplacementFunctional, controlled_step
    ref, pb = biaxial_weak_square(), biaxial_weak_square()
    for p in (ref, pb):
        for t in (0.25, 0.5):
            p.set_time(t)
            assert newton_step(p, NewtonOptions()).converged
            p.commit()
    ref.set_time(0.6)
    assert newton_step(ref, NewtonOptions()).converged
    bulge = lambda p: DisplacementFunctional.at_points(p, [((1.0, 1.0), 0, 1.0)], label="bulging")
    res = controlled_step(pb, bulge(pb), bulge(ref).value(), NewtonOptions(), t_predictor=0.5,
                          fallback=ElasticFallback(after=0, max_iterations=400))
    assert res.converged and res.fallback, res.reason
    assert abs(pb.t - 0.6) <= 1e-7 * 0.6, pb.t
    u, u_ref = pb.u.x.array, ref.u.x.array
    assert np.abs(u - u_ref).max() <= 1e-7 * np.abs(u_ref).max()
    assert res.iterations > 10        # linear convergence: it did run on the elastic stiffness


def test_a_ramp_extends_past_its_end_only_when_asked():
    """History.extend (set under [path_following]): a controlled step's iterations may pass t = 1; the
    prescribed displacement then continues the ramp (value x t) instead of holding its end value, so the
    load rate dR/dt does not vanish there (it did, measured as w . db = 0 on the biaxial DEM scene)."""
    from multiscale.fem.problem import History
    h = History(-0.008, ramp=True)
    assert h(1.5) == -0.008 and h(0.5) == -0.004
    h.extend = True
    assert h(1.5) == pytest.approx(-0.012, rel=1e-15) and h(0.5) == -0.004 and h(1.0) == -0.008


def test_band_slip_path_of_a_softening_bar_matches_its_closed_form(tmp_path):
    """The exact reference: the column in uniaxial strain (rollers on both flanks, so every element is
    homogeneous and the FE column is a 1D bar), the weak element's friction falling 0.8 -> 0.1 over
    eps_s 4e-3 -> 4.5e-3, dilatancy 0. In uniaxial strain sigma_xx = sigma_zz, eps_s = 2 eps / 3 and, with
    no plastic volume change, p = p0 + K eps exactly (eps the compressive axial strain). So:

    * the weak element at yield with the friction eta_k frozen over the step (updated at each commit from
      the committed strain, the staggered update): sigma_{k+1} = (p0 + K eps_w,{k+1}) (1 + 2 eta_k / 3);
    * the 19 other elements elastic (friction 1.4 is not reached): their shortening 0.95 m (sigma - p0) / M,
      M = K + 4G/3, so the top displacement is 0.01 t = slip + 0.95 (sigma - p0) / M, the slip being the
      weak element's shortening h eps_w.

    Displacement control fails at t = 0.6 (the snap-back); along the controlled path (the load factor falls
    to 0.397, then rises to 1) both closed forms hold at every committed step: measured 2.2e-11 and 2.1e-11
    relative (the FE residual tolerance 1e-10 of the step's force scale); asserted 1e-8."""
    bar = (COLUMN.replace("x = [0.0, 0.002, 0.006]\nfriction = [0.8, 0.8, 0.3]",
                          "x = [0.0, 0.004, 0.0045]\nfriction = [0.8, 0.8, 0.1]")
           .replace('[[traction]]\nboundary = "xmax"\npressure = 100e3\n',
                    '[[dirichlet]]\nboundary = "xmax"\ncomponent = "x"\n')
           .replace("max_strain_increment = 2e-3", "max_strain_increment = 1e-3"))
    assert "0.0045" in bar and 'pressure = 100e3\n[stepping]' not in bar
    f = tmp_path / "bar.toml"
    f.write_text(bar)
    with pytest.raises(ConvergenceError, match="runs away at fixed load"):
        run_scenario(load_scenario(f), tmp_path / "dc")
    assert abs(_history(tmp_path / "dc")["t"][-1] - 0.6) < 1e-12
    f.write_text(bar + PF.format(max_steps=100))
    s = run_scenario(load_scenario(f), tmp_path / "pf")
    assert s["completed"] and s["final_t"] == 1.0
    h = _history(tmp_path / "pf")
    E, nu, p0, hw, eta_table = 40e6, 0.2, 1e5, 0.05, ([0.0, 0.004, 0.0045], [0.8, 0.8, 0.1])
    K, G = E / (3 * (1 - 2 * nu)), E / (2 * (1 + nu))
    M = K + 4 * G / 3
    t, slip = np.asarray(h["t"]), np.asarray(h["band_slip"])
    sig = -np.asarray(h["Fy_ymax"]) / 0.05                      # compressive axial stress [Pa]
    k0 = s["path_following"]["switched"]["switched_at_step"]
    assert k0 == 12 and np.isfinite(slip[k0]) and np.all(np.isnan(slip[:k0]))
    t, slip, sig = t[k0:], slip[k0:], sig[k0:]
    assert t.min() < 0.4 < 0.6 == t[0]                           # the snap-back, measured 0.397
    eps = slip / hw
    eta = np.interp(2.0 * eps / 3.0, *eta_table)
    sig_cf = (p0 + K * eps[1:]) * (1.0 + 2.0 * eta[:-1] / 3.0)
    assert np.abs(sig[1:] - sig_cf).max() <= 1e-8 * sig.max()
    top_cf = slip + 0.95 * (sig - p0) / M
    assert np.abs(0.01 * t - top_cf).max() <= 1e-8 * 0.01
    # t_end = 1.2: past the prescribed history's end the top displacement ramps on (0.01 t = 1.2 cm)
    f.write_text(bar + PF.format(max_steps=100) + "t_end = 1.2\n")
    s = run_scenario(load_scenario(f), tmp_path / "pf12")
    h = _history(tmp_path / "pf12")
    assert s["completed"] and s["final_t"] == 1.2 and h["t"][-1] == 1.2
    sig, slip = -h["Fy_ymax"][-1] / 0.05, h["band_slip"][-1]
    assert abs(0.012 - (slip + 0.95 * (sig - p0) / M)) <= 1e-8 * 0.012


ELASTIC = """
[solver]
elastic_fallback = true
fallback_after = 0
fallback_max_iterations = 3000
"""


def _bar():
    return (COLUMN.replace("x = [0.0, 0.002, 0.006]\nfriction = [0.8, 0.8, 0.3]",
                           "x = [0.0, 0.004, 0.0045]\nfriction = [0.8, 0.8, 0.1]")
            .replace('[[traction]]\nboundary = "xmax"\npressure = 100e3\n',
                     '[[dirichlet]]\nboundary = "xmax"\ncomponent = "x"\n'))


def test_anderson_acceleration_solves_the_same_equations_in_fewer_elastic_iterations(tmp_path):
    """The softening bar (the closed-form test above) on the elastic stiffness from the first iteration
    (displacement-controlled and controlled steps alike), plain against Anderson-accelerated (depth 5):
    both paths satisfy the closed form of the controlled branch to 1e-8 (as above), they agree with
    each other at t = 1 to the solver tolerance (measured 1.7e-11 relative on the reaction), and the
    accelerated run needs far fewer iterations (measured 400 against 50; on the column with traction
    flanks 1830 against 181; asserted 4x, iteration counts being deterministic)."""
    E, nu, p0, hw, eta_table = 40e6, 0.2, 1e5, 0.05, ([0.0, 0.004, 0.0045], [0.8, 0.8, 0.1])
    K, G = E / (3 * (1 - 2 * nu)), E / (2 * (1 + nu))
    M = K + 4 * G / 3
    runs = {}
    for depth in (0, 5):
        f = tmp_path / f"bar{depth}.toml"
        f.write_text(_bar() + PF.format(max_steps=100) + ELASTIC + (f"anderson = {depth}\n" if depth else ""))
        s = run_scenario(load_scenario(f), tmp_path / f"bar{depth}")
        assert s["completed"] and abs(s["final_t"] - 1.0) <= 1e-9     # PathOptions.end_tolerance
        h = _history(tmp_path / f"bar{depth}")
        k0 = s["path_following"]["switched"]["switched_at_step"]
        t, slip = np.asarray(h["t"][k0:]), np.asarray(h["band_slip"][k0:])
        sig = -np.asarray(h["Fy_ymax"][k0:]) / 0.05
        eps = slip / hw
        eta = np.interp(2.0 * eps / 3.0, *eta_table)
        assert np.abs(sig[1:] - (p0 + K * eps[1:]) * (1.0 + 2.0 * eta[:-1] / 3.0)).max() <= 1e-8 * sig.max()
        assert np.abs(0.01 * t - (slip + 0.95 * (sig - p0) / M)).max() <= 1e-8 * 0.01
        runs[depth] = (s["newton_iterations"], h)
    (n0, h0), (n5, h5) = runs[0], runs[5]
    # the records differ (fewer iterations make "easy" steps, so the follower grows its increments
    # differently); both end at t = 1, where the equilibrium is the same
    assert abs(h0["Fy_ymax"][-1] - h5["Fy_ymax"][-1]) <= 1e-8 * abs(h0["Fy_ymax"][-1])
    assert n5 * 4 <= n0


def test_anderson_needs_the_elastic_fallback(tmp_path):
    from multiscale.errors import ScenarioError
    f = tmp_path / "s.toml"
    f.write_text(COLUMN + "[solver]\nanderson = 5\n")
    with pytest.raises(ScenarioError, match="anderson.*only used with elastic_fallback = true"):
        run_scenario(load_scenario(f), tmp_path / "out")
    assert not (tmp_path / "out").exists()


@pytest.mark.mpi
def test_two_ranks_give_the_serial_accelerated_path(tmp_path):
    """mpirun -n 2 with the accelerated elastic iterations: the least-squares sums run over owned dofs and
    are summed over ranks, so the path is the serial one to 1e-8 of each column's largest magnitude (the
    tolerance of the plain test above), every column; the iteration counts are equal."""
    outs = _serial_and_two_ranks(tmp_path, COLUMN + PF.format(max_steps=12) + ELASTIC + "anderson = 5\n")
    _same_histories(_history(outs[1]), _history(outs[2]))
    sa, sb = (json.loads((o / "summary.json").read_text()) for o in (outs[1], outs[2]))
    assert sa["newton_iterations"] == sb["newton_iterations"]
