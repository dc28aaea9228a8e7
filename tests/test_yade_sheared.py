"""The sheared cell in the coupling (multiscale.coupling.sheared_law): a YADE cell given the whole strain
increment by the DEM law, its mixed probe, its commit contract, the region's cell_engine key and the
simple-shear element test.

One 100-grain YADE cell is prepared per module with the shear servo (an isotropic start, about 4 CPU s)
and copied for each test. References: the imposed increment (closed form: the committed cell matrix must
go from h to exp(deps) h, whose log strain is deps), the committed stresses the probe must hold, the
digest of the committed files (unchanged by a failure), the invariants of the probe's stress.
"""
import shutil
from pathlib import Path

import numpy as np
import pytest

from multiscale.constitutive.tensors import from_mandel, to_mandel
from multiscale.coupling.law import CellLawConfig
from multiscale.coupling.sheared_law import ShearedCellLaw, log_strain, stretch_gradient
from multiscale.errors import DEMError

pytestmark = pytest.mark.dem

#: a Mandel increment with all six strain components, up to 1e-3
DEPS = to_mandel(np.array([[-1.0e-3, 2.5e-4, -1.5e-4],
                           [2.5e-4, 4.0e-4, 2.0e-4],
                           [-1.5e-4, 2.0e-4, 3.0e-4]]))
K0, G0 = 4.0e7, 3.0e7   # continuum moduli of the law (the plastic split; not the cell's)


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    if shutil.which("yade") is None:
        pytest.skip("yade not installed (tools/setup.sh installs yade python3-yade)")
    from multiscale.yade import YadeCell, YadeParams
    d = tmp_path_factory.mktemp("yshear") / "cell"
    YadeCell.prepare(d, YadeParams(n_particles=100, confining=1.0e5, prep_shear_servo=True), seed=1)
    return d


@pytest.fixture
def cell(prepared, tmp_path):
    from multiscale.yade import YadeCell
    shutil.copytree(prepared, tmp_path / "cell")
    return YadeCell.load(tmp_path / "cell")


def _law(cell, **kw):
    cfg = CellLawConfig(model="drucker_prager", elastic=(K0, G0), **kw)
    return ShearedCellLaw(cfg, [cell], [np.arange(1)], 1, initial=(0.5, 0.0))


def test_law_imposes_the_whole_increment_and_probe_holds_its_stresses(cell):
    law = _law(cell, stress_axes=("x", "y"))
    sig = np.array([[-1e5, -1e5, -1e5, 0, 0, 0]])
    f, d = law.update(DEPS[None], sig, np.array([1e-4]), np.array([0.5]), np.array([0.0]))
    st = cell.state
    assert cell.meta["state"] == 1 and st["op"] == "advance"
    # advance: the cell matrix went to (I + H) h with H = exp(deps) - I (quantized at 1e-12 of the largest
    # entry); measured from the committed matrices: 4.6e-14 (round-off n eps of the cell matrix over ~400
    # forward-Euler steps, ~1e-13); asserted 1e-12 as the slice's test_yade_cell
    H = np.array(st["H"])
    assert np.abs(H - stretch_gradient(DEPS)).max() < 1e-12
    assert np.abs(log_strain(H) - from_mandel(DEPS)).max() < 1e-12
    assert np.abs(H - H.T).max() < 1e-12          # no spin given: a pure stretch
    assert law.log.frame_angles[0] > 10.0         # recorded (the increment's frame is not the cell's)
    # probe: the same H on every component but xx, yy, which held the committed stress within stress_tol
    rec = law.last_probes[0]
    sig_c = cell.stress
    for i in (0, 1):
        assert abs(rec["stress_raw"][i, i] / sig_c[i, i] - 1.0) <= cell.params.stress_tol * (1 + 1e-9)
    Hp, Hi = np.asarray(rec["H"]), np.asarray(rec["H_imposed"])
    # the strain-controlled components follow the imposed velocity gradient; the planned path had the
    # imposed diagonal H_ii on the held rows too, so F drifts at second order, dF_ij = L_ik F_kj:
    # |dH_ij| <= |H|max sum_held |Hi_ii - Hp_ii| (the planned minus the actual held strains), and zz (a row
    # without a held component) only through the shear components, at third order (measured 7.4e-8 and
    # 1.0e-12 against bounds of 1.4e-6 and 1.4e-9)
    slip = sum(abs(Hi[i, i] - Hp[i, i]) for i in (0, 1))
    hmax = np.abs(Hi).max()
    off = [(0, 1), (1, 0), (0, 2), (2, 0), (1, 2), (2, 1)]
    assert max(abs(Hp[i, j] - Hi[i, j]) for i, j in off) <= hmax * slip
    assert abs(Hp[2, 2] - Hi[2, 2]) <= hmax ** 2 * slip
    # friction and dilatancy come back from the probe: eta of its full stress (DP, independent)
    from multiscale.constitutive import invariants as inv
    assert f[0] == pytest.approx(inv.eta(to_mandel(np.asarray(rec["stress"]))[None])[0], rel=1e-12)
    assert np.isfinite(d[0])


