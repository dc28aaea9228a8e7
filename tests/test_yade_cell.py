"""The YADE periodic cell (multiscale.yade): a whole 3x3 strain increment, mixed probes, commits.

One 100-grain cell is prepared per module (about 4 CPU s, 1.3 s of it YADE's start-up) and copied
for each test. References: the imposed displacement gradient (closed form: the cell matrix must go
from h to (I + H) h), the committed stresses the probe must hold, and the digest of the committed
files (unchanged by a failure).
"""
import shutil

import numpy as np
import pytest

from multiscale.errors import DEMError
from multiscale.yade import YadeCell, YadeParams
from multiscale.yade import kinematics as K
from multiscale.yade.kinematics import step_velocity_gradient
from multiscale.yade.runner import YadeRunner

pytestmark = pytest.mark.dem

#: all nine components: six strains and three rotations, up to 1e-3
H_FULL = np.array([[-1.0e-3, 4.0e-4, -2.0e-4],
                   [1.0e-4, 5.0e-4, 3.0e-4],
                   [-3.0e-4, 2.0e-4, 2.0e-4]])


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    d = tmp_path_factory.mktemp("yade") / "cell"
    cell = YadeCell.prepare(d, YadeParams(n_particles=100, confining=1.0e5), seed=1)
    return d


@pytest.fixture
def cell(prepared, tmp_path):
    shutil.copytree(prepared, tmp_path / "cell")
    return YadeCell.load(tmp_path / "cell")


def test_step_velocity_gradient_reproduces_increment():
    # (I + dt L)^n = I + H, forward Euler as YADE integrates the cell; round-off n eps |H| ~ 1e-16 * 1000
    L = step_velocity_gradient(H_FULL, 1000, 1.0e-6)
    A = np.eye(3) + 1.0e-6 * L
    assert np.abs(np.linalg.matrix_power(A, 1000) - np.eye(3) - H_FULL).max() < 1e-13


#: an isochoric simple shear of amount 0.54 on a tilted plane (u = (1,1,1), v = (1,-1,0), u.v = 0): |H|_2 =
#: 0.22 sqrt(6) = 0.539, above the log series' 0.5 (one square root first), with max |H_ij| = 0.22 only
H_LARGE = 0.22 * np.outer([1.0, 1.0, 1.0], [1.0, -1.0, 0.0])


@pytest.mark.parametrize("n", [1, 7, 20000])
def test_large_increments_reproduce_increment(n):
    # |H|_2 = 0.683 (the band cell's refused increment in docs/yade.md), a general 0.95 and a rotation of
    # 50 degrees plus stretch: (I + dt L)^n = I + H. Round-off of the n-fold product: measured 3.5e-12 at
    # n = 20000 (about n eps |F|^2 = 20000 * 2.2e-16 * 1.9^2 = 1.6e-11); bound 5e-11
    rng = np.random.default_rng(3)
    G = rng.normal(size=(3, 3))
    c, s = np.cos(np.radians(50)), np.sin(np.radians(50))
    for H in (np.diag([0.683, -0.405, 0.0]), 0.95 * G / np.linalg.norm(G, 2),
              np.array([[c * 1.1, -s, 0], [s, c, 0], [0, 0, 1.0]]) - np.eye(3), H_LARGE):
        assert 0.5 < np.linalg.norm(H, 2) < 1.0
        dt = 1.0e-6
        A = np.eye(3) + dt * step_velocity_gradient(H, n, dt)
        assert np.abs(np.linalg.matrix_power(A, n) - np.eye(3) - H).max() < 5e-11
    # a pure stretch has the closed form L_ii = expm1(log1p(H_ii) / n) / dt (its log is diagonal): to 1e-15
    # (measured 4.4e-16 absolute in dt L at n = 1, 4e-17 at n = 7 and 20000)
    H = np.diag([0.683, -0.405, 0.0])
    L = step_velocity_gradient(H, n, 1.0e-6)
    assert np.abs(1.0e-6 * L - np.diag(np.expm1(np.log1p(np.diag(H)) / n))).max() < 1e-15
    # up to |H|_2 = 0.5 no square root is taken: L is the plain series' (bit for bit the earlier code)
    Ls = (K._expm_small(K._log_series(H_FULL) / n) - np.eye(3)) / 1.0e-6
    assert np.array_equal(step_velocity_gradient(H_FULL, n, 1.0e-6), Ls)


