"""Coupled FEM-DEM runs on a small cell (300 grains): both modes, upscaled parameters equal to what the
cell reports, resume after an interruption, and the cell pool against a serial run.

DEM runs are deterministic for a given restart file and deck (same binary, one process each), so
"the same" below is exact equality of the parameters, and of the stresses to round-off of the CSV.
"""
import numpy as np
import pytest

from multiscale.constitutive import invariants as inv
from multiscale.constitutive.drucker_prager import DruckerPrager
from multiscale.constitutive.elasticity import Elasticity
from multiscale.constitutive.tensors import to_mandel
from multiscale.coupling.law import CellLawConfig, DEMCellLaw, principal_frame
from multiscale.coupling.run import run_steps
from multiscale.coupling.upscaling import plastic_increments
from multiscale.material_point import MaterialPoint

pytestmark = pytest.mark.dem

K, G = 2.3e6, 2.4e6
E = Elasticity.from_bulk_shear(K, G).E
NU = Elasticity.from_bulk_shear(K, G).nu
STEPS, AXIAL = 4, -0.008


def row(k, mp, fr, di):
    return {"step": k, "eps_zz": mp.eps[0, 2], "eps_v": mp.eps[0, :3].sum(),
            "stress_ratio": inv.stress_ratio(mp.sig)[0], "mu": fr[0], "beta": di[0]}


def coupled(cell, out, mode, steps=STEPS, stop_after=None, resume=False, crit=1.0):
    model = DruckerPrager(E, NU, allow_dilatancy_above_friction=True)
    cfg = CellLawConfig(model="drucker_prager", mode=mode, critical_friction=crit, elastic=(K, G))
    law = DEMCellLaw(cfg, [cell], [np.array([0])], 1)
    if not resume:
        law.initial_from_probe([0.0, 0.0, AXIAL / steps])
    mp = MaterialPoint(model, "triaxial_compression", 1e5, AXIAL, steps)
    h = run_steps(mp, law, steps, out, row, resume=resume, stop_after=stop_after, progress=False)
    return h, law


def test_principal_frame_keeps_coaxial_axes_and_diagonalises():
    v, V = principal_frame(np.array([1e-4, 2e-4, -1e-3, 0, 0, 0]))
    assert np.allclose(v, [1e-4, 2e-4, -1e-3]) and np.allclose(V, np.eye(3))
    rng = np.random.default_rng(0)
    d = rng.normal(size=6) * 1e-3
    v, V = principal_frame(d)
    from multiscale.constitutive.tensors import from_mandel
    assert np.allclose(V.T @ from_mandel(d) @ V, np.diag(v), atol=1e-15)


@pytest.mark.parametrize("mode", ["independent", "stress_dilatancy"])
def test_both_modes_run_and_parameters_are_what_the_cell_reports(coupling_cell, tmp_path, mode):
    cell = coupling_cell.clone(tmp_path / "cell")
    s0 = cell.meta["state"]
    h, law = coupled(cell, tmp_path / "out", mode)
    assert len(h["step"]) == STEPS + 1 and np.all(np.isfinite(h["stress_ratio"]))
    probed = [(k, r) for k, recs in enumerate(law.records, start=1) for r in recs]
    assert probed, "the loading point must be probed"
    for k, r in probed:
        s6 = to_mandel(np.asarray(r["stress"]))[None]
        if mode == "independent":
            # friction is the eta of the cell's Love-Weber stress, exactly
            assert h["mu"][k] == pytest.approx(inv.eta(s6)[0], rel=1e-12)
        else:
            assert h["mu"][k] == pytest.approx(1.0 + r["beta"], rel=1e-12)
        assert h["beta"][k] == pytest.approx(r["beta"], rel=1e-12)
    # the cell was advanced once per load step (the initial probe commits nothing), by the continuum's
    # converged strain increments: the log strains of its box lengths against eps_zz and the lateral
    # (eps_v - eps_zz)/2 of the history. Measured 1.30-1.37e-9 per step (6.7e-7 of the 2e-3 increment;
    # x and y equal to 3e-15), so 1e-8
    assert cell.meta["state"] == s0 + STEPS
    states = cell.committed_states()[s0:]
    assert [s["op"] for s in states[1:]] == ["advance"] * STEPS
    L = np.array([np.subtract(s["hi"], s["lo"]) for s in states])
    de_cell = np.diff(np.log(L), axis=0)
    de_fe = np.diff(np.stack([(h["eps_v"] - h["eps_zz"]) / 2] * 2 + [h["eps_zz"]], -1), axis=0)
    assert np.allclose(de_cell, de_fe, rtol=0, atol=1e-8)


def test_plastic_dilatancy_split_closed_form():
    # an increment that is exactly elastic has no plastic part
    de = np.array([1e-4, 1e-4, -1e-3])
    m = (K + 4 * G / 3) * de[2] + (K - 2 * G / 3) * 2e-4
    sxx = (K - 2 * G / 3) * (de[2] + 1e-4) + (K + 4 * G / 3) * 1e-4
    ds = np.diag([sxx, sxx, m])
    evp, esp, es = plastic_increments(de, ds, K, G)
    assert abs(evp) < 1e-15 and esp < 1e-15 and es > 0


