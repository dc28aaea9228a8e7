"""Adaptive DEM cells (mapping "adaptive", multiscale.coupling.adaptive).

Pure grouping rules on synthetic strain histories (no DEM), then small FE runs with 300-grain cells:
on a homogeneous specimen the adaptive mapping is the region mapping exactly (one cell); on a
heterogeneous one tolerance 0 reproduces the per-Gauss-point run (under ``mpirun -n 2`` when
available) and a larger tolerance uses fewer cells. DEM runs are deterministic for a given restart
and deck, so "reproduces" is equality to the round-off of the CSV."""
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from multiscale.coupling.adaptive import ROUND_OFF, AdaptiveGrouping, cluster
from multiscale.loadings import biaxial_loading
from multiscale.output import read_csv

from conftest import ROOT, mpirun_cmd, mpirun_env, run_cli
from test_coupling_fem import SCENARIO as COUPLING_FEM_SCENARIO

A = np.array([1e-4, 1e-4, -1e-3, 0.0, 0.0, 0.0])     # a homogeneous increment (triaxial-like)
B = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1e-3])        # a shear mode, orthogonal to A


def run_histories(g, H):
    """Feed the accumulated strains H (steps, n, 6) to the grouping; labels after each step."""
    out = []
    for Hk in H:
        g.regroup(Hk)
        out.append(g.labels().copy())
    return out


# -- pure grouping ------------------------------------------------------------------------------------
def test_two_points_split_at_the_first_step_beyond_the_tolerance():
    # point 0 follows k*A, point 1 k*A + f_k*B with f growing quadratically. Together the cell follows
    # the mean, so each deviates by |f_k B|/2; the scale is the larger norm, |H_1|.
    steps = 12
    f = 0.02 * np.arange(1, steps + 1) ** 2
    H = np.zeros((steps, 2, 6))
    for k in range(steps):
        H[k, 0] = (k + 1) * A
        H[k, 1] = (k + 1) * A + f[k] * B
    tol = 0.1
    delta = 0.5 * f * np.linalg.norm(B) / np.linalg.norm(H[:, 1], axis=1)
    k_split = int(np.argmax(delta > tol))
    assert 2 < k_split < steps - 1           # the synthetic case really splits mid-way
    g = AdaptiveGrouping(2, tol)
    labels = run_histories(g, H)
    for k in range(steps):
        assert len(set(labels[k])) == (1 if k < k_split else 2), k
    # after the split each cell follows its point from the group's committed path: the inherited
    # deviation is the one of step k_split - 1, exactly, and it does not change afterwards
    inherited = 0.5 * f[k_split - 1] * B
    for p, sign in ((0, 1.0), (1, -1.0)):
        i = g.labels()[p]
        assert np.allclose(g.path[i], H[-1, p] + sign * inherited, rtol=0, atol=1e-15)
    assert np.all(g.deviations() <= tol)


def test_tolerance_zero_gives_one_cell_per_distinct_history():
    # 7 points, 3 distinct histories (point sets {0,3,5}, {1,6}, {2,4}); the second and third separate
    # from the first at steps 2 and 4 and from each other at step 6
    steps, n = 8, 7
    H = np.zeros((steps, n, 6))
    for k in range(steps):
        base = (k + 1) * A
        H[k, [0, 3, 5]] = base
        H[k, [1, 6]] = base + max(0, k - 1) * 1e-5 * B
        H[k, [2, 4]] = base + max(0, k - 1) * 1e-5 * B + max(0, k - 5) * 1e-5 * A
        H[k, [2, 4]] += max(0, k - 3) * 1e-6 * np.roll(B, 1)
    g = AdaptiveGrouping(n, 0.0)
    labels = run_histories(g, H)
    n_groups = [len(set(l)) for l in labels]
    assert n_groups == [1, 1, 2, 2, 3, 3, 3, 3]
    lab = labels[-1]
    assert lab[0] == lab[3] == lab[5] and lab[1] == lab[6] and lab[2] == lab[4]
    assert len({lab[0], lab[1], lab[2]}) == 3
    # identical histories up to round-off still share a cell (ROUND_OFF floor)
    g2 = AdaptiveGrouping(3, 0.0)
    for k in range(steps):
        Hk = np.repeat(((k + 1) * A)[None], 3, axis=0)
        Hk[1] *= 1 + 1e-15
        g2.regroup(Hk)
    assert g2.n_groups == 1 and ROUND_OFF > 1e-15


