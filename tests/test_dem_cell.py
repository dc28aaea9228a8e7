"""DEM unit cell on LIGGGHTS: consolidation, stress measures, probes, restarts and error paths.

One small cell (300 grains, E = 1e8 Pa, 100 kPa) is prepared once per session and reused; every run
is short (a few thousand steps). Tolerances are justified next to each assertion.
"""
import json
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from multiscale.dem import DEMCell, DEMParams
from multiscale.dem import deck as deckmod
from multiscale.errors import DEMError

pytestmark = pytest.mark.dem

HAVE_LIGGGHTS = shutil.which("liggghts") is not None
needs_liggghts = pytest.mark.skipif(not HAVE_LIGGGHTS, reason="liggghts binary not installed")

CONFINING = 1e5
DEPS_Z = -1e-3


@pytest.fixture(scope="session")
def cell(tmp_path_factory):
    if not HAVE_LIGGGHTS:
        pytest.skip("liggghts binary not installed")
    return DEMCell.prepare(tmp_path_factory.mktemp("dem") / "cell", DEMParams(n_particles=300,
                           confining=CONFINING), seed=7)


@pytest.fixture
def fresh(cell, tmp_path):
    """A clone of the session cell, free to be modified or broken."""
    return cell.clone(tmp_path / "clone")


@needs_liggghts
def test_consolidation_reaches_target(cell):
    st = cell.state
    rec = st["record"]
    # each of the six walls within 2 % of the target (the servo stops at stress_tol = 0.5 %)
    for key in ("wall_stress_hi", "wall_stress_lo"):
        err = np.abs(np.array(rec[key]) / -CONFINING - 1.0)
        assert np.max(err) < 0.02, (key, err)
    assert rec["n_particles"] == 300
    # equilibrium criteria used to stop: unbalanced-force ratio and KE / elastic energy
    assert rec["ufr"] < cell.params.ufr_tol
    assert rec["ke_ratio"] < cell.params.ke_tol


@needs_liggghts
def test_love_weber_matches_wall_stress_at_equilibrium(cell):
    rec = cell.state["record"]
    lw = np.diag(np.array(rec["stress"]))
    wall = np.array(rec["wall_stress"])
    # static equilibrium: contact stress (with the particle-wall branch vectors) = boundary stress, 5 %
    assert np.max(np.abs(lw / wall - 1.0)) < 0.05
    # without the particle-wall term the internal virial is short by about d_mean / L (15-20 % here),
    # which is why the boundary term is needed in such a small cell
    internal = np.diag(np.array(rec["stress_internal"]))
    d_over_L = cell.params.d_mean / np.array(cell.lengths)
    assert np.max(np.abs((1 - internal / wall) / d_over_L - 1.0)) < 0.35


@needs_liggghts
def test_strain_probe_returns_imposed_strains(cell):
    deps = np.array([2e-4, -1e-4, DEPS_Z])
    rec = cell.probe(deps)
    # walls move with v = rate L / 2 each, integrated step by step: the log strain is exact to
    # O(rate dt) ~ 1e-6 relative; positions are printed with 15 digits
    assert rec["deps"] == pytest.approx(deps, rel=1e-4, abs=1e-9)
    assert rec["quasi_static"] and rec["inertial_number"] <= 1e-3
    # isochoric-ish compression of a dense packing: the record is consistent with its own strains
    ev = deps.sum()
    es = np.sqrt(2 / 3) * np.linalg.norm(deps - ev / 3)
    assert rec["beta"] == pytest.approx(ev / es, rel=1e-3)
    # axial compression raises the axial compressive stress
    assert rec["stress"][2, 2] < cell.stress[2, 2]


@needs_liggghts
def test_mixed_probe_holds_stress(cell):
    target = np.array(cell.state["wall_stress"])
    rec = cell.probe([0.0, 0.0, DEPS_Z], stress_controlled=(True, True, False))
    # the servo (hi) walls converge to stress_tol = 0.5 %; the mean with the fixed opposite walls to 1 %
    assert np.abs(rec["wall_stress_hi"][:2] / target[:2] - 1.0).max() < 0.005 + 1e-12
    assert np.abs(rec["wall_stress"][:2] / target[:2] - 1.0).max() < 0.01
    assert rec["deps"][2] == pytest.approx(DEPS_Z, rel=1e-4)
    # the lateral axes are free: compression of a dense packing makes them expand or contract, but
    # never by more than the axial strain
    assert np.all(np.abs(rec["deps"][:2]) < abs(DEPS_Z))
    assert np.isfinite(rec["eta"]) and rec["eta"] > 0 and np.isfinite(rec["mn_phi"])


