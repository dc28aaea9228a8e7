"""Periodic orthogonal DEM cell (``DEMParams.boundary = "periodic"``): consolidation, exact box strains,
in-deck stress servo, repeatability, restarts, and the stress measure against the individual contacts.

One 300-grain cell (E = 1e8 Pa, 100 kPa) is prepared once per module (~7 s); every other run is a few
hundred to a few thousand steps. Tolerances are justified next to each assertion.
"""
import json
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from multiscale.dem import DEMCell, DEMParams
from multiscale.errors import DEMError, ScenarioError
from multiscale.scenario import Table

pytestmark = pytest.mark.dem

HAVE_LIGGGHTS = shutil.which("liggghts") is not None
needs_liggghts = pytest.mark.skipif(not HAVE_LIGGGHTS, reason="liggghts binary not installed")

CONFINING = 1e5
DEPS_Z = -1e-3


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    if not HAVE_LIGGGHTS:
        pytest.skip("liggghts binary not installed")
    return DEMCell.prepare(tmp_path_factory.mktemp("dem_periodic") / "cell",
                           DEMParams(n_particles=300, confining=CONFINING, boundary="periodic"), seed=7)


def test_boundary_option_from_table_and_validation(tmp_path):
    assert DEMParams().boundary == "walls"     # default: the wall cell, unchanged
    assert DEMParams.from_table(Table({"boundary": "periodic"}, "cell")).boundary == "periodic"
    with pytest.raises(ScenarioError, match="boundary"):
        DEMParams.from_table(Table({"boundary": "triclinic"}, "cell"))
    with pytest.raises(DEMError, match="boundary"):
        DEMCell.prepare(tmp_path / "bad", DEMParams(boundary="shear"))


@needs_liggghts
def test_consolidation_reaches_target_on_all_axes(cell):
    rec = cell.state["record"]
    assert cell.periodic and rec["n_particles"] == 300
    # the in-deck servo on each box length stops only when every pressure component is within
    # stress_tol (0.5 %) of the target, and the committed record is that last, checked row
    err = np.abs(np.diag(np.array(rec["stress"])) / -CONFINING - 1.0)
    assert np.max(err) < cell.params.stress_tol, err
    # the record's "wall" stress of a periodic cell is the box's normal stress itself
    assert np.allclose(rec["wall_stress"], np.diag(rec["stress"]), rtol=0, atol=0)
    assert rec["ufr"] < cell.params.ufr_tol and rec["ke_ratio"] < cell.params.ke_tol
    # no wall boundary layer: denser than the wall cells (0.59-0.61, docs/dem.md) and below the
    # random-close-packing bound of monodisperse spheres (0.64) plus the polydispersity allowance
    assert 0.62 < rec["solid_fraction"] < 0.66, rec["solid_fraction"]


@needs_liggghts
def test_stress_equals_contact_sum(cell):
    cs = cell.contact_stress()
    a, b = cs["stress_contacts"], cs["stress_pressure"]
    assert cs["n_contacts"] > 300 and cs["n_periodic"] > 0   # contacts across the boundary are included
    # -(1/V) sum_c l (x) f over the dumped contacts (nearest-image branch vectors) and the pair pressure
    # tensor are the same double-precision sum in another order (~1e3 terms of similar size): agree to
    # round-off, 1e-10 of the pressure. LIGGGHTS' off-diagonals are sum l_a f_b for a < b (upper triangle).
    iu = np.triu_indices(3)
    p = -np.trace(b) / 3.0
    assert np.max(np.abs(a[iu] - b[iu])) < 1e-10 * p
    # and the committed stress is that same tensor (read back from the restart: 1e-5, the restart
    # re-evaluation of forces, measured 1e-6 for the wall cell)
    assert np.allclose(np.diag(b), np.diag(cell.stress), rtol=1e-5)


@needs_liggghts
def test_strain_probe_imposes_exact_box_strains(cell):
    before = json.dumps(cell.state, sort_keys=True)
    deps = np.array([2e-4, -1e-4, DEPS_Z])
    rec = cell.probe(deps)
    # fix deform trate: L = L0 exp(rate n dt) with rate = deps / (n dt): exact up to the 15 printed
    # digits of the box bounds (ln of a ratio of numbers known to ~1e-15 relative)
    assert np.max(np.abs(rec["deps"] - deps)) < 1e-12
    assert rec["converged"] and rec["n_move"] > 0
    assert rec["stress"][2, 2] < cell.stress[2, 2]   # compressing z raises the z compression
    assert json.dumps(cell.state, sort_keys=True) == before   # a probe commits nothing