def test_huge_tolerance_keeps_one_cell_and_no_merging():
    rng = np.random.default_rng(1)
    H = np.cumsum(rng.normal(size=(10, 20, 6)) * 1e-3, axis=0)   # 20 wildly different random walks
    g = AdaptiveGrouping(20, 2.0)   # |H_p - mean H| <= 2 max|H_q|: no deviation can exceed 2
    run_histories(g, H)
    assert g.n_groups == 1
    assert np.allclose(g.path[0], H[-1].mean(axis=0), rtol=1e-12, atol=1e-18)
    # a point that left and came back keeps its own cell (groups never merge)
    H2 = np.zeros((6, 2, 6))
    for k in range(6):
        H2[k, 0] = (k + 1) * A
        H2[k, 1] = (k + 1) * A + (1.0 if k == 2 else 0.0) * B   # 16 % off at step 3 only
    g = AdaptiveGrouping(2, 0.05)
    labels = run_histories(g, H2)
    assert [len(set(l)) for l in labels] == [1, 1, 2, 2, 2, 2]


def test_leavers_form_groups_among_themselves_and_the_snapshot_restores():
    # 6 points: {0,1,2} stay on A; {3,4} leave together along B; {5} leaves along -B
    steps, n = 5, 6
    H = np.zeros((steps, n, 6))
    for k in range(steps):
        H[k] = (k + 1) * A
        H[k, [3, 4]] += k * 0.3 * B          # 3e-4 shear per step
        H[k, 5] -= k * 0.3 * B
    g = AdaptiveGrouping(n, 0.05)
    g.regroup(H[0])
    splits = g.regroup(H[1])
    assert sorted(sorted(s.points.tolist()) for s in splits) == [[3, 4], [5]]
    assert all(s.parent == 0 for s in splits) and sorted(s.child for s in splits) == [1, 2]
    assert g.groups[0].tolist() == [0, 1, 2]
    # each new cell path = the parent's path before the step + its members' mean increment
    for s in splits:
        assert np.allclose(g.path[s.child], H[0, 0] + (H[1, s.points] - H[0, s.points]).mean(0), atol=1e-18)
    st = {k: np.array(v) for k, v in g.state().items()}
    g2 = AdaptiveGrouping.from_state(st)
    for k in range(2, steps):
        assert [s.points.tolist() for s in g.regroup(H[k])] == [s.points.tolist() for s in g2.regroup(H[k])]
    assert np.array_equal(g.labels(), g2.labels()) and np.array_equal(g.path, g2.path)


def test_cluster_partitions_and_fits():
    rng = np.random.default_rng(5)
    X = rng.normal(size=(40, 6)) * 1e-3
    dH = X * 0.5
    thr = 1.5e-3
    parts = cluster(X, dH, thr)
    allp = np.sort(np.concatenate(parts))
    assert np.array_equal(allp, np.arange(40))
    for c in parts:
        if c.size > 1:
            assert np.all(np.linalg.norm(X[c] - dH[c].mean(0), axis=1) <= thr)
    with pytest.raises(ValueError, match="tolerance"):
        AdaptiveGrouping(3, -0.1)
    with pytest.raises(ValueError, match="shape"):
        AdaptiveGrouping(3, 0.1).regroup(np.zeros((2, 6)))



def test_tolerance_key_is_checked():
    from multiscale.constitutive.drucker_prager import DruckerPrager
    from multiscale.coupling.config import DEFAULT_TOLERANCE, read_coupling
    from multiscale.coupling.region_law import DEMRegionLaw
    from multiscale.errors import ScenarioError
    from multiscale.scenario import Table
    model = DruckerPrager(5.6e6, 0.11)

    def law(**keys):
        cfg = read_coupling(Table(keys, "material.band.dem"), "fem", Path("."), regions=("band",))
        return DEMRegionLaw("band", "drucker_prager", model, cfg)

    assert law(mapping="adaptive", tolerance=0.2).tolerance == 0.2
    assert law(mapping="adaptive").tolerance == DEFAULT_TOLERANCE
    with pytest.raises(ScenarioError, match=r"\[material\.band\.dem\] tolerance: only used with mapping"):
        law(mapping="gauss", tolerance=0.1)
    with pytest.raises(ScenarioError, match=r"tolerance"):
        law(mapping="adaptive", tolerance=-0.1)


