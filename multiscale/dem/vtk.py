"""VTK files of the grains of chosen DEM cells at their committed states, for ParaView and meshio.

A scenario names the cells in a ``grains`` table (the same layout in every scenario kind; where the
table goes is in ``docs/dem.md``)::

    [dem.grains]                     # shear band; [material.REGION.dem.grains] in fem; [grains] in
    cells = ["band:0", "outside:0"]  # dem_triaxial / dem_multiscale_triaxial; "band:*" = every band cell
    every = 1                        # every k-th committed state (by state index)
    contacts = false                 # also the contact network (one extra LIGGGHTS run 0 per state)

A cell name is ``REGION:INDEX``: REGION is the region the scenario gives the cell (``band``,
``outside``, a material region's name, ``cell``, ``dns``, ``independent``, ``stress_dilatancy``),
INDEX its number in that region (element order; under MPI, the cells of rank 0).

Each chosen cell writes, into ``OUT/grains/`` (``OUT`` the folder of its region's outputs):

* ``NAME/grains_KKKK.vtu``: one VTK point per grain (a ``vertex`` cell each) at committed state KKKK,
  point data ``id``, ``radius`` [m], ``velocity`` [m/s], ``angular_velocity`` [rad/s], ``force`` [N]
  (total force on the grain); the header comment holds the state index, its solid fraction and
  p, q [Pa] (meshio 5.0 writes no VTU field data);
* ``NAME/box_KKKK.vtu``: the cell box (the wall planes, or the periodic box) as its 12 edges;
* with ``contacts``: ``NAME/contacts_KKKK.vtu``, one line per grain-grain contact from centre to
  centre, cell data ``force`` [N] (on the first grain) and ``force_magnitude``;
* ``NAME.pvd``: the time series of the three (parts 0, 1, 2), "time" = the state index. In ParaView:
  open it, *Glyph* with glyph type Sphere (radius 0.5), orientation off, scale array ``radius``, scale
  factor 2: each sphere then has the grain's radius.

SI units; stresses tension positive, ``p`` and ``q`` compression positive as in the cell record.

Cost: the grains of a committed state come from a ``write_dump`` in the committing deck (< 0.3 ms per
state on 400 grains, measured); the state a cell has when it is chosen, and every state when
``contacts`` is set, comes from :meth:`multiscale.dem.cell.DEMCell.dump_grains` (one LIGGGHTS
``run 0`` on the restart: 0.17 s on 400 grains in walls, 0.13 s on 300 in a periodic box).
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ScenarioError

HEADER = ("multiscale DEM grains: SI units (m, m/s, rad/s, N, Pa); point = grain centre, radius = grain "
          "radius; force = total force on the grain; stresses tension positive, p and q compression positive")
_NAME = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*):(\d+|\*)$")


@dataclass
class GrainOutput:
    """The parsed ``grains`` table: which cells write their grains, how often, with contacts or not."""
    cells: tuple[str, ...] = ()
    every: int = 1
    contacts: bool = False

    @classmethod
    def from_table(cls, t, regions=None) -> "GrainOutput | None":
        """Read a ``grains`` table (None if absent). ``regions``: the region names the scenario has;
        a name with another region is refused, naming the ones there are."""
        if t is None:
            return None
        cells = t.raw("cells", None, list)
        if cells is None:
            raise t.error("cells", "missing (required): the cells to write, e.g. cells = [\"band:0\"]")
        for c in cells:
            m = _NAME.match(c) if isinstance(c, str) else None
            if m is None:
                raise t.error("cells", f"a cell is named REGION:INDEX (INDEX a number or *), got {c!r}")
            if regions is not None and m.group(1) not in regions:
                raise t.error("cells", f"no region {m.group(1)!r} here (cell {c!r}); the regions with DEM "
                                       f"cells are {', '.join(repr(r) for r in regions)}")
        out = cls(cells=tuple(cells), every=t.integer("every", 1, lo=1), contacts=t.boolean("contacts", False))
        t.finish()
        return out

    def for_region(self, region: str) -> "GrainOutput | None":
        """The part of this output naming ``region`` (None if it names none of its cells)."""
        cells = tuple(c for c in self.cells if c.split(":")[0] == region)
        return GrainOutput(cells, self.every, self.contacts) if cells else None

    def wants(self, region: str, index: int) -> bool:
        return f"{region}:{int(index)}" in self.cells or f"{region}:*" in self.cells

    def attach(self, cell, region: str, index: int, folder) -> bool:
        """If ``region:index`` is named: from now on ``cell`` writes its grains into ``folder/grains``
        at every ``every``-th committed state, starting with its current one (written now). Returns
        whether the cell was chosen."""
        if not self.wants(region, index):
            return False
        cell.update_meta(grains={"folder": str((Path(folder) / "grains").resolve()), "name": f"{region}_{int(index)}",
                                 "every": int(self.every), "contacts": bool(self.contacts)})
        write_committed(cell, None)
        return True


def attach_all(spec: "GrainOutput | None", cells, region: str, folder) -> int:
    """:meth:`GrainOutput.attach` for ``cells`` numbered 0, 1, ... in ``region``; returns how many."""
    if spec is None:
        return 0
    return sum(spec.attach(c, region, i, folder) for i, c in enumerate(cells))


# -- writing ---------------------------------------------------------------------------------------

def write_committed(cell, rundir: Path | None) -> Path | None:
    """Write the grains of ``cell``'s committed state (called by ``DEMCell._commit``): from the run's
    ``grains.txt`` if the committing deck wrote one, else from :meth:`DEMCell.dump_grains`. Does
    nothing unless the state index is a multiple of ``every``. Returns the grains file written."""
    from . import deck
    g = cell.meta["grains"]
    k = int(cell.meta["state"])
    if k % int(g.get("every", 1)):
        return None
    contacts = None
    f = None if rundir is None else Path(rundir) / "grains.txt"
    if f is not None and f.exists() and not g.get("contacts"):
        cols = deck.parse_grains(f)
    else:
        cols, contacts, _ = cell.dump_grains(k, contacts=bool(g.get("contacts")))
    st = cell.state
    return write_state(Path(g["folder"]), g["name"], k, cols, np.array(st["lo"]), np.array(st["hi"]),
                       st["record"], contacts, periodic=cell.periodic)


def _vtu(path: Path, mesh, note: str = "") -> None:
    """meshio's VTU with the units header (and ``note``) in place of meshio's comment, atomically."""
    import meshio
    tmp = path.with_name(path.name + ".tmp.vtu")
    meshio.write(tmp, mesh)
    text = tmp.read_text()
    text = re.sub(r"<!--.*?-->", f"<!-- {HEADER}{'; ' + note if note else ''} -->", text, count=1)
    tmp.write_text(text)
    os.replace(tmp, path)


def box_edges(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """(8 corners, 12 edges as index pairs) of the box [lo, hi]."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[(hi if (c >> a) & 1 else lo)[a] for a in range(3)] for c in range(8)])
    edges = np.array([(c, c | (1 << a)) for c in range(8) for a in range(3) if not (c >> a) & 1])
    return corners, edges


