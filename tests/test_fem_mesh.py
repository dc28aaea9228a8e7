"""Mesh files (meshio, gmsh physical groups as regions), geostatic initial stress with gravity."""
import numpy as np
import pytest

pytest.importorskip("dolfinx")
meshio = pytest.importorskip("meshio")

from multiscale.output import read_csv
from multiscale.runners import runner
from multiscale.scenario import load


def hex_grid(n, L=1.0):
    """Structured n^3 hexahedra in meshio (VTK) node order, physical tag 1 below z = L/2, 2 above."""
    g = np.linspace(0, L, n + 1)
    X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
    pts = np.c_[X.ravel(), Y.ravel(), Z.ravel()]
    idx = np.arange(pts.shape[0]).reshape(n + 1, n + 1, n + 1)
    cells, tags = [], []
    for i in range(n):
        for j in range(n):
            for k in range(n):
                c = [idx[i, j, k], idx[i + 1, j, k], idx[i + 1, j + 1, k], idx[i, j + 1, k],
                     idx[i, j, k + 1], idx[i + 1, j, k + 1], idx[i + 1, j + 1, k + 1], idx[i, j + 1, k + 1]]
                cells.append(c)
                tags.append(1 if (k + 0.5) * L / n < L / 2 else 2)
    return pts, np.array(cells), np.array(tags)


SC = """
kind = "fem"
[mesh]
type = "file"
file = "grid.msh"
[regions.lower]
tag = 1
[regions.upper]
tag = 2
[material.lower]
model = "drucker_prager"
E = 60e6
nu = 0.4
friction = 1.2
dilatancy = 0.2
[material.upper]
model = "drucker_prager"
E = 30e6
nu = 0.4
friction = 1.0
dilatancy = 0.1
[initial_stress]
type = "geostatic"
unit_weight = 18e3
K0 = 0.5
surface = 1.0
[body_force]
value = [0.0, 0.0, -18e3]
[[dirichlet]]
boundary = "zmin"
component = "all"
[[dirichlet]]
boundary = "xmin"
component = "x"
[[dirichlet]]
boundary = "xmax"
component = "x"
[[dirichlet]]
boundary = "ymin"
component = "y"
[[dirichlet]]
boundary = "ymax"
component = "y"
[[traction]]
boundary = "zmax"
pressure = { times = [0.0, 1.0], values = [0.0, 50e3] }
[stepping]
steps = 2
[output]
xdmf = true
"""


def test_file_mesh_regions_geostatic_surcharge(tmp_path):
    """A gmsh file read with meshio, two tagged regions with different stiffness. The geostatic state
    with gravity is in exact discrete equilibrium (linear stress, exact quadrature), so the only
    deformation is the oedometric response to the 50 kPa surcharge: each layer compresses by
    q h / M with M = E (1 - nu)/((1 + nu)(1 - 2 nu)); the bottom reaction is weight + surcharge.
    nu = 0.4 keeps every point elastic (K0 = 0.5 and the oedometric ratio nu/(1 - nu) = 2/3 stay inside
    the cones eta = 1.0, 1.2)."""
    pts, cells, tags = hex_grid(4)
    meshio.write(tmp_path / "grid.msh", meshio.Mesh(pts, [("hexahedron", cells)],
                                                   cell_data={"gmsh:physical": [tags]}), file_format="gmsh22")
    (tmp_path / "s.toml").write_text(SC)
    runner("fem")(load(tmp_path / "s.toml"), tmp_path / "out")
    h = read_csv(tmp_path / "out" / "history.csv")
    # step 0: volume-averaged geostatic stress: sigma_zz = -gamma H/2, sigma_xx = K0 sigma_zz
    assert abs(h["Fz_zmin"][0] - 18e3) < 1e-6      # the weight of the unit cube
    assert abs(h["sig_zz"][0] + 9e3) < 1e-6 and abs(h["sig_xx"][0] + 4.5e3) < 1e-6
    M = lambda E, nu: E * (1 - nu) / ((1 + nu) * (1 - 2 * nu))
    eps_zz = -0.5 * (50e3 / M(60e6, 0.4) + 50e3 / M(30e6, 0.4))     # average over both halves
    assert abs(h["eps_zz"][-1] - eps_zz) / abs(eps_zz) < 1e-9
    assert abs(h["sig_zz"][-1] - (-9e3 - 50e3)) / 59e3 < 1e-9
    # reaction at the base = weight (18 kN for the unit cube) + surcharge (50 kN), int sigma n ds, n = -z
    assert abs(h["Fz_zmin"][-1] - (18e3 + 50e3)) / 68e3 < 1e-9
    assert h["plastic_points"][-1] == 0


def test_xdmf_mesh_with_cell_tags_roundtrip(tmp_path):
    """A mesh and cell tags written by dolfinx.io are read back with the tags on the right cells."""
    import dolfinx
    import dolfinx.io
    from mpi4py import MPI
    from multiscale.fem import compat
    from multiscale.fem import mesh as M
    m = M.box(MPI.COMM_WORLD, [0, 0, 0], [1, 1, 1], [2, 2, 2], "hexahedron")
    nc = m.topology.index_map(3).size_local
    mid = dolfinx.mesh.compute_midpoints(m, 3, np.arange(nc, dtype=np.int32))
    ct = dolfinx.mesh.meshtags(m, 3, np.arange(nc, dtype=np.int32),
                               np.where(mid[:, 2] < 0.5, 1, 2).astype(np.int32))
    ct.name = "cell_tags"
    with dolfinx.io.XDMFFile(MPI.COMM_WORLD, str(tmp_path / "m.xdmf"), "w") as f:
        f.write_mesh(m)
        compat.write_meshtags(f, ct, m)
    m2, tags, _ = M.read_mesh(MPI.COMM_WORLD, tmp_path / "m.xdmf")
    n2 = m2.topology.index_map(3).size_local
    mid2 = dolfinx.mesh.compute_midpoints(m2, 3, np.arange(n2, dtype=np.int32))
    assert np.array_equal(tags[:n2], np.where(mid2[:, 2] < 0.5, 1, 2))
