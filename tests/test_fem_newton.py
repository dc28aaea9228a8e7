"""Newton and load stepping: quadratic convergence, cut-back/re-growth, the minimum-step error, and the
plane-strain Drucker-Prager limit state of verification.md."""
import numpy as np
import pytest

pytest.importorskip("dolfinx")

from multiscale import parameters as par
from multiscale.constitutive.drucker_prager import DruckerPrager
from multiscale.errors import ConvergenceError
from multiscale.fem.drivers import biaxial_weak_square as biaxial, element_drive, specimen
from multiscale.fem.newton import LoadStepper, NewtonOptions, StepperOptions
from multiscale.fem.problem import Dirichlet, History, MechanicsProblem, Traction
from multiscale.fem.quadrature import Region


def convergence_orders(r, floor):
    """Observed orders p_k = log(r_{k+1}/r_k) / log(r_k/r_{k-1}) while r_{k+1} is above the floor."""
    r = np.asarray(r)
    return [np.log(r[k + 1] / r[k]) / np.log(r[k] / r[k - 1])
            for k in range(1, len(r) - 1) if r[k + 1] > floor]


def test_newton_converges_quadratically():
    """With the consistent tangent the residual sequence of a plastic step must show order ~2 once in
    the asymptotic range. The last iterate is excluded when within 1e3 of round-off (|R| ~ 1e-15 |F|).
    Order >= 1.8 rejects any linear (elastic- or secant-tangent) scheme, whose order is 1."""
    pb = biaxial()
    st = LoadStepper(pb, NewtonOptions(), StepperOptions(dt=0.25))
    res = []
    st.on_step = lambda s, t, r: res.append(r.residuals)
    st.run(1.0)
    plastic_steps = [r for r in res if len(r) >= 5]
    assert plastic_steps, f"expected plastic steps needing several iterations, got {[len(r) for r in res]}"
    for r in plastic_steps:
        orders = convergence_orders(r, floor=1e-12 * r[0])
        assert orders and orders[-1] >= 1.8, f"residuals {r}: orders {orders}"
        assert r[-1] <= 1e-10 * r[0]
    assert pb.qmap.global_counts()["plastic_points"] > 100


def test_cutback_recovers_and_regrows():
    """One step for the whole history with at most 4 iterations fails; the stepper halves the step until
    Newton converges, grows it again after easy steps, and ends at t = 1 in equilibrium."""
    pb = biaxial()
    st = LoadStepper(pb, NewtonOptions(max_iterations=4), StepperOptions(dt=1.0, grow_after=2))
    dts, last = [], [0.0]

    def on(step, t, r):
        dts.append(t - last[0])
        last[0] = t
        assert r.converged
    st.on_step = on
    st.run(1.0)
    assert st.cutbacks >= 2
    assert abs(pb.t - 1.0) < 1e-14
    assert min(dts) < 0.5 and any(b > a * 1.01 for a, b in zip(dts, dts[1:])), dts   # grew again
    # equilibrium of the final state: relative residual below the Newton tolerance
    pb.update_state()
    r, full = pb.assemble_residual()
    assert r <= 1e-9 * full


def test_minimum_step_raises_clear_convergence_error():
    """Axial pressure above the DP limit load (q_y = 3 eta p0/(3 - eta) = 173.7 kPa at eta = 1.1, so
    sigma_1 <= 273.7 kPa) has no equilibrium: cut-backs must end in ConvergenceError naming the cause."""
    m = DruckerPrager(40e6, 0.2)
    pb = specimen(m, par.Constant(1.1, 0.3), "triaxial_compression", 100e3, -1e-3)
    # replace the prescribed top displacement by a pressure ramp 100 -> 400 kPa
    mesh = pb.mesh
    bcs = [Dirichlet("xmin", 0), Dirichlet("ymin", 1), Dirichlet("zmin", 2)]
    tr = [Traction("xmax", pressure=History(1e5)), Traction("ymax", pressure=History(1e5)),
          Traction("zmax", pressure=History(times=[0, 1], values=[1e5, 4e5]))]
    pb = MechanicsProblem(mesh, [Region("all", np.arange(1), m, par.Constant(1.1, 0.3))],
                          dirichlet=bcs, tractions=tr)
    pb.qmap.set_initial_stress(np.array([-1e5, -1e5, -1e5, 0, 0, 0]))
    st = LoadStepper(pb, NewtonOptions(max_iterations=8), StepperOptions(dt=0.1, dt_min=1e-3))
    with pytest.raises(ConvergenceError, match="minimum step"):
        st.run(1.0)
    # the failure happens where the limit load is reached: 100 + 300 t = 273.7 kPa at t = 0.579
    assert 0.5 < pb.t < 0.5791


