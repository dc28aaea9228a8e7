"""Acoustic tensor and band search against Rudnicki & Rice (1975) closed forms (verification.md)."""
import numpy as np
import pytest

from multiscale.constitutive.drucker_prager import DruckerPrager
from multiscale.constitutive.matsuoka_nakai import MatsuokaNakai
from multiscale.localization import acoustic_tensor, continuum_tangent, min_det

E, NU = 40e6, 0.2


def dp_state(eta, N, p=100e3):
    """Stress on the DP cone q = eta p (compression) with Lode parameter N = s_II/sqrt(J2); z most compressive."""
    # deviator (a, b, c) with a + b + c = 0, c most compressive; s_II = b
    b = N / np.sqrt(2.0)  # sqrt(J2) = 1/sqrt(2) |s| with |s| = 1
    # solve a + c = -b, a^2 + c^2 = 1 - b^2
    disc = np.sqrt(2 * (1 - b * b) - b * b)
    a, c = (-b + disc) / 2, (-b - disc) / 2
    s = np.array([a, b, c])
    q = np.sqrt(1.5) * np.linalg.norm(s)
    s *= eta * p / q
    return np.array([[-p + s[0], -p + s[1], -p + s[2], 0.0, 0.0, 0.0]])


def rr_closed_form(eta, beta, N):
    mu, bRR = eta / np.sqrt(3), beta / np.sqrt(3)
    G = E / (2 * (1 + NU))
    hcr = G * ((1 + NU) / (9 * (1 - NU)) * (bRR - mu) ** 2 - (1 + NU) / 2 * (N + (bRR + mu) / 3) ** 2)
    alpha = ((2 / 3) * (1 + NU) * (bRR + mu) - N * (1 - 2 * NU)) / np.sqrt(4 - 3 * N * N)
    return 3 * hcr, np.degrees(np.pi / 4 + np.arcsin(alpha) / 2)


def critical_H(model, s, fr, di, dim=3):
    # bracket inside -(f:C:g) < H: below it the denominator of C_ep changes sign
    lo, hi = -40e6, 40e6
    for _ in range(55):
        mid = 0.5 * (lo + hi)
        d, _ = min_det(continuum_tangent(model, s, fr, di, mid), model.elastic, dim)
        lo, hi = (lo, mid) if d[0] > 0 else (mid, hi)
    d, n = min_det(continuum_tangent(model, s, fr, di, hi), model.elastic, dim)
    return hi, n[0]


def test_verification_numbers():
    # the two numeric checks of verification.md
    H, th = rr_closed_form(1.15, 0.3, 1 / np.sqrt(3))
    assert H == pytest.approx(-20.0e6, abs=0.05e6) and th == pytest.approx(50.38, abs=0.01)
    H, th = rr_closed_form(1.15, 0.3, 0.0)
    assert H == pytest.approx(-0.33e6, abs=0.005e6) and th == pytest.approx(54.78, abs=0.01)


@pytest.mark.parametrize("eta,beta,N", [(1.15, 0.3, 1 / np.sqrt(3)), (1.15, 0.3, 0.0), (0.9, 0.0, 0.2),
                                        (1.2, 0.6, -0.3), (0.6, -0.1, 0.4)])
def test_critical_hardening_and_band_angle_match_rudnicki_rice(eta, beta, N):
    m = DruckerPrager(E, NU, allow_dilatancy_above_friction=True)
    s = dp_state(eta, N)
    H, n = critical_H(m, s, eta, beta)
    H_rr, theta_rr = rr_closed_form(eta, beta, N)
    assert H == pytest.approx(H_rr, abs=2e-4 * m.elastic.G)  # bisection + search to ~1e-6 rad
    theta = np.degrees(np.arccos(abs(n[2])))                   # from the most compressive axis z
    assert theta == pytest.approx(theta_rr, abs=0.01)
    # the band normal lies in the plane of the major and minor principal stresses (x-z), unless the
    # state is axisymmetric about z (triaxial compression) and every azimuth is critical
    if N < 1 / np.sqrt(3) - 1e-9:
        assert abs(n[1]) < 1e-4


def test_elastic_acoustic_tensor_eigenvalues(rng):
    m = DruckerPrager(E, NU)
    n = rng.normal(size=(50, 3)); n /= np.linalg.norm(n, axis=1)[:, None]
    A = acoustic_tensor(m.elastic.C[None], n)[0]
    w = np.sort(np.linalg.eigvalsh(A), axis=1)
    G, lam = m.elastic.G, m.elastic.lame
    assert np.allclose(w, [G, G, lam + 2 * G], rtol=1e-12)
    d, _ = min_det(m.elastic.C[None], m.elastic, 3)
    assert d[0] == pytest.approx(1.0, rel=1e-10)


@pytest.mark.parametrize("cls,fr,di", [(DruckerPrager, 1.15, 0.3), (MatsuokaNakai, np.radians(35), np.radians(8))])
def test_perfectly_plastic_tangent_keeps_stress_on_the_surface(cls, fr, di, rng):
    # consistency: f : C_ep = 0 when H = 0, for every strain rate
    m = cls(E, NU)
    sig = np.zeros((20, 6)); sig[:, :3] = -1e5
    r = m.integrate(sig, rng.normal(size=(20, 6)) * 3e-3, fr, di, tangent=False)
    s = r.stress[r.plastic & ~r.apex]
    C = continuum_tangent(m, s, fr, di, 0.0)
    h = 1.0  # Pa, on stresses of ~1e5 Pa
    for k in range(s.shape[0]):
        # yield gradient by central differences, then f : C_ep must vanish (relative to |f| |C|)
        f = np.array([(m.yield_function(s[k:k + 1] + h * e, fr)[0] - m.yield_function(s[k:k + 1] - h * e, fr)[0])
                      / (2 * h) for e in np.eye(6)])
        assert np.abs(f @ C[k]).max() < 1e-6 * np.linalg.norm(f) * np.abs(m.elastic.C).max()


def test_2d_search_finds_the_plane_strain_band():
    # plane strain in x-y (z out of plane, here the intermediate stress): normals searched in x-y
    m = DruckerPrager(E, NU)
    s = dp_state(1.15, 0.0)[:, [0, 2, 1, 3, 4, 5]]  # major compressive along y, intermediate along z
    H3, n3 = critical_H(m, s, 1.15, 0.3, dim=3)
    H2, n2 = critical_H(m, s, 1.15, 0.3, dim=2)
    assert H2 == pytest.approx(H3, abs=2e-4 * m.elastic.G)
    assert np.degrees(np.arccos(abs(n2[1]))) == pytest.approx(54.78, abs=0.01)
