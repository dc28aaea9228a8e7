"""The plastic dilatancy estimator of a probe (multiscale.coupling.dilatancy_estimate) on synthetic probes
with known elastic and plastic parts, and on a Drucker-Prager stand-in cell under the probe's boundary
conditions (benchmarks/dilatancy_estimator.py: lateral stresses held, axial strain imposed)."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from multiscale.coupling.dilatancy_estimate import (accept, alignment, compliance_from_probes, elastic_strain,
                                                     estimate, path_moduli, unloading_probe)
from multiscale.coupling.law import CellLawConfig, DEMCellLaw
from multiscale.coupling.upscaling import measurable
from multiscale.dem.measures import plastic_increments
from multiscale.errors import ParameterError

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("dilatancy_estimator", ROOT / "benchmarks" / "dilatancy_estimator.py")
B = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(B)


def synthetic(beta, dgamma, dsig, K, G, rng):
    """A probe whose plastic part is DP flow with dilatancy beta (random unit deviator n) and whose
    elastic part is the isotropic strain of dsig (diag, Pa) with K, G."""
    n = rng.normal(size=3)
    n -= n.mean()
    n /= np.linalg.norm(n)
    ep = dgamma * (np.sqrt(1.5) * n + beta / 3.0)
    ds = np.diag(dsig)
    return elastic_strain(ds, K, G) + ep, ds


def test_exact_moduli_recover_the_plastic_dilatancy():
    """Known parts: beta to round-off (measured max 2e-14 over 50 draws with plastic fractions 0.02-0.9)."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        K, G = rng.uniform(1e6, 1e7, 2)
        beta = rng.uniform(-0.5, 0.8)
        de, ds = synthetic(beta, rng.uniform(1e-6, 1e-3), rng.normal(0, 2e3, 3), K, G, rng)
        e = estimate(de, ds, K, G, 0.1)
        assert e.beta == pytest.approx(beta, abs=1e-11)
        assert e.lo <= beta <= e.hi
        assert e.plastic_fraction == pytest.approx(plastic_increments(de, ds, K, G)[1] / plastic_increments(de, ds, K, G)[2])


def test_half_range_is_the_linear_bound_for_small_uncertainty_and_contains_the_truth():
    """For delta -> 0 the half range over the moduli box equals the first-order bound
    delta (|d eps_v^e| + |beta| d eps_s^e)/d eps_s^p when the volumetric and deviatoric errors push beta the
    same way, and never exceeds it (measured ratio 0.55-1.000 at delta 1e-4 over 200 draws; asserted
    <= 1 + 1e-3); and with the nominal moduli off by a factor inside the box, the range contains the true
    beta (checked for factors 0.8-1.25 with delta 0.25 on 200 draws)."""
    rng = np.random.default_rng(4)
    ratios = []
    for _ in range(200):
        K, G = rng.uniform(1e6, 1e7, 2)
        beta = rng.uniform(-0.5, 0.8)
        de, ds = synthetic(beta, rng.uniform(1e-5, 1e-3), rng.normal(0, 2e3, 3), K, G, rng)
        e = estimate(de, ds, K, G, 1e-4)
        ratios.append(e.half_width / e.linear_half_width)
        fk, fg = rng.uniform(0.8, 1.25, 2)
        e2 = estimate(de, ds, K * fk, G * fg, 0.25)
        assert e2.lo - 1e-12 <= beta <= e2.hi + 1e-12
    assert max(ratios) <= 1 + 1e-3 and max(ratios) > 0.99


def test_measured_compliance_from_three_unloading_probes():
    """An orthotropic stiffness (a sheared fabric) probed by three all-strain-controlled axial increments
    is returned exactly (round-off, measured 3e-17 relative), and with it the estimator recovers beta where
    the isotropic K, G fitted to the axial probe alone do not (measured 0.375 for 0.3 on this stiffness)."""
    rng = np.random.default_rng(5)
    C = np.array([[9e6, 2e6, 1.5e6], [2e6, 9e6, 1.5e6], [1.5e6, 1.5e6, 16e6]])   # stiffer axially
    stress = np.diag([-1e5, -1e5, -2e5])
    probes = [unloading_probe(stress, 1e-5, k) for k in range(3)]
    assert probes[2][2] > 0 and probes[0][0] < 0        # unloading: axial extension, lateral compression
    S = compliance_from_probes(probes, [np.diag(C @ d) for d in probes])
    assert np.allclose(S, np.linalg.inv(C), rtol=1e-12, atol=0)
    beta = 0.3
    n = np.array([0.5, 0.5, -1.0]) / np.sqrt(1.5)
    ep = 2e-4 * (np.sqrt(1.5) * n + beta / 3.0)
    ds = np.diag([0.0, 0.0, -3e3])                     # the probe's lateral stresses held
    de = np.linalg.inv(C) @ np.diag(ds) + ep
    assert estimate(de, ds, None, None, 0.1, compliance=S).beta == pytest.approx(beta, abs=1e-12)
    d = probes[2][2]
    sxx, szz = C[0, 2] * d, C[2, 2] * d
    K, G = (szz + 2 * sxx) / (3 * d), (szz - sxx) / (2 * d)   # coupling.triaxial.elastic_probe's fit
    assert abs(estimate(de, ds, K, G, 0.1).beta - beta) > 0.05
    assert alignment(de, ds, stress, compliance=S) > 0.9


