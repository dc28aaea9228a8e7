"""The band angle of a field and the classical band angles (multiscale.band_angle), and the per-point
acoustic-tensor field (multiscale.fem.localization_field), against closed forms and brute force."""
import numpy as np
import pytest

from multiscale.band_angle import classical_angles, find_band, fold, mobilised_angles
from multiscale.fem.localization_field import band_inclination


def grid(nx=8, ny=16, w=0.05, h=0.10):
    x = (np.arange(nx) + 0.5) * w / nx
    y = (np.arange(ny) + 0.5) * h / ny
    X, Y = np.meshgrid(x, y)
    return np.column_stack([X.ravel(), Y.ravel()])


@pytest.mark.parametrize("angle", [35.0, 52.0, 60.0, 118.0, 140.0])
def test_find_band_recovers_a_synthetic_band(angle):
    """A Gaussian ridge of eps_s along a line of known inclination through the specimen's centre, on
    the 8 x 16 centroids of the demo, plus noise: the refined inclination is within 3 deg (measured
    0.7-2.4 deg; the grid angle alone was up to 5.5 deg off: the centroids sample the ridge coarsely)."""
    rng = np.random.default_rng(3)
    xy = grid()
    a = np.radians(angle)
    c = np.array([0.025, 0.05])
    d = -(xy[:, 0] - c[0]) * np.sin(a) + (xy[:, 1] - c[1]) * np.cos(a)
    v = 0.01 + 0.2 * np.exp(-(d / 0.005) ** 2) + 0.002 * rng.standard_normal(len(d))
    b = find_band(xy, v, width=2 * 0.00625, min_count=8)
    err = (b["inclination_deg"] - angle + 90) % 180 - 90
    assert abs(err) <= 3.0, b
    assert b["contrast"] > 3
    # the strip's centre line passes within half an element of the centre
    off_c = -c[0] * np.sin(np.radians(b["inclination_deg"])) + c[1] * np.cos(np.radians(b["inclination_deg"]))
    assert abs(b["offset_m"] - off_c) <= 0.00625


def test_find_band_ignores_a_corner_and_refuses_bad_input():
    """A hot spot of 3 elements in a corner (next to a platen, 3 x the band's strain) and a full band at
    60 deg: the band wins (it holds more excess in one strip); a strip must hold min_count points."""
    xy = grid()
    a = np.radians(60.0)
    d = -(xy[:, 0] - 0.025) * np.sin(a) + (xy[:, 1] - 0.05) * np.cos(a)
    v = 0.01 + 0.1 * (np.abs(d) < 0.004)
    corner = np.argsort(np.hypot(xy[:, 0], xy[:, 1]))[:3]
    v[corner] = 0.3
    b = find_band(xy, v, width=0.0125, min_count=8)
    assert abs(b["inclination_deg"] - 60.0) <= 4.0
    with pytest.raises(ValueError, match="min_count"):
        find_band(xy, v, width=0.0125, min_count=10_000)


def test_classical_angles_and_fold():
    """Closed forms: phi = 30, psi = 10 deg give Coulomb 60, Roscoe 50, Arthur 55 deg."""
    a = classical_angles(30.0, 10.0)
    assert a == pytest.approx({"coulomb_deg": 60.0, "roscoe_deg": 50.0, "arthur_deg": 55.0}, abs=1e-12)
    assert fold(120.0) == pytest.approx(60.0) and fold(60.0) == pytest.approx(60.0) and fold(-30.0) == pytest.approx(30.0)


def test_mobilised_angles_closed_form_and_rotation():
    """In-plane principal stresses 300/100 kPa (compression): sin phi = 0.5, phi = 30 deg; plastic
    increments d1 = 1, d3 = -2 (compression positive): sin psi = 1/3 (dilatant). The same tensors rotated
    in the x-y plane by 37 deg give the same angles (1e-12)."""
    s = np.diag([-100e3, -300e3, -150e3])
    e = np.diag([2e-3, -1e-3, 0.0])
    th = np.radians(37.0)
    R = np.eye(3)
    R[:2, :2] = [[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]
    for S, D in ((s, e), (R @ s @ R.T, R @ e @ R.T)):
        phi, psi = mobilised_angles(S[None], D[None])
        assert phi[0] == pytest.approx(30.0, abs=1e-12)
        assert psi[0] == pytest.approx(np.degrees(np.arcsin(1 / 3)), abs=1e-12)


def test_band_inclination_is_normal_to_the_normal():
    """The band direction is perpendicular to the critical normal: normal at theta -> band at theta + 90
    (mod 180); checked by the dot product too."""
    th = np.radians(np.array([0.0, 30.0, 100.0, 170.0]))
    n = np.stack([np.cos(th), np.sin(th), 0 * th], 1)
    inc = band_inclination(n)
    assert inc == pytest.approx((np.degrees(th) + 90.0) % 180.0, abs=1e-9)
    t = np.stack([np.cos(np.radians(inc)), np.sin(np.radians(inc))], 1)
    assert np.abs(np.sum(t * n[:, :2], 1)).max() < 1e-12