def test_law_with_the_spin_imposes_the_displacement_gradient(cell):
    # a simple-shear step with dilation: grad du = [[0, dg, 0], [0, dyy, 0], [0, 0, 0]]; deps = sym, W = skew
    dg, dyy = 2e-3, 1e-4
    Hss = np.array([[0.0, dg, 0.0], [0.0, dyy, 0.0], [0.0, 0.0, 0.0]])
    W = 0.5 * (Hss - Hss.T)
    law = ShearedCellLaw(CellLawConfig(model="drucker_prager", elastic=(K0, G0), stress_axes=("y",)), [cell],
                         [np.arange(2)], 2, initial=(0.5, 0.0), spin=lambda: np.stack([W, W]))
    d6 = to_mandel(0.5 * (Hss + Hss.T))
    law.update(np.stack([d6, d6]), np.tile([-1e5, -1e5, -1e5, 0, 0, 0], (2, 1)), np.array([1e-4, 1e-4]),
               np.array([0.5, 0.5]), np.array([0.0, 0.0]))
    # the committed cell matrix went to (I + grad du) h: round-off as above (asserted 1e-12)
    assert np.abs(np.array(cell.state["H"]) - Hss).max() < 1e-12
    rec = law.last_probes[0]     # the probe: xy by the same simple shear, yy held (its H_yy measured)
    assert abs(rec["H"][0, 1] - dg) <= dg * abs(rec["H"][1, 1] - dyy) + 1e-12 and abs(rec["H"][1, 0]) < 1e-12


def test_failed_probe_commits_nothing_and_retry_from_the_committed_state(cell):
    h0, dig = cell.h, cell.digest()
    with pytest.raises(DEMError, match="too large"):
        # the probe (|H|_2 = 1.1, above the kinematics' bound of 1) is refused after the advance ran
        cell.advance_and_probe(stretch_gradient(DEPS), 1.1 * np.eye(3))
    assert cell.digest() == dig and cell.meta["state"] == 0
    a, p = cell.advance_and_probe(stretch_gradient(DEPS), stretch_gradient(DEPS), (False, True, False))
    assert np.abs(np.asarray(a["H"]) - stretch_gradient(DEPS)).max() < 1e-12
    assert np.abs(cell.h - (np.eye(3) + stretch_gradient(DEPS)) @ h0).max() < 1e-12 * np.abs(h0).max()
    # the probe started from the state that was then committed: its servo target is that state's stress
    assert np.asarray(p["stress0"]) == pytest.approx(cell.stress, rel=0, abs=0)


def test_region_with_cell_engine_yade(prepared, tmp_path, capsys):
    from mpi4py import MPI
    from multiscale.constitutive.drucker_prager import DruckerPrager
    from multiscale.coupling.region_law import DEMRegionLaw
    from multiscale.output import read_csv
    from multiscale.scenario import Table
    from multiscale.yade import YadeCell
    from multiscale.coupling.config import read_coupling
    law = DEMRegionLaw("band", "drucker_prager", DruckerPrager(5.6e6, 0.11),
                       read_coupling(Table({"cell_engine": "yade", "mapping": "region", "prepared": str(prepared),
                                            "stress_axes": ["y"], "initial_probe": [0.0, -2e-4, 0.0]},
                                           "material.band.dem"), "fem", Path(".")))
    law.bind(1, tmp_path, MPI.COMM_SELF)
    fr, di = law.initial(2)
    assert isinstance(law.inner, ShearedCellLaw) and isinstance(law.inner.cells[0], YadeCell)
    assert fr.shape == (2,) and np.all(fr > 0)
    # a simple-shear increment at both points: frame angle 45, recorded, no warning (the cell shears)
    d6 = np.zeros(6)
    d6[5] = np.sqrt(2) * 5e-4
    strain = np.stack([d6, d6])
    law.update(strain, np.tile([-1e5, -1e5, -1e5, 0, 0, 0], (2, 1)), np.array([1e-4, 1e-4]), fr, di)
    c = read_csv(tmp_path / "cells" / "band" / "cells.csv")
    assert c["frame_angle_max_deg"][0] == pytest.approx(45.0, abs=1e-6)
    assert "WARNING" not in capsys.readouterr().out
    H = np.array(law.inner.cells[0].state["H"])
    assert np.abs(H - stretch_gradient(d6)).max() < 1e-12


def test_simple_shear_element_test_runs_and_resumes(prepared, tmp_path):
    # two coupled steps of 0.2 % each; the history's imposed path is exact (strain control), sigma_n held
    from multiscale.coupling.simple_shear import run_element_test
    from multiscale.yade import YadeCell
    base = YadeCell.load(prepared)
    h, law = run_element_test(base, tmp_path / "el", "drucker_prager", K0, G0, 1e5, 0.004, 2, progress=False)
    assert list(h["gamma"]) == pytest.approx([0.0, 0.002, 0.004], rel=1e-12, abs=1e-18)
    assert np.allclose(h["sigma_n"], 1e5, rtol=1e-10)
    assert np.all(h["tau_over_sigma_n"][1:] > 0) and np.all(np.isfinite(h["beta"]))
    assert [s["op"] for s in law.cells[0].committed_states()][-2:] == ["advance", "advance"]
    # interrupted after step 1 and resumed: the same history (the same YADE scripts from the same saved
    # states, one thread: bit for bit)
    run_element_test(base, tmp_path / "el2", "drucker_prager", K0, G0, 1e5, 0.004, 2, progress=False, stop_after=1)
    h2, _ = run_element_test(base, tmp_path / "el2", "drucker_prager", K0, G0, 1e5, 0.004, 2, progress=False,
                             resume=True)
    for k in ("gamma", "tau", "sigma_n", "eps_v", "mu", "beta"):
        assert np.array_equal(h[k], h2[k]), k
