"""Invariants, Lode angle, b, friction conversions and stress-dilatancy (verification.md)."""
import numpy as np
import pytest

from multiscale.constitutive import invariants as inv
from multiscale.constitutive.tensors import from_mandel, to_mandel, I_DEV, ONE


def diag(a, b, c):
    return np.array([[a, b, c, 0.0, 0.0, 0.0]])


def test_mandel_roundtrip_and_inner_product(rng):
    t = rng.normal(size=(10, 3, 3)); t = t + t.transpose(0, 2, 1)
    u = rng.normal(size=(10, 3, 3)); u = u + u.transpose(0, 2, 1)
    assert np.allclose(from_mandel(to_mandel(t)), t, atol=1e-14)
    assert np.allclose(np.einsum("nij,nij->n", t, u), np.einsum("ni,ni->n", to_mandel(t), to_mandel(u)))
    assert np.allclose(I_DEV @ ONE, 0.0)


def test_triaxial_compression_invariants():
    # sigma3 = 100 kPa, sigma1 = 300 kPa (compression): p = 166.67 kPa, q = 200 kPa
    s = diag(-100e3, -100e3, -300e3)
    assert inv.pressure(s)[0] == pytest.approx(500e3 / 3, rel=1e-14)
    assert inv.q_invariant(s)[0] == pytest.approx(200e3, rel=1e-14)
    assert inv.eta(s)[0] == pytest.approx(1.2, rel=1e-14)
    assert inv.stress_ratio(s)[0] == pytest.approx(1.2 / (3 * np.sqrt(1.5)), rel=1e-14)
    assert inv.b_value(s)[0] == pytest.approx(0.0, abs=1e-14)
    assert inv.lode_angle(s)[0] == pytest.approx(0.0, abs=1e-14)
    assert inv.I3(s)[0] == pytest.approx(-100e3 * 100e3 * 300e3, rel=1e-12)


def _lode_from_j3(S):
    """Independent reference: cos(3 theta) = -(3 sqrt(3)/2) J3 / J2^(3/2) of the deviator of the 3x3
    tension-positive stress S (theta = 0 on the compression meridian, where J3 < 0; pi/3 in extension)."""
    s = S - np.trace(S) / 3 * np.eye(3)
    J2, J3 = 0.5 * np.sum(s * s), np.linalg.det(s)
    return np.arccos(np.clip(-1.5 * np.sqrt(3) * J3 / J2 ** 1.5, -1.0, 1.0)) / 3


def test_lode_angle_of_b(rng):
    # tan theta = sqrt(3) b / (2 - b) (lode_angle's formula), checked against the J3 definition of the
    # Lode angle. arccos loses half the digits at cos(3 theta) = +-1: measured 8.6e-9 rad at b = 1 and
    # 0 at b = 0, <= 3.4e-16 at b = 0.25, 0.5, 0.75, <= 5e-15 over 2000 random symmetric stresses
    for b in (0.0, 0.25, 0.5, 0.75, 1.0):
        s2 = 1 + b * (3 - 1)
        S = np.diag([-1.0, -s2, -3.0])
        s = to_mandel(S)[None]
        assert inv.b_value(s)[0] == pytest.approx(b, abs=1e-14)
        assert inv.lode_angle(s)[0] == pytest.approx(_lode_from_j3(S), abs=3e-8 if b in (0.0, 1.0) else 1e-14)
    assert inv.lode_angle(diag(-1.0, -3.0, -3.0))[0] == pytest.approx(np.pi / 3, rel=1e-14)
    assert inv.lode_angle(diag(-1.0, -2.0, -3.0))[0] == pytest.approx(np.pi / 6, rel=1e-14)   # b = 1/2, J3 = 0
    # any symmetric stress, any order of its principal axes
    A = rng.normal(size=(200, 3, 3))
    A = A + A.transpose(0, 2, 1)
    got = inv.lode_angle(to_mandel(A))
    assert np.allclose(got, [_lode_from_j3(a) for a in A], rtol=0, atol=1e-13)


def test_dp_meridian_conversions():
    phi = np.radians(30.0)
    assert inv.eta_from_phi(phi) == pytest.approx(1.2, rel=1e-14)            # 6 * 0.5 / 2.5
    assert inv.eta_from_phi(phi, "extension") == pytest.approx(6 * 0.5 / 3.5, rel=1e-14)
    for m in ("compression", "extension"):
        assert inv.phi_from_eta(inv.eta_from_phi(0.6, m), m) == pytest.approx(0.6, rel=1e-13)
    with pytest.raises(ValueError, match="meridian"):
        inv.eta_from_phi(0.5, "side")


def test_mn_friction_angle_matches_mohr_coulomb_on_both_meridians():
    # phi = 30 deg: R = sigma1/sigma3 = 3 in compression and in extension (verification.md)
    for s in (diag(-1.0, -1.0, -3.0), diag(-1.0, -3.0, -3.0)):
        assert np.degrees(inv.mn_friction_angle(s)[0]) == pytest.approx(30.0, abs=1e-10)
    assert inv.mn_alpha(np.arctan(0.8)) == pytest.approx(14.12, rel=1e-14)


def test_stress_dilatancy_relations_invert():
    assert inv.beta_from_eta(1.4, 1.15) == pytest.approx(0.25)
    assert inv.eta_from_beta(inv.beta_from_eta(1.4, 1.15), 1.15) == pytest.approx(1.4)
    phi, phicv = np.radians(40.0), np.radians(32.0)
    psi = inv.psi_from_phi(phi, phicv)
    assert np.tan(psi) == pytest.approx(np.tan(phi) - np.tan(phicv), rel=1e-14)
    assert inv.phi_from_psi(psi, phicv) == pytest.approx(phi, rel=1e-14)


def test_strain_measures():
    e = np.array([[-0.01, 0.005, 0.005, 0, 0, 0]])
    assert inv.volumetric_strain(e)[0] == pytest.approx(0.0, abs=1e-17)
    assert inv.deviatoric_strain(e)[0] == pytest.approx(0.01, rel=1e-14)  # = eps1 - eps3 for isochoric TXC