def grains_mesh(cols: dict):
    """The meshio mesh of one grain dump (:func:`multiscale.dem.deck.parse_grains` columns)."""
    import meshio
    x = np.stack([cols["x"], cols["y"], cols["z"]], -1)
    n = len(x)
    pd = {"id": cols["id"].astype(np.int64), "radius": cols["radius"],
          "velocity": np.stack([cols["vx"], cols["vy"], cols["vz"]], -1),
          "angular_velocity": np.stack([cols["omegax"], cols["omegay"], cols["omegaz"]], -1),
          "force": np.stack([cols["fx"], cols["fy"], cols["fz"]], -1)}
    return meshio.Mesh(x, [("vertex", np.arange(n, dtype=np.int64)[:, None])], point_data=pd)


def contacts_mesh(rows: np.ndarray, lo, hi, periodic: bool):
    """Contact lines from :func:`multiscale.dem.deck.parse_contacts` rows (x1 x2 id1 id2 periodic f):
    a contact across a periodic boundary is drawn from grain 1 to the nearest image of grain 2."""
    import meshio
    x1, x2, f = rows[:, 0:3], rows[:, 3:6].copy(), rows[:, 9:12]
    if periodic and len(rows):
        L = np.asarray(hi, float) - np.asarray(lo, float)
        x2 = x1 - ((x1 - x2) - L * np.round((x1 - x2) / L))
    m = len(rows)
    pts = np.concatenate([x1, x2]) if m else np.zeros((0, 3))
    lines = np.stack([np.arange(m), m + np.arange(m)], -1).astype(np.int64)
    return meshio.Mesh(pts, [("line", lines)], cell_data={"force": [f], "force_magnitude": [np.linalg.norm(f, axis=1)]})