@needs_liggghts
def test_repeated_probe_reproduces_and_leaves_state(cell):
    before = cell.digest()
    a = cell.probe([0.0, 0.0, DEPS_Z], stress_controlled=(True, True, False))
    b = cell.probe([0.0, 0.0, DEPS_Z], stress_controlled=(True, True, False))
    # same restart, same deck, one process each: LIGGGHTS is deterministic, so bit-identical
    assert np.array_equal(a["stress"], b["stress"])
    assert np.array_equal(a["deps"], b["deps"])
    assert cell.digest() == before


@needs_liggghts
def test_advance_commits_and_reload_in_new_process(fresh):
    k0 = fresh.meta["state"]
    rec = fresh.advance([0.0, 0.0, 2 * DEPS_Z])
    assert fresh.meta["state"] == k0 + 1
    assert rec["deps"] == pytest.approx([0, 0, 2 * DEPS_Z], abs=1e-9, rel=1e-4)
    # the committed state starts the next run where it ended: first row of a probe = committed lengths
    p_here = fresh.probe([0.0, 0.0, DEPS_Z])
    assert p_here["series"]["eps_zz"][0] == 0.0
    # restart non-bit-exactness: the stress recomputed from the restart vs the committed one
    s0 = np.array([p_here["series"][k][0] for k in ("sig_xx", "sig_yy", "sig_zz")])
    assert np.abs(s0 / np.diag(fresh.stress) - 1).max() < 1e-3
    code = textwrap.dedent(f"""
        import json, numpy as np
        from multiscale.dem import DEMCell
        c = DEMCell.load({str(fresh.workdir)!r})
        r = c.probe([0.0, 0.0, {DEPS_Z!r}])
        print(json.dumps({{"stress": np.asarray(r["stress"]).tolist(), "deps": list(map(float, r["deps"]))}}))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    other = json.loads(out.stdout.strip().splitlines()[-1])
    # a new process reading the same restart runs the same deck: identical to 1e-12 relative
    assert np.allclose(other["stress"], p_here["stress"], rtol=1e-12, atol=0)
    assert np.allclose(other["deps"], p_here["deps"], rtol=1e-12, atol=0)


@needs_liggghts
def test_clone_of_an_earlier_state(fresh, tmp_path):
    """clone(state=k) copies committed state k, not the last one: its stress is state k's, bit for bit;
    a state that was never committed is refused."""
    k0, s0 = fresh.meta["state"], fresh.stress.copy()
    fresh.advance([0.0, 0.0, DEPS_Z])
    old = fresh.clone(tmp_path / "old", state=k0)
    assert old.meta["state"] == k0 and np.array_equal(old.stress, s0)
    assert not np.array_equal(fresh.stress, s0)
    with pytest.raises(DEMError, match="no committed state"):
        fresh.clone(tmp_path / "none", state=k0 + 5)


@needs_liggghts
def test_nearby_increments_give_nearby_stresses_before_the_peak(cell, tmp_path):
    """Every cell mapping rests on this: two copies of a cell driven by increments that differ by 1e-6
    relative (three strain-controlled advances of -1e-3 along z, hardening) end with stresses that differ
    by less: measured 1.5e-7 of the largest stress (the band cells of benchmarks/cell_sensitivity.py: 1.5e-4
    in q/p up to the peak even at 1e-3). Asserted 1e-4: a hundredfold amplification of a 1e-6 difference in
    three small steps would make the response jump with its history at the scale of round-off, not follow
    it. (After a shear band's drop it does jump: the same benchmark measures 7-22 % for 1e-9.)"""
    a, b = cell.clone(tmp_path / "a"), cell.clone(tmp_path / "b")
    d = np.array([0.0, 0.0, DEPS_Z])
    for _ in range(3):
        a.advance(d)
        b.advance(d * (1 + 1e-6))
    rel = np.abs(a.stress - b.stress).max() / np.abs(a.stress).max()
    assert 0 < rel < 1e-4, rel


@needs_liggghts
def test_error_missing_binary(fresh):
    # the binary is the process engine's (the library engine's counterpart: test_dem_engine.py)
    from multiscale.dem.runner import make_runner
    fresh.params.binary = "/nonexistent/liggghts"
    fresh.runner = make_runner(fresh.params.binary, engine="process")
    with pytest.raises(DEMError, match="apt-get install -y --no-install-recommends liggghts"):
        fresh.probe([0, 0, DEPS_Z])


def test_error_missing_binary_at_prepare(tmp_path):
    from multiscale.dem import engine
    with engine.using("process"), pytest.raises(DEMError, match="not found"):
        DEMCell.prepare(tmp_path / "c", DEMParams(binary="/nonexistent/liggghts"))


@needs_liggghts
def test_error_lost_particles_keeps_state(fresh):
    before = fresh.digest()
    # a time step 100x too large blows the packing apart: grains leave the box -> 'Lost atoms'
    fresh.meta["dt"] *= 100
    with pytest.raises(DEMError, match="(?i)lost") as e:
        fresh.probe([0, 0, -0.05], rate=5.0)   # I = 8e-4: a faster probe is refused as not quasi-static
    assert "in.lmp" in str(e.value) and "log tail" in str(e.value)
    assert fresh.digest() == before


@needs_liggghts
def test_error_liggghts_syntax(fresh, tmp_path, monkeypatch):
    bad = tmp_path / "templates"
    shutil.copytree(deckmod.TEMPLATES, bad)
    text = (bad / "cell.in").read_text().replace("neigh_modify    delay 0", "neigh_modify    delay 0\nbogus_command 1")
    (bad / "cell.in").write_text(text)
    monkeypatch.setattr(deckmod, "TEMPLATES", bad)
    before = fresh.digest()
    with pytest.raises(DEMError, match="Unknown command") as e:
        fresh.probe([0, 0, DEPS_Z])
    assert str(fresh.workdir) in str(e.value)
    assert fresh.digest() == before


@needs_liggghts
def test_error_timeout(fresh):
    before = fresh.digest()
    fresh.runner.timeout = 0.3   # s; the triaxial below needs ~10 s
    with pytest.raises(DEMError, match="timed out"):
        fresh.triaxial(0.05, n_records=5)
    assert fresh.digest() == before


@needs_liggghts
def test_error_nonconverged_servo(fresh):
    before = fresh.digest()
    # a servo that may move only 1e-9 m/s cannot follow a 1e-3 axial strain: stress drifts -> DEMError
    fresh.params.relax_chunks = 1
    fresh.params.kp = 1e-6
    with pytest.raises(DEMError, match="did not converge"):
        fresh.probe([0.0, 0.0, 5 * DEPS_Z], stress_controlled=(True, True, False))
    assert fresh.digest() == before


@needs_liggghts
def test_open_update_params_and_committed_states(cell, tmp_path):
    """DEMCell.open loads, clones or prepares (one call for the scenarios); parameter changes go to
    cell.json at once (update_params) or only inside a block (temporary_params, restored on an error)."""
    a = DEMCell.open(tmp_path / "a", clone_of=cell.workdir)
    assert a.opened == "cloned"
    assert a.restart_path.read_bytes() == cell.restart_path.read_bytes()
    b = DEMCell.open(tmp_path / "a", DEMParams(n_particles=5), seed=99)    # the folder holds a cell: loaded
    assert b.opened == "loaded" and b.params.n_particles == 300
    b.update_params(advance_skip_relax=False, stress_tol=1e-3)
    again = DEMCell.load(tmp_path / "a").params
    assert again.advance_skip_relax is False and again.stress_tol == 1e-3
    with pytest.raises(RuntimeError, match="inside"):
        with b.temporary_params(stress_tol=0.02):
            assert DEMCell.load(tmp_path / "a").params.stress_tol == 1e-3 and b.params.stress_tol == 0.02
            raise RuntimeError("inside")
    assert b.params.stress_tol == 1e-3 and DEMCell.load(tmp_path / "a").params.stress_tol == 1e-3
    with pytest.raises(DEMError, match="unknown DEM cell parameter"):
        b.update_params(stress_tolerance=1e-3)
    st = cell.committed_states()
    assert [s["index"] for s in st] == list(range(cell.meta["state"] + 1)) and st[0]["op"] == "prepare"
    assert [s["index"] for s in a.committed_states()] == [cell.meta["state"]]     # a clone keeps one state
    assert st[-1] == cell.state
