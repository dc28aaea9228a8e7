"""VTK files of DEM grains (multiscale.dem.vtk): read back with meshio, checked against the cell."""
import math
import shutil
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from multiscale.errors import ScenarioError
from multiscale.scenario import Table

pytestmark = pytest.mark.skipif(shutil.which("liggghts") is None, reason="liggghts binary not installed")


@pytest.fixture(scope="module", params=["walls", "periodic"])
def written(request, tmp_path_factory):
    """A 200-grain cell chosen as "cell:0" (contacts on), then one committed advance and one fused
    advance+probe: states 0 (written at attach, on demand), 1 and 2."""
    from multiscale.dem.cell import DEMCell
    from multiscale.dem.params import DEMParams
    from multiscale.dem.vtk import GrainOutput
    root = tmp_path_factory.mktemp(f"vtk_{request.param}")
    p = DEMParams(n_particles=200, boundary=request.param)
    cell = DEMCell.prepare(root / "cell", p, seed=4)
    spec = GrainOutput.from_table(Table({"cells": ["cell:0"], "every": 1, "contacts": request.param == "periodic"},
                                        "grains"), ("cell",))
    assert spec.attach(cell, "cell", 0, root / "out")
    assert not spec.attach(cell.clone(root / "other"), "cell", 1, root / "out")
    sc = (True, True, False) if request.param == "walls" else (False, False, False)
    cell.advance([0.0, 0.0, -2e-3], stress_controlled=sc)
    cell.advance_and_probe([0.0, 0.0, -2e-3], [0.0, 0.0, -1e-3], sc)
    return cell, root / "out" / "grains", p


def _states(cell):
    return cell.committed_states()


def test_grains_match_the_cell(written):
    """Every committed state: the grain count, radii in [d_min/2, d_max/2], centres inside the cell box,
    and sum of grain volumes / box volume = the solid fraction the cell reports. That one is computed
    from the radii of the seeded packing (cell.json radii_sum3) and the box from the thermo table
    (15 digits), against the dumped radii (17 digits) and the state's box: 1e-12 relative covers the
    printed digits (measured on a 400-grain wall cell: equal in all 16 printed digits)."""
    import meshio
    cell, folder, p = written
    states = _states(cell)
    assert len(states) == 3
    for k, st in enumerate(states):
        m = meshio.read(folder / "cell_0" / f"grains_{k:04d}.vtu")
        r = m.point_data["radius"]
        assert len(m.points) == len(r) == p.n_particles == st["record"]["n_particles"]
        assert m.cells_dict["vertex"].shape == (p.n_particles, 1)
        assert np.all(r >= 0.5 * p.d_min * (1 - 1e-12)) and np.all(r <= 0.5 * p.d_max * (1 + 1e-12))
        lo, hi = np.array(st["lo"]), np.array(st["hi"])
        assert np.all(m.points >= lo - 1e-12 * (hi - lo)) and np.all(m.points <= hi + 1e-12 * (hi - lo))
        phi = (4.0 / 3.0) * math.pi * np.sum(r ** 3) / np.prod(hi - lo)
        assert phi == pytest.approx(st["record"]["solid_fraction"], rel=1e-12)
        assert sorted(m.point_data["id"]) == list(range(1, p.n_particles + 1))
        for key in ("velocity", "angular_velocity", "force"):
            assert m.point_data[key].shape == (p.n_particles, 3) and np.all(np.isfinite(m.point_data[key]))
        box = meshio.read(folder / "cell_0" / f"box_{k:04d}.vtu")
        assert box.cells_dict["line"].shape == (12, 2)
        assert np.allclose(box.points.min(0), lo, rtol=0, atol=0) and np.allclose(box.points.max(0), hi, rtol=0, atol=0)
        assert "SI units" in (folder / "cell_0" / f"grains_{k:04d}.vtu").read_text()[:400]


def test_in_deck_dump_equals_the_restart(written):
    """States 1 and 2 were written by the committing deck (write_dump before write_restart, for walls;
    the periodic cell with contacts reads them from the restart); a dump from the committed restart
    (DEMCell.dump_grains, an independent LIGGGHTS run) gives the same positions and radii: the
    restart stores doubles, the dump prints 17 digits (measured: identical)."""
    import meshio
    cell, folder, p = written
    for k in (1, 2):
        cols, _, _ = cell.dump_grains(k)
        m = meshio.read(folder / "cell_0" / f"grains_{k:04d}.vtu")
        order = np.argsort(m.point_data["id"])
        x = np.stack([cols["x"], cols["y"], cols["z"]], -1)
        assert np.array_equal(cols["id"], m.point_data["id"][order])
        assert np.allclose(m.points[order], x, rtol=0, atol=1e-15 * np.abs(x).max())
        assert np.array_equal(m.point_data["radius"][order], cols["radius"])


