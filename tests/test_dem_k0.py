"""The anisotropic (K0) preparation of a wall cell (``DEMParams.preparation = "k0"``) and the contact-normal
fabric measure (``measures.contact_fabric``); docs/lab.md, "Anisotropic fabric (K0 preparation)".

SI units, tension positive."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from multiscale.dem import deck, measures as M
from multiscale.dem.cell import DEMCell, K0_LATTICE_ASPECT, make_packing
from multiscale.dem.params import DEMParams
from multiscale.errors import ParameterError, ScenarioError
from multiscale.scenario import Table

HAVE_LIGGGHTS = shutil.which("liggghts") is not None


def test_contact_fabric_closed_forms():
    """F = <n n> of contacts along the axes (I/3, a = 0), all along z (F_zz = 1, a_zz = 15/2 (1 - 1/3) = 5),
    and of normals uniform on the sphere (I/3 within the sampling error: the standard deviation of a mean of
    n_i^2 over N normals is sqrt(4/45 / N) = 9.4e-4 at N = 1e5, the tolerance is 5 of them)."""
    axes = np.vstack([np.eye(3), -2.0 * np.eye(3)])          # sign and length do not matter
    f = M.contact_fabric(axes)
    assert np.allclose(f["F"], np.eye(3) / 3, atol=1e-15) and np.allclose(f["a"], 0, atol=1e-14)
    assert f["count"] == 6
    f = M.contact_fabric([[0, 0, 1e-3], [0, 0, -2e-3]])
    assert f["F"][2, 2] == pytest.approx(1.0, abs=1e-15) and f["a"][2, 2] == pytest.approx(5.0, abs=1e-14)
    assert np.trace(f["deviator"]) == pytest.approx(0.0, abs=1e-15)
    n = np.random.default_rng(3).normal(size=(100_000, 3))
    assert np.allclose(M.contact_fabric(n)["F"], np.eye(3) / 3, atol=5 * np.sqrt(4 / 45 / 1e5))
    with pytest.raises(ValueError, match="at least one contact"):
        M.contact_fabric(np.zeros((0, 3)))


def test_tall_lattice_and_default_unchanged():
    """aspect 1 is the former cube lattice (m = ceil(n^(1/3)) sites a side; the same seeded numbers as its
    formula written out here); a tall lattice has m x m x ceil(n/m^2) sites, m = round((n/aspect)^(1/3)),
    every grain inside it and no two overlapping."""
    n, d0, d1 = 200, 0.8e-3, 1.2e-3
    x, r, lo, hi = make_packing(n, d0, d1, 7)
    rng = np.random.default_rng(7)
    d = rng.uniform(d0, d1, n)
    a, m = 1.1 * d1, 6
    sites = np.array([(i, j, k) for i in range(m) for j in range(m) for k in range(m)], float)
    sites = sites[np.sort(rng.choice(len(sites), n, replace=False))]
    x_ref = (sites + 0.5) * a - 0.5 * m * a + 0.5 * (a - d[:, None]) * rng.uniform(-0.9, 0.9, (n, 3))
    assert np.array_equal(x, x_ref) and np.array_equal(r, 0.5 * d)
    assert np.allclose(hi, 0.5 * m * a) and np.allclose(lo, -hi)
    x, r, lo, hi = make_packing(n, d0, d1, 7, aspect=K0_LATTICE_ASPECT)
    m = round((n / K0_LATTICE_ASPECT) ** (1 / 3))
    assert np.allclose(hi - lo, np.array([m, m, np.ceil(n / m ** 2)]) * a)
    assert np.all(x - r[:, None] >= lo) and np.all(x + r[:, None] <= hi)
    gap = np.linalg.norm(x[:, None] - x[None], axis=-1) - (r[:, None] + r[None]) + np.eye(n)
    assert gap.min() > 0


def test_k0_preparation_refusals():
    """An unknown preparation, and K0 in a periodic box (no walls to hold), are refused before any work,
    naming the key in a scenario."""
    with pytest.raises(ParameterError, match="preparation must be one of"):
        DEMParams(preparation="pluviated").check()
    with pytest.raises(ParameterError, match="needs boundary = 'walls'"):
        DEMParams(preparation="k0", boundary="periodic").check()
    with pytest.raises(ScenarioError, match=r"s\.toml.*preparation"):
        DEMParams.from_table(Table({"preparation": "k0", "boundary": "periodic"}, "cell", "s.toml"))
    assert DEMParams.from_table(Table({"preparation": "k0"}, "cell", "s.toml")).preparation == "k0"
    assert DEMParams().preparation == "isotropic"
    from multiscale.lab.dem_calibrate import parse_cell          # dem-calibrate --cell preparation=k0
    assert parse_cell("preparation=k0") == {"preparation": "k0"}


def test_k0_release_block():
    """The switch from the one-dimensional to the isotropic stage servoes x and y (not z again: its
    controller exists from the start) with the lowered velocity cap, and the equilibrium flag checks all six walls."""
    text = deck.k0_release(2e5, 2.5, 0.05, stress_tol=5e-3, ufr_tol=1e-2, ke_tol=1e-3)
    assert "fix sv_xhi" in text and "fix sv_yhi" in text and "fix sv_zhi" not in text
    assert text.splitlines()[0] == "variable k0vmax equal 0.05"
    conv = [ln for ln in text.splitlines() if ln.startswith("variable conv")][0]
    assert all(f"f_{f}[" in conv for f in deck.FACES)


@pytest.mark.skipif(not HAVE_LIGGGHTS, reason="liggghts not installed")
def test_k0_preparation_runs(tmp_path):
    """A 200-grain K0 preparation (default grains, 100 kPa, about 30 s): during the one-dimensional stage the
    lateral walls stay at the lattice's width and the lateral wall stress ends below the vertical one
    (a packing's K0 is below 1: 0.44-0.51 measured on the 1000-grain calibrated cells, docs/lab.md; the bounds
    0.3-0.95 only say "one-dimensional compaction", not a value), then the committed
    state is isotropic at the confining stress within stress_tol, like an isotropic preparation's."""
    p = DEMParams(n_particles=200, preparation="k0", confining=1e5)
    cell = DEMCell.prepare(tmp_path / "k0", p, seed=1)
    _, _, lo, hi = make_packing(200, p.d_min, p.d_max, 1, aspect=K0_LATTICE_ASPECT)
    text = sorted((tmp_path / "k0").glob("runs/*_prepare/log.lammps"))[0].read_text()
    k = text.find("MULTISCALE convergedK = 1")
    assert k > 0
    th = deck.parse_thermo(text[:k])
    L = M.lengths(th)
    assert np.allclose(L[:, :2], (hi - lo)[:2], rtol=1e-12)        # the lateral walls held
    assert L[-1, 2] < 0.6 * (hi - lo)[2]                            # z compacted (by 2.4 here)
    w = M.wall_stresses(th)["mean"][-1]
    assert w[2] == pytest.approx(-1e5, rel=p.stress_tol)
    assert 0.3 < 0.5 * (w[0] + w[1]) / w[2] < 0.95
    ws = np.asarray(cell.state["wall_stress"])
    assert np.allclose(ws, -1e5, rtol=p.stress_tol)
    assert cell.state["record"]["solid_fraction"] > 0.55
