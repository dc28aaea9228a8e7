"""Material-point driver against the closed forms of verification.md (drained triaxial, plane strain,
Matsuoka-Nakai peak ratios) and the convergence of the frozen-parameter scheme."""
import numpy as np
import pytest

from multiscale import parameters as par
from multiscale.constitutive.drucker_prager import DruckerPrager
from multiscale.constitutive.matsuoka_nakai import MatsuokaNakai
from multiscale.material_point import MaterialPoint, drive, path_control

E, NU, P0 = 300e6, 0.25, 860e3


def test_triaxial_compression_dp_closed_form():
    eta, beta = 0.9, 0.3
    h = drive(DruckerPrager(E, NU), par.Constant(eta, beta), "triaxial_compression", P0, -0.05, 250)
    q, e1 = h["q"], -h["eps_zz"]
    qy = 3 * eta * P0 / (3 - eta)
    el = q < 0.999 * qy
    # elastic branch: q = E eps1, eps_v = -(1 - 2 nu) q / E (compression shortens: eps_v < 0)
    assert np.allclose(q[el], E * e1[el], rtol=1e-10)
    assert np.allclose(h["eps_v"][el], -(1 - 2 * NU) * q[el] / E, rtol=1e-10, atol=1e-16)
    # limit state and flow: d eps_v/d eps1 = 3 beta/(3 - beta) (dilation positive per shortening)
    assert q[-1] == pytest.approx(qy, rel=1e-10)
    post = slice(-100, None)
    assert np.polyfit(e1[post], h["eps_v"][post], 1)[0] == pytest.approx(3 * beta / (3 - beta), rel=1e-9)
    # radial strain: d eps3/d eps1 = (3 + 2 beta)/(2 (3 - beta)) (extension positive)
    assert np.polyfit(e1[post], h["eps_xx"][post], 1)[0] == pytest.approx((3 + 2 * beta) / (2 * (3 - beta)), rel=1e-9)
    assert np.abs(h["sig_xx"] + P0).max() < 1e-6 and np.abs(h["sig_yy"] + P0).max() < 1e-6


def test_triaxial_extension_dp_limit_state():
    # extension meridian: sigma_zz reduced with radial stress held; DP limit q = 3 eta p0 / (3 + eta)
    eta, beta = 0.9, 0.2
    h = drive(DruckerPrager(E, NU), par.Constant(eta, beta), "triaxial_extension", P0, 0.03, 150)
    assert h["sig_zz"][-1] > -P0
    assert h["q"][-1] == pytest.approx(3 * eta * P0 / (3 + eta), rel=1e-10)


@pytest.mark.parametrize("b,R", [(0.0, 4.3290), (0.25, 5.3987), (0.5, 5.2218), (0.75, 4.7718), (1.0, 4.3290)])
def test_mn_peak_ratios_true_triaxial(b, R):
    # tan phi = 0.8: sigma1/sigma3 at failure for each b (verification.md, 4 decimals given)
    h = drive(MatsuokaNakai(E, NU), par.Constant(np.arctan(0.8), np.radians(5)), "true_triaxial",
              P0, -0.04, 120, b=b)
    c = -np.array([h["sig_xx"][-1], h["sig_yy"][-1], h["sig_zz"][-1]])
    assert c.max() / c.min() == pytest.approx(R, abs=6e-5)
    assert (c[1] - c[0]) / (c[2] - c[0]) == pytest.approx(b, abs=1e-9)


def test_mn_phi30_compression_and_extension():
    law = par.Constant(np.radians(30), np.radians(0))
    for path, strain in (("triaxial_compression", -0.03), ("triaxial_extension", 0.03)):
        h = drive(MatsuokaNakai(E, NU), law, path, P0, strain, 120)
        c = -np.array([h["sig_xx"][-1], h["sig_yy"][-1], h["sig_zz"][-1]])
        assert c.max() / c.min() == pytest.approx(3.0, rel=1e-9)
        # psi = 0: isochoric plastic flow, so eps_v stops changing after yield
        assert abs(h["eps_v"][-1] - h["eps_v"][-20]) < 1e-12


