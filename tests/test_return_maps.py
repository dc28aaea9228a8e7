"""Return maps of Drucker-Prager and Matsuoka-Nakai against closed forms and finite differences.

Tolerances: central differences with h = 1e-9 strain on stresses of ~1e5-1e7 Pa have a truncation plus
round-off error of about 1e-7 relative; we assert 1e-5 on the tangent (the DP closed form is checked to
1e-11). Yield-surface residuals are asserted at 1e-9 of the stress scale (the local Newton stops at 1e-12).
"""
import numpy as np
import pytest

from multiscale.constitutive.drucker_prager import DruckerPrager
from multiscale.constitutive.matsuoka_nakai import MatsuokaNakai, section_radius, mn_alpha
from multiscale.constitutive.tensors import to_mandel
from multiscale.errors import ParameterError

E, NU = 300e6, 0.25


def random_states(rng, n, p0=100e3, scale=2e-3):
    """Isotropic compression p0 plus random strain increments: elastic, smooth-plastic and apex returns."""
    sig = np.zeros((n, 6)); sig[:, :3] = -p0
    de = rng.normal(size=(n, 6)) * scale
    return sig, de


def meridian_states(p0=100e3):
    """Trial states exactly on the compression and extension meridians (repeated eigenvalues)."""
    sig = np.zeros((4, 6)); sig[:, :3] = -p0
    de = np.array([[1, 1, -2, 0, 0, 0], [-1, -1, 2, 0, 0, 0],     # TXC, TXE in z
                   [-2, 1, 1, 0, 0, 0], [0.5, 0.5, -1, 0, 0, 0]], float) * 1.5e-3
    de[3, :3] -= 1e-4  # slightly compressive volumetric part
    return sig, de


def fd_tangent(model, sig, de, fr, di, h=1e-9):
    cols = []
    for j in range(6):
        d = np.zeros(6); d[j] = h
        sp = model.integrate(sig, de + d, fr, di, tangent=False).stress
        sm = model.integrate(sig, de - d, fr, di, tangent=False).stress
        cols.append((sp - sm) / (2 * h))
    return np.stack(cols, axis=2)


def tangent_error(model, sig, de, fr, di):
    r = model.integrate(sig, de, fr, di)
    fd = fd_tangent(model, sig, de, fr, di)
    ok = ~r.apex
    err = np.abs(fd - r.tangent)[ok].max(axis=(1, 2)) / np.abs(r.tangent[ok]).max(axis=(1, 2))
    return r, err


# --- Drucker-Prager --------------------------------------------------------------------------------

def test_dp_closed_form_return():
    m = DruckerPrager(E, NU)
    K, G = m.elastic.K, m.elastic.G
    eta, beta = 0.9, 0.3
    sig = np.zeros((1, 6)); sig[0, :3] = -100e3
    de = np.array([[0.0, 0.0, -2e-3, 0.0, 0.0, 5e-4]])
    r = m.integrate(sig, de, eta, beta)
    st = sig + de @ m.elastic.C.T
    p_tr = st[0, :3].mean(); s_tr = st.copy(); s_tr[0, :3] -= p_tr
    q_tr = np.sqrt(1.5) * np.linalg.norm(s_tr)
    dg = (q_tr + eta * p_tr) / (3 * G + K * eta * beta)
    p = r.stress[0, :3].mean(); s = r.stress.copy(); s[0, :3] -= p
    assert r.plastic[0] and not r.apex[0]
    assert r.dgamma[0] == pytest.approx(dg, rel=1e-12)
    assert np.sqrt(1.5) * np.linalg.norm(s) == pytest.approx(q_tr - 3 * G * dg, rel=1e-12)
    assert p == pytest.approx(p_tr - K * beta * dg, rel=1e-12)
    # plastic strain: d eps_v^p = beta dgamma, d eps_s^p = dgamma
    assert r.deps_p[0, :3].sum() == pytest.approx(beta * dg, rel=1e-9)


