"""DEMCell.advance_and_probe: advance + probe in one LIGGGHTS process, against advance then probe.

Equivalence (measured on this 300-grain cell, 0.1-0.2 % increments, mixed and strain-controlled probes):

* the advance part runs the very same commands from the same restart as ``advance``: record and
  committed restart are **bit-identical** (asserted exactly);
* the probe continues from the in-memory state, whereas ``probe`` after ``advance`` reads the restart
  and recomputes forces from the written positions. The two start equal to round-off (thermo rows
  agree to 1e-15 for the first few hundred steps) and the granular dynamics amplify that round-off
  over the ~1,500 probe steps. Measured on one 300-grain cell (the first case below): stress 3.7e-7,
  beta 4.8e-7, eta 2.2e-7, wall stress 2.9e-8, beta_plastic 3.3e-6, measured deps 1.8e-6 relative.
  The amplification grows as the cell is sheared: along 8 coupled steps of 0.2 % (N = 300 and 500,
  benchmarks/bench_dem_overhead.py increments) the worst differences were stress 2.2e-6 relative,
  eta 3.1e-6 relative, beta 3.0e-5 absolute (6e-5 relative at beta = -0.5).
  Asserted: 1e-4, relative for tensors (to their largest component) and for beta, eta,
  beta_plastic relative to max(1, |value|) (beta crosses zero, where a relative test is meaningless):
  two decades above the single-step round-off, two decades below the seed-to-seed spread of beta
  (0.04-0.1, docs/dem.md). Step counts, n_move and convergence flags are identical.
"""
import shutil

import numpy as np
import pytest

from multiscale.dem import DEMCell, DEMParams
from multiscale.dem import deck as deckmod
from multiscale.errors import DEMError

pytestmark = pytest.mark.dem

HAVE_LIGGGHTS = shutil.which("liggghts") is not None
needs_liggghts = pytest.mark.skipif(not HAVE_LIGGGHTS, reason="liggghts binary not installed")

RTOL = 1e-4            # probe: restart round-off (measured <= 3.3e-6), see the module docstring
ELASTIC = (5e6, 3e6)   # Pa, any (K, G): beta_plastic is compared as a number
KEYS = ("stress", "stress_internal", "wall_stress", "wall_stress_hi", "wall_stress_lo", "deps", "lengths",
        "beta", "eta", "mn_phi", "p", "q", "coordination", "solid_fraction")


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    if not HAVE_LIGGGHTS:
        pytest.skip("liggghts binary not installed")
    return DEMCell.prepare(tmp_path_factory.mktemp("fused") / "cell", DEMParams(n_particles=300), seed=5)


