"""Serial and `mpirun -n 2` give the same global history (issue 3: relative difference below 1e-8).

The run is a 12 x 24 plane-strain biaxial specimen with a weak region (heterogeneous plasticity, MUMPS
direct solver). The only difference between the runs is the summation order of parallel reductions and
the distributed factorisation, i.e. round-off amplified by at most a few Newton steps: ~1e-12 measured.
"""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("dolfinx")
from multiscale.output import read_csv
from multiscale.loadings import biaxial_loading

ROOT = Path(__file__).resolve().parents[1]

SCENARIO = """
kind = "fem"
[mesh]
type = "rectangle"
upper = [1.0, 2.0]
cells = [12, 24]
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
critical_friction = 0.9
[material.sand.table]
measure = "gamma_p"
x = [0.0, 0.02, 0.1]
dilatancy = [0.3, 0.15, 0.0]
""" + biaxial_loading(-0.03, 6) + """[output]
xdmf = true
every = 3
axis = "y"
"""


def _run(cmd, cwd):
    from conftest import mpirun_env
    p = subprocess.run(cmd, cwd=cwd, env=mpirun_env(), capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    return p


@pytest.mark.mpi
def test_serial_and_two_ranks_agree(tmp_path):
    if shutil.which("mpirun") is None:
        pytest.skip("mpirun not installed (package openmpi-bin)")
    sc = tmp_path / "biaxial.toml"
    sc.write_text(SCENARIO)
    py = sys.executable
    _run([py, "-m", "multiscale", "run", str(sc), "--out", str(tmp_path / "serial")], ROOT)
    p = _run(["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", "2", py, "-m", "multiscale", "run",
              str(sc), "--out", str(tmp_path / "mpi")], ROOT)
    # only rank 0 prints: the final line appears once
    assert p.stdout.count("multiscale: fem finished") == 1
    a, b = read_csv(tmp_path / "serial" / "history.csv"), read_csv(tmp_path / "mpi" / "history.csv")
    assert list(a) == list(b) and len(a["step"]) == len(b["step"]) == 7
    worst = 0.0
    for k in a:
        x, y = np.asarray(a[k], float), np.asarray(b[k], float)
        scale = np.abs(x).max()
        if scale > 0:
            worst = max(worst, np.abs(x - y).max() / scale)
    assert worst < 1e-8, worst
    assert a["plastic_points"][-1] > 50          # the comparison covers plastic states
    # one set of outputs
    files = sorted(f.name for f in (tmp_path / "mpi").iterdir() if not f.name.startswith("checkpoint"))
    assert files == ["history.csv", "history.png", "results.h5", "results.xdmf", "run.json", "summary.json"]