def test_plane_strain_dp_limit_state():
    # verification.md: sigma3 = 105 kPa, eta = 1.15, beta = 0 -> sigma1 = 519.912, sigma2 = 312.456 kPa.
    # The limit is approached asymptotically (at 5 % strain sigma1 is still 2.6 kPa short): drive to 20 %.
    h = drive(DruckerPrager(40e6, 0.2), par.Constant(1.15, 0.0), "plane_strain", 105e3, -0.2, 400)
    assert -h["sig_zz"][-1] == pytest.approx(519.912e3, abs=5.0)
    assert -h["sig_yy"][-1] == pytest.approx(312.456e3, abs=5.0)
    assert np.abs(h["eps_yy"]).max() < 1e-15


class _Recording:
    """The model, recording every (strain increment, stress) the Newton evaluates."""

    def __init__(self, model):
        self.model, self.calls = model, []

    def __getattr__(self, name):
        return getattr(self.model, name)

    def integrate(self, sig, deps, fr, di, tangent=False):
        up = self.model.integrate(sig, deps, fr, di, tangent=tangent)
        self.calls.append((deps.copy(), up.stress.copy()))
        return up


def test_mixed_control_newton_converges_quadratically():
    """The order of convergence measured from the residual sequence of every plastic step.

    Each step starts from a zero strain increment (not the previous one, which converges in one
    correction and leaves no sequence to measure), so every plastic step has 5-6 iterates. The residual
    (the mixed conditions, strain rows times E, over P0) is recomputed here from the iterates; the order
    ``log(r_k+1/r_k)/log(r_k/r_k-1)`` of the last three residuals above 1e-12 (the round-off floor
    measured 5e-16 to 7e-15) is the asymptotic one: measured 1.87-1.95 over 20 and 10 steps (1.996 at
    100); pre-asymptotic orders (1.3-3.0) come before it. With the tangent scaled by 1 + 1e-4 the
    measured orders drop to 1.40-1.55 (the test fails), so the band is [1.75, 2.25]."""
    steps, axial, b = 20, -0.05, 0.5
    rec = _Recording(MatsuokaNakai(E, NU))
    mp = MaterialPoint(rec, "true_triaxial", P0, axial, steps, b=b)
    law = par.Constant(np.radians(35), np.radians(10))
    fr, di = law.initial(1)
    orders = []
    for k in range(1, steps + 1):
        rec.calls.clear()
        mp.deps_guess[:] = 0.0
        mp.step(k, fr, di)
        ctl = path_control("true_triaxial", P0, axial * k / steps, b)
        w = np.where(ctl.S_eps.any(axis=1), E, 1.0)
        r = np.array([np.max(np.abs((ctl.S_eps @ (mp.eps[0] + d[0]) + ctl.S_sig @ s[0] - ctl.r) * w)) / P0
                      for d, s in rec.calls])
        assert r[-1] < 1e-12                                    # converged to the driver's tolerance
        big = np.log(r[r > 1e-12])
        if big.size >= 3:
            orders.append((big[-1] - big[-2]) / (big[-2] - big[-3]))
        mp.commit()
        fr, di = law.update(mp.eps, mp.sig, mp.gamma_p, fr, di)
    assert len(orders) >= steps // 2                            # the plastic steps: 19 of 20 measured
    assert np.all((np.array(orders) > 1.75) & (np.array(orders) < 2.25)), orders


def test_previous_increment_predictor_needs_few_iterations():
    """Regression check (iteration counts the driver produced on 2026-12-18, not a reference): with the
    previous step's increment as predictor, 98 of 100 steps took 2 evaluations and the two at first yield
    3 and 4."""
    h = drive(MatsuokaNakai(E, NU), par.Constant(np.radians(35), np.radians(10)), "true_triaxial",
              P0, -0.05, 100, b=0.5)
    assert h["newton_iterations"][1:].max() <= 4


def _dp_evolving_closed_form(eta_of, beta_of, gam):
    """q, eps1, eps_v of drained TXC with eta(gamma), beta(gamma) (verification.md), compression +."""
    q = 3 * eta_of(gam) * P0 / (3 - eta_of(gam))
    integ1 = np.concatenate([[0], np.cumsum(np.diff(gam) * 0.5 * ((1 - beta_of(gam[1:]) / 3) + (1 - beta_of(gam[:-1]) / 3)))])
    integv = np.concatenate([[0], np.cumsum(np.diff(gam) * 0.5 * (beta_of(gam[1:]) + beta_of(gam[:-1])))])
    return q, q / E + integ1, (1 - 2 * NU) * q / E - integv