def _limit_state(s3, eta, beta):
    a = 2 * beta / 9
    r = np.sqrt(4 / 3 - 3 * a * a)
    q = s3 / (1 / eta - a / 2 - r / 2)
    return s3 + r * q, q / eta + a * q


@pytest.mark.parametrize("dim", [3, 2], ids=["brick", "quads_3x3"])
def test_plane_strain_dp_limit_state(dim):
    """verification.md: sigma3 = 105 kPa, eta = 1.15, beta = 0 -> sigma1 = 519.912, sigma2 = 312.456 kPa.
    The stress approaches the limit exponentially with the plastic strain; at 30 % axial strain the gap
    is below 1e-7 relative (measured: 1e-4 at 10 %, 6e-8 at 20 %), so we assert 1e-6."""
    s1, s2 = _limit_state(105e3, 1.15, 0.0)
    assert abs(s1 - 519.912e3) < 0.5 and abs(s2 - 312.456e3) < 0.5     # the published rounding
    kw = dict(dim=3) if dim == 3 else dict(dim=2, cells=(3, 3, 1), cell="quadrilateral")
    fe = element_drive(DruckerPrager(40e6, 0.2), par.Constant(1.15, 0.0), "plane_strain", 105e3, -0.3, 60, **kw)
    S = -fe["stress_full"][-1]
    ax, mid = (2, 1) if dim == 3 else (1, 2)
    assert abs(S[0] - 105e3) / 105e3 < 1e-9
    assert abs(S[ax] - s1) / s1 < 1e-6, (S, s1)
    assert abs(S[mid] - s2) / s2 < 1e-6, (S, s2)


# -- path following (multiscale.fem.path_following) ------------------------------------------------------

def _lateral_node_functional(pb):
    """u_x of the right face's mid-height node (1, 1): the bulging of the biaxial specimen, a free dof."""
    from multiscale.fem.path_following import DisplacementFunctional
    return DisplacementFunctional.at_points(pb, [((1.0, 1.0), 0, 1.0)], label="bulging")


def test_indirect_displacement_control_reproduces_the_prescribed_step():
    """A step controlled on a free displacement (the bulging u_x(1, 1)) to the value a prescribed step
    reached must land on the same load factor and displacement: the equilibrium of the step is unique
    (same committed state, same return map). Both solutions are converged to |R| <= 1e-10 |R_0|, so
    t and u agree to ~1e-9 relative; we assert 1e-7. The bordered Newton with the load rate dR/dt
    (lifting of the moving prescribed displacement) is an exact Newton: order ~2."""
    from multiscale.fem.newton import newton_step
    from multiscale.fem.path_following import controlled_step
    ref, pb = biaxial(), biaxial()
    for p in (ref, pb):                      # common first steps (0 plastic points, then 31)
        for t in (0.25, 0.5):
            p.set_time(t)
            assert newton_step(p, NewtonOptions()).converged
            p.commit()
    ref.set_time(0.6)
    r_ref = newton_step(ref, NewtonOptions())
    assert r_ref.converged
    target = _lateral_node_functional(ref).value()
    phi = _lateral_node_functional(pb)
    res = controlled_step(pb, phi, target, NewtonOptions(), t_predictor=0.5)
    assert res.converged, res
    assert abs(pb.t - 0.6) < 1e-7 * 0.6
    u, u_ref = pb.u.x.array, ref.u.x.array
    assert np.linalg.norm(u - u_ref) < 1e-7 * np.linalg.norm(u_ref)
    assert pb.qmap.global_counts()["plastic_points"] > 100         # measured 333 of 512
    # measured: t within 5e-13, u within 1.3e-12; residuals 4.6e-10 (the committed state), 1.9e4, 7.7e3,
    # 3.4e2, 2.7e-1, 7.3e-7: orders 2.28 and 1.79 once asymptotic. Their mean >= 1.8 rejects a linearly
    # convergent (wrong load rate or secant) scheme, order 1; the three-point estimate is noisy, so the mean
    orders = convergence_orders(res.residuals[1:], floor=1e-12 * max(res.residuals))
    assert len(orders) >= 2 and np.mean(orders[-2:]) >= 1.8, (res.residuals, orders)


