"""The committed states of a DEM cell on disk: one folder, its ``cell.json`` and ``states/``.

Layout (see ``docs/dem.md``)::

    workdir/
      cell.json              {"params": DEMParams fields, "meta": seed, time step, index of the committed state, ...}
      data.txt               the seeded loose packing (read_data)
      states/NNNN.restart    one LIGGGHTS restart per committed state
      states/NNNN.json       wall positions, stress (3x3, Pa, tension positive) and record of that state
      runs/KKKK_<op>/        one directory per LIGGGHTS run

:class:`CellStore` is the only code that writes these files. A state commits only after its run
succeeded: the run's ``out.restart`` is moved into ``states/``, its ``.json`` written, then
``cell.json`` is rewritten atomically, last. Parameters changed between runs (a relaxation switch, a
tolerance) go through :meth:`CellStore.update_params`, which writes ``cell.json`` at once, so a clone or
a later :meth:`CellStore.load` sees them.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
from dataclasses import fields
from pathlib import Path

from ..errors import DEMError
from .params import DEMParams


def write_json(path: Path, obj) -> None:
    """``obj`` as indented JSON in ``path``, atomically (a temporary file, then rename)."""
    from ..output import _jsonable
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(_jsonable(obj), indent=2) + "\n")
    os.replace(tmp, path)


class CellStore:
    """The folder of one cell: parameters, meta data and committed states.

    ``params`` (:class:`DEMParams`) and ``meta`` (dict: ``seed``, ``dt`` [s], ``skin`` [m], radii
    statistics [m, m^3], ``box`` [m], ``state`` = index of the committed state, ...) are the content of
    ``cell.json``."""

    def __init__(self, workdir, params: DEMParams, meta: dict):
        self.workdir = Path(workdir)
        self.params = params
        self.meta = meta

    # -- opening -------------------------------------------------------------------------------------
    @staticmethod
    def holds_cell(workdir) -> bool:
        """Whether ``workdir`` holds a cell (its ``cell.json``)."""
        return (Path(workdir) / "cell.json").exists()

    @classmethod
    def load(cls, workdir) -> "CellStore":
        workdir = Path(workdir)
        f = workdir / "cell.json"
        if not f.exists():
            raise DEMError(f"{workdir}: no cell.json (not a DEM cell working directory)")
        d = json.loads(f.read_text())
        return cls(workdir, DEMParams.from_dict(d["params"]), d["meta"])

    @classmethod
    def create(cls, workdir, params: DEMParams, meta: dict) -> "CellStore":
        """A new cell's folders (``states/``, ``runs/``); nothing committed and ``cell.json`` not yet
        written (the first commit writes it)."""
        workdir = Path(workdir)
        if cls.holds_cell(workdir):
            raise DEMError(f"{workdir} already holds a DEM cell; use DEMCell.load (or DEMCell.open)")
        (workdir / "states").mkdir(parents=True, exist_ok=True)
        (workdir / "runs").mkdir(exist_ok=True)
        return cls(workdir, params, meta)

    def clone_to(self, new_workdir, state: int | None = None) -> "CellStore":
        """Copy the committed state (only; or the earlier committed state ``state``) and ``data.txt``
        into a new folder, with ``meta["cloned_from"]`` and without the grain output (a clone is another
        cell: its owner chooses whether its grains are written)."""
        new = Path(new_workdir)
        if self.holds_cell(new):
            raise DEMError(f"{new} already holds a DEM cell")
        k = self.meta["state"] if state is None else int(state)
        if not (self.workdir / "states" / f"{k:04d}.restart").exists():
            raise DEMError(f"{self.workdir}: no committed state {k} to clone")
        (new / "states").mkdir(parents=True, exist_ok=True)
        (new / "runs").mkdir(exist_ok=True)
        shutil.copy2(self.workdir / "data.txt", new / "data.txt")
        for ext in ("restart", "json"):
            shutil.copy2(self.workdir / "states" / f"{k:04d}.{ext}", new / "states" / f"{k:04d}.{ext}")
        meta = dict(self.meta, state=k,
                    cloned_from=str(self.workdir.resolve()) + ("" if state is None else f" state {k}"))
        meta.pop("grains", None)
        store = CellStore(new, DEMParams.from_dict(self.params.to_dict()), meta)
        store.save()
        return store

    # -- parameters and meta data ------------------------------------------------------------------
    def save(self) -> None:
        """Write ``cell.json`` (atomically)."""
        write_json(self.workdir / "cell.json", {"params": self.params.to_dict(), "meta": self.meta})

    def update_params(self, **changes) -> DEMParams:
        """Change parameters of the cell (e.g. ``advance_skip_relax=False``) and write ``cell.json``;
        an unknown name is a DEMError naming the fields. Returns the parameters."""
        names = {f.name for f in fields(DEMParams)}
        bad = sorted(set(changes) - names)
        if bad:
            raise DEMError(f"{self.workdir}: unknown DEM cell parameter(s) {bad}; the fields of DEMParams are "
                           f"{sorted(names)}")
        for k, v in changes.items():
            setattr(self.params, k, v)
        self.save()
        return self.params

    @contextlib.contextmanager
    def temporary_params(self, **changes):
        """``with store.temporary_params(advance_skip_relax=False): ...``: the changes hold inside the
        block (and are written, so clones made inside see them); the old values come back at its end,
        also on an error, and ``cell.json`` is written again."""
        old = {k: getattr(self.params, k) for k in changes if hasattr(self.params, k)}
        try:
            for k, v in changes.items():
                if k not in old:
                    raise DEMError(f"{self.workdir}: unknown DEM cell parameter {k!r}")
                setattr(self.params, k, v)
            yield self.params
        finally:
            for k, v in old.items():
                setattr(self.params, k, v)
            self.save()

    def update_meta(self, **changes) -> dict:
        """Set (or, with a value None, remove) keys of the meta data and write ``cell.json``."""
        for k, v in changes.items():
            if v is None:
                self.meta.pop(k, None)
            else:
                self.meta[k] = v
        self.save()
        return self.meta

    # -- committed states --------------------------------------------------------------------------
    @property
    def index(self) -> int | None:
        """Index of the committed state (None before the first commit)."""
        return self.meta["state"]

    def state_path(self, k: int | None = None, ext: str = "json") -> Path:
        k = self.meta["state"] if k is None else int(k)
        return self.workdir / "states" / f"{k:04d}.{ext}"

    def state(self, k: int | None = None) -> dict:
        """The ``states/NNNN.json`` dict of committed state ``k`` (default: the current one); DEMError if
        there is none."""
        p = self.state_path(k)
        if not p.exists():
            raise DEMError(f"{self.workdir}: no committed state {self.meta['state'] if k is None else k}")
        return json.loads(p.read_text())

    def restart_path(self, k: int | None = None) -> Path:
        return self.state_path(k, "restart")

    def indices(self) -> list[int]:
        """Indices of the committed states kept in ``states/``, ascending (a clone starts with one)."""
        st = self.workdir / "states"
        return sorted(int(p.stem) for p in st.glob("*.json") if p.stem.isdigit())

    def committed_states(self) -> list[dict]:
        """Every committed state kept in ``states/``, in order: the ``states/NNNN.json`` dicts (keys
        ``index``, ``op``, ``run``, ``lo``, ``hi`` [m], ``stress``, ``wall_stress`` [Pa, tension positive],
        ``record``), each with ``index`` set to its file's number."""
        return [dict(self.state(k), index=k) for k in self.indices()]

    def next_rundir(self, op: str) -> Path:
        """A new ``runs/KKKK_<op>`` directory."""
        runs = self.workdir / "runs"
        runs.mkdir(exist_ok=True)
        ks = [int(p.name[:4]) for p in runs.iterdir() if p.name[:4].isdigit()]
        d = runs / f"{(max(ks) + 1 if ks else 0):04d}_{op}"
        d.mkdir()
        return d

    def commit(self, rundir: Path, state: dict) -> int:
        """Make the successful run ``rundir``'s ``out.restart`` the next committed state, with the
        ``states/NNNN.json`` content ``state`` (its ``index`` set here); writes ``cell.json`` last.
        Returns the new index."""
        k = 0 if self.meta["state"] is None else self.meta["state"] + 1
        st = self.workdir / "states"
        os.replace(Path(rundir) / "out.restart", st / f"{k:04d}.restart")
        write_json(st / f"{k:04d}.json", dict(state, index=k))
        self.meta["state"] = k
        self.save()
        return k

    def digest(self) -> str:
        """sha256 of the committed states and ``cell.json``: equal before and after a call exactly when
        that call committed nothing."""
        h = hashlib.sha256()
        for p in sorted((self.workdir / "states").iterdir()):
            h.update(p.name.encode())
            h.update(p.read_bytes())
        h.update((self.workdir / "cell.json").read_bytes())
        return h.hexdigest()

    def adopt(self, src: "CellStore") -> None:
        """Copy ``data.txt``, ``states/`` and ``runs/`` of another (a calibration trial's) folder here."""
        for name in ("data.txt", "states", "runs"):
            s = src.workdir / name
            (shutil.copytree if s.is_dir() else shutil.copy2)(s, self.workdir / name)
