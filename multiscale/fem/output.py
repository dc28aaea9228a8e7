"""FE results: one XDMF time series of every field (whole mesh), history rows of global quantities.

``results.xdmf`` + ``results.h5`` are written by this module (h5py on rank 0, the fields gathered from
every rank), not by dolfinx's writer: dolfinx writes one temporal collection per function, which meshio's
``TimeSeriesReader`` reads only one of, and mis-writes a 6-vector DG0 as node data (platform notes).
Layout: one temporal collection ``fem``; its grid of every written step carries the mesh (topology and
geometry, stored once in ``/mesh`` of the HDF5 file) and all the fields of that step:

* ``displacement`` [m] at the mesh nodes, 3 components (z = 0 in plane strain; a P2 solution at the
  vertices),
* cell data, DG0 cell averages (volume-weighted over the cell's Gauss points): ``stress`` [Pa] and
  ``strain`` [-] (3x3 tensors, tension positive; plane strain: the zz strain is 0 and sig_zz is the
  out-of-plane stress), ``plastic_shear_strain`` (gamma_p) [-], ``friction`` and ``dilatancy`` in the
  model's units: Drucker-Prager eta and beta [-], Matsuoka-Nakai phi and psi in **radians**, as in
  history.csv,
* any extra cell fields of the caller.

Nodes and cells are stored in the mesh's input order (creation or file order), so the files of a serial
and of an MPI run of the same scenario are directly comparable. The units are stated in an
``<Information Name="units">`` element of the domain. The XML is rewritten (atomically) after every
step: an interrupted run leaves a readable file with every step written so far, and a resumed run
keeps the steps up to its checkpoint and appends.

Everything collective; only rank 0 writes the CSV/JSON/XDMF/HDF5 files (see :mod:`multiscale.output`).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..constitutive import invariants as inv
from ..constitutive.tensors import from_mandel
from . import compat

XDMF_TOPOLOGY = {"triangle": "Triangle", "quadrilateral": "Quadrilateral", "tetrahedron": "Tetrahedron",
                 "hexahedron": "Hexahedron"}
# dolfinx (tensor-product) vertex order -> XDMF/VTK order
_TO_VTK = {"quadrilateral": [0, 1, 3, 2], "hexahedron": [0, 1, 3, 2, 4, 5, 7, 6]}


def angle_units(model_names) -> str:
    """The units of the friction and dilatancy fields/columns for the regions' models."""
    kinds = sorted(set(model_names.values()) if isinstance(model_names, dict) else set(model_names))
    text = {"drucker_prager": "Drucker-Prager eta, beta [-]",
            "matsuoka_nakai": "Matsuoka-Nakai phi, psi [rad]"}
    return "; ".join(text.get(k, k) for k in kinds)


