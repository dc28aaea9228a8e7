"""Upscaling a DEM probe (cell stress, dilatancy) to the continuum's friction and dilatancy."""
import numpy as np
import pytest

from multiscale.constitutive import invariants as inv
from multiscale.constitutive.matsuoka_nakai import psi_from_ratio
from multiscale.coupling.upscaling import parameters_from_probe
from multiscale.errors import ParameterError

TXC = np.array([[-100e3, -100e3, -350e3, 0, 0, 0]])  # sigma1/sigma3 = 3.5


def test_independent_dp_friction_is_q_over_p():
    fr, di = parameters_from_probe("drucker_prager", TXC, [0.25])
    assert fr[0] == pytest.approx(250e3 / (550e3 / 3), rel=1e-14)
    assert di[0] == 0.25


def test_independent_mn_friction_is_mohr_coulomb_in_triaxial_compression():
    fr, di = parameters_from_probe("matsuoka_nakai", TXC, [0.25])
    assert np.sin(fr[0]) == pytest.approx((3.5 - 1) / (3.5 + 1), rel=1e-12)
    # compression meridian: beta = 6 sin psi / (3 - sin psi)  <=>  sin psi = 3 beta / (6 + beta)
    assert np.sin(di[0]) == pytest.approx(3 * 0.25 / 6.25, abs=1e-9)


def test_psi_inversion_roundtrip_at_general_lode_angles(rng):
    from multiscale.constitutive.matsuoka_nakai import plastic_dilatancy_ratio
    s = -np.abs(rng.normal(size=(40, 3))) * 1e5 - 5e4
    stress = np.concatenate([s, np.zeros((40, 3))], axis=1)
    psi = np.radians(rng.uniform(-20, 30, 40))
    r = plastic_dilatancy_ratio(stress, psi)
    assert psi_from_ratio(stress, r) == pytest.approx(psi, abs=1e-8)


def test_stress_dilatancy_mode():
    fr, di = parameters_from_probe("drucker_prager", TXC, [0.25], "stress_dilatancy", 1.2)
    assert fr[0] == pytest.approx(1.45) and di[0] == 0.25
    phicv = np.radians(32)
    fr, di = parameters_from_probe("matsuoka_nakai", TXC, [0.25], "stress_dilatancy", phicv)
    assert np.tan(fr[0]) == pytest.approx(np.tan(phicv) + np.tan(di[0]), rel=1e-13)


def test_bad_probe_inputs():
    with pytest.raises(ParameterError, match="mode"):
        parameters_from_probe("drucker_prager", TXC, [0.1], "magic")
    with pytest.raises(ParameterError, match="critical-state"):
        parameters_from_probe("drucker_prager", TXC, [0.1], "stress_dilatancy")
    with pytest.raises(ParameterError, match="not compressive"):
        parameters_from_probe("matsuoka_nakai", np.array([[1e3, -1e5, -1e5, 0, 0, 0]]), [0.1])


def test_cell_mappings():
    from multiscale.coupling.mapping import groups
    pts = np.arange(16, 32)  # elements 2 and 3 of a hexahedral mesh, 8 Gauss points each
    assert [g.tolist() for g in groups(pts, 8, "element")] == [list(range(16, 24)), list(range(24, 32))]
    assert len(groups(pts, 8, "gauss")) == 16 and groups(pts, 8, "gauss")[3].tolist() == [19]
    assert [g.tolist() for g in groups(pts, 8, "region")] == [list(range(16, 32))]
    with pytest.raises(ValueError, match="whole elements"):
        groups(np.arange(5), 8, "element")
