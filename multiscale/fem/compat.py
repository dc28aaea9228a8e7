"""The only module that knows the differences between dolfinx 0.5.2 (Debian 12) and 0.9 (Debian 13).

Everything else in :mod:`multiscale.fem` calls these helpers. Facts from ``shared/notes/platform.md``:

* quadrature spaces: 0.5 ``ufl.VectorElement("Quadrature", cell, q, dim=n, quad_scheme="default")``,
  0.9 ``basix.ufl.quadrature_element(cell_name, value_shape=(n,), degree=q)`` with ``fem.functionspace``;
* ``VectorFunctionSpace`` is gone in 0.9 (``fem.functionspace(mesh, ("Lagrange", k, (gdim,)))``);
* ``Expression.eval(cells)`` (0.5, **int32** cells) vs ``Expression.eval(mesh, cells)`` (0.9);
* ``u.vector`` (0.5) vs ``u.x.petsc_vec`` (0.9);
* ``dofmap.list`` is an AdjacencyList in 0.5 and a 2-D array in 0.9;
* ``basix.make_quadrature(QuadratureType.Default, cell, q)`` (0.5) vs ``make_quadrature(cell, q)`` (0.9).
"""
from __future__ import annotations

import numpy as np

import basix
import dolfinx
import ufl
import dolfinx.io
import dolfinx.mesh
from dolfinx import fem

VERSION = tuple(int(x) for x in dolfinx.__version__.split(".")[:2])
VERSION_TEXT = dolfinx.__version__   # e.g. "0.5.2", for summaries
V09 = VERSION >= (0, 8)   # the 0.8/0.9 API (functionspace, petsc_vec, basix.ufl elements)

_BASIX_CELL = {
    "interval": basix.CellType.interval,
    "triangle": basix.CellType.triangle,
    "quadrilateral": basix.CellType.quadrilateral,
    "tetrahedron": basix.CellType.tetrahedron,
    "hexahedron": basix.CellType.hexahedron,
}


def cell_name(mesh) -> str:
    return mesh.topology.cell_type.name


def gdim(mesh) -> int:
    return mesh.geometry.dim


def tdim(mesh) -> int:
    return mesh.topology.dim


def ufl_cell(mesh):
    if V09:
        return mesh.ufl_domain().ufl_cell()
    return mesh.ufl_cell()


def num_owned_cells(mesh) -> int:
    return mesh.topology.index_map(mesh.topology.dim).size_local


def num_global_cells(mesh) -> int:
    return mesh.topology.index_map(mesh.topology.dim).size_global


def lagrange_vector_space(mesh, degree: int):
    if V09:
        return fem.functionspace(mesh, ("Lagrange", degree, (gdim(mesh),)))
    return fem.VectorFunctionSpace(mesh, ("Lagrange", degree))


def dg0_space(mesh, shape=()):
    """Cell-wise constant space: scalar ``()`` or tensor ``(3, 3)``."""
    if V09:
        return fem.functionspace(mesh, ("DG", 0, tuple(shape)))
    if shape == ():
        return fem.FunctionSpace(mesh, ("DG", 0))
    return fem.TensorFunctionSpace(mesh, ("DG", 0), shape=tuple(shape))


def quadrature_space(mesh, degree: int, size: int):
    """Quadrature space of ``size`` components per point ("default" scheme, degree ``degree``)."""
    if V09:
        import basix.ufl
        qe = basix.ufl.quadrature_element(cell_name(mesh), value_shape=(size,), scheme="default",
                                          degree=degree)
        return fem.functionspace(mesh, qe)
    if size == 1:
        e = ufl.FiniteElement("Quadrature", ufl_cell(mesh), degree, quad_scheme="default")
    else:
        e = ufl.VectorElement("Quadrature", ufl_cell(mesh), degree, dim=size, quad_scheme="default")
    return fem.FunctionSpace(mesh, e)


def quadrature_rule(mesh, degree: int):
    """(points (nq, tdim), weights (nq,)) of the rule FFCx uses for scheme "default"."""
    c = _BASIX_CELL[cell_name(mesh)]
    if V09:
        return basix.make_quadrature(c, degree)
    return basix.make_quadrature(basix.QuadratureType.Default, c, degree)


def dx(mesh, degree: int, subdomain_data=None):
    md = {"quadrature_degree": degree, "quadrature_scheme": "default"}
    return ufl.Measure("dx", domain=mesh, metadata=md, subdomain_data=subdomain_data)


def petsc_vec(u):
    return u.x.petsc_vec if V09 else u.vector