@needs_liggghts
@pytest.mark.parametrize("deps_a, deps_p, sc, rate", [
    ([-1e-3, -1e-3, -2e-3], [-1e-3, -1e-3, -2e-3], (True, True, False), None),   # coupling-like, mixed
    ([5e-4, 0.0, -1e-3], [0.0, 0.0, -2e-3], (False, False, False), 1.0),          # strain probe, rate given
])
def test_fused_equals_advance_then_probe(cell, tmp_path, deps_a, deps_p, sc, rate):
    sep, fus = cell.clone(tmp_path / "sep"), cell.clone(tmp_path / "fus")
    a1 = sep.advance(deps_a, rate=rate)
    p1 = sep.probe(deps_p, sc, elastic=ELASTIC, rate=rate)
    a2, p2 = fus.advance_and_probe(deps_a, deps_p, sc, elastic=ELASTIC, rate=rate)

    # advance: same restart, same commands -> bit-identical record, restart and state
    for k in KEYS + ("ufr", "ke", "ke_ratio", "inertial_number", "steps", "n_move", "converged"):
        assert np.array_equal(np.asarray(a1[k]), np.asarray(a2[k])), k
    for k in a1["series"]:
        assert np.array_equal(a1["series"][k], a2["series"][k], equal_nan=True), k
    assert fus.meta["state"] == sep.meta["state"] == cell.meta["state"] + 1
    assert sep.restart_path.read_bytes() == fus.restart_path.read_bytes()
    s1, s2 = sep.state, fus.state
    assert s1.pop("run").endswith("_advance") and s2.pop("run").endswith("_advance_probe")
    s1["record"].pop("rundir"), s2["record"].pop("rundir")
    assert s1 == s2

    # probe: in-memory continuation vs restart read -> equal to the restart's round-off
    for k in KEYS:
        if np.ndim(p1[k]) == 0:     # beta, eta, mn_phi, p, q, ...: scalars, some crossing zero
            assert abs(p2[k] - p1[k]) <= RTOL * max(1.0, abs(p1[k])), k
        else:
            assert np.allclose(p2[k], p1[k], rtol=0, atol=RTOL * np.max(np.abs(p1[k]))), k
    assert abs(p2["beta_plastic"] - p1["beta_plastic"]) <= RTOL * max(1.0, abs(p1["beta_plastic"]))
    assert np.array_equal(p1["stress0"], p2["stress0"]) and np.array_equal(p1["wall_stress0"], p2["wall_stress0"])
    for k in ("steps", "n_move", "converged", "quasi_static", "n_particles"):
        assert p1[k] == p2[k], k
    assert np.array_equal(p1["series"]["step"], p2["series"]["step"])
    assert np.allclose(p1["rate_imposed"], p2["rate_imposed"], rtol=1e-12, atol=0)
    # the first probe row: the committed lengths (zero strain) and the committed wall stresses
    assert p2["series"]["eps_zz"][0] == 0.0
    assert p2["series"]["wall_zz"][0] == p1["series"]["wall_zz"][0]
    if any(sc):
        assert p2["servo_error"] == pytest.approx(p1["servo_error"], abs=1e-4)


@needs_liggghts
def test_fused_probe_failure_commits_nothing(cell, tmp_path, monkeypatch):
    fresh = cell.clone(tmp_path / "c")
    before = fresh.digest()
    real = deckmod.fused_probe

    def broken(**kw):     # a LIGGGHTS error after the advance's restart was written
        params, run = real(**kw)
        return params, run + "\nbogus_command 1"
    monkeypatch.setattr(deckmod, "fused_probe", broken)
    with pytest.raises(DEMError, match="Unknown command"):
        fresh.advance_and_probe([0, 0, -1e-3], [0, 0, -1e-3], (True, True, False))
    assert fresh.digest() == before
    monkeypatch.setattr(deckmod, "fused_probe", real)
    # still usable afterwards: a retry of the same call commits exactly one state
    k0 = fresh.meta["state"]
    fresh.advance_and_probe([0, 0, -1e-3], [0, 0, -1e-3], (True, True, False))
    assert fresh.meta["state"] == k0 + 1


@needs_liggghts
def test_fused_nonconverged_probe_servo_commits_nothing(cell, tmp_path):
    fresh = cell.clone(tmp_path / "c")
    before = fresh.digest()
    fresh.params.relax_chunks = 1
    fresh.params.kp = 1e-6    # the probe's servo cannot follow: DEMError, and the advance is not kept
    with pytest.raises(DEMError, match="did not converge"):
        fresh.advance_and_probe([0, 0, -1e-3], [0, 0, -5e-3], (True, True, False))
    assert fresh.digest() == before


def test_fused_log_parsing():
    log = ("a\nMULTISCALE convergedR = 1\n"
           "MULTISCALE probe_params n = 733 rate = 1.5 vel_max = 0.1 every = 73 chunk = 733 target_x = 1e+05\n"
           f"{deckmod.FUSED_MARKER}\nb\n")
    adv, prb = deckmod.split_fused_log(log)
    assert adv.endswith("target_x = 1e+05\n") and prb.startswith(deckmod.FUSED_MARKER)
    got = deckmod.fused_params(log)
    assert got == {"n": 733, "rate": 1.5, "vel_max": 0.1, "every": 73, "chunk": 733, "target_x": 1e5}
    assert deckmod.split_fused_log("no marker") == ("no marker", "")
