"""The prescribed shear band with sheared YADE cells (kind shear_band, ``[dem] cell_engine = "yade"``;
issue 16 section 1, multiscale.shear_band.dem_source).

Reading (no DEM run): the key is accepted in ``[dem]`` and handed to both regions; what YADE cells cannot
honour is refused by name before anything runs (no output folder is made).

One reduced run (the demo of tests/demo_reductions.py with 100-grain YADE cells, 2 load steps of 1e-3,
rough platens, no grains table, no tables reference; about 90 s wall): the base cell is a consolidated
YADE cell, every cell committed one state per step, and the first step's increment of each cell is the
continuum's: its committed cell matrices give ``H = exp(deps) - I`` of its points' mean converged
strain (the shear component eps_xy included, which a principal-axis cell does not get), with the
plane-strain components zz, xz, yz zero, and its probe held xx at the committed stress. The run is
rerun with ``--resume`` (this kind reruns from the start, reusing the consolidated base cell): the
history is the same bit for bit.

The same reduced run with ``cell_kinematics = "principal"`` (the YADE cells driven as LIGGGHTS cells, for
the frame error alone; about 90 s wall more): every cell's committed displacement gradient is diagonal
and its log strains are the principal values of its points' mean strain increment in the matched axes
(``principal_frame``), while the default run's cells got the shear; the frame angle is recorded per
region and step as for LIGGGHTS cells. ``cell_kinematics`` is refused by name with LIGGGHTS cells,
before any work.
"""
import json
import re
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from multiscale.errors import ScenarioError
from multiscale.output import read_csv
from multiscale.scenario import Table

sys.path.insert(0, str(Path(__file__).resolve().parent))
from demo_reductions import reduced  # noqa: E402

SA, SL = -210e3, -105e3


def _source(data, base=Path(".")):
    from multiscale.shear_band.dem_source import DEMSource
    return DEMSource.from_table(Table(dict(data), "dem", "s.toml"), base, SL)


def test_cell_engine_is_read_for_both_regions(tmp_path):
    assert _source({}).cell_engine == "liggghts"               # the default
    assert _source({}).cell_kinematics is None                 # LIGGGHTS cells: principal values, no key
    src = _source({"cell_engine": "yade"})
    assert src.cell_engine == "yade" and src.cell_kinematics == "full"   # the default for YADE cells
    for tag in (1, 0):
        cfg = src.region_config(tag, tmp_path)
        assert cfg.cell_engine == "yade" and cfg.stress_axes == ("x",)
        assert cfg.mapping == ("element" if tag == 1 else "region")
    for kin in ("full", "principal"):
        src = _source({"cell_engine": "yade", "cell_kinematics": kin})
        assert all(src.region_config(tag, tmp_path).cell_kinematics == kin for tag in (1, 0))


@pytest.mark.parametrize("cell_engine", ["yade", "liggghts"])
def test_the_base_cell_is_made_on_the_dem_engine(cell_engine, tmp_path, monkeypatch):
    # [dem] engine = "process" held only from the region laws on: the base cell (prepare, consolidation)
    # ran on the default engine before (found by benchmarks/bench_yade_worker.py band); no DEM run here
    from multiscale.coupling.sheared_law import CellEngine
    from multiscale.dem import engine
    from multiscale.shear_band.dem_source import base_cell
    seen = []

    def stop(self, *a, **kw):
        seen.append(engine.settings.engine)
        raise RuntimeError("stop before any DEM run")
    monkeypatch.setattr(CellEngine, "open", stop)
    for name in ("process", "library"):
        with engine.using("library" if name == "process" else "process"):
            with pytest.raises(RuntimeError, match="stop before"):
                base_cell(_source({"cell_engine": cell_engine, "engine": name}), tmp_path / "base", SA, SL)
    assert seen == ["process", "library"]


def test_the_kinematics_choose_the_law():
    from multiscale.coupling.law import DEMCellLaw
    from multiscale.coupling.sheared_law import CellEngine, PrincipalShearedCellLaw, ShearedCellLaw
    assert CellEngine("liggghts").law is DEMCellLaw and CellEngine("liggghts").kinematics == "principal"
    assert CellEngine("yade").law is ShearedCellLaw and not ShearedCellLaw.principal_only
    assert CellEngine("yade", "principal").law is PrincipalShearedCellLaw and PrincipalShearedCellLaw.principal_only
    assert CellEngine("yade", "principal").label == "yade, principal-only" and CellEngine("yade").label == "yade"