# -- FE runs with 300-grain cells ---------------------------------------------------------------------
# the homogeneous two-brick scenario of test_coupling_fem, with the whole mapping line (and tolerance) as
# the placeholder
HOMOGENEOUS = COUPLING_FEM_SCENARIO.replace('mapping = "{mapping}"', "{mapping}")
assert "{mapping}" in HOMOGENEOUS

# plane strain, 4 P1 triangles (one Gauss point each, so "gauss" = "element"), rough platens and a top
# that moves sideways as it compresses: the points' strain histories differ, and a stiff continuum
# (E = 30 MPa) yields within the first step, so the cells' friction drives the response
HETEROGENEOUS = """kind = "fem"
[mesh]
type = "rectangle"
lower = [0.0, 0.0]
upper = [1.0, 2.0]
cells = [1, 2]
cell = "triangle"
[material]
model = "drucker_prager"
E = 30e6
nu = 0.11
allow_dilatancy_above_friction = true
[material.dem]
{mapping}
prepared = "{prepared}"
initial_probe = [0.0, -1e-3, 0.0]
stress_axes = ["x"]
""" + biaxial_loading(-0.008, 2, shear=0.004) + """[output]
xdmf = false
"""

RESPONSE = ("stress_ratio", "eps_v", "gamma_p", "mu", "Fy_ymax", "Fx_ymax")