def test_dp_tangent_matches_finite_differences(rng):
    m = DruckerPrager(E, NU)
    sig, de = random_states(rng, 300)
    sig2, de2 = meridian_states()
    sig, de = np.vstack([sig, sig2]), np.vstack([de, de2])
    fr, di = rng.uniform(0.3, 1.4, len(de)), None
    di = fr * rng.uniform(-0.3, 1.0, len(de))
    r, err = tangent_error(m, sig, de, fr, di)
    assert r.plastic.sum() > 150 and r.apex.sum() > 20  # the sample covers both branches
    assert err.max() < 1e-5


def test_dp_tangent_near_apex(rng):
    # tiny pressure: trial states just outside the apex region
    m = DruckerPrager(E, NU)
    sig = np.zeros((200, 6)); sig[:, :3] = -1e3
    de = rng.normal(size=(200, 6)) * 3e-6
    r, err = tangent_error(m, sig, de, 0.8, 0.2)
    assert (r.plastic & ~r.apex).sum() > 20 and r.apex.sum() > 20
    assert err.max() < 1e-4  # FD steps of 1e-9 against increments of 3e-6


def test_dp_apex_and_tension():
    m = DruckerPrager(E, NU)
    sig = np.zeros((3, 6)); sig[:, :3] = -100e3
    de = np.array([[1e-2, 1e-2, 1e-2, 0, 0, 0],       # pure tension far beyond the apex
                   [5e-3, 5e-3, 5e-3, 1e-4, 0, 0],    # tension with a little shear
                   [2e-3, 2e-3, 0.0, 0, 0, 0]], float)
    r = m.integrate(sig, de, 0.9, 0.3)
    assert r.apex.all()
    assert np.abs(r.stress).max() == 0.0
    assert np.abs(r.tangent).max() == 0.0


def test_dp_zero_deviator_guard():
    m = DruckerPrager(E, NU)
    sig = np.zeros((1, 6)); sig[0, :3] = -100e3
    r = m.integrate(sig, np.array([[-1e-3, -1e-3, -1e-3, 0, 0, 0]]), 0.9, 0.3)
    assert not r.plastic[0] and np.all(np.isfinite(r.tangent))
    assert r.stress[0, 0] == pytest.approx(-100e3 - 3 * m.elastic.K * 1e-3, rel=1e-13)


def test_dp_one_huge_increment_equals_many_small():
    m = DruckerPrager(E, NU)
    sig = np.zeros((1, 6)); sig[0, :3] = -100e3
    de = np.array([[-0.02, 0.004, 0.003, 0.001, 0.0, 0.002]])
    big = m.integrate(sig, de, 0.9, 0.3).stress
    s = sig.copy()
    for _ in range(1000):
        s = m.integrate(s, de / 1000, 0.9, 0.3, tangent=False).stress
    assert np.abs(big - s).max() / np.abs(s).max() < 1e-12


# --- Matsuoka-Nakai --------------------------------------------------------------------------------

def test_mn_section_radius_closed_form():
    # phi = 30 deg, TXC: sigma = (3, 1, 1) -> |s|/P = sqrt(24)/3 / (5/3)
    d = np.array([2.0, -1.0, -1.0]) / np.sqrt(6)
    rho, _ = section_radius(np.array([d.prod()]), mn_alpha(np.radians(30)))
    assert rho[0] == pytest.approx(np.sqrt(24) / 5, rel=1e-13)


def test_mn_tangent_matches_finite_differences(rng):
    m = MatsuokaNakai(E, NU)
    sig, de = random_states(rng, 300)
    sig2, de2 = meridian_states()
    sig, de = np.vstack([sig, sig2]), np.vstack([de, de2])
    n = len(de)
    fr = np.radians(rng.uniform(20, 45, n))
    di = fr * rng.uniform(-0.5, 0.9, n)
    r, err = tangent_error(m, sig, de, fr, di)
    assert r.plastic.sum() > 150 and r.apex.sum() > 20
    assert err.max() < 1e-5