def test_displacement_functional_needs_a_node():
    from multiscale.fem.path_following import DisplacementFunctional
    pb = biaxial(n=4)
    with pytest.raises(ValueError, match="no mesh node"):
        DisplacementFunctional.at_points(pb, [((0.3, 0.3), 0, 1.0)])


def test_path_following_raises_when_the_controlled_quantity_cannot_grow():
    """A functional on a fixed dof (u_x at the bottom corner, prescribed 0) does not respond to the load
    factor: every step fails, the increment halves below the minimum -> ConvergenceError saying so."""
    from multiscale.fem.path_following import DisplacementFunctional, PathFollower, PathOptions
    pb = biaxial(n=4)
    phi = DisplacementFunctional.at_points(pb, [((0.0, 0.0), 0, 1.0)])
    fol = PathFollower(pb, phi, PathOptions(increment=1e-4, min_increment=2e-5))
    with pytest.raises(ConvergenceError, match="does not respond"):
        fol.advance(1.0)
    assert fol.cutbacks == 3 and pb.t == 0.0


def test_petsc_error_in_the_linear_solve_is_a_failed_iteration():
    """A PETSc error raised inside the solve (a MUMPS factorisation failing on an indefinite tangent
    raises PETSc error 76 instead of returning a negative converged reason) must come back as a failed
    Newton step with the reason, not as an exception out of the solver, so the stepper can cut back."""
    from petsc4py import PETSc

    pb = biaxial(n=2)

    class FailingKSP:          # the real KSP, whose solve raises as MUMPS does
        def __init__(self, ksp):
            self._ksp, self.resets = ksp, 0

        def solve(self, b, x):
            raise PETSc.Error(76)

        def reset(self):
            self.resets += 1

        def __getattr__(self, name):
            return getattr(self._ksp, name)

    failing = pb.ksp = FailingKSP(pb.ksp)
    pb.set_time(0.5)
    from multiscale.fem.newton import newton_step
    r = newton_step(pb, NewtonOptions())
    assert not r.converged
    assert "failed inside PETSc (error 76)" in r.reason
    # the failed solver is replaced by a fresh one of the same kind (problem.rebuild_solver), with which
    # the same step converges (after a real MUMPS failure, KSPReset left a solver whose every later solve
    # failed with error 56: seen on the biaxial DEM scene past its limit point, docs/biaxial.md)
    assert pb.ksp is not failing and failing.resets == 0
    r = newton_step(pb, NewtonOptions())
    assert r.converged, r.reason


def _step_increments(pb, stepper_like):
    """Record after every committed step the largest |principal| strain increment over the points."""
    from multiscale.constitutive.tensors import from_mandel
    last = [pb.qmap.committed["strain"].copy()]
    incs = []

    def on(step, t, r):
        d = pb.qmap.committed["strain"] - last[0]
        incs.append(float(np.abs(np.linalg.eigvalsh(from_mandel(d))).max()))
        last[0] = pb.qmap.committed["strain"].copy()
    stepper_like.on_step = on
    return incs