def test_frozen_parameter_scheme_converges_first_order():
    # eta and beta evolve with the plastic shear strain: the semi-implicit scheme must converge to the
    # closed form with error O(step): halving the step halves the error
    xs = np.array([0.0, 0.01, 0.03, 0.1])
    eta_t, beta_t = np.array([0.6, 1.0, 1.1, 1.1]), np.array([0.0, 0.3, 0.1, 0.0])
    law = par.TableLaw(xs, beta_t, eta_t, measure="gamma_p")
    errs = []
    for steps in (50, 100, 200):
        # to -1.5 % axial strain: the parameters are still evolving (gamma_p ~ 0.01)
        h = drive(DruckerPrager(E, NU), law, "triaxial_compression", P0, -0.015, steps)
        g = h["gamma_p"]
        q_ex, e1_ex, ev_ex = _dp_evolving_closed_form(lambda x: np.interp(x, xs, eta_t),
                                                      lambda x: np.interp(x, xs, beta_t),
                                                      np.linspace(0, g[-1], 20001))
        # largest error of the whole q(eps1) curve past first yield
        e1 = -h["eps_zz"]
        past = e1 > e1_ex[0] * 1.5
        errs.append(np.max(np.abs(h["q"][past] - np.interp(e1[past], e1_ex, q_ex))) / q_ex[-1])
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert errs[-1] < 5e-3
    assert np.all((rates > 0.7) & (rates < 1.4))


def test_stress_dilatancy_law_gives_friction_from_dilatancy():
    law = par.StressDilatancy(par.TableLaw([0.0, 0.02], [0.0, 0.2], measure="eps_s", model="drucker_prager",
                                           critical_friction=1.0), "drucker_prager", 1.0)
    h = drive(DruckerPrager(E, NU), law, "triaxial_compression", P0, -0.03, 60)
    assert np.allclose(h["mu"] - h["beta"], 1.0, atol=1e-14)


def test_drive_from_an_initial_stress_plane_strain_closed_form():
    """``initial_stress``: a plane-strain path from an anisotropic state (x held at -confining, y zero
    strain, z shortened) in the elastic range: sigma = sigma_0 + the plane-strain closed form,
    d sig_zz = E d eps_zz / (1 - nu^2), d sig_yy = nu d sig_zz, d sig_xx = 0, d eps_xx = -nu d eps_zz / (1 - nu)
    (Hooke with d eps_yy = 0, d sig_xx = 0); 1e-9 relative: the Newton's tolerance is 1e-12 of the stress."""
    s0 = np.array([-105e3, -150e3, -210e3])
    h = drive(DruckerPrager(E, NU), par.Constant(2.0, 0.0), "plane_strain", 105e3, -2e-4, 10, initial_stress=s0)
    de = h["eps_zz"]
    dsz = E * de / (1 - NU ** 2)
    assert np.allclose(h["sig_zz"], s0[2] + dsz, rtol=1e-9)
    assert np.allclose(h["sig_yy"], s0[1] + NU * dsz, rtol=1e-9)
    assert np.allclose(h["sig_xx"], s0[0], rtol=1e-12)
    assert np.allclose(h["eps_xx"], -NU / (1 - NU) * de, rtol=1e-9, atol=1e-18)
    assert h["gamma_p"].max() == 0.0                      # elastic throughout (friction 2 >> the ratio)
    assert np.abs(h["eps_yy"]).max() < 1e-15                 # the zero-strain axis
    # the default is the isotropic -confining; a stress of the wrong size is refused
    assert drive(DruckerPrager(E, NU), par.Constant(2.0, 0.0), "plane_strain", 105e3, -2e-4, 2)["sig_yy"][0] == -105e3
    with pytest.raises(ValueError, match="initial_stress"):
        MaterialPoint(DruckerPrager(E, NU), "plane_strain", 105e3, -2e-4, 2, initial_stress=[1.0, 2.0])