class XDMFWriter:
    """Time series of the displacement and the cell averages of the state of a MechanicsProblem.

    ``model_names`` ({region: model}) states the units of friction and dilatancy; ``resume_t``: keep the
    steps of an existing file written before this time and append (a resumed run, which writes its
    checkpoint's step again); ``extra_units``: {name: unit} of the extra cell fields passed to
    :meth:`write`."""

    def __init__(self, problem, path: Path, model_names=None, resume_t: float | None = None,
                 extra_units: dict | None = None):
        self.pb = problem
        mesh = problem.mesh
        self.comm = comm = mesh.comm
        self.path = Path(path)
        self.h5path = self.path.with_suffix(".h5")
        self.cell = compat.cell_name(mesh)
        self.gdim = compat.gdim(mesh)
        nc = problem.qmap.ncells
        geo = compat.geometry_dofmap(mesh)[:nc]
        nodes_in = compat.geometry_input_indices(mesh)
        x = mesh.geometry.x[:, : self.gdim]
        # displacement at the geometry nodes of the owned cells: the first nv (vertex) dofs of a cell
        # are its geometry nodes in the same order, for P1 and P2 alike (checked on the coordinates)
        nv = geo.shape[1]
        vdofs = compat.cell_dofs(problem.V)[:nc, :nv]
        node_dof = np.full(x.shape[0], -1, np.int64)
        node_dof[geo.reshape(-1)] = vdofs.reshape(-1)
        used = np.nonzero(node_dof >= 0)[0]
        self._node_dof = node_dof[used]
        xv = problem.V.tabulate_dof_coordinates()[self._node_dof, : self.gdim]
        if not np.allclose(xv, x[used], rtol=0, atol=1e-9 * max(1.0, float(np.abs(x).max(initial=0.0)))):
            raise RuntimeError("XDMFWriter: the vertex dofs of the displacement space do not match the "
                               "geometry nodes")
        cells_in = compat.original_cell_index(mesh)[:nc]
        parts = comm.gather((nodes_in[used], x[used], cells_in, nodes_in[geo]), root=0)
        self.n_nodes = compat.num_global_nodes(mesh)
        self.n_elements = compat.num_global_cells(mesh)
        units = [
            "SI units; stresses and strains tension positive (small strain; 3x3 tensors)",
            "displacement [m] at the nodes (3 components; z = 0 in plane strain)",
            "cell data are DG0 cell averages over the Gauss points: stress [Pa], strain [-], "
            "plastic_shear_strain gamma_p [-], friction and dilatancy: "
            + (angle_units(model_names) if model_names else "the model's units"),
        ] + [f"{k} [{u}]" for k, u in (extra_units or {}).items()]
        if problem.degree != 1:
            units[1] += "; a P2 solution: its vertex values"
        self.units = units
        self.nv = nv
        self.steps = []          # (time, hdf5 group) of the steps in the file
        if comm.rank == 0:
            import h5py
            self._node_order = np.concatenate([p[0] for p in parts])
            self._cell_order = np.concatenate([p[2] for p in parts])
            X = np.zeros((self.n_nodes, self.gdim))
            X[self._node_order] = np.concatenate([p[1] for p in parts])
            T = np.zeros((self.n_elements, nv), np.int64)
            T[self._cell_order] = np.concatenate([p[3].reshape(-1, nv) for p in parts])
            if self.cell in _TO_VTK:
                T = T[:, _TO_VTK[self.cell]]
            if self.cell in ("triangle", "quadrilateral") and self.gdim == 2:
                # counter-clockwise polygons (positive area, normals along +z in ParaView)
                x_, y_ = X[T, 0], X[T, 1]
                cw = np.sum(x_ * np.roll(y_, -1, axis=1) - np.roll(x_, -1, axis=1) * y_, axis=1) < 0
                T[cw] = T[cw][:, ::-1]
            mode = "a" if (resume_t is not None and self.h5path.exists()) else "w"
            self.h5 = h5py.File(self.h5path, mode)
            if mode == "a":
                for name in sorted(self.h5.get("steps", {}), key=int):
                    t = float(self.h5["steps"][name].attrs["time"])
                    if t < resume_t - 1e-12:
                        self.steps.append((t, f"steps/{name}"))
                    else:
                        del self.h5["steps"][name]
            for name, data in (("mesh/geometry", X), ("mesh/topology", T)):
                if name in self.h5:
                    del self.h5[name]
                self.h5.create_dataset(name, data=data)
            self.h5.flush()
            self._write_xml()

    # -- fields ------------------------------------------------------------------------------------------
    def cell_fields(self) -> dict[str, np.ndarray]:
        """The DG0 cell averages of the committed state on the owned cells, as written."""
        q = self.pb.qmap
        c = q.committed
        return {
            "stress": from_mandel(q.cell_average(c["stress"])).reshape(-1, 9),
            "strain": from_mandel(q.cell_average(c["strain"])).reshape(-1, 9),
            "plastic_shear_strain": q.cell_average(c["gamma_p"]),
            "friction": q.cell_average(c["friction"]),
            "dilatancy": q.cell_average(c["dilatancy"]),
        }

    def write(self, t: float, extra: dict | None = None):
        """Append the state at time ``t``: displacement, the cell averages and ``extra`` cell fields
        ({name: (owned cells,) or (owned cells, k) array}). Collective."""
        u = self.pb.u.x.array.reshape(-1, self.gdim)[self._node_dof]
        u3 = np.zeros((u.shape[0], 3))
        u3[:, : self.gdim] = u
        fields = self.cell_fields()
        fields.update(extra or {})
        names = list(fields)
        parts = self.comm.gather((u3, [np.asarray(fields[k], float) for k in names]), root=0)
        if self.comm.rank != 0:
            return
        U = np.zeros((self.n_nodes, 3))
        U[self._node_order] = np.concatenate([p[0] for p in parts])
        k = len(self.steps)
        while f"steps/{k}" in self.h5:
            k += 1
        g = self.h5.create_group(f"steps/{k}")
        g.attrs["time"] = float(t)
        g.create_dataset("displacement", data=U)
        for j, name in enumerate(names):
            loc = [p[1][j] for p in parts]
            shape = next((a.shape[1:] for a in loc if a.size), loc[0].shape[1:])
            A = np.zeros((self.n_elements,) + tuple(shape))
            A[self._cell_order] = np.concatenate([a.reshape((-1,) + tuple(shape)) for a in loc])
            g.create_dataset(name, data=A)
        self.h5.flush()
        self.steps.append((float(t), f"steps/{k}"))
        self._write_xml()

    # -- the XML -----------------------------------------------------------------------------------------
    def _write_xml(self):
        from xml.sax.saxutils import quoteattr
        h5 = self.h5path.name
        nv = self.nv
        geo_type = "XYZ" if self.gdim == 3 else "XY"

        def item(path, dims, number="Float"):
            prec = "8"
            return (f'<DataItem Dimensions="{dims}" NumberType="{number}" Precision="{prec}" Format="HDF">'
                    f"{h5}:/{path}</DataItem>")

        lines = ['<?xml version="1.0"?>', '<Xdmf Version="3.0">', "<Domain>",
                 f'<Information Name="units" Value={quoteattr(" | ".join(self.units))}/>',
                 '<Grid Name="fem" GridType="Collection" CollectionType="Temporal">']
        for t, grp in self.steps:
            g = self.h5[grp]
            lines.append(f'<Grid Name="t={t!r}" GridType="Uniform">')
            lines.append(f'<Topology TopologyType="{XDMF_TOPOLOGY[self.cell]}" NumberOfElements="{self.n_elements}" '
                         f'NodesPerElement="{nv}">' + item("mesh/topology", f"{self.n_elements} {nv}", "Int") + "</Topology>")
            lines.append(f'<Geometry GeometryType="{geo_type}">'
                         + item("mesh/geometry", f"{self.n_nodes} {self.gdim}") + "</Geometry>")
            lines.append(f'<Time Value="{t!r}"/>')
            for name in g:
                d = g[name]
                center = "Node" if name == "displacement" else "Cell"
                kind = {1: "Scalar", 3: "Vector", 9: "Tensor"}.get(int(np.prod(d.shape[1:], dtype=int)), "Matrix")
                dims = " ".join(str(n) for n in d.shape)
                lines.append(f'<Attribute Name={quoteattr(name)} AttributeType="{kind}" Center="{center}">'
                             + item(f"{grp}/{name}", dims) + "</Attribute>")
            lines.append("</Grid>")
        lines += ["</Grid>", "</Domain>", "</Xdmf>", ""]
        tmp = self.path.with_suffix(".xdmf.tmp")
        tmp.write_text("\n".join(lines))
        os.replace(tmp, self.path)

    def close(self):
        if self.comm.rank == 0 and getattr(self, "h5", None) is not None:
            self.h5.close()
            self.h5 = None