def test_strain_increment_limit_bounds_every_committed_step():
    """StepperOptions.max_strain_increment: four nominal steps strain the weak zone by ~4e-3 each; with a
    1e-3 bound every committed step stays within it (steps redone at 0.9 x limit / measured), the run
    still ends at t = 1, and it needs at least (largest accumulated principal strain) / 1e-3 steps."""
    from multiscale.constitutive.tensors import from_mandel
    free = biaxial(n=4)
    st0 = LoadStepper(free, NewtonOptions(), StepperOptions(dt=0.25))
    inc0 = _step_increments(free, st0)
    st0.run(1.0)
    assert max(inc0) > 3e-3 and st0.increment_cutbacks == 0
    pb = biaxial(n=4)
    st = LoadStepper(pb, NewtonOptions(), StepperOptions(dt=0.25, dt_min=1e-4, max_strain_increment=1e-3))
    incs = _step_increments(pb, st)
    st.run(1.0)
    assert abs(pb.t - 1.0) < 1e-14
    assert max(incs) <= 1e-3 and st.increment_cutbacks >= 4
    total = float(np.abs(np.linalg.eigvalsh(from_mandel(pb.qmap.committed["strain"]))).max())
    assert len(incs) >= total / 1e-3
    # the same end state to the path-dependence of plasticity: the accumulated strains agree closely
    e, e0 = pb.qmap.committed["strain"], free.qmap.committed["strain"]
    assert np.abs(e - e0).max() < 0.05 * np.abs(e0).max()


def test_strain_increment_limit_that_no_step_meets_raises_naming_it():
    pb = biaxial(n=2)
    st = LoadStepper(pb, NewtonOptions(), StepperOptions(dt=0.25, dt_min=0.05, max_strain_increment=1e-7))
    with pytest.raises(ConvergenceError, match="max_strain_increment"):
        st.run(1.0)
    assert pb.t == 0.0


def test_path_following_strain_increment_limit():
    """PathOptions.max_strain_increment: controlled steps on the bulging that strain a point by more are
    redone smaller, and every committed step stays within the bound."""
    from multiscale.fem.path_following import PathFollower, PathOptions
    pb = biaxial(n=4)
    fol = PathFollower(pb, _lateral_node_functional(pb),
                       PathOptions(increment=2e-3, min_increment=1e-7, max_strain_increment=1e-3))
    incs = _step_increments(pb, fol)
    for _ in range(4):
        fol.advance()
    assert max(incs) <= 1e-3 and fol.increment_cutbacks >= 1 and pb.t > 0


# -- Newton options: line search, elastic fallback, pre-commit hook (multiscale.fem.newton) ------------