def test_principal_kinematics_is_the_liggghts_cells_increment():
    """No DEM: the increment a principal-only YADE cell is given, against a LIGGGHTS cell's (the same
    values, principal_frame quantized) and an independent eigen-decomposition of a sheared increment."""
    from multiscale.constitutive.tensors import to_mandel
    from multiscale.coupling.law import DEMCellLaw
    from multiscale.coupling.sheared_law import PrincipalShearedCellLaw
    e = np.array([[-0.4e-3, 0.3e-3, 0.0], [0.3e-3, -1.0e-3, 0.0], [0.0, 0.0, 0.0]])
    d6 = to_mandel(e)
    H = PrincipalShearedCellLaw._cell_increment(None, d6, [0])
    v = DEMCellLaw._cell_increment(None, d6, [0])
    assert np.array_equal(H, np.diag(np.expm1(v)))            # diagonal: no shear, in the cell's fixed axes
    # closed form of the x-y block: mean -0.7e-3, radius sqrt(0.3^2 + 0.3^2) e-3; y (the shortened
    # axis) takes the smaller value; 5e-15 = half the quantization step (12 significant digits of the
    # largest value, 1.1e-3: a step of 1e-14); expm1/log1p add ~1e-19
    r = np.hypot(0.3e-3, 0.3e-3)
    assert np.allclose(np.log1p(np.diag(H)), [-0.7e-3 + r, -0.7e-3 - r, 0.0], rtol=0, atol=5e-15)


@pytest.mark.parametrize("keys, match", [
    ({"cell_engine": "lammps"}, r"s\.toml: \[dem\] cell_engine"),
    ({"cell_engine": "yade", "grains": {"cells": ["band:0"]}}, r"\[dem\] grains: .*LIGGGHTS cells only"),
    ({"cell_engine": "yade", "moduli": "unloading"}, r"\[dem\] moduli: .*principal-axis compliance"),
    ({"cell_engine": "yade", "on_collapse": "hold"}, r"\[dem\] on_collapse: not a key of kind 'shear_band'"),
    ({"on_collapse": "stop"}, r"\[dem\] on_collapse: not a key of kind 'shear_band'"),
    ({"cell_engine": "yade", "max_holds": 2}, r"\[dem\] max_holds: not a key"),
])
def test_what_yade_cells_refuse_is_named(keys, match):
    with pytest.raises(ScenarioError, match=match):
        _source(keys)


@pytest.mark.parametrize("keys, match", [
    ({"cell_kinematics": "principal"}, r"s\.toml: \[dem\] cell_kinematics: only used with cell_engine = \"yade\""),
    ({"cell_engine": "liggghts", "cell_kinematics": "full"}, r"\[dem\] cell_kinematics: only used with"),
    ({"cell_engine": "yade", "cell_kinematics": "rotating"}, r"\[dem\] cell_kinematics"),
])
def test_cell_kinematics_is_refused_by_name(keys, match):
    with pytest.raises(ScenarioError, match=match):
        _source(keys)


@pytest.mark.parametrize("keys, match", [
    ({"cell_spin": True}, r"s\.toml: \[dem\] cell_spin: only used with cell_engine = \"yade\""),
    ({"cell_engine": "liggghts", "cell_spin": False}, r"\[dem\] cell_spin: only used with cell_engine"),
    ({"cell_engine": "yade", "cell_kinematics": "principal", "cell_spin": True},
     r"\[dem\] cell_spin: only used with cell_kinematics = \"full\""),
    ({"cell_engine": "yade", "cell_spin": 1}, r"\[dem\] cell_spin"),
])
def test_cell_spin_is_refused_by_name(keys, match):
    with pytest.raises(ScenarioError, match=match):
        _source(keys)


def test_cell_spin_is_read_for_both_regions(tmp_path):
    assert not _source({}).cell_spin and not _source({"cell_engine": "yade"}).cell_spin   # the default
    src = _source({"cell_engine": "yade", "cell_spin": True})
    assert src.cell_spin and all(src.region_config(tag, tmp_path).cell_spin for tag in (1, 0))