def test_hertz_moduli_follow_the_pressure():
    s0, s1 = np.diag([-1e5] * 3), np.diag([-7e5, -7e5, -13e5])
    K, G = path_moduli(2.0, 3.0, 1e5, s0, np.diag([-15e5] * 3), "hertz")   # mid pressure 8e5: factor 2
    assert (K, G) == (pytest.approx(4.0, rel=1e-14), pytest.approx(6.0, rel=1e-14))
    assert path_moduli(2.0, 3.0, 1e5, s0, s1, "fixed") == (2.0, 3.0)
    assert path_moduli(2.0, 3.0, None, s0, s1, "hertz") == (2.0, 3.0)


def test_dp_stand_in_reproduces_the_sign_flip_and_the_bound_rejects_it():
    """Issue 16: a DP cell (beta 0.2, eta 0.9, the demo cell's K, G, linear elasticity) probed from 0.9 of
    its yield q; a probe with plastic fraction ~0.2 (measured 0.215 at |de_z| = 1.5e-3): with the exact
    moduli beta = 0.2 (measured error 1e-13), with moduli 20 % too stiff beta < 0 (measured -0.404; the
    issue's -0.14 for its unstated cell, -0.129 here at fraction 0.39) and the fixed gate
    min_plastic_fraction = 0.1 still lets it through (it sees a fraction 0.35); the bound (uncertainty
    0.25, tolerance 0.05) rejects it (half range measured 1.13, 13 with the exact moduli: the probe says
    nothing about beta unless the moduli are known far better). A probe that crosses yield far (plastic
    fraction 0.96, |de_z| = 2e-2; half range 0.016) passes the bound, and x 0.5 / x 2 moduli give
    0.272 / 0.166 (the issue: 0.327 / 0.149 at an unstated fraction)."""
    s0 = B.start_state(0.9)
    de, ds, _ = B.dp_probe(s0, -1.5e-3, exponent=0.0)
    K0, G0 = B.K0, B.G0
    e = estimate(de, ds, K0, G0, 0.25)
    assert e.beta == pytest.approx(0.2, abs=1e-6) and 0.15 < e.plastic_fraction < 0.25
    evp, esp, es = plastic_increments(de, ds, 1.2 * K0, 1.2 * G0)
    assert evp / esp < 0 and measurable(esp, es, 0.1)
    e12 = estimate(de, ds, 1.2 * K0, 1.2 * G0, 0.25)
    assert not accept(e12, 0.05) and e12.lo < 0.2 < e12.hi
    de, ds, _ = B.dp_probe(s0, -2e-2, exponent=0.0)
    assert accept(estimate(de, ds, K0, G0, 0.25), 0.05)
    b05 = estimate(de, ds, 0.5 * K0, 0.5 * G0, 0).beta
    b2 = estimate(de, ds, 2 * K0, 2 * G0, 0).beta
    assert b05 == pytest.approx(0.272, abs=2e-3) and b2 == pytest.approx(0.166, abs=2e-3)   # regression values


def _dp_unloading_compliance(stress, exponent):
    """Compliance of the DP stand-in at ``stress`` (3,) from three elastic unloading probes: its moduli
    K0, G0 (p/p0)^exponent (the stand-in's elasticity; an unloading probe of a DP point is elastic)."""
    from multiscale.constitutive.elasticity import Elasticity
    f = (-np.mean(stress) / B.P0) ** exponent
    el = Elasticity.from_bulk_shear(B.K0 * f, B.G0 * f)
    lam, mu = el.K - 2 * el.G / 3, el.G
    C = lam * np.ones((3, 3)) + 2 * mu * np.eye(3)
    probes = [unloading_probe(np.diag(stress), 1e-5, k) for k in range(3)]
    return compliance_from_probes(probes, [np.diag(C @ d) for d in probes])


