"""Meshes: built-in boxes and rectangles, files (meshio or dolfinx XDMF), named boundaries and regions.

Boundaries of a mesh are named ``xmin, xmax, ymin, ymax[, zmin, zmax]`` (faces of the global bounding
box, found geometrically) or ``tag:N`` (facet tag N read from a file). Regions (materials) are
``tag:N`` cell tags from a file, or axis-aligned boxes given in the scenario (cells whose midpoint lies
inside), or ``all``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import dolfinx
import dolfinx.mesh

from . import compat

AXES = "xyz"


def box(comm, lower, upper, cells, cell="hexahedron"):
    return compat.create_box(comm, lower, upper, cells, cell)


def rectangle(comm, lower, upper, cells, cell="quadrilateral", diagonal="right"):
    return compat.create_rectangle(comm, lower, upper, cells, cell, diagonal)


def bounding_box(mesh):
    x = mesh.geometry.x[:, : compat.gdim(mesh)]
    lo = x.min(0) if x.size else np.full(compat.gdim(mesh), np.inf)
    hi = x.max(0) if x.size else np.full(compat.gdim(mesh), -np.inf)
    from mpi4py import MPI
    glo, ghi = np.empty_like(lo), np.empty_like(hi)
    mesh.comm.Allreduce(np.ascontiguousarray(lo, float), glo, op=MPI.MIN)
    mesh.comm.Allreduce(np.ascontiguousarray(hi, float), ghi, op=MPI.MAX)
    return glo, ghi


def boundary_names(mesh):
    return [f"{a}{m}" for a in AXES[: compat.gdim(mesh)] for m in ("min", "max")]


def boundary_facets(mesh, name: str, facet_tags=None) -> np.ndarray:
    """Local facet indices of a named boundary (see module doc)."""
    fdim = compat.tdim(mesh) - 1
    if name.startswith("tag:"):
        if facet_tags is None:
            raise KeyError(f"boundary {name!r}: the mesh has no facet tags")
        return facet_tags.indices[facet_tags.values == int(name[4:])].astype(np.int32)
    if name not in boundary_names(mesh):
        raise KeyError(f"unknown boundary {name!r}; use one of {', '.join(boundary_names(mesh))} or tag:N")
    ax = AXES.index(name[0])
    lo, hi = bounding_box(mesh)
    val = lo[ax] if name.endswith("min") else hi[ax]
    tol = 1e-10 * max(1.0, float(np.max(hi - lo)))
    mesh.topology.create_connectivity(fdim, fdim + 1)
    return dolfinx.mesh.locate_entities_boundary(mesh, fdim, lambda x: np.abs(x[ax] - val) < tol)


def cells_in_box(mesh, lower, upper) -> np.ndarray:
    """Local cells (owned and ghost) whose midpoint lies in the closed box [lower, upper]."""
    td = compat.tdim(mesh)
    im = mesh.topology.index_map(td)
    cells = np.arange(im.size_local + im.num_ghosts, dtype=np.int32)
    mid = dolfinx.mesh.compute_midpoints(mesh, td, cells)[:, : len(lower)]
    ok = np.all((mid >= np.asarray(lower) - 1e-12) & (mid <= np.asarray(upper) + 1e-12), axis=1)
    return cells[ok]


def local_cell_count(mesh) -> int:
    """Local cells (owned and ghost) of ``mesh``."""
    im = mesh.topology.index_map(compat.tdim(mesh))
    return int(im.size_local + im.num_ghosts)


def read_mesh(comm, path: Path, cell_tag_name: str = "cell_tags", facet_tag_name: str = "facet_tags"):
    """Read a mesh file: ``.xdmf`` through dolfinx.io (with optional meshtags of the given names), anything
    else through meshio (rank 0 reads; gmsh physical groups become cell tags).

    Returns ``(mesh, cell_tags | None, facet_tags | None)``; cell tags as a (ncells_local,) int array.
    """
    path = Path(path)
    if path.suffix == ".xdmf":
        with compat.xdmf_file(comm, path, "r") as f:
            mesh = None
            for name in ("mesh", "Grid"):       # dolfinx writes "mesh", meshio "Grid"
                try:
                    mesh = f.read_mesh(name=name)
                    break
                except RuntimeError:
                    continue
            if mesh is None:
                raise ValueError(f"{path}: no <Grid> named 'mesh' or 'Grid'")
            td = compat.tdim(mesh)
            ctags = ftags = None
            try:
                ct = f.read_meshtags(mesh, name=cell_tag_name)
                ctags = np.full(mesh.topology.index_map(td).size_local + mesh.topology.index_map(td).num_ghosts,
                                -1, np.int64)
                ctags[ct.indices] = ct.values
            except RuntimeError:
                pass
            try:
                mesh.topology.create_connectivity(td - 1, td)
                ftags = f.read_meshtags(mesh, name=facet_tag_name)
            except RuntimeError:
                pass
        return mesh, ctags, ftags

    import meshio
    kinds = {"hexahedron": 3, "tetra": 3, "quad": 2, "triangle": 2}
    names = {"hexahedron": "hexahedron", "tetra": "tetrahedron", "quad": "quadrilateral",
             "triangle": "triangle"}
    if comm.rank == 0:
        m = meshio.read(path)
        blocks = [(i, b) for i, b in enumerate(m.cells) if b.type in kinds]
        if not blocks:
            raise ValueError(f"{path}: no hexahedron/tetra/quad/triangle cells")
        top = max(kinds[b.type] for _, b in blocks)
        blocks = [(i, b) for i, b in blocks if kinds[b.type] == top]
        if len({b.type for _, b in blocks}) > 1:
            raise ValueError(f"{path}: mixed cell types are not supported")
        ctype = names[blocks[0][1].type]
        cells = np.vstack([b.data for _, b in blocks]).astype(np.int64)
        tag = None
        for key in ("gmsh:physical", "cell_tags", "medit:ref"):
            if key in m.cell_data:
                tag = np.concatenate([np.asarray(m.cell_data[key][i]) for i, _ in blocks]).astype(np.int64)
                break
        gd = 3 if top == 3 else (2 if np.allclose(m.points[:, 2:], 0) else 3)
        pts = m.points[:, :gd]
        if ctype == "hexahedron":   # meshio/VTK -> dolfinx (tensor-product) node order
            cells = cells[:, [0, 1, 3, 2, 4, 5, 7, 6]]
        elif ctype == "quadrilateral":
            cells = cells[:, [0, 1, 3, 2]]
        meta = (ctype, gd, cells.shape[1])
    else:
        meta = None
    meta = comm.bcast(meta, root=0)
    ctype, gd, nv = meta
    if comm.rank != 0:
        cells, pts, tag = np.zeros((0, nv), np.int64), np.zeros((0, gd)), None
    has_tag = comm.bcast(tag is not None if comm.rank == 0 else None, root=0)
    mesh = compat.create_mesh_from_arrays(comm, cells, pts, ctype)
    ctags = None
    if has_tag:
        alltags = comm.bcast(tag if comm.rank == 0 else None, root=0)
        ctags = alltags[compat.original_cell_index(mesh)]
    return mesh, ctags, None
