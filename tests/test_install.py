"""The set-up installs the full stack: a broken dolfinx/petsc4py/mpi4py/h5py/meshio install is caught here.

Each part is exercised, not only imported: PETSc solves a 2x2 system, dolfinx assembles the area of a
rectangle (a closed form), h5py and meshio round-trip data through a file, LIGGGHTS runs."""
import shutil
import subprocess

import numpy as np
import pytest


def test_dolfinx_stack_imports():
    import dolfinx
    major, minor = (int(v) for v in dolfinx.__version__.split(".")[:2])
    # the supported range (GUIDE: Debian 12's 0.5.2 and Debian 13's 0.9; differences only in fem/compat.py)
    assert (0, 5) <= (major, minor) <= (0, 9)


def test_petsc_solves_in_real_double_precision():
    from petsc4py import PETSc
    # the package assumes a real, double-precision PETSc (Mandel arrays are float64)
    assert np.dtype(PETSc.ScalarType) == np.float64
    A = PETSc.Mat().createDense([2, 2], array=np.array([[4.0, 1.0], [1.0, 3.0]]), comm=PETSc.COMM_SELF)
    A.assemble()
    b = PETSc.Vec().createWithArray(np.array([1.0, 2.0]), comm=PETSc.COMM_SELF)
    x = b.duplicate()
    ksp = PETSc.KSP().create(PETSc.COMM_SELF)
    ksp.setOperators(A)
    ksp.setType("preonly")
    ksp.getPC().setType("lu")
    ksp.solve(b, x)
    # closed form: x = (1/11, 7/11); LU in double precision: round-off
    assert x.getArray() == pytest.approx([1 / 11, 7 / 11], rel=1e-14)


def test_dolfinx_assembles_the_area_of_a_rectangle():
    import ufl
    from mpi4py import MPI
    from dolfinx import fem
    from multiscale.fem import compat
    mesh = compat.create_rectangle(MPI.COMM_WORLD, (0.0, 0.0), (2.0, 0.5), (3, 2), "triangle")
    area = mesh.comm.allreduce(fem.assemble_scalar(fem.form(compat.constant(mesh, 1.0) * ufl.dx(domain=mesh))),
                               op=MPI.SUM)
    assert area == pytest.approx(1.0, rel=1e-14)      # 2 x 0.5 m, round-off


def test_h5py_and_meshio_round_trip(tmp_path):
    import h5py
    import meshio
    a = np.arange(12.0).reshape(3, 4) / 7
    with h5py.File(tmp_path / "a.h5", "w") as f:
        f["a"] = a
    with h5py.File(tmp_path / "a.h5", "r") as f:
        assert np.array_equal(f["a"][...], a)
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    meshio.write(tmp_path / "t.vtu", meshio.Mesh(pts, [("triangle", np.array([[0, 1, 2]]))]))
    m = meshio.read(tmp_path / "t.vtu")
    assert np.array_equal(m.points, pts) and m.cells_dict["triangle"].tolist() == [[0, 1, 2]]


def test_liggghts_installed():
    exe = shutil.which("liggghts")
    assert exe is not None
    # the binary starts and reads an (empty) input: it prints its version banner
    out = subprocess.run([exe, "-log", "none", "-echo", "none"], input="", capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0 and "LIGGGHTS" in out.stdout + out.stderr


def test_yade_installed():
    # the second DEM engine (multiscale/yade), installed by tools/setup.sh (yade, python3-yade); its runs
    # are exercised in tests/test_yade_cell.py
    assert shutil.which("yade") is not None