@needs_liggghts
def test_mixed_probe_holds_stress_controlled_axes(cell):
    rec = cell.probe([0.0, 0.0, DEPS_Z], stress_controlled=(True, True, False))
    target = -np.diag(cell.stress)
    # the relaxation ends only when each servo axis is within stress_tol of its target
    sig = -np.diag(rec["stress"])
    assert np.all(np.abs(sig[:2] / target[:2] - 1.0) < cell.params.stress_tol), sig / target
    assert np.max(rec["servo_error"][:2]) < cell.params.stress_tol
    # the strain-controlled axis got exactly its increment; the lateral ones expanded (Poisson effect)
    assert abs(rec["deps"][2] - DEPS_Z) < 1e-12
    assert rec["deps"][0] > 0 and rec["deps"][1] > 0
    # during the motion the proportional servo lags by about (required rate) / (kp vel_max) ~ 1 %
    # (kp = 10, vel_max = 10 rate L); it must never be off by more than the 2 % the driver refuses at
    ser = rec["series"]
    lag = np.max(np.abs(-ser["wall_xx"][1:] / target[0] - 1.0))
    assert lag < 0.02, lag


@needs_liggghts
def test_two_probes_from_the_same_restart_are_identical(cell, tmp_path):
    deps = [0.0, 0.0, DEPS_Z]
    a = cell.probe(deps, stress_controlled=(True, True, False))
    other = cell.clone(tmp_path / "clone")
    b = other.probe(deps, stress_controlled=(True, True, False))
    # the same deck from the same restart on one core: bit-identical (1e-12 as for the wall cell)
    assert np.allclose(a["stress"], b["stress"], rtol=1e-12, atol=0)
    assert np.allclose(a["deps"], b["deps"], rtol=1e-12, atol=0)
    assert a["steps"] == b["steps"]


@needs_liggghts
def test_reload_in_new_process_and_advance_commits(cell, tmp_path):
    c = cell.clone(tmp_path / "adv")
    rec = c.advance([0.0, 0.0, DEPS_Z])
    assert c.meta["state"] == 1 and abs(rec["deps"][2] - DEPS_Z) < 1e-12
    code = textwrap.dedent(f"""
        import json, numpy as np
        from multiscale.dem import DEMCell
        c = DEMCell.load({str(c.workdir)!r})
        r = c.probe([0.0, 0.0, -5e-4])
        print(json.dumps({{"periodic": c.periodic, "state": c.meta["state"], "dz": float(r["deps"][2])}}))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["periodic"] and got["state"] == 1
    assert abs(got["dz"] + 5e-4) < 1e-12


@needs_liggghts
def test_fused_advance_and_probe_matches_separate_calls(cell, tmp_path):
    c1, c2 = cell.clone(tmp_path / "f1"), cell.clone(tmp_path / "f2")
    sc = (True, True, False)
    ra, rp = c1.advance_and_probe([0.0, 0.0, DEPS_Z], [0.0, 0.0, DEPS_Z], sc)
    ra2 = c2.advance([0.0, 0.0, DEPS_Z])
    rp2 = c2.probe([0.0, 0.0, DEPS_Z], sc)
    # the advance part is the same deck as advance(): bit-identical record
    assert np.array_equal(ra["stress"], ra2["stress"])
    # the probe differs only by the restart's round-off amplified by the dynamics (as for the wall cell,
    # tests/test_dem_fused.py: 1e-4)
    assert np.max(np.abs(rp["stress"] - rp2["stress"])) < 1e-4 * CONFINING
    assert abs(rp["beta"] - rp2["beta"]) < 1e-4
    assert np.max(rp["servo_error"][:2]) < cell.params.stress_tol


@needs_liggghts
def test_triaxial_holds_confining_in_periodic_box(cell):
    h = cell.triaxial(0.01, confining=CONFINING, n_records=20)
    # axial strain exactly imposed (trate); lateral stresses held by the servo within its lag (~0.3 %
    # measured at this rate, proportional control) and always below the 2 % refusal limit
    m = h["_meta"]   # n = ceil(strain / rate / dt) steps at the true strain rate: eps = -rate n dt exactly
    assert abs(h["eps_zz"][-1] + m["rate"] * m["steps"] * m["dt"]) < 1e-12
    assert 0.0 <= -h["eps_zz"][-1] - 0.01 < m["rate"] * m["dt"]
    assert max(h["servo_error_x"][1:].max(), h["servo_error_y"][1:].max()) < 0.02
    assert np.all(h["inertial_number"] <= 1e-3)
    # loading: the deviator grows from the isotropic state
    assert h["q"][-1] > 10 * abs(h["q"][0])


@needs_liggghts
def test_nonconverged_box_servo_raises_and_commits_nothing(cell, tmp_path):
    c = cell.clone(tmp_path / "bad_servo")
    before = json.dumps(c.state, sort_keys=True), c.meta["state"]
    # kp = 1e-6: the box servo barely moves, so the lateral stresses rise with the axial compression
    # (Poisson effect, ~5 % for 5e-3) far beyond the 2 % the driver accepts -> DEMError
    c.params.relax_chunks = 1
    c.params.kp = 1e-6
    with pytest.raises(DEMError, match="did not converge"):
        c.probe([0.0, 0.0, 5 * DEPS_Z], stress_controlled=(True, True, False))
    assert (json.dumps(c.state, sort_keys=True), c.meta["state"]) == before
