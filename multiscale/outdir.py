"""Output folders: checked before any work, and marked with the kind of run they hold.

* :func:`check_out_dir` (and :func:`check_out_file` for a single output file) refuses, before a run
  starts, an output path that is an existing file, lies under ``/proc``, ``/sys`` or ``/dev``, or
  cannot be created or written: it creates the missing folders, writes and removes a probe file, and
  removes again the folders it created, so a check leaves no trace.
* :func:`claim` writes the marker ``run.json`` (kind, source = the scenario file, start time) into the folder of a
  ``multiscale run`` and refuses a folder that holds a run of another kind (the outputs would mix), or a
  run of the same kind unless it is resumed (as ``dem_multiscale_triaxial`` always did). Folders
  written before the marker existed are recognised by the ``kind`` of their ``summary.json``.
  :func:`release` withdraws the marker of a run that failed before writing anything else.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

from .errors import MultiscaleError

MARKER = "run.json"
KERNEL_FS = ("/proc", "/sys", "/dev")


class OutputError(MultiscaleError, OSError):
    """An output path that cannot hold the results, or a folder that holds another run."""


def _make(path: Path) -> list[Path]:
    """Create ``path`` and its missing parents; returns the folders created (outermost first)."""
    a = Path(os.path.abspath(path))
    missing = []
    q = a
    while not q.exists():
        missing.append(q)
        q = q.parent
    if not q.is_dir():
        raise OutputError(f"{q} is a file, so no folder can be made under it")
    created = []
    for d in reversed(missing):
        d.mkdir()
        created.append(d)
    return created


def _remove_empty(created: list[Path]):
    for d in reversed(created):
        try:
            d.rmdir()
        except OSError:
            break


def check_out_dir(path: str | Path, what: str = "--out") -> Path:
    """Check that ``path`` can be a results folder (see the module doc); raises :class:`OutputError`
    naming ``what`` (the option) and the path. Returns the path."""
    p = Path(path)
    real = Path(os.path.realpath(p))
    for fs in KERNEL_FS:
        if real == Path(fs) or Path(fs) in real.parents:
            raise OutputError(f"{what} {p}: lies under {fs}, a kernel file system, not a place for results; "
                              "give a folder on disk")
    if p.exists() and not p.is_dir():
        raise OutputError(f"{what} {p}: exists and is a file, not a folder; give a folder path (or remove "
                          "the file)")
    created = []
    try:
        created = _make(p)
        probe = p / f".multiscale_write_probe_{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OutputError as e:
        raise OutputError(f"{what} {p}: {e}; give a folder path") from None
    except OSError as e:
        raise OutputError(f"{what} {p}: cannot write there ({e.strerror or e}); give a writable folder") from None
    finally:
        _remove_empty(created)
    return p


def check_out_file(path: str | Path, what: str = "--out") -> Path:
    """Check that the file ``path`` can be written: not a folder, its folder writable (see
    :func:`check_out_dir`). Returns the path."""
    p = Path(path)
    if p.is_dir():
        raise OutputError(f"{what} {p}: is a folder; give the name of the file to write")
    check_out_dir(p.parent if str(p.parent) else Path("."), what=f"{what} {p}: its folder")
    if p.exists() and not os.access(p, os.W_OK):
        raise OutputError(f"{what} {p}: exists and is not writable")
    return p


def run_info(folder: str | Path) -> dict | None:
    """What run a folder holds: its ``run.json`` marker, else ``{"kind": ...}`` of its summary.json,
    else None."""
    folder = Path(folder)
    for name in (MARKER, "summary.json"):
        f = folder / name
        if f.is_file():
            try:
                rec = json.loads(f.read_text())
            except (ValueError, OSError):
                continue
            if isinstance(rec, dict) and isinstance(rec.get("kind"), str):
                return rec
    return None


def claim(folder: str | Path, kind: str, source: str | Path, *, resume: bool, option: str | None = None) -> list[Path]:
    """Refuse or mark ``folder`` for a run of ``kind`` read from ``source`` (the scenario file); returns
    the folders created (for :func:`release`). ``resume``: the run continues (or, for a kind that
    cannot resume, replaces) a run of the same kind in the folder. ``option`` names the folder's
    command-line option in messages (default ``--resume`` or ``--out``)."""
    folder = Path(folder)
    held = run_info(folder)
    if held is not None:
        src = f" (from {held['source']})" if held.get("source") else ""
        if held["kind"] != kind:
            opt = option or ("--resume" if resume else "--out")
            raise OutputError(f"{opt} {folder}: the folder holds a run of kind {held['kind']!r}{src}, and this "
                              f"scenario is of kind {kind!r}; give another {opt} (or remove the folder), so "
                              "that the outputs do not mix")
        if not resume:
            raise OutputError(f"{folder} already holds a {kind} run{src}; continue it with --resume {folder}, "
                              "or give another --out (or remove the folder) to start afresh")
    created = _make(folder)
    if not (folder / MARKER).exists():
        rec = {"kind": kind, "source": str(Path(source).resolve()),
               "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        tmp = folder / (MARKER + ".tmp")
        tmp.write_text(json.dumps(rec, indent=2) + "\n")
        os.replace(tmp, folder / MARKER)
    return created


def release(folder: str | Path, created: list[Path]):
    """Withdraw the marker of a run that failed before it wrote anything else into ``folder``, and the
    folders :func:`claim` created for it."""
    folder = Path(folder)
    try:
        if [p.name for p in folder.iterdir()] == [MARKER]:
            (folder / MARKER).unlink()
            _remove_empty(created)
    except OSError:
        pass