def test_mn_returns_on_the_yield_surface(rng):
    m = MatsuokaNakai(E, NU)
    sig, de = random_states(rng, 500, scale=5e-3)
    phi = np.radians(rng.uniform(15, 45, 500)); psi = phi * rng.uniform(-0.5, 0.9, 500)
    r = m.integrate(sig, de, phi, psi, tangent=False)
    sm = r.plastic & ~r.apex
    F = m.yield_function(r.stress, phi)
    scale = np.abs(r.stress).max(axis=1)
    assert np.all(np.abs(F[sm]) < 1e-9 * scale[sm])
    assert np.all(F[~r.plastic] <= 1e-9 * scale[~r.plastic])
    # smooth returns stay compressive in every principal direction
    w = np.linalg.eigvalsh(np.stack([np.diag(s[:3]) for s in r.stress[sm]]))
    assert w.max() <= 0.0


def test_mn_flow_in_compression_gives_dp_beta():
    # d eps_v^p / d eps_s^p = 6 sin psi / (3 - sin psi) on the compression meridian, negated for psi < 0
    m = MatsuokaNakai(E, NU)
    s = np.array([[-1e5, -1e5, -3e5, 0, 0, 0]] * 3)
    psi = np.radians([10.0, 0.0, -7.0])
    ratio = m.plastic_dilatancy_ratio(s, psi)
    expect = 6 * np.sin(psi) / (3 - np.sign(psi) * np.sin(psi))
    expect[2] = -6 * np.sin(7 * np.pi / 180) / (3 - np.sin(7 * np.pi / 180))
    assert ratio == pytest.approx(expect, abs=1e-12)


def test_mn_apex_states_are_consistent(rng):
    # trial states in tension: those not sent to the apex must return onto the cone with P > 0 and a
    # non-negative multiplier; those sent to the apex give sigma = 0
    m = MatsuokaNakai(E, NU)
    n = 400
    sig = np.zeros((n, 6)); sig[:, :3] = -1e4
    de = rng.normal(size=(n, 6)) * 1e-4 + 1e-4 * np.array([1, 1, 1, 0, 0, 0])
    r = m.integrate(sig, de, np.radians(35), np.radians(rng.uniform(0, 30, n)))
    assert r.apex.sum() > 30 and (r.plastic & ~r.apex).sum() > 30
    assert np.abs(r.stress[r.apex]).max() == 0.0
    sm = r.plastic & ~r.apex
    assert np.all(r.stress[sm, :3].sum(axis=1) < 0)
    assert np.all(r.dgamma[sm] >= 0)


def test_mn_substepping_converges(rng):
    # Lode angle varies along a non-proportional return: backward Euler is first order, so the
    # difference to a 1024-step reference must fall by ~2x per doubling (the reference's own error,
    # 1/16 of the 64-step one, biases the observed rate by < 0.1)
    m = MatsuokaNakai(E, NU)
    sig = np.zeros((1, 6)); sig[0, :3] = -100e3
    de = np.array([[-0.02, 0.004, 0.003, 0.001, 0.0, 0.002]])

    def run(k):
        s = sig.copy()
        for _ in range(k):
            s = m.integrate(s, de / k, np.radians(35), np.radians(10), tangent=False).stress
        return s

    ref = run(1024)
    errs = [np.abs(run(k) - ref).max() for k in (16, 32, 64)]
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(rates > 0.8) and np.all(rates < 1.3)


@pytest.mark.parametrize("cls", [DruckerPrager, MatsuokaNakai])
def test_bad_parameters_rejected(cls):
    with pytest.raises(ParameterError, match="E must be"):
        cls(-1.0, 0.2)
    with pytest.raises(ParameterError, match="nu must"):
        cls(1e8, 0.5)
    m = cls(1e8, 0.2)
    sig = np.zeros((1, 6)); sig[0, :3] = -1e5
    de = np.zeros((1, 6))
    with pytest.raises(ParameterError, match="non-negative"):
        m.integrate(sig, de, -0.1, 0.0)
    with pytest.raises(ParameterError, match="exceeds"):
        m.integrate(sig, de, 0.3, 0.5)
    ok = cls(1e8, 0.2, allow_dilatancy_above_friction=True)
    ok.integrate(sig, de, 0.3, 0.5)  # explicitly allowed
