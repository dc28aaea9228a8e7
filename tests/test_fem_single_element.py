"""One 8-node brick (8 Gauss points) against the material-point driver (issue 3, paper section 5.2).

The element's strain field is homogeneous, so every Gauss point must follow the material-point path
exactly; both solvers converge to ~1e-12 relative, so 1e-8 relative (on the column's magnitude) leaves
four orders of margin for round-off while catching any modelling difference (a wrong BC, sign,
Mandel factor or parameter-update timing shows up at 1e-3 or more).
"""
import numpy as np
import pytest

pytest.importorskip("dolfinx")

from multiscale import parameters as par
from multiscale.constitutive.drucker_prager import DruckerPrager
from multiscale.fem.drivers import element_drive
from multiscale.material_point import drive

try:
    from multiscale.constitutive.matsuoka_nakai import MatsuokaNakai
except ImportError:  # the lead's MN not there yet
    MatsuokaNakai = None

E, NU, PC = 40e6, 0.2, 100e3
COLS = ("sig_xx", "sig_yy", "sig_zz", "eps_xx", "eps_yy", "eps_zz", "eps_v", "stress_ratio", "mu", "beta")


def _law(model, evolving):
    if model == "drucker_prager":
        if evolving:   # dilatancy decays with gamma_p, friction by stress-dilatancy eta = eta_cv + beta
            return par.TableLaw([0.0, 0.01, 0.05], [0.3, 0.15, 0.0], model=model, critical_friction=0.9,
                                measure="gamma_p")
        return par.Constant(1.1, 0.3)
    if evolving:
        return par.TableLaw([0.0, 0.01, 0.03, 0.08], np.radians([0.0, 12.0, 8.0, 0.0]), model=model,
                            critical_friction=np.radians(30.0), measure="eps_s")
    return par.Constant(np.radians(35.0), np.radians(8.0))


def _model(name):
    if name == "matsuoka_nakai":
        if MatsuokaNakai is None:
            pytest.skip("multiscale.constitutive.matsuoka_nakai not available yet")
        return MatsuokaNakai(E, NU)
    return DruckerPrager(E, NU)


def _compare(fe, mp):
    for k in COLS:
        scale = max(np.abs(mp[k]).max(), 1e-300)
        err = np.abs(fe[k] - mp[k]).max() / scale
        assert err < 1e-8, f"{k}: FE vs material point rel. diff {err:.2e}"


@pytest.mark.parametrize("model", ["drucker_prager", "matsuoka_nakai"])
@pytest.mark.parametrize("evolving", [False, True], ids=["constant", "evolving"])
def test_triaxial_compression_matches_material_point(model, evolving):
    m = _model(model)
    mp = drive(m, _law(model, evolving), "triaxial_compression", PC, -0.06, 60)
    fe = element_drive(m, _law(model, evolving), "triaxial_compression", PC, -0.06, 60)
    _compare(fe, mp)
    assert fe["cutbacks"] == 0
    # the path must actually be plastic, and reach the failure stress ratio
    assert fe["gamma_p"][-1] > 0.01


@pytest.mark.parametrize("b", [0.0, 0.5, 1.0])
def test_true_triaxial_follower_face_matches_material_point(b):
    """sigma_yy = sigma_xx + b (sigma_zz - sigma_xx) through the follower pressure on ymax (rank-one
    Jacobian term): the FE element equals the driver's true_triaxial path."""
    m = _model("matsuoka_nakai")
    law = par.Constant(np.radians(35.0), np.radians(5.0))
    mp = drive(m, law, "true_triaxial", PC, -0.04, 40, b=b)
    fe = element_drive(m, law, "true_triaxial", PC, -0.04, 40, b=b)
    _compare(fe, mp)


def test_dp_closed_form_yield_and_dilatancy():
    """verification.md: q_y = 3 eta p0/(3 - eta); after yield d eps_v/d eps_1 = -3 beta/(3 - beta)
    (compression positive eps_1), exact for perfect plasticity (1e-10 relative)."""
    eta, beta = 1.1, 0.3
    fe = element_drive(DruckerPrager(E, NU), par.Constant(eta, beta), "triaxial_compression", PC, -0.05, 50)
    q_y = 3 * eta * PC / (3 - eta)
    assert abs(fe["q"][-1] - q_y) / q_y < 1e-10
    de_v = np.diff(fe["eps_v"])[-10:]
    de_1 = -np.diff(fe["eps_zz"])[-10:]
    assert np.allclose(de_v / de_1, 3 * beta / (3 - beta), rtol=1e-9, atol=0)  # dilation positive