def test_cell_spin_with_liggghts_is_refused_before_any_work(tmp_path):
    from multiscale.scenario import load
    from multiscale.scenarios.shear_band import run_scenario
    f = reduced("shear_band_dem", tmp_path)
    f.write_text(f.read_text().replace("[dem]\n", "[dem]\ncell_spin = true\n", 1))
    with pytest.raises(ScenarioError, match=r"\[dem\] cell_spin: only used with cell_engine"):
        run_scenario(load(f), tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_cell_kinematics_is_refused_for_liggghts_in_the_fem_kind():
    from multiscale.coupling.config import read_coupling
    t = Table({"cell_kinematics": "principal"}, "material.band.dem", "f.toml")
    with pytest.raises(ScenarioError, match=r"f\.toml: \[material\.band\.dem\] cell_kinematics: only used"):
        read_coupling(t, "fem")


def test_cell_kinematics_with_liggghts_is_refused_before_any_work(tmp_path):
    from multiscale.scenario import load
    from multiscale.scenarios.shear_band import run_scenario
    f = reduced("shear_band_dem", tmp_path)
    f.write_text(f.read_text().replace("[dem]\n", '[dem]\ncell_kinematics = "principal"\n', 1))
    with pytest.raises(ScenarioError, match=r"\[dem\] cell_kinematics: only used with cell_engine"):
        run_scenario(load(f), tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_a_liggghts_folder_is_no_prepared_yade_cell(tmp_path):
    d = tmp_path / "cell"
    d.mkdir()
    (d / "cell.json").write_text(json.dumps({"params": {}, "meta": {"engine": "liggghts"}}))
    with pytest.raises(ScenarioError, match=r"\[dem\] prepared: .*not a YADE cell"):
        _source({"cell_engine": "yade", "prepared": str(d)})


def test_refused_before_any_work(tmp_path):
    """Through the scenario runner: the error comes from reading, before the output folder exists."""
    from multiscale.scenario import load
    from multiscale.scenarios.shear_band import run_scenario
    f = reduced("shear_band_dem", tmp_path)          # it has a [dem.grains] table
    f.write_text(f.read_text().replace("[dem]\n", '[dem]\ncell_engine = "yade"\n', 1))
    with pytest.raises(ScenarioError, match=r"\[dem\] grains"):
        run_scenario(load(f), tmp_path / "out")
    assert not (tmp_path / "out").exists()


# -- one reduced run with YADE cells -------------------------------------------------------------------------

def _scenario(folder: Path, extra: str = "") -> Path:
    f = reduced("shear_band_dem", folder)
    t = f.read_text()
    t, n1 = re.subn(r"(?m)^\[dem\.grains\].*\n^cells = .*\n", "", t)          # refused with YADE cells
    t, n2 = re.subn(r"(?ms)^\[tables\].*?(?=^\[loading\])", "[output]\nxdmf = false\npng = false\n\n", t)
    t, n3 = re.subn(r"(?m)^nu = \"cell\"\n", 'nu = "cell"\ncell_engine = "yade"\n' + extra, t)
    t, n4 = re.subn(r"(?m)^n_particles = 150", "n_particles = 100", t)
    assert (n1, n2, n3, n4) == (1, 1, 1, 1), "the demo changed: update _scenario"
    f.write_text(t)
    return f


def _run_band(tmp_path_factory, name: str, extra: str = "") -> dict:
    if shutil.which("yade") is None:
        pytest.skip("yade not installed (tools/setup.sh installs yade python3-yade)")
    import multiscale.scenarios.shear_band_dem as sbd
    from multiscale.scenario import load
    from multiscale.scenarios.shear_band import run_scenario
    d = tmp_path_factory.mktemp(name)
    f = _scenario(d, extra)
    kept = {}

    def run_meshes(*a, **kw):   # the real one; its region laws are kept for the checks below
        r = real(*a, **kw)
        kept["laws"] = r[2]["20_elements"]
        return r
    real = sbd._run_meshes
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sbd, "_run_meshes", run_meshes)
        summary = run_scenario(load(f), d / "out")
    return {"dir": d, "toml": f, "out": d / "out", "summary": summary, "laws": kept["laws"]}


@pytest.fixture(scope="module")
def band(tmp_path_factory):
    return _run_band(tmp_path_factory, "band_yade")


@pytest.fixture(scope="module")
def band_principal(tmp_path_factory):
    return _run_band(tmp_path_factory, "band_yade_principal", 'cell_kinematics = "principal"\n')


@pytest.fixture(scope="module")
def band_spin(tmp_path_factory):
    return _run_band(tmp_path_factory, "band_yade_spin", "cell_spin = true\n")


@pytest.mark.dem
def test_the_run_uses_consolidated_yade_cells_and_commits_every_step(band):
    from multiscale.yade import YadeCell
    out, s = band["out"], band["summary"]
    assert s["cell_engine"] == "yade"
    run = s["runs"]["20_elements"]
    assert run["cells_per_region"] == {"band": 4, "outside": 1} and not run["stopped"]
    base = YadeCell.load(out / "cells" / "base")
    assert base.meta["engine"] == "yade" and base.params.n_particles == 100
    # consolidated to the specimen's stress (y within the path's 0.5 %, x and z held within 1 %)
    c = read_csv(out / "consolidation.csv")
    assert c["wall_yy"][-1] == pytest.approx(SA, rel=5e-3)
    assert np.allclose(c["wall_xx"], SL, rtol=1e-2) and np.allclose(c["wall_zz"], SL, rtol=1e-2)
    k0 = base.meta["state"]
    h = read_csv(out / "history_20_elements.csv")
    assert h["step"].size == 3 and np.all(np.isfinite(h["stress_ratio"]))
    cells = sorted((out / "20_elements" / "cells").glob("*/rank0/g*"))
    assert len(cells) == 5
    for wd in cells:
        cell = YadeCell.load(wd)
        assert cell.meta["state"] == k0 + 2                       # one committed advance per step
        sts = cell.committed_states()      # the base cell's consolidated state (copied), then the steps'
        assert [st["index"] for st in sts] == [k0, k0 + 1, k0 + 2]
        assert [st["op"] for st in sts[1:]] == ["advance", "advance"]
    # the regions' sheared cells record the frame angle and never warn
    for region in ("band", "outside"):
        cc = read_csv(out / "20_elements" / "cells" / region / "cells.csv")
        assert cc["update"].size == 2 and np.all(np.isfinite(cc["frame_angle_max_deg"]))


@pytest.mark.dem
def test_first_step_cells_get_the_continuums_whole_increment(band):
    """Cell state k0 + 1 (the first step): H measured from its committed cell matrices against
    stretch_gradient of its points' mean converged strain, the continuum's (the strain starts at 0, so
    step 1's strain is its increment). Quantized at 1e-12 of the largest entry and round-off of the
    cell matrix over the motion: 1e-12 absolute for entries ~1e-3 (test_yade_sheared measures 5e-14)."""
    from multiscale.constitutive.tensors import from_mandel
    from multiscale.coupling.sheared_law import stretch_gradient
    from multiscale.yade import YadeCell
    laws = band["laws"]
    shear = []
    for tag in (1, 0):
        law = laws[tag]
        first = law.steps[1]["strain_mean"]
        assert len(first) == len(law.inner.cells)
        for cell, e6 in zip(law.inner.cells, first):
            cell = YadeCell.load(cell.workdir)
            st = cell.state_json(cell.meta["state"] - 1)            # the first step's state
            H = np.asarray(st["H"], float)
            e = from_mandel(np.asarray(e6, float))
            assert np.abs(H - stretch_gradient(e6)).max() < 1e-12
            # plane strain: zz, xz, yz of the continuum are 0, and so are the cell's
            assert abs(e[2, 2]) < 1e-15 and np.abs(H[2]).max() < 1e-12 and np.abs(H[:, 2]).max() < 1e-12
            # the shear entry is the continuum's eps_xy to second order (H = e + e^2/2 + ...): |dH_xy| <=
            # |e_xy| max|e| (measured 4.3e-4 relative against max|e| = 1e-3)
            assert H[0, 1] == pytest.approx(e[0, 1], rel=np.abs(e).max())
            shear.append(abs(e[0, 1]) / np.abs(e).max())
    # the rough platens shear the specimen: every cell got a shear component (measured 0.1-0.3 % of its
    # largest strain; a principal-axis cell would have got the principal values only)
    assert min(shear) > 1e-4


@pytest.mark.dem
def test_the_probe_held_xx_and_kept_the_plane_strain(band):
    law = band["laws"][1].inner
    for i, cell in enumerate(law.cells):
        rec = law.last_probes[i]
        assert list(rec["stress_controlled"]) == [True, False, False]
        sig_c = np.asarray(rec["stress0"], float)
        assert abs(rec["stress_raw"][0][0] / sig_c[0, 0] - 1.0) <= max(5 * cell.params.stress_tol, 0.02)
        Hi = np.asarray(rec["H_imposed"], float)
        assert np.abs(Hi[2]).max() == 0.0 and np.abs(Hi[:, 2]).max() == 0.0


@pytest.mark.dem
def test_resume_reruns_from_the_consolidated_base_cell_bit_for_bit(band):
    """``--resume`` on this kind (no checkpoints) reruns the band in the same folder: the consolidated
    base cell is reused (no preparation, no consolidation), the region cells start again from clones
    of it, and the history is the same bit for bit but for the measured times (dem_wall_s, dem_cpu_s)."""
    from conftest import run_cli
    out = band["out"]
    before = read_csv(out / "history_20_elements.csv")
    p = run_cli("run", band["toml"], "--resume", out)
    assert "reruns the band from the start" in p.stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["base_cell"].get("reused") is True and s["base_cell"]["consolidation_advances"] == 0
    after = read_csv(out / "history_20_elements.csv")
    assert sorted(after) == sorted(before)
    for k in before:
        if k not in ("dem_wall_s", "dem_cpu_s"):
            assert np.array_equal(np.asarray(after[k]), np.asarray(before[k])), k


# -- the same reduced run with principal-only YADE cells ------------------------------------------------------

def _first_step_cells(b):
    """(law, [(cell, mean strain Mandel 6 of its points, committed H of its first step)]) per region."""
    from multiscale.yade import YadeCell
    out = {}
    for tag in (1, 0):
        law = b["laws"][tag]
        first = law.steps[1]["strain_mean"]
        assert len(first) == len(law.inner.cells)
        rows = []
        for cell, e6 in zip(law.inner.cells, first):
            cell = YadeCell.load(cell.workdir)
            rows.append((e6, np.asarray(cell.state_json(cell.meta["state"] - 1)["H"], float)))
        out[tag] = (law, rows)
    return out


@pytest.mark.dem
def test_principal_cells_get_a_diagonal_gradient_of_the_principal_values(band_principal):
    """Cell state k0 + 1 (the first step, whose strain is its increment): H measured from the committed
    cell matrices is diagonal and ``log1p(diag H)`` are the principal values of the points' mean
    converged strain in the matched axes (principal_frame, the LIGGGHTS cell's). 1e-12 absolute: the
    values are quantized to 12 significant digits of the largest (~1e-3: within 5e-15) and the cell matrix's round-off over
    the motion is 5e-14 (measured in test_yade_sheared), both well below it; the shear a full cell gets
    here is >= 1e-4 x 1e-3 = 1e-7 (test_first_step_cells_get_the_continuums_whole_increment), far above."""
    from multiscale.coupling.law import principal_frame
    from multiscale.coupling.sheared_law import PrincipalShearedCellLaw
    s = band_principal["summary"]
    assert s["cell_engine"] == "yade" and s["cell_kinematics"] == "principal"
    assert not s["runs"]["20_elements"]["stopped"]
    for tag, (law, rows) in _first_step_cells(band_principal).items():
        assert type(law.inner) is PrincipalShearedCellLaw
        for e6, H in rows:
            vals, _ = principal_frame(np.asarray(e6, float))
            assert np.abs(H - np.diag(np.diag(H))).max() < 1e-12      # no shear, no spin
            assert np.abs(np.log1p(np.diag(H)) - vals).max() < 1e-12
            assert abs(vals[2]) < 1e-15                                # plane strain: z stays principal, 0


@pytest.mark.dem
def test_principal_and_full_cells_differ_by_the_shear_only(band, band_principal):
    """Same packing (the consolidated base cells are equal), same first continuum increment (the initial
    parameters are the same probe of the same cell); the full cells get the shear eps_xy, the
    principal-only ones the principal values of the same increment."""
    from multiscale.constitutive.tensors import from_mandel
    from multiscale.coupling.law import principal_frame
    from multiscale.yade import YadeCell
    b_full = YadeCell.load(band["out"] / "cells" / "base")
    b_prin = YadeCell.load(band_principal["out"] / "cells" / "base")
    assert np.array_equal(np.asarray(b_full.state["h"]), np.asarray(b_prin.state["h"]))
    assert np.array_equal(np.asarray(b_full.state["stress"]), np.asarray(b_prin.state["stress"]))
    full, prin = _first_step_cells(band), _first_step_cells(band_principal)
    for tag in (1, 0):
        for (e6_f, H_f), (e6_p, H_p) in zip(full[tag][1], prin[tag][1]):
            assert np.array_equal(e6_f, e6_p)                   # step 1 starts from the same parameters
            e = from_mandel(np.asarray(e6_f, float))
            assert abs(H_f[0, 1]) > 1e-4 * np.abs(e).max() and H_p[0, 1] == pytest.approx(0.0, abs=1e-12)
            # the two increments share their invariants: the principal values (1e-12, as above)
            assert np.allclose(np.sort(np.linalg.eigvalsh(0.5 * (H_f + H_f.T))),
                               np.sort(np.expm1(principal_frame(np.asarray(e6_f, float))[0])), rtol=0, atol=1e-12)


@pytest.mark.dem
def test_principal_cells_record_the_frame_angle_as_liggghts_cells(band_principal):
    """cells.csv holds per region and update the largest and mean frame angle of the cells' increments
    (the LIGGGHTS path's columns), recomputed here from the laws' per-cell mean strains."""
    from multiscale.coupling.frame import frame_angles
    out = band_principal["out"] / "20_elements" / "cells"
    for tag, region in ((1, "band"), (0, "outside")):
        law = band_principal["laws"][tag]
        cc = read_csv(out / region / "cells.csv")
        assert cc["update"].size == 2
        prev = np.zeros_like(np.asarray(law.steps[1]["strain_mean"], float))
        for k in (1, 2):
            now = np.asarray(law.steps[k]["strain_mean"], float)
            ang = frame_angles(now - prev)
            prev = now
            assert cc["frame_angle_max_deg"][k - 1] == pytest.approx(ang.max(), abs=1e-9)
            assert cc["frame_angle_mean_deg"][k - 1] == pytest.approx(ang.mean(), abs=1e-9)
        assert "cells: yade, principal-only" in (out / region / "cells.csv").read_text()


# -- the same reduced run with the spin -----------------------------------------------------------------------

@pytest.mark.dem
def test_spin_cells_get_their_points_mean_displacement_gradient(band, band_spin):
    """``cell_spin = true``: cell state k0 + 1 (the first step, whose strain is its increment) has, from its
    committed cell matrices, ``H = e + W``: its points' mean converged strain ``e`` plus their mean spin
    ``W = skew(grad du)`` from the FE problem (the small-strain displacement gradient, as
    ShearedCellLaw(spin=) gives the simple-shear element), to 1e-12 (quantization 1e-12 relative of ~1e-3,
    cell-matrix round-off 5e-14 measured in test_yade_sheared). Plane strain: W has W_xy = -W_yx only. The
    spin is no round-off: |W_xy| > 1e-7, 1e5 times the tolerance (measured 7.7e-7 to 8.6e-6 in the band,
    3.5e-6 outside: 0.1-0.9 % of the largest strain in this first step of the reduced run), so dropping it
    would fail the 1e-12 check. Same packing and same first continuum increment as the default run (bit for
    bit): only what the cells get differs."""
    from multiscale.constitutive.tensors import from_mandel
    s = band_spin["summary"]
    assert s["cell_engine"] == "yade" and s["cell_kinematics"] == "full" and s["cell_spin"] is True
    assert band["summary"]["cell_spin"] is False
    assert not s["runs"]["20_elements"]["stopped"]
    full, spin = _first_step_cells(band), _first_step_cells(band_spin)
    rel = []
    for tag, (law, rows) in spin.items():
        assert law.inner.spin is not None
        Wm = np.asarray(law.steps[1]["spin_mean"], float)
        assert Wm.shape == (len(rows), 3, 3)
        for (e6, H), W, (e6_f, _) in zip(rows, Wm, full[tag][1]):
            assert np.array_equal(e6, e6_f)                      # the same first continuum increment
            e = from_mandel(np.asarray(e6, float))
            assert np.abs(W + W.T).max() == 0.0 and np.count_nonzero(W) == 2 and W[0, 1] != 0.0
            assert np.abs(H - (e + W)).max() < 1e-12
            assert np.abs(0.5 * (H - H.T) - W).max() < 1e-12     # the cell turned by the points' spin
            rel.append(abs(W[0, 1]))
    assert min(rel) > 1e-7, rel
    for region in ("band", "outside"):
        assert "cells: yade, with spin" in (band_spin["out"] / "20_elements" / "cells" / region / "cells.csv").read_text()