def cell_dofs(V) -> np.ndarray:
    """(ncells, ndofs_per_cell) block dofmap of ``V`` (all local cells, owned first)."""
    lst = V.dofmap.list
    if V09 or isinstance(lst, np.ndarray):
        return np.asarray(lst)
    n = V.mesh.topology.index_map(V.mesh.topology.dim).size_local + \
        V.mesh.topology.index_map(V.mesh.topology.dim).num_ghosts
    # the width from the dof layout, not from the array: a rank that owns no cell has an empty list
    return lst.array.reshape(n, V.dofmap.dof_layout.num_dofs)


def expression(expr, points):
    return fem.Expression(expr, points)


def eval_expression(ex, mesh, cells) -> np.ndarray:
    """Evaluate a compiled Expression on ``cells``; returns (ncells, npoints*ncomp)."""
    cells = np.asarray(cells, dtype=np.int32)
    if V09:
        out = ex.eval(mesh, cells)
    else:
        out = ex.eval(cells)
    out = np.asarray(out)
    # the width from the shape, not ``-1``: numpy cannot infer it for zero cells (a rank owning no cell)
    return out.reshape(cells.size, int(np.prod(out.shape[1:], dtype=int)))


def create_box(comm, p0, p1, n, cell: str):
    ct = getattr(dolfinx.mesh.CellType, cell)
    return dolfinx.mesh.create_box(comm, [np.asarray(p0, float), np.asarray(p1, float)], list(n), ct)


def create_rectangle(comm, p0, p1, n, cell: str, diagonal: str = "right"):
    ct = getattr(dolfinx.mesh.CellType, cell)
    kw = {}
    if cell == "triangle":
        kw["diagonal"] = getattr(dolfinx.mesh.DiagonalType, diagonal)
    return dolfinx.mesh.create_rectangle(comm, [np.asarray(p0, float), np.asarray(p1, float)], list(n),
                                         ct, **kw)


def original_cell_index(mesh) -> np.ndarray:
    """Input (file) index of each local cell, for mapping cell data read alongside the mesh. 0.9 keeps
    one array per cell type (mixed topologies): the first is the mesh's."""
    oi = mesh.topology.original_cell_index
    if isinstance(oi, (list, tuple)) and len(oi) and not np.isscalar(oi[0]):
        oi = oi[0]
    return np.asarray(oi, dtype=np.int64)


_CELL_VERTICES = {"interval": 2, "triangle": 3, "quadrilateral": 4, "tetrahedron": 4, "hexahedron": 8}


def geometry_dofmap(mesh) -> np.ndarray:
    """(local cells, nodes per cell) geometry nodes of every local cell (linear geometry): an
    AdjacencyList in 0.5, a 2-D array in 0.9; the width from the cell type (a rank may own no cell)."""
    dm = mesh.geometry.dofmap
    arr = np.asarray(dm.array if hasattr(dm, "array") else dm)
    return arr.reshape(-1, _CELL_VERTICES[cell_name(mesh)])


def geometry_input_indices(mesh) -> np.ndarray:
    """Input (creation or file) index of every local geometry node: the same in serial and under MPI."""
    return np.asarray(mesh.geometry.input_global_indices, dtype=np.int64)


def num_global_nodes(mesh) -> int:
    return mesh.geometry.index_map().size_global


def create_mesh_from_arrays(comm, cells, points, cell: str):
    """Distributed mesh from a cell array and point coordinates held on rank 0 (empty elsewhere)."""
    gd = points.shape[1]
    if V09:
        import basix.ufl
        el = basix.ufl.element("Lagrange", cell, 1, shape=(gd,))
        domain = ufl.Mesh(el)
    else:
        domain = ufl.Mesh(ufl.VectorElement("Lagrange", getattr(ufl, cell), 1))
    return dolfinx.mesh.create_mesh(comm, cells, points, domain)


def xdmf_file(comm, path, mode="w"):
    return dolfinx.io.XDMFFile(comm, str(path), mode)


def locate_dofs_topological(V, fdim, facets):
    return fem.locate_dofs_topological(V, fdim, facets)


def constant(mesh, value):
    from petsc4py import PETSc
    return fem.Constant(mesh, PETSc.ScalarType(value))


def write_meshtags(xdmf, tags, mesh):
    """``XDMFFile.write_meshtags``: from dolfinx 0.7 on it also takes the mesh geometry."""
    if VERSION >= (0, 7):
        xdmf.write_meshtags(tags, mesh.geometry)
    else:
        xdmf.write_meshtags(tags)