def fem_run(tmp_path, template, name, mapping, cell, mpi=False):
    f = tmp_path / f"{name}.toml"
    f.write_text(template.format(mapping=mapping, prepared=cell.workdir))
    if mpi:
        cmd = mpirun_cmd(2) + [sys.executable, "-m", "multiscale", "run", str(f), "--out", str(tmp_path / name)]
        p = subprocess.run(cmd, cwd=ROOT, env=mpirun_env(), capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stdout + p.stderr
    else:
        run_cli("run", f, "--out", tmp_path / name)
    return read_csv(tmp_path / name / "history.csv"), read_csv(tmp_path / name / "cells" / "all" / "cells.csv")


@pytest.mark.dem
def test_adaptive_equals_region_on_a_homogeneous_test(coupling_cell, tmp_path):
    h_reg, log_reg = fem_run(tmp_path, HOMOGENEOUS, "region", 'mapping = "region"', coupling_cell)
    # tolerance 0: the strictest setting; the 16 points' strains are equal to round-off, so one cell
    h_ad, log_ad = fem_run(tmp_path, HOMOGENEOUS, "adaptive", 'mapping = "adaptive"\ntolerance = 0.0',
                           coupling_cell)
    assert list(log_ad["cells"]) == [1, 1, 1] and list(log_ad["new_cells"]) == [0, 0, 0]
    assert list(log_reg["cells_run"]) == list(log_ad["cells_run"]) == [1, 1, 1]
    for k in ("stress_ratio", "eps_v", "mu", "beta"):
        # the same cell driven by the same quantised increments: identical histories (CSV round-off)
        assert np.array_equal(h_reg[k], h_ad[k]), k
    assert h_ad["stress_ratio"][-1] > 0.05   # the cell's friction really drove the response
    assert len(list((tmp_path / "adaptive" / "cells" / "all" / "rank0").glob("g*"))) == 1


@pytest.mark.dem
def test_adaptive_tolerance_zero_is_gauss_and_a_larger_one_uses_fewer_cells(coupling_cell, tmp_path):
    h_g, log_g = fem_run(tmp_path, HETEROGENEOUS, "gauss", 'mapping = "gauss"', coupling_cell)
    # tolerance 0 under mpirun -n 2 when there is one (the grouping then runs on the gathered histories
    # of both ranks' points, on rank 0), else serially: the same results either way
    mpi = shutil.which("mpirun") is not None
    h_0, log_0 = fem_run(tmp_path, HETEROGENEOUS, "tol0", 'mapping = "adaptive"\ntolerance = 0.0', coupling_cell,
                         mpi=mpi)
    h_m, log_m = fem_run(tmp_path, HETEROGENEOUS, "tol03", 'mapping = "adaptive"\ntolerance = 0.3', coupling_cell)
    assert list(log_g["cells"]) == [4, 4]
    # tolerance 0 splits as the histories separate, never beyond one cell per point
    assert log_0["cells"][-1] > 1 and np.all(np.diff(log_0["cells"]) >= 0) and np.all(log_0["cells"] <= 4)
    assert log_0["cells"][0] < 4 and log_0["cells_run"].sum() < log_g["cells_run"].sum()  # it saved runs
    for k in RESPONSE:
        # every distinct history has its own cell, cloned from a state that equals the gauss cells':
        # the same LIGGGHTS runs on the same restarts, so equal to the CSV's round-off (1e-15 relative)
        assert np.allclose(h_0[k], h_g[k], rtol=1e-12, atol=1e-12 * np.max(np.abs(h_g[k]))), k
    assert log_m["cells"][-1] < log_0["cells"][-1]
    # fewer cells really changed the response (so the equality above is not trivial): the top's shear
    # force differs by more than 1 % of its largest value (26 % measured with one cell)
    dF = np.max(np.abs(h_m["Fx_ymax"] - h_g["Fx_ymax"])) / np.max(np.abs(h_g["Fx_ymax"]))
    assert dF > 0.01


@pytest.mark.dem
def test_adaptive_law_clones_the_committed_state_and_resumes(coupling_cell, tmp_path):
    from multiscale.coupling.law import CellLawConfig, DEMCellLaw
    K, G = 2.3e6, 2.4e6      # the 300-grain cell's elastic constants (as in test_coupling.py)
    cfg = CellLawConfig(model="drucker_prager", elastic=(K, G))

    def make_law(root):
        cell = coupling_cell.clone(root / "g00000")
        return DEMCellLaw(cfg, [cell], [np.arange(2)], 2, initial=(np.full(2, 0.5), np.zeros(2)),
                          grouping=AdaptiveGrouping(2, 0.05))

    def state(k):
        # point 0 in triaxial compression; point 1 the same until step 1, then also sheared laterally
        e = np.zeros((2, 6))
        e[:, 2] = -2e-3 * k
        e[:, :2] = 4e-4 * k
        e[1, 0] += 1e-3 * max(0, k - 1)
        s = np.zeros((2, 6))
        s[:, :3] = -1e5
        s[:, 2] -= 2e4 * k                         # a rising stress ratio and plastic strain: loading,
        return e, s, np.full(2, 1e-4 * k)          # so every cell is probed

    law = make_law(tmp_path / "a")
    fr, di = law.initial(2)
    k0 = law.cells[0].meta["state"]
    fr, di = law.update(*state(1), fr, di)
    assert law.log.n_cells == 1 and law.log.n_new == 0 and law.log.n_probed == 1
    parent_restart = law.cells[0].restart_path.read_bytes()      # committed state after step 1
    fr, di = law.update(*state(2), fr, di)
    # the lateral strain of point 1 (1e-3 against a largest strain of ~4e-3) is beyond 5 %: it got its
    # own cell, a clone of the group cell's state after step 1, then both cells ran step 2
    assert law.log.n_cells == 2 and law.log.n_new == 1 and law.log.n_advanced == 2
    assert [g.tolist() for g in law.groups] == [[0], [1]]
    child = law.cells[1]
    assert (child.workdir / "states" / f"{k0 + 1:04d}.restart").read_bytes() == parent_restart
    assert child.meta["state"] == law.cells[0].meta["state"] == k0 + 2
    assert fr[0] != fr[1]                       # the two cells now give different friction
    law.save(tmp_path / "snap")
    f3, d3 = law.update(*state(3), fr, di)
    # a fresh law (one cell, as at start-up) restored from the snapshot repeats step 3 exactly
    law2 = make_law(tmp_path / "b")
    law2.load(tmp_path / "snap")
    assert len(law2.cells) == 2 and [g.tolist() for g in law2.groups] == [[0], [1]]
    g3, e3 = law2.update(*state(3), fr, di)
    assert np.array_equal(f3, g3) and np.array_equal(d3, e3)