def test_line_search_and_elastic_fallback_reach_the_plain_newton_equilibrium():
    """The options of the one Newton against plain Newton (a second method; the step's equilibrium is
    unique: same committed state, same return map). Over two plastic steps of the biaxial specimen:
    with the line search (here every full step decreases |R|, so it must not change the iterates beyond
    round-off) and with the elastic fallback from the first iteration (initial-stiffness iterations:
    linear convergence, observed order ~1 where plain Newton shows >= 1.8) the displacement agrees to
    1e-7 relative (all three converged to |R| <= 1e-10 |R_0|; measured: 0 with the line search, 3.6e-10
    with the fallback, which needs 73 iterations at a contraction of 0.78 each where plain Newton needs 6).
    The fallback leaves the state's consistent tangent in place, and every committed step counts in
    ``LoadStepper.fallbacks``; ``before_commit`` sees each converged trial state before the commit."""
    from multiscale.fem.newton import ElasticFallback
    runs = {}
    for name, opts in (("plain", NewtonOptions()), ("line_search", NewtonOptions(line_search=True)),
                       ("fallback", NewtonOptions(elastic_fallback=ElasticFallback(after=0, max_iterations=3000)))):
        pb = biaxial()
        st = LoadStepper(pb, opts, StepperOptions(dt=0.25))
        res, seen = [], []
        st.on_step = lambda s, t, r: res.append(r)
        st.before_commit = lambda: seen.append((pb.t, float(np.abs(pb.qmap.trial["strain"]
                                                                    - pb.qmap.committed["strain"]).max())))
        st.advance(0.25)
        st.advance(0.5)
        assert [r.converged for r in res] == [True, True] and len(seen) == 2
        assert [t for t, _ in seen] == [0.25, 0.5] and all(d > 0 for _, d in seen)   # the trial, uncommitted
        runs[name] = (pb, st, res)
    u_ref = runs["plain"][0].u.x.array
    for name in ("line_search", "fallback"):
        u = runs[name][0].u.x.array
        assert np.abs(u - u_ref).max() <= 1e-7 * np.abs(u_ref).max(), name
    plain_res, fb = runs["plain"][2], runs["fallback"]
    assert runs["plain"][1].fallbacks == 0 and fb[1].fallbacks == 2 and all(r.fallback for r in fb[2])
    r = np.asarray(fb[2][-1].residuals)
    assert len(r) > 2 * len(plain_res[-1].residuals)
    orders = convergence_orders(r, floor=1e-9 * r[0])
    assert orders and 0.7 < np.median(orders) < 1.3, orders
    # the consistent tangent of the state is back after an elastic assembly
    q = fb[0].qmap
    before = q.tangent_q.x.array.copy()
    fb[0].assemble_jacobian(elastic=True)
    assert np.array_equal(q.tangent_q.x.array, before)


def test_elastic_fallback_on_a_failed_consistent_solve_reaches_the_plain_equilibrium():
    """``ElasticFallback(on_singular=True)`` (the fem kind's ``[solver] elastic_fallback``): when the
    solve with the consistent tangent fails (as MUMPS does on the singular tangent past a limit point),
    the step goes on at once with the elastic stiffness and converges to the same equilibrium as plain
    Newton (a second method: the step's equilibrium is unique here; 1e-7 relative as the test above,
    both to |R| <= 1e-10 |R_0|); without ``on_singular`` the same failure fails the step. The failure is
    made by the KSP raising PETSc error 76 (as MUMPS does) on every solve with the consistent tangent from
    the step's second iteration on, so the problem's own failure handling runs (the real solver otherwise)."""
    from multiscale.fem.newton import ElasticFallback, newton_step

    def run(opts, fail):
        from petsc4py import PETSc
        pb = biaxial()
        calls = {"consistent": 0}
        assemble = pb.assemble_jacobian
        state = {"elastic": False}

        def assemble_jacobian(elastic=False):
            state["elastic"] = elastic
            return assemble(elastic=elastic)

        class RefusingKSP:     # the real KSP, refusing consistent-tangent solves as MUMPS does (error 76)
            def __init__(self, ksp):
                self._ksp = ksp

            def solve(self, b, x):
                if not state["elastic"]:
                    calls["consistent"] += 1
                    if fail and calls["consistent"] >= 2:
                        raise PETSc.Error(76)
                return self._ksp.solve(b, x)

            def __getattr__(self, name):
                return getattr(self._ksp, name)
        pb.assemble_jacobian = assemble_jacobian
        pb.ksp = RefusingKSP(pb.ksp)
        pb.set_time(0.5)
        return pb, newton_step(pb, opts)

    ref_pb, ref = run(NewtonOptions(), fail=False)
    assert ref.converged and not ref.fallback and ref.iterations >= 3     # plastic: several iterations
    pb, r = run(NewtonOptions(elastic_fallback=ElasticFallback(after=15, max_iterations=3000, on_singular=True)),
                fail=True)
    assert r.converged and r.fallback, r.reason
    u, u_ref = pb.u.x.array, ref_pb.u.x.array
    assert np.abs(u - u_ref).max() <= 1e-7 * np.abs(u_ref).max()
    _, off = run(NewtonOptions(elastic_fallback=ElasticFallback(after=15, max_iterations=3000)), fail=True)
    assert not off.converged and "error 76" in off.reason
