"""Probes of a :class:`~multiscale.fem.problem.MechanicsProblem`'s displacement at its mesh nodes.

What a scenario reads off the FE solution without touching dolfinx objects: the displacement along a
vertical edge (LVDT readings), the coordinates of the nodes of a set of cells (to place a path-following
functional), and the deformed cells of a quadrilateral mesh (for plots). Lengths in m, displacements in m;
every function returns the same arrays on every MPI rank where it says "gathered".
"""
from __future__ import annotations

import numpy as np


def edge_displacement(pb, x_edge: float, heights, tol=1e-9, component: int = 0) -> np.ndarray:
    """Displacement ``component`` (default u_x) [m] at ``heights`` [m] along the vertical edge
    ``x = x_edge``, linear between its nodes (exact for Q1); gathered over the ranks."""
    V = pb.V
    bs = V.dofmap.index_map_bs
    nloc = V.dofmap.index_map.size_local
    X = V.tabulate_dof_coordinates()[:nloc]
    ux = pb.u.x.array.reshape(-1, bs)[:nloc, component]
    on = np.abs(X[:, 0] - x_edge) < tol * max(1.0, abs(x_edge)) + 1e-12
    ys = pb.comm.allgather(X[on, 1])
    us = pb.comm.allgather(ux[on])
    y, u = np.concatenate(ys), np.concatenate(us)
    o = np.argsort(y)
    return np.interp(np.asarray(heights, float), y[o], u[o])


def cell_node_coordinates(pb, cells) -> np.ndarray:
    """Coordinates (n, gdim) [m] of the displacement nodes of the owned ``cells`` (local cell indices) of
    every rank, gathered in rank order (a node shared by ranks appears once per rank holding it)."""
    V = pb.V
    X = V.tabulate_dof_coordinates()
    cells = np.asarray(cells, np.int64)
    nodes = np.unique(np.concatenate([V.dofmap.cell_dofs(int(c)) for c in cells])) if cells.size \
        else np.zeros(0, int)
    P = X[nodes, :pb.gdim] if nodes.size else np.zeros((0, pb.gdim))
    return np.concatenate(pb.comm.allgather(P), axis=0)


def deformed_quads(pb, scale: float = 1.0) -> np.ndarray:
    """The owned cells of a 2-D quadrilateral mesh displaced by ``scale`` u: (cells, 4, 2) vertex
    coordinates [m] in counter-clockwise order (for a polygon plot). Needs the Q1 displacement space
    (its nodes are the mesh vertices)."""
    from scipy.spatial import cKDTree
    mesh = pb.mesh
    X = mesh.geometry.x[:, :2]
    dm = mesh.geometry.dofmap
    conn = np.asarray(dm.array if hasattr(dm, "array") else dm).reshape(-1, 4)[: pb.qmap.ncells]
    # nodal displacement at geometry nodes (Q1 space shares the vertex positions)
    Vx = pb.V.tabulate_dof_coordinates()[:, :2]
    u = pb.u.x.array.reshape(-1, 2)
    idx = cKDTree(Vx).query(X)[1]
    Y = X + scale * u[idx]
    return Y[conn[:, [0, 1, 3, 2]]]
