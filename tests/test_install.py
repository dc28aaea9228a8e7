"""The set-up installs the full stack: a broken dolfinx/petsc4py/mpi4py install is caught here."""
import shutil


def test_dolfinx_stack_imports():
    import dolfinx
    import mpi4py
    import petsc4py
    import h5py
    import meshio
    major, minor = (int(v) for v in dolfinx.__version__.split(".")[:2])
    assert (major, minor) >= (0, 5)
    assert mpi4py and petsc4py and h5py and meshio


def test_liggghts_installed():
    assert shutil.which("liggghts") is not None


def test_yade_installed():
    # the second DEM engine (multiscale/yade), installed by tools/setup.sh (yade, python3-yade)
    assert shutil.which("yade") is not None
