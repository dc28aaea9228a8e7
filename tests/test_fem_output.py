"""FE output files people open (issue 13, section 4): results.xdmf, history.csv headers, history.png.

* meshio's TimeSeriesReader reads **every** field at **every** written step of results.xdmf, and the
  values are the in-memory DG0 cell averages and nodal displacements (compared exactly: the writer
  copies float64 arrays, only reordered into the mesh's input order);
* in 2D, stress and strain are cell data (one 3x3 tensor per cell), as in 3D; the cells are stored with
  a positive orientation and their shoelace areas, computed from the file alone, weight the cell
  averages back to the volume averages of history.csv (round-off only: <= 1e-12 relative);
* friction is in radians in both files for Matsuoka-Nakai and every header says so; plane-strain
  forces are per unit thickness [N/m];
* a resumed run keeps the XDMF steps written before its checkpoint and appends: the same times and the
  same final fields as the uninterrupted run;
* a history.png is written beside history.csv.
Under 2 ranks the file is a whole-mesh file equal to the serial one: tests/test_demos_mpi.py runs the
demos, :func:`test_two_rank_xdmf_is_the_serial_file` compares the files.
"""
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("dolfinx")
meshio = pytest.importorskip("meshio")

from multiscale.output import read_csv
from multiscale.runners import runner
from multiscale.scenario import load
from conftest import triaxial_box_loading
from multiscale.loadings import biaxial_loading

ROOT = Path(__file__).resolve().parents[1]
FIELDS = {"displacement", "stress", "strain", "plastic_shear_strain", "friction", "dilatancy"}


def _series(path):
    with meshio.xdmf.TimeSeriesReader(str(path)) as r:
        pts, cells = r.read_points_cells()
        steps = [r.read_data(k) for k in range(r.num_steps)]
    return pts, cells, steps


def test_every_field_at_every_step_equals_the_in_memory_values(tmp_path):
    """A 3 x 2 x 1 brick mesh in Matsuoka-Nakai triaxial compression, written every step."""
    from multiscale.constitutive.matsuoka_nakai import MatsuokaNakai
    from multiscale.fem import compat
    from multiscale.fem.drivers import specimen
    from multiscale.fem.newton import LoadStepper, NewtonOptions, StepperOptions
    from multiscale.fem.output import XDMFWriter
    from multiscale.parameters import Constant
    pb = specimen(MatsuokaNakai(40e6, 0.2), Constant(np.radians(30.0), np.radians(10.0)), "triaxial_compression",
                  100e3, -0.02, cells=(3, 2, 1))
    w = XDMFWriter(pb, tmp_path / "r.xdmf", {"all": "matsuoka_nakai"})
    st = LoadStepper(pb, NewtonOptions(), StepperOptions(dt=0.25))
    mem = []

    def snap(t):
        w.write(t)
        mem.append((t, {k: v.copy() for k, v in w.cell_fields().items()}, pb.u.x.array.copy()))
    snap(0.0)
    st.on_step = lambda step, t, res: snap(t)
    st.run(1.0)
    w.close()
    pts, cells, steps = _series(tmp_path / "r.xdmf")
    assert len(steps) == len(mem) == 5
    order = compat.original_cell_index(pb.mesh)[: pb.qmap.ncells]
    xdof = pb.V.tabulate_dof_coordinates()
    for (t, cd_mem, u_mem), (tf, pd, cd) in zip(mem, steps):
        assert tf == t
        assert set(pd) | set(cd) == FIELDS
        for k, v in cd_mem.items():
            got = np.asarray(cd[k][0])
            assert got.shape[0] == 6
            assert np.array_equal(got[order].reshape(v.shape), v), k
        # nodal displacement: matched by coordinates to the dofs of u
        U = u_mem.reshape(-1, 3)
        for p, val in zip(pts, pd["displacement"]):
            j = np.argmin(np.linalg.norm(xdof - p, axis=1))
            assert np.array_equal(val, U[j])
    assert np.any(steps[-1][2]["plastic_shear_strain"][0] > 0)        # plastic states are covered
    # friction of Matsuoka-Nakai in radians (the law's value at t = 0), and the file says so
    assert np.allclose(steps[0][2]["friction"][0], np.radians(30.0), rtol=1e-14)
    info = ET.parse(tmp_path / "r.xdmf").getroot().find("Domain/Information")
    assert info.get("Name") == "units" and "Matsuoka-Nakai phi, psi [rad]" in info.get("Value")
    # hexahedra in VTK order: positive volume at the centre
    for c in cells[0].data:
        X = pts[c]
        J = np.array([X[1] - X[0], X[3] - X[0], X[4] - X[0]])
        assert np.linalg.det(J) > 0


