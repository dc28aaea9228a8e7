import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from multiscale.loadings import triaxial_box_loading  # noqa: F401  (the tests import it from here)

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def run_cli(*args, cwd=None, check=True, timeout=600):
    """Run the console entry point in a subprocess (as a user would), returning CompletedProcess."""
    cmd = [sys.executable, "-m", "multiscale", *map(str, args)]
    p = subprocess.run(cmd, cwd=cwd or ROOT, capture_output=True, text=True, timeout=timeout)
    if check and p.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stdout}\n{p.stderr}")
    return p


def mpirun_env():
    """Environment for launching ``mpirun`` from the test process: the test process may itself have
    initialised MPI (importing dolfinx does), and its Open MPI/PMIx variables would make the child
    mpirun fail silently; they are removed."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("OMPI_", "PMIX_", "PMI_", "ORTE_", "OPAL_", "HYDRA_"))}
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1")
    return env


def mpirun_cmd(n):
    exe = shutil.which("mpirun")
    if exe is None:
        pytest.skip("mpirun not installed")
    extra = ["--allow-run-as-root", "--oversubscribe"] if os.geteuid() == 0 else ["--oversubscribe"]
    return [exe, *extra, "-n", str(n)]


@pytest.fixture(scope="session")
def coupling_cell(tmp_path_factory):
    """A small prepared DEM cell (300 grains, 100 kPa) for the coupling tests."""
    if shutil.which("liggghts") is None:
        pytest.skip("liggghts binary not installed")
    from multiscale.dem.cell import DEMCell
    from multiscale.dem.params import DEMParams
    return DEMCell.prepare(tmp_path_factory.mktemp("coupling") / "cell", DEMParams(n_particles=300), seed=3)