def test_matrix_square_root_of_a_large_increment():
    F = np.eye(3) + 0.99 * np.array([[0.2, 1.0, 0.0], [0.0, -0.6, 0.1], [0.3, 0.0, 0.4]]) / 1.2
    Y = K._sqrtm(F)
    assert np.abs(Y @ Y - F).max() < 1e-14            # the iteration's stop criterion, 1e-15 |F|
    assert np.all(np.linalg.eigvals(Y).real > 0)       # the principal root


def test_increments_at_or_above_the_bound_are_refused_by_name():
    for H in (-np.eye(3), np.diag([0.0, 0.0, 1.2]), 2.0 * H_LARGE):
        with pytest.raises(DEMError, match=r"\|H\|_2 = .*must be < 1.*smaller increments \(more load steps\)"):
            step_velocity_gradient(H, 100, 1.0e-6)


def test_prepared_cell_is_isotropic_and_tension_positive(prepared):
    c = YadeCell.load(prepared)
    s = c.stress
    # YADE's getStress is negative in compression: the committed diagonal is -confining within stress_tol
    assert np.all(np.abs(np.diag(s) / -1.0e5 - 1.0) <= c.params.stress_tol)
    # (the shear components are not servo-controlled: a fixed-shape 100-grain cell keeps a residual shear
    # stress, measured 5.8 % of p for seed 1; not asserted)
    rec = c.state["record"]
    assert rec["ufr"] < c.params.ufr_tol and rec["n_particles"] == 100
    assert 0.6 < rec["solid_fraction"] < 0.7 and rec["coordination"] > 4


def test_preparation_with_shear_servo_is_isotropic(tmp_path):
    # prep_shear_servo: the shear stresses are servo-controlled to 0 as well; the stage ends only when
    # every |s_ij| <= stress_tol p (measured 9.8e-4 p at most for seed 1, against 5.8e-2 p without)
    c = YadeCell.prepare(tmp_path / "c", YadeParams(n_particles=100, prep_shear_servo=True), seed=1)
    s = c.stress
    assert np.all(np.abs(np.diag(s) / -1.0e5 - 1.0) <= c.params.stress_tol)
    off = np.abs(s - np.diag(np.diag(s))).max()
    assert off <= c.params.stress_tol * 1.0e5 * 1.02    # p within stress_tol of 1e5


def test_advance_imposes_all_components_exactly_and_restarts(cell):
    h0 = cell.h
    rec = cell.advance(H_FULL)
    # the cell matrix goes to (I + H) h0: measured 3.5e-14 after 385 steps; round-off bound n eps ~ 1e-13
    assert np.abs(rec["H"] - H_FULL).max() < 1e-12
    assert np.abs(cell.h - (np.eye(3) + H_FULL) @ h0).max() < 1e-12 * np.abs(h0).max()
    assert np.abs(rec["eps"] - 0.5 * (H_FULL + H_FULL.T)).max() < 1e-12
    assert np.abs(rec["omega"] - 0.5 * (H_FULL - H_FULL.T)).max() < 1e-12
    assert rec["quasi_static"] and rec["n_move"] > 100
    assert cell.meta["state"] == 1 and cell.state["op"] == "advance"
    # restart from the committed state in a new object: a second increment composes with the first
    again = YadeCell.load(cell.workdir)
    H2 = np.array([[2e-4, 0, 0], [-3e-4, -5e-4, 0], [0, 1e-4, 0]])
    rec2 = again.advance(H2)
    assert np.abs(rec2["H"] - H2).max() < 1e-12
    total = (np.eye(3) + H2) @ (np.eye(3) + H_FULL) - np.eye(3)
    assert np.abs(rec2["H_total"] - total).max() < 1e-12
    assert [s["index"] for s in again.committed_states()] == [0, 1, 2]


