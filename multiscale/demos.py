"""The shipped demos (``demos/*.toml`` of the source tree), for ``multiscale demos``.

The list is kept as data in the demo files themselves: each names what it is (its ``title`` key, or
else its first comment line) and how long it takes, in a comment line ``# expected run time: ...``
(measured on the 2-core development machine). tests/test_cli.py checks that every demo has both.
"""
from __future__ import annotations

import re
import tomllib
from pathlib import Path

from .errors import MultiscaleError

FOLDER = Path(__file__).resolve().parent.parent / "demos"
RUN_TIME = re.compile(r"^#\s*expected run time:\s*(.+?)\s*$", re.IGNORECASE | re.MULTILINE)


def read_demo(path: Path) -> dict:
    """``{"file", "kind", "title", "run_time"}`` of one demo file (run_time None when not stated)."""
    text = path.read_text(encoding="utf-8")
    data = tomllib.loads(text)
    title = data.get("title")
    if not title:
        first = next((ln.lstrip("# ").strip() for ln in text.splitlines() if ln.startswith("#")), "")
        title = first
    m = RUN_TIME.search(text)
    return {"file": path, "kind": data.get("kind", "?"), "title": title,
            "run_time": m.group(1) if m else None}


def list_demos(folder: Path = FOLDER) -> list[dict]:
    """Every ``*.toml`` in ``folder``, by name."""
    if not folder.is_dir():
        raise MultiscaleError(f"no demos folder at {folder}: the demos ship with the source tree "
                              "(a clone of the repository, installed with pip install -e)")
    return [read_demo(p) for p in sorted(folder.glob("*.toml"))]
