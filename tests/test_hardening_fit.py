"""multiscale.lab.hardening.fit_dp_hardening on a synthetic element test of known plastic dilatancy.

Reference (closed form): the test is built from isotropic elasticity (K, G) plus a plastic flow whose
d eps_v^p / d eps_s^p is ``BETA`` exactly, with a constant friction ``MU``; the fit must return BETA in every
bin (the elastic part removed with the same K, G: only round-off, 1e-12 relative asserted) and MU, and
the total ratio (what a fit without the elastic split would give) must differ from BETA clearly."""
import numpy as np
import pytest

from multiscale.dem.measures import vol_dev
from multiscale.lab.hardening import fit_dp_hardening

K, G, BETA, MU = 40e6, 25e6, 0.3, 0.9


def synthetic_dns(steps=60, g=1e-3):
    d = np.array([-0.5, -0.5, 1.0])                    # unit deviatoric strain direction: eps_s(d) = 1
    dp = g * (d + BETA / 3.0)                          # plastic increment: eps_v^p = BETA g, eps_s^p = g
    ds = np.array([-2e3, -2e3, -8e3])                  # principal stress increment per step [Pa]
    m = ds.mean()
    de = dp + (m / (3.0 * K) + (ds - m) / (2.0 * G))   # total = plastic + elastic
    eps = np.cumsum(np.vstack([np.zeros(3), np.tile(de, (steps, 1))]), 0)
    sig = -1e5 + np.cumsum(np.vstack([np.zeros(3), np.tile(ds, (steps, 1))]), 0)
    ev, es = vol_dev(eps)
    cols = {f"eps_{a * 2}": eps[:, i] for i, a in enumerate("xyz")}
    cols.update({f"sig_{a * 2}": sig[:, i] for i, a in enumerate("xyz")})
    cols.update(eps_s=es, eps_v=ev, mu=np.full(steps + 1, MU))
    return cols, float(vol_dev(de)[0] / vol_dev(de)[1])


def test_fit_recovers_the_plastic_dilatancy():
    dns, total_beta = synthetic_dns()
    law, fit = fit_dp_hardening(dns, K, G, knots=0.005)
    assert len(fit["eps_s"]) > 5 and fit["eps_s"][0] == 0.0 and np.all(np.diff(fit["eps_s"]) > 0)
    assert np.allclose(fit["dilatancy"], BETA, rtol=1e-12, atol=0)
    assert np.allclose(fit["friction"], MU, rtol=1e-15, atol=0)
    assert abs(total_beta - BETA) > 0.05                # the elastic split matters in this test
    eps6 = np.zeros((3, 6))
    eps6[:, 2] = [-0.001, -0.01, -0.05]
    f, b = law.update(eps6, None, np.zeros(3), None, None)
    assert np.allclose(b, BETA, rtol=1e-12) and np.allclose(f, MU, rtol=1e-15)


def test_dilatancy_is_capped_at_the_friction():
    dns, _ = synthetic_dns()
    dns["mu"] = np.full_like(dns["mu"], 0.2)            # below BETA: DP refuses beta > eta
    _, fit = fit_dp_hardening(dns, K, G)
    assert np.allclose(fit["dilatancy"], 0.2, rtol=1e-15)
    with pytest.raises(KeyError):
        fit_dp_hardening({k: v for k, v in dns.items() if k != "sig_zz"}, K, G)