BIAXIAL = """
kind = "fem"
title = "small biaxial"
[mesh]
type = "rectangle"
upper = [1.0, 2.0]
cells = [4, 8]
[regions.weak]
box = [[0.0, 0.75], [0.25, 1.0]]
[regions.sand]
box = [[0.0, 0.0], [1.0, 2.0]]
[material.weak]
model = "drucker_prager"
E = 40e6
nu = 0.2
friction = 0.8
dilatancy = 0.2
[material.sand]
model = "drucker_prager"
E = 40e6
nu = 0.2
friction = 1.1
dilatancy = 0.3
""" + biaxial_loading(-0.03, 4) + """[output]
every = 2
axis = "y"
"""


def _run(text, out, resume=None):
    f = out.parent / "s.toml"
    f.write_text(text)
    root = load(f)
    assert root.string("kind") == "fem"
    return runner("fem")(root, out, resume=resume)


def test_plane_strain_fields_are_cell_data_and_average_to_the_history(tmp_path):
    _run(BIAXIAL, tmp_path / "o")
    out = tmp_path / "o"
    root = ET.parse(out / "results.xdmf").getroot()
    grids = root.findall("Domain/Grid/Grid")
    assert len(grids) == 3                      # steps 0, 2, 4
    for g in grids:
        for a in g.findall("Attribute"):
            dims = a.find("DataItem").get("Dimensions").split()
            if a.get("Name") == "displacement":
                assert a.get("Center") == "Node"
            else:
                assert a.get("Center") == "Cell" and int(dims[0]) == 32, (a.get("Name"), dims)
        assert {a.get("Name") for a in g.findall("Attribute")} == FIELDS
    pts, cells, steps = _series(out / "results.xdmf")
    quads = cells[0].data
    assert cells[0].type == "quad" and quads.shape == (32, 4)
    x, y = pts[quads, 0], pts[quads, 1]
    area = 0.5 * np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y, axis=1)
    assert np.all(area > 0) and np.isclose(area.sum(), 2.0, rtol=1e-14)
    h = read_csv(out / "history.csv")
    for (t, pd, cd), step in zip(steps, (0, 2, 4)):
        S = cd["stress"][0].reshape(-1, 3, 3)
        E = cd["strain"][0].reshape(-1, 3, 3)
        assert S.shape == (32, 3, 3)
        avg_s = np.einsum("c,cij->ij", area, S) / area.sum()
        avg_e = np.einsum("c,cij->ij", area, E) / area.sum()
        i = list(h["step"]).index(step)
        for j, a in enumerate("xyz"):
            assert abs(avg_s[j, j] - h[f"sig_{a}{a}"][i]) <= 1e-12 * abs(h["sig_yy"]).max()
            assert abs(avg_e[j, j] - h[f"eps_{a}{a}"][i]) <= 1e-12 * max(abs(h["eps_yy"]).max(), 1e-30)
        assert np.all(E[:, 2, 2] == 0.0)                      # plane strain
        fr = np.asarray(cd["friction"][0])
        assert abs(area @ fr / area.sum() - h["friction"][i]) <= 1e-12
    assert pd["displacement"].shape == (45, 3) and np.all(pd["displacement"][:, 2] == 0.0)
    assert np.isclose(pd["displacement"][:, 1].min(), -0.03, rtol=1e-12)
    comments = [line for line in (out / "history.csv").read_text().splitlines() if line.startswith("#")]
    assert any("[N/m, per unit thickness (plane strain)]" in c for c in comments)
    assert any("Drucker-Prager eta, beta [-]" in c for c in comments)
    assert (out / "history.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


MN = """
kind = "fem"
[mesh]
type = "box"
upper = [1.0, 1.0, 1.0]
cells = [1, 1, 1]
[material]
model = "matsuoka_nakai"
E = 40e6
nu = 0.2
critical_friction = 30.0
[material.table]
measure = "eps_s"
x = [0.0, 0.01, 0.03]
dilatancy = [0.0, 12.0, 8.0]
""" + triaxial_box_loading(-0.03, 10)


def test_matsuoka_nakai_friction_is_radians_in_both_files(tmp_path):
    _run(MN, tmp_path / "o")
    out = tmp_path / "o"
    h = read_csv(out / "history.csv")
    _, _, steps = _series(out / "results.xdmf")
    assert len(steps) == len(h["step"]) == 11
    for (t, pd, cd), fr, di in zip(steps, h["friction"], h["dilatancy"]):
        assert cd["friction"][0][0] == pytest.approx(fr, rel=1e-14)      # one cell: its average is the average
        assert cd["dilatancy"][0][0] == pytest.approx(di, rel=1e-14, abs=1e-300)
    assert h["friction"][0] == pytest.approx(np.radians(30.0), rel=1e-14)
    assert h["dilatancy"].max() > np.radians(5.0)                          # radians: 12 deg = 0.21
    comments = [line for line in (out / "history.csv").read_text().splitlines() if line.startswith("#")]
    assert any("friction, dilatancy: Matsuoka-Nakai phi, psi [rad]" in c for c in comments)
    assert any("int sigma n ds [N]" in c for c in comments)


def test_a_resumed_run_appends_to_the_xdmf(tmp_path, monkeypatch):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    text = MN.replace("steps = 10", "steps = 8\n[output]\nevery = 3")
    _run(text, tmp_path / "a" / "o")
    import multiscale.fem.output as fo
    orig = fo.history_row

    def crash(pb, step, *a, **k):
        if step == 5:
            raise KeyboardInterrupt("simulated interruption")
        return orig(pb, step, *a, **k)
    monkeypatch.setattr(fo, "history_row", crash)
    with pytest.raises(KeyboardInterrupt):
        _run(text, tmp_path / "b" / "o")
    monkeypatch.setattr(fo, "history_row", orig)
    # the interrupted file is readable: steps 0 and 3
    assert [s[0] for s in _series(tmp_path / "b" / "o" / "results.xdmf")[2]] == [0.0, 0.375]
    _run(text, tmp_path / "b" / "o", resume=tmp_path / "b" / "o")
    ref = _series(tmp_path / "a" / "o" / "results.xdmf")[2]
    got = _series(tmp_path / "b" / "o" / "results.xdmf")[2]
    assert [s[0] for s in got] == [s[0] for s in ref] == [0.0, 0.375, 0.75, 1.0]
    for (t, pd, cd), (t2, pd2, cd2) in zip(ref, got):
        for k in cd:
            assert np.allclose(cd[k][0], cd2[k][0], rtol=1e-12, atol=0), k


@pytest.mark.mpi
def test_two_rank_xdmf_is_the_serial_file(tmp_path):
    """The biaxial specimen on 2 ranks: the same points, cells and fields as serially (the file is in
    input order, so the partition does not show), to the 1e-8 of the history comparison."""
    if shutil.which("mpirun") is None:
        pytest.skip("mpirun not installed")
    from conftest import mpirun_cmd, mpirun_env
    sc = tmp_path / "b.toml"
    sc.write_text(BIAXIAL)
    py = sys.executable
    for cmd, name in (([py], "serial"), (mpirun_cmd(2) + [py], "mpi")):
        p = subprocess.run(cmd + ["-m", "multiscale", "run", str(sc), "--out", str(tmp_path / name)], cwd=ROOT,
                           env=mpirun_env(), capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr[-3000:]
    pa, ca, sa = _series(tmp_path / "serial" / "results.xdmf")
    pb, cb, sb = _series(tmp_path / "mpi" / "results.xdmf")
    assert np.array_equal(pa, pb) and np.array_equal(ca[0].data, cb[0].data)
    assert len(sa) == len(sb) == 3
    for (t, pd, cd), (t2, pd2, cd2) in zip(sa, sb):
        assert t == t2 and set(cd) == set(cd2)
        for d, d2 in ((pd, pd2), (cd, cd2)):
            for k in d:
                x = np.asarray(d[k][0] if isinstance(d[k], list) else d[k])
                y = np.asarray(d2[k][0] if isinstance(d2[k], list) else d2[k])
                scale = np.abs(x).max()
                assert np.abs(x - y).max() <= 1e-8 * max(scale, 1e-300), k
