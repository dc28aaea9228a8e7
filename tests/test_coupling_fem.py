"""DEM cells as the material of an FE region (scenario kind ``fem`` with ``[material.dem]``).

A two-element specimen in homogeneous triaxial compression: one cell per element must give exactly the
history of one cell for the whole region (same packing, same strain increments), and under
``mpirun -n 2`` the shared region cell, run on rank 0 with all-reduced strains, must give the serial
history (DEM runs are deterministic for a given restart and deck)."""
import subprocess
import sys

import numpy as np
import pytest

from multiscale.output import read_csv

from conftest import ROOT, mpirun_cmd, mpirun_env, run_cli, triaxial_box_loading

pytestmark = pytest.mark.dem

SCENARIO = """kind = "fem"
[mesh]
type = "box"
lower = [0.0, 0.0, 0.0]
upper = [1.0, 1.0, 2.0]
cells = [1, 1, 2]
cell = "hexahedron"
[material]
model = "drucker_prager"
E = 5.6e6
nu = 0.11
allow_dilatancy_above_friction = true
[material.dem]
mapping = "{mapping}"
prepared = "{prepared}"
initial_probe = [0.0, 0.0, -2e-3]
""" + triaxial_box_loading(-0.012, 3, xdmf=False)


def scenario(tmp_path, mapping, cell):
    f = tmp_path / f"{mapping}.toml"
    f.write_text(SCENARIO.format(mapping=mapping, prepared=cell.workdir))
    return f


def test_element_and_region_mappings_agree_on_a_homogeneous_test(coupling_cell, tmp_path):
    h = {}
    for mapping in ("element", "region"):
        run_cli("run", scenario(tmp_path, mapping, coupling_cell), "--out", tmp_path / mapping)
        h[mapping] = read_csv(tmp_path / mapping / "history.csv")
    n_elem = len(list((tmp_path / "element" / "cells" / "all" / "rank0").glob("g*")))
    assert n_elem == 2
    for k in ("stress_ratio", "eps_v"):
        assert np.allclose(h["element"][k], h["region"][k], rtol=1e-10, atol=1e-14), k
    assert h["region"]["stress_ratio"][-1] > 0.05  # the cell's friction really drove the response


def test_shared_region_cell_under_mpi_equals_serial(coupling_cell, tmp_path):
    f = scenario(tmp_path, "region", coupling_cell)
    run_cli("run", f, "--out", tmp_path / "serial")
    cmd = mpirun_cmd(2) + [sys.executable, "-m", "multiscale", "run", str(f), "--out", str(tmp_path / "mpi")]
    p = subprocess.run(cmd, cwd=ROOT, env=mpirun_env(), capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    a, b = read_csv(tmp_path / "serial" / "history.csv"), read_csv(tmp_path / "mpi" / "history.csv")
    for k in ("stress_ratio", "eps_v"):
        assert np.allclose(a[k], b[k], rtol=1e-8, atol=1e-14), k
    # only rank 0 ran the shared cell
    assert (tmp_path / "mpi" / "cells" / "all" / "shared").exists()