def test_advance_of_an_increment_above_the_series_bound_is_exact(cell):
    # |H|_2 = 0.539 > 0.5: L from one square root, then the series; one run of n constant-L steps, one commit.
    # The reference is the closed form: the cell matrix must go from h0 to (I + H) h0
    h0 = cell.h
    rec = cell.advance(H_LARGE)
    # round-off of n forward-Euler steps: about n eps |F| = 84494 * 2.2e-16 * 1.5 = 2.8e-11; measured 1.56e-11
    # in H and in h/|h0| after 84494 steps (seed 1; the isochoric shear raised p from 100 to 417 kPa, about
    # 40 s of YADE); bound 1e-10
    assert np.abs(rec["H"] - H_LARGE).max() < 1e-10
    assert np.abs(cell.h - (np.eye(3) + H_LARGE) @ h0).max() < 1e-10 * np.abs(h0).max()
    assert rec["quasi_static"] and rec["n_move"] > 1000
    assert cell.meta["state"] == 1 and [s["index"] for s in cell.committed_states()] == [0, 1]


def test_mixed_probe_holds_its_stress_components(cell):
    before = cell.digest()
    s0 = cell.stress
    H = np.diag([0.0, 0.0, -1.0e-3])
    H[0, 1] = 5.0e-4             # a shear component too
    rec = cell.probe(H, stress_controlled=(True, True, False))
    # xx, yy hold the committed stress: the relaxation stops within stress_tol (measured 0.29 %, 0.33 %)
    for i in (0, 1):
        assert abs(rec["stress_raw"][i, i] / s0[i, i] - 1.0) <= cell.params.stress_tol
    assert rec["servo_error"][2] == 0.0
    # H_zz is imposed exactly (the velocity gradient's zz row has no other entry); the shear H_xy couples
    # with the servo's stretch at second order (dF_xy/dt = L_xx F_xy + L_xy F_yy): measured 3.7e-8, bound
    # |H_xy| (|H_xx| + |H_yy|)
    assert abs(rec["H"][2, 2] + 1.0e-3) < 1e-12
    assert abs(rec["H"][0, 1] - 5.0e-4) <= 5.0e-4 * (abs(rec["H"][0, 0]) + abs(rec["H"][1, 1]))
    # the stress-controlled axes moved (the servo acted: Poisson-type expansion under zz compression)
    assert rec["H"][0, 0] > 1e-5 and rec["H"][1, 1] > 1e-5
    assert cell.digest() == before          # a probe commits nothing
    # a clone of the committed state probes the same path: YADE restarts are deterministic on one
    # thread (measured: stress and H identical to the last bit, N = 100); asserted to 1e-9 p and 1e-12
    other = cell.clone(cell.workdir.parent / "clone")
    rec2 = other.probe(H, stress_controlled=(True, True, False))
    assert np.abs(rec2["stress"] - rec["stress"]).max() <= 1e-9 * 1.0e5
    assert np.abs(rec2["H"] - rec["H"]).max() <= 1e-12


def test_failures_commit_nothing(cell):
    before = cell.digest()
    # refused before any run: a component that would have to hold a tensile stress, a too large increment
    nruns = len(list((cell.workdir / "runs").iterdir()))
    with pytest.raises(DEMError, match=r"too large.*must be < 1"):
        cell.advance(np.eye(3) * 1.1)
    assert len(list((cell.workdir / "runs").iterdir())) == nruns
    # a relaxation that cannot reach its equilibrium criterion: YADE runs, the script reports, nothing commits
    cell.params.ufr_tol, cell.params.relax_chunks, cell.params.skip_relax = 1e-30, 1, False
    with pytest.raises(DEMError, match="did not reach equilibrium") as e:
        cell.advance(H_FULL)
    assert "log tail" in str(e.value)
    assert cell.digest() == before and cell.meta["state"] == 0
    # a timeout
    cell.runner.timeout = 0.01
    with pytest.raises(DEMError, match="timed out"):
        cell.advance(H_FULL)
    assert cell.digest() == before
    assert YadeCell.load(cell.workdir).meta["state"] == 0


def test_runner_reports_a_script_error(tmp_path):
    r = YadeRunner()
    with pytest.raises(DEMError, match="boom") as e:
        r.calculate(tmp_path / "run", "raise RuntimeError('boom')\n")
    assert "script.py" in str(e.value)
    with pytest.raises(DEMError, match="not found"):
        YadeRunner("no-such-yade").executable()
