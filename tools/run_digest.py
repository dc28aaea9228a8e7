"""Copy the small outputs of a run folder into a digest folder that can be committed, so that a long
run's measurements survive the loss of its (large) run folder.

    python tools/run_digest.py RUN OUT [--max-mb 5]

A digest is a run folder without what only a resume needs: every file of ``RUN`` (at any depth) that is a
CSV, JSON, PNG, TXT or TOML file, or an HDF5/XDMF file of at most ``--max-mb`` megabytes, is copied to
``OUT`` under the same relative path, except the DEM cells' own folders (LIGGGHTS decks, restarts, logs,
grain dumps: ``cells/REGION/<cell>/...``, kept only as their region's ``cells/REGION/*.csv``), the
checkpoints (``checkpoint*``) and the per-step states (``states/``). The scripts that read run folders for
their records (``benchmarks/biaxial_error_cost.py``: ``history.csv``, ``results.h5``,
``cells/*/cells.csv``) read a digest as they read the run. It prints what it copied and what it left out,
with sizes. Units: the files' own (SI, tension positive).
"""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

SMALL = {".csv", ".json", ".png", ".txt", ".toml", ".md"}
FIELDS = {".h5", ".xdmf"}


def keep(rel: Path, size: int, max_bytes: int) -> bool:
    """Whether a file at ``rel`` (relative to the run folder) of ``size`` bytes belongs in the digest."""
    parts = rel.parts
    if parts[0].startswith("checkpoint") or parts[0] == "states":
        return False
    if parts[0] == "cells" and len(parts) > 3:      # cells/REGION/<cell>/...: the cell's own folder
        return False
    suffix = rel.suffix.lower()
    if suffix in SMALL:
        return size <= max_bytes
    return suffix in FIELDS and size <= max_bytes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--max-mb", type=float, default=5.0, help="largest file copied [MB] (default 5)")
    a = ap.parse_args(argv)
    if not a.run.is_dir():
        sys.exit(f"run_digest: {a.run} is not a folder: give a run folder of `multiscale run`")
    if a.out.resolve() == a.run.resolve():
        sys.exit("run_digest: OUT must differ from RUN")
    max_bytes = int(a.max_mb * 1e6)
    copied = left = 0
    n_copied = n_left = 0
    for f in sorted(a.run.rglob("*")):
        if not f.is_file():
            continue
        rel, size = f.relative_to(a.run), f.stat().st_size
        if keep(rel, size, max_bytes):
            (a.out / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(f, a.out / rel)
            copied, n_copied = copied + size, n_copied + 1
        else:
            left, n_left = left + size, n_left + 1
    print(f"run_digest: {a.run} -> {a.out}: copied {n_copied} files ({copied / 1e6:.2f} MB), "
          f"left out {n_left} ({left / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
