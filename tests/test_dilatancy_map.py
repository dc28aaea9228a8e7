"""The psi -> Drucker-Prager beta maps of the shear-band tables (multiscale.shear_band.tables) against a
driven plane-strain Drucker-Prager point (multiscale.material_point, path ``plane_strain``: sigma_xx held,
eps_yy = 0, eps_zz driven), and the closed form of the plane-strain map."""
import numpy as np
import pytest

from multiscale.constitutive.drucker_prager import DruckerPrager
from multiscale.errors import ScenarioError
from multiscale.material_point import MaterialPoint
from multiscale.shear_band.tables import DILATANCY_MAPS, psi_table_law, beta_from_psi, plane_strain_psi

PSI = np.radians(14.0)


def realised_psi(beta, eta, steps=100, strain=-0.05):
    """Dilatancy angle [deg] a plane-strain DP point realises in its last step, from the total in-plane
    strain increments: sin psi = (d eps_xx + d eps_zz)/(d eps_xx - d eps_zz) (eps_zz compressed)."""
    m = DruckerPrager(4e7, 0.2, allow_dilatancy_above_friction=True)
    mp = MaterialPoint(m, "plane_strain", 105e3, strain, steps)
    prev = mp.eps[0].copy()
    for k in range(1, steps + 1):
        prev = mp.eps[0].copy()
        mp.step(k, np.array([eta]), np.array([beta]))
        mp.commit()
    d = mp.eps[0] - prev
    assert abs(d[1]) < 1e-15          # the path holds eps_yy = 0
    return float(np.degrees(np.arcsin((d[0] + d[2]) / (d[0] - d[2]))))


def test_plane_strain_map_closed_form():
    """beta = sqrt(3) sin psi / sqrt(1 + sin^2 psi / 3) is the inverse of sin psi = beta/sqrt(3 - beta^2/3)
    (round-off), and zero out-of-plane plastic strain holds for its flow direction: with n_2 = -sqrt(2/27)
    beta, |n| = 1 and sum n = 0 the DP flow sqrt(3/2) n + beta/3 has a zero second component."""
    psi = np.radians(np.linspace(-40, 40, 17))
    b = beta_from_psi(psi, "plane_strain")
    assert np.allclose(plane_strain_psi(b), psi, atol=1e-14)
    for bi, pi in zip(b, psi):
        n2 = -np.sqrt(2.0 / 27.0) * bi
        dn = np.sqrt(2.0 - 3.0 * n2 ** 2)          # n1 - n3
        n = np.array([(-n2 + dn) / 2, n2, (-n2 - dn) / 2])
        assert abs(np.linalg.norm(n) - 1) < 1e-14 and abs(n.sum()) < 1e-15
        de = np.sqrt(1.5) * n + bi / 3.0
        assert abs(de[1]) < 1e-15
        assert (de.sum()) / (de[0] - de[2]) == pytest.approx(np.sin(pi), abs=1e-14)
    assert beta_from_psi(PSI, "paper") == pytest.approx(2 * np.sin(PSI), rel=1e-15)
    assert beta_from_psi(PSI, "triaxial") == pytest.approx(6 * np.sin(PSI) / (3 - np.sin(PSI)), rel=1e-15)


@pytest.mark.parametrize("dmap, expected", [("plane_strain", 14.000), ("paper", 16.442), ("triaxial", 17.977)])
def test_table_psi_14_realised_on_a_driven_plane_strain_point(dmap, expected):
    """A table psi of 14 deg, mapped to beta and driven in plane strain to its limit state (eta = 0.5 + beta,
    eq. 2.9 with eta_cv = 0.5, so that a plane-strain limit state exists: verification.md), realises the
    closed form plane_strain_psi(beta): 14.00 deg only with the plane-strain map (paper 16.44, triaxial
    17.98). Measured at 5 % in 100 steps: 13.999 / 16.437 / 17.961 deg (the last step still approaches
    the limit: 0.016 deg short at most); asserted 0.05 deg, far below the 1.5 deg between two maps."""
    beta = float(beta_from_psi(PSI, dmap))
    closed = float(np.degrees(plane_strain_psi(beta)))
    assert closed == pytest.approx(expected, abs=5e-4)
    assert realised_psi(beta, 0.5 + beta) == pytest.approx(closed, abs=0.05)


def test_table_law_uses_its_map():
    x, psi = np.array([0.0, 0.1]), np.array([14.0, 14.0])
    for m in DILATANCY_MAPS:
        f, d = psi_table_law(x, psi, 1.15, dilatancy_map=m).initial(2)
        assert np.allclose(d, beta_from_psi(PSI, m), rtol=1e-14) and np.allclose(f, 1.15 + d, rtol=1e-14)
    with pytest.raises(ValueError, match="dilatancy_map"):
        psi_table_law(x, psi, dilatancy_map="axisymmetric")


def test_scenario_rejects_an_unknown_map(tmp_path):
    from pathlib import Path
    from multiscale.scenario import load
    from multiscale.runners import runner
    root = Path(__file__).resolve().parents[1]
    txt = (root / "demos" / "shear_band.toml").read_text()
    assert 'dilatancy_map = "plane_strain"' in txt
    f = tmp_path / "s.toml"
    f.write_text(txt.replace('dilatancy_map = "plane_strain"', 'dilatancy_map = "biaxial"').replace(
        "data/shear_band", str(root / "demos" / "data" / "shear_band")))
    with pytest.raises(ScenarioError, match="dilatancy_map"):
        runner("shear_band")(load(f), tmp_path / "out", check_only=True)