def history_row(problem, step: int, t: float, iterations: int, axis: int, model_names, dp_equiv) -> dict:
    """Global quantities of the committed state: volume averages (named as the material-point driver's
    columns; friction and dilatancy in the model's units, Matsuoka-Nakai angles in radians), boundary force
    resultants ``F{x,y,z}_{boundary}`` [N; N/m per unit thickness in plane strain] and Newton statistics."""
    q = problem.qmap
    sig = q.average("stress")
    eps = q.average("strain")
    fr, di = q.average("friction"), q.average("dilatancy")
    mu, beta = dp_equiv(fr, di)
    cols = inv.state_columns([step], np.asarray(eps, float)[None], np.asarray(sig, float)[None], [mu], [beta])
    row = {"step": step, "t": t, **{k: float(v[0]) for k, v in cols.items() if k != "step"}}
    row["friction"], row["dilatancy"] = float(fr), float(di)
    row["gamma_p"] = float(q.average("gamma_p"))
    row["axial_strain"] = float(eps[axis])
    for name, f in problem.boundary_forces().items():
        for i in range(problem.gdim):
            row[f"F{'xyz'[i]}_{name}"] = float(f[i])
    row["plastic_points"] = q.global_counts()["plastic_points"]
    row["newton_iterations"] = iterations
    return row