def test_resume_after_interruption_gives_the_same_run(coupling_cell, tmp_path):
    full, _ = coupled(coupling_cell.clone(tmp_path / "a" / "cell"), tmp_path / "a", "independent")
    cb = coupling_cell.clone(tmp_path / "b" / "cell")
    coupled(cb, tmp_path / "b", "independent", stop_after=2)          # "killed" after step 2
    from multiscale.dem.cell import DEMCell
    cb2 = DEMCell.load(tmp_path / "b" / "cell")
    resumed, _ = coupled(cb2, tmp_path / "b", "independent", resume=True)
    for k in ("stress_ratio", "eps_v", "mu", "beta"):
        assert np.array_equal(full[k], resumed[k]), k


def test_pool_and_serial_agree(coupling_cell, tmp_path):
    # two points with different strain histories, each with its own cell
    strain = np.zeros((2, 6)); strain[:, 2] = [-2e-3, -1e-3]; strain[:, :2] = [[3e-4], [1.5e-4]]
    stress = np.zeros((2, 6)); stress[:, :3] = -1e5; stress[:, 2] = [-1.1e5, -1.05e5]
    res = []
    for w, name in ((1, "serial"), (2, "pool")):
        cells = [coupling_cell.clone(tmp_path / name / f"c{i}") for i in range(2)]
        cfg = CellLawConfig(model="drucker_prager", elastic=(K, G), workers=w)
        law = DEMCellLaw(cfg, cells, [np.array([0]), np.array([1])], 2, initial=(0.5, 0.0))
        res.append(law.update(strain, stress, np.array([1e-4, 1e-4]), np.full(2, 0.5), np.zeros(2)))
    assert np.array_equal(res[0][0], res[1][0]) and np.array_equal(res[0][1], res[1][1])
    assert res[0][0][0] != res[0][0][1]  # the two cells really differ


def test_brick_equals_material_point_when_coupled(coupling_cell, tmp_path):
    # one 8-node brick served by one shared cell: the same coupled history as the material point
    from multiscale.coupling.steppers import triaxial_brick
    res = {}
    for name in ("point", "brick"):
        cell = coupling_cell.clone(tmp_path / name / "cell")
        model = DruckerPrager(E, NU, allow_dilatancy_above_friction=True)
        cfg = CellLawConfig(model="drucker_prager", elastic=(K, G))
        st = (MaterialPoint(model, "triaxial_compression", 1e5, AXIAL, 3) if name == "point"
              else triaxial_brick(model, 1e5, AXIAL, 3))
        law = DEMCellLaw(cfg, [cell], [np.arange(st.n_points)], st.n_points)
        law.initial_from_probe([0.0, 0.0, AXIAL / 3])
        res[name] = run_steps(st, law, 3, tmp_path / name, row, progress=False)
    for k in ("stress_ratio", "eps_v", "mu", "beta"):
        assert np.allclose(res["brick"][k], res["point"][k], rtol=1e-9, atol=1e-12), k


def test_triaxial_scenario_refuses_to_overwrite_a_previous_run(tmp_path):
    """Running the section 5.2 scenario into a folder that holds a run (without --resume) must stop
    before any DEM work instead of silently mixing the old prepared cell / DNS with new settings."""
    from multiscale.errors import ScenarioError
    from multiscale.runners import runner
    from multiscale.scenario import load
    f = tmp_path / "s.toml"
    f.write_text('kind = "dem_multiscale_triaxial"\n[cell]\nn_particles = 300\n')
    out = tmp_path / "out"
    (out / "dns").mkdir(parents=True)
    with pytest.raises(ScenarioError, match="--resume"):
        runner("dem_multiscale_triaxial")(load(f), out)
    assert not (out / "prepared").exists()


def test_cell_parameters_the_return_map_refuses_are_not_passed_on():
    """A cell's contractive beta can be so negative that Drucker-Prager's consistency denominator
    3G + K eta beta is <= 0 (the biaxial scene stopped on it at 7.67 %); DEMCellLaw keeps the points'
    previous parameters then. Reference: the return map itself, which raises for exactly those pairs."""
    from multiscale.errors import ParameterError
    E, nu = 40e6, 0.2
    model = DruckerPrager(E, nu, allow_dilatancy_above_friction=True)
    K, G = model.elastic.K, model.elastic.G
    law = DEMCellLaw.__new__(DEMCellLaw)
    law.cfg = CellLawConfig(model="drucker_prager", elastic=(K, G))
    sig = np.array([[-1e5, -1e5, -2e5, 0.0, 0.0, 0.0]])
    deps = np.array([[0.0, 0.0, -1e-3, 0.0, 0.0, 0.0]])
    b_crit = -3.0 * G / K        # at eta = 1: A = 0
    for eta, beta in [(1.0, 0.3), (1.0, -0.5), (1.0, b_crit * 0.999), (1.0, b_crit * 1.001), (0.8, -4.0),
                      (1.2, -4.0), (0.5, b_crit * 2.5)]:
        try:
            model.integrate(sig, deps, np.array([eta]), np.array([beta]), tangent=False)
            accepted = True
        except ParameterError:
            accepted = False
        assert law._admissible(eta, beta) == accepted, (eta, beta)
    assert not law._admissible(1.0, b_crit * 1.001) and law._admissible(1.0, b_crit * 0.999)
    law.cfg = CellLawConfig(model="matsuoka_nakai", elastic=(K, G))
    assert law._admissible(1.0, -10.0)            # only Drucker-Prager has this bound