def test_measured_moduli_fix_the_hertzian_drift():
    """A Hertzian DP stand-in (K, G ~ p^(1/3)) probed after its pressure rose (lateral 150 kPa, the
    moduli measured at 100 kPa): fixed moduli err (measured beta 0.549 for 0.2 at plastic fraction 0.50),
    the compliance of unloading probes at the probe's end state gives 0.197 (the probe's moduli vary along
    it, the end state's are a little stiffer than the mean; asserted 0.01)."""
    s0 = B.start_state(0.95, p_lat=1.5e5)
    de, ds, st = B.dp_probe(s0, -1.5e-3)
    fixed = estimate(de, ds, B.K0, B.G0, 0.0)
    assert 0.4 < fixed.plastic_fraction < 0.6 and abs(fixed.beta - 0.2) > 0.3
    S = _dp_unloading_compliance(np.diag(st), 1.0 / 3.0)
    assert estimate(de, ds, None, None, 0.0, compliance=S).beta == pytest.approx(0.2, abs=0.01)


def _law(mode, dilatancy, **kw):
    cfg = CellLawConfig(model="drucker_prager", mode=mode, critical_friction=0.8, elastic=(B.K0, B.G0),
                        dilatancy=dilatancy, **kw)
    return DEMCellLaw(cfg, [None], [np.array([0])], 1, initial=(0.8, 0.0))


def _rec(size):
    s0 = B.start_state(0.9)
    de, ds, st = B.dp_probe(s0, -size, exponent=0.0)
    return {"deps": de, "dsigma": ds, "stress": st, "beta": float(np.sum(de) / (np.sqrt(2 / 3) * np.linalg.norm(de - de.mean())))}


def test_law_uses_the_estimator_and_the_paper_option():
    """DEMCellLaw on stand-in probe records: acceptance = "bound" keeps the last beta for the ambiguous probe
    and takes the clear one (the former gate, the default, takes both); 'paper' is the total beta in independent mode and the plastic one in
    stress-dilatancy mode; 'fraction' is the former gate."""
    amb, clear = _rec(1.5e-3), _rec(2e-2)
    cfg_kw = dict(moduli="fixed", elastic_pressure=1e5)
    law = _law("independent", "plastic", acceptance="bound", **cfg_kw)
    law.beta[0] = 0.05
    rec = dict(amb)
    law._upscale(0, rec)
    assert law.beta[0] == 0.05 and not rec["measured"]    # exact moduli, but not known to 0.05 with 10 %
    assert rec["beta_half_range"] > 0.5                    # measured 0.77 (modulus_uncertainty 0.1)
    # moduli 20 % stiff: the bound keeps the last value, the fraction gate takes the flipped sign
    for acc, expect_kept in (("bound", True), ("fraction", False)):
        cfg = CellLawConfig(model="drucker_prager", mode="independent", elastic=(1.2 * B.K0, 1.2 * B.G0),
                            acceptance=acc, **cfg_kw)
        lw = DEMCellLaw(cfg, [None], [np.array([0])], 1, initial=(0.8, 0.0))
        lw.beta[0] = 0.05
        lw._upscale(0, dict(amb))
        assert (lw.beta[0] == 0.05) == expect_kept
        if not expect_kept:
            assert lw.beta[0] < 0
        lw._upscale(0, dict(clear))
        assert lw.beta[0] == pytest.approx(0.2, abs=0.02)
    ind = _law("independent", "paper", **cfg_kw)
    ind._upscale(0, dict(clear))
    assert ind.beta[0] == pytest.approx(clear["beta"], rel=1e-12) and abs(clear["beta"] - 0.2) > 0.01
    sd = _law("stress_dilatancy", "paper", **cfg_kw)
    sd._upscale(0, dict(clear))
    assert sd.beta[0] == pytest.approx(0.2, abs=1e-6)


def test_bad_estimator_options_are_refused():
    for kw, msg in ((dict(moduli="linear"), "moduli"), (dict(acceptance="always"), "acceptance"),
                    (dict(dilatancy="elastic"), "dilatancy"), (dict(beta_tolerance=0.0), "beta_tolerance")):
        with pytest.raises(ParameterError, match=msg):
            CellLawConfig(model="drucker_prager", elastic=(1e6, 1e6), **kw)