def write_state(folder: Path, name: str, k: int, cols: dict, lo, hi, record: dict | None = None,
                contacts: np.ndarray | None = None, periodic: bool = False) -> Path:
    """Write state ``k`` of cell ``name`` into ``folder`` (layout in the module docstring), remove that
    cell's files of later states (left by an abandoned run segment) and rewrite ``NAME.pvd``."""
    import meshio
    d = Path(folder) / name
    d.mkdir(parents=True, exist_ok=True)
    out = d / f"grains_{k:04d}.vtu"
    note = f"cell {name}, committed state {k}, DEM step {cols.get('step', '?')}"
    if record:
        note += "".join(f", {key} = {float(record[key])!r}{u}" for key, u in
                        (("solid_fraction", ""), ("p", " Pa"), ("q", " Pa")) if key in record)
    _vtu(out, grains_mesh(cols), note)
    corners, edges = box_edges(lo, hi)
    _vtu(d / f"box_{k:04d}.vtu", meshio.Mesh(corners, [("line", edges.astype(np.int64))]))
    if contacts is not None:
        _vtu(d / f"contacts_{k:04d}.vtu", contacts_mesh(contacts, lo, hi, periodic))
    for p in d.glob("*_[0-9][0-9][0-9][0-9].vtu"):
        if int(p.stem[-4:]) > k:
            p.unlink()
    write_pvd(Path(folder), name)
    return out


def write_pvd(folder: Path, name: str) -> Path:
    """``folder/NAME.pvd``: every ``NAME/{grains,box,contacts}_KKKK.vtu`` there, time = KKKK."""
    d = Path(folder) / name
    rows = []
    for part, kind in enumerate(("grains", "box", "contacts")):
        for p in sorted(d.glob(f"{kind}_[0-9][0-9][0-9][0-9].vtu")):
            rows.append((int(p.stem[-4:]), part, f"{name}/{p.name}"))
    rows.sort()
    text = ['<?xml version="1.0"?>',
            f"<!-- {HEADER}; timestep = committed state index of the DEM cell; part 0 grains, 1 cell box, "
            "2 contacts -->",
            '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">', "<Collection>"]
    text += [f'<DataSet timestep="{k}" group="" part="{part}" file="{f}"/>' for k, part, f in rows]
    text += ["</Collection>", "</VTKFile>"]
    pvd = Path(folder) / f"{name}.pvd"
    tmp = pvd.with_name(pvd.name + ".tmp")
    tmp.write_text("\n".join(text) + "\n")
    os.replace(tmp, pvd)
    return pvd


def write_run_end(cell, rundir: Path, record: dict) -> Path | None:
    """The end state of an uncommitted run of ``cell`` (the triaxial DNS) as frame ``state + 1`` of its
    grains, from the run's ``grains.txt`` (``record``: that run's final record, for the header)."""
    from . import deck
    g = cell.meta["grains"]
    f = Path(rundir) / "grains.txt"
    if not f.exists():
        return None
    return write_state(Path(g["folder"]), g["name"], int(cell.meta["state"]) + 1, deck.parse_grains(f),
                       np.array(record["lo"]), np.array(record["hi"]), record, periodic=cell.periodic)