def test_contacts_and_pvd(written):
    """The .pvd lists every written file, grains (part 0) and box (part 1) for states 0..2, contacts
    (part 2) only when asked; a contact line joins two grain centres less than r1 + r2 apart (with
    the periodic nearest image)."""
    import meshio
    cell, folder, p = written
    tree = ET.parse(folder / "cell_0.pvd")
    ds = tree.getroot().findall("./Collection/DataSet")
    parts = {(int(d.get("timestep")), int(d.get("part"))) for d in ds}
    want = {(k, part) for k in range(3) for part in ((0, 1, 2) if p.boundary == "periodic" else (0, 1))}
    assert parts == want
    for d in ds:
        assert (folder / d.get("file")).exists()
    if p.boundary == "periodic":
        g = meshio.read(folder / "cell_0" / "grains_0002.vtu")
        c = meshio.read(folder / "cell_0" / "contacts_0002.vtu")
        lines = c.cells_dict["line"]
        assert len(lines) > p.n_particles          # a jammed packing: coordination above 2
        length = np.linalg.norm(c.points[lines[:, 0]] - c.points[lines[:, 1]], axis=1)
        assert np.all(length < 2 * g.point_data["radius"].max() * (1 + 1e-9))
        assert np.all(c.cell_data["force_magnitude"][0] > 0)


def test_grains_table_refused_before_work():
    from multiscale.dem.vtk import GrainOutput
    with pytest.raises(ScenarioError, match="no region 'inside'.*'band', 'outside'"):
        GrainOutput.from_table(Table({"cells": ["inside:0"]}, "dem.grains"), ("band", "outside"))
    with pytest.raises(ScenarioError, match="REGION:INDEX"):
        GrainOutput.from_table(Table({"cells": ["band0"]}, "dem.grains"), ("band",))
    with pytest.raises(ScenarioError, match="every"):
        GrainOutput.from_table(Table({"cells": ["band:0"], "every": 0}, "dem.grains"), ("band",))
    g = GrainOutput.from_table(Table({"cells": ["band:*", "outside:0"]}, "dem.grains"), ("band", "outside"))
    assert g.wants("band", 7) and g.wants("outside", 0) and not g.wants("outside", 1)
    assert g.for_region("outside").cells == ("outside:0",)


def test_dem_triaxial_scenario_writes_prepared_and_dns_end(tmp_path):
    """Scenario dem_triaxial with [grains] cells = ["cell:0"]: frame 0 = the prepared packing, frame 1
    = the DNS's end state, whose box has the DNS's final axial strain (history.csv, log strain written
    with repr; the box bounds are the thermo's 15 digits: 1e-9 absolute on the strain)."""
    import meshio
    from multiscale.output import read_csv
    from multiscale.runners import runner
    root = Table({"kind": "dem_triaxial", "seed": 2, "cell": {"n_particles": 150},
                  "triaxial": {"axial_strain": 0.01, "n_records": 10}, "grains": {"cells": ["cell:0"]}}, "", "s.toml")
    root.string("kind")
    runner("dem_triaxial")(root, tmp_path)
    d = tmp_path / "grains" / "cell_0"
    assert sorted(p.name for p in d.iterdir()) == ["box_0000.vtu", "box_0001.vtu", "grains_0000.vtu", "grains_0001.vtu"]
    h = read_csv(tmp_path / "history.csv")
    b0, b1 = meshio.read(d / "box_0000.vtu").points, meshio.read(d / "box_0001.vtu").points
    L0, L1 = np.ptp(b0, axis=0), np.ptp(b1, axis=0)
    assert math.log(L1[2] / L0[2]) == pytest.approx(h["eps_zz"][-1], abs=1e-9)
    assert len(meshio.read(d / "grains_0001.vtu").points) == 150
    with pytest.raises(ScenarioError, match=r"no region 'dns'"):
        r2 = Table({"kind": "dem_triaxial", "grains": {"cells": ["dns:0"]}}, "", "s.toml")
        r2.string("kind")
        runner("dem_triaxial")(r2, tmp_path / "x")


def test_fem_region_cell_named_in_grains_table(coupling_cell, tmp_path):
    """An fem scenario with [material.dem.grains] cells = ["all:1"] (region "all", element mapping, two
    elements): only cell 1 writes, one frame per committed state (its start and the 3 load steps), and
    the last frame's solid fraction is the one that cell's last state reports (1e-12, as above)."""
    import json
    import meshio
    from conftest import run_cli
    from test_coupling_fem import SCENARIO
    text = SCENARIO.format(mapping="element", prepared=coupling_cell.workdir).replace(
        "[initial_stress]", '[material.dem.grains]\ncells = ["all:1"]\n[initial_stress]')
    (tmp_path / "s.toml").write_text(text)
    run_cli("run", tmp_path / "s.toml", "--out", tmp_path / "out")
    g = tmp_path / "out" / "grains"
    assert sorted(p.name for p in g.iterdir()) == ["all_1", "all_1.pvd"]
    k0 = coupling_cell.meta["state"]
    assert sorted(p.name for p in (g / "all_1").glob("grains_*")) == [f"grains_{k:04d}.vtu" for k in range(k0, k0 + 4)]
    cd = tmp_path / "out" / "cells" / "all" / "rank0" / "g00001"
    from multiscale.dem.cell import DEMCell
    st = DEMCell.load(cd).store.state(k0 + 3)
    m = meshio.read(g / "all_1" / f"grains_{k0 + 3:04d}.vtu")
    phi = (4.0 / 3.0) * math.pi * np.sum(m.point_data["radius"] ** 3) / np.prod(np.subtract(st["hi"], st["lo"]))
    assert phi == pytest.approx(st["record"]["solid_fraction"], rel=1e-12)
