"""Run every shipped demo (reduced to test size) and compare two such recordings: a refactoring's check.

    python tools/compare_outputs.py record [--root TREE] [--only NAME ...] OUT
    python tools/compare_outputs.py compare BEFORE AFTER

``record`` copies each demo of ``TREE/demos`` reduced as in ``TREE/tests/demo_reductions.py`` (fewer steps,
smaller meshes and DEM cells, the structure kept) into ``OUT/NAME.toml`` and runs it serially with the
interpreter running this script and ``TREE`` first on ``PYTHONPATH``; its outputs go to ``OUT/NAME/``
and its console to ``OUT/NAME.log``. Every DEM cell of the four DEM demos runs in LIGGGHTS, so the
recording covers the DEM runner, cells, coupling and farm too.

``compare`` reads, for every demo in both recordings:

* every CSV (histories, cells, per-cell logs): same files, same columns and rows; numbers equal to
  ``1e-12`` relative to the column's largest magnitude for the FE and material-point kinds, **bit for
  bit** for the kinds whose numbers come from LIGGGHTS (their histories are deterministic for a given
  deck); columns that hold wall or CPU times and placement (slots, ranks, imbalance) are skipped;
* every number of ``summary.json``, recursively, with the same rule (times skipped);
* every dataset of every ``.h5`` file (fields), to ``1e-12``.

A column or key only in AFTER is a new output: listed ("added"), not counted as a difference; one only in
BEFORE, or a changed value, is a difference.

It prints one line per demo and a verdict, and exits 1 on any difference. Units: whatever the files hold
(SI, tension positive); the comparison is relative and unit-free.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

RTOL = 1e-12
DEM_DEMOS = None          # filled from the reductions table: names whose third field says LIGGGHTS
# measured times and what follows from them (costs relative to a DNS, memory), and placement (slots, ranks)
TIMING = re.compile(r"(wall|_s$|^s$|seconds|cpu|imbalance|ranks_used|slots?$|elapsed|time_s|date|host|version"
                    r"|started|finished_at|rss|memory|cost_relative)", re.IGNORECASE)
ADDED: list[str] = []      # new columns and keys (new outputs, not changes): listed, not counted
ROOTS: list[str] = []      # the two recordings' folders: replaced by <OUT> in text before comparing


def _text(s: str) -> str:
    for r in ROOTS:
        s = s.replace(r, "<OUT>")
    return s


def _reductions(root: Path):
    """The tree's table, or this script's tree's for a tree older than the table (same demos)."""
    here = Path(__file__).resolve().parent.parent
    sys.path.insert(0, str(root / "tests" if (root / "tests" / "demo_reductions.py").exists() else here / "tests"))
    import demo_reductions          # noqa: E402  (the tree's own table)
    return demo_reductions


def record(root: Path, out: Path, only: list[str]) -> int:
    red = _reductions(root)
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    names = only or list(red.REDUCE)
    bad = 0
    meta = {"root": str(root), "dem": [n for n in names if red.REDUCE[n][1]]}
    for i, name in enumerate(names, 1):
        sc = red.reduced(name, out)
        t0 = time.time()
        with open(out / f"{name}.log", "w") as log:
            p = subprocess.run([sys.executable, "-m", "multiscale", "run", str(sc), "--out", str(out / name)],
                               cwd=root, env=env, stdout=log, stderr=subprocess.STDOUT)
        print(f"[record {i}/{len(names)}] {name}: rc {p.returncode} in {time.time() - t0:.0f} s", flush=True)
        bad += p.returncode != 0
    (out / "recording.json").write_text(json.dumps(meta, indent=1))
    return 1 if bad else 0


def _read_csv(f: Path) -> tuple[list[str], list[list[str]]]:
    rows = [ln.rstrip("\n").split(",") for ln in f.read_text().splitlines() if ln and not ln.startswith("#")]
    return (rows[0], rows[1:]) if rows else ([], [])


def _numbers(col: list[str]):
    try:
        return np.array([float(x) if x != "" else np.nan for x in col])
    except ValueError:
        return None


def _close(x: np.ndarray, y: np.ndarray, exact: bool) -> float:
    """0 when equal under the rule, else the relative difference (inf for a shape or NaN mismatch)."""
    if x.shape != y.shape or not np.array_equal(np.isnan(x), np.isnan(y)):
        return np.inf
    if exact:
        return 0.0 if np.array_equal(x, y, equal_nan=True) else float(np.nanmax(np.abs(x - y)) or np.inf)
    scale = np.nanmax(np.abs(x)) if np.any(np.isfinite(x)) else 0.0
    d = float(np.nanmax(np.abs(x - y))) if x.size and np.any(np.isfinite(x)) else 0.0
    return 0.0 if d <= RTOL * scale else (d / scale if scale else np.inf)


def _csv_diffs(a: Path, b: Path, exact: bool) -> list[str]:
    ha, ra = _read_csv(a)
    hb, rb = _read_csv(b)
    if set(ha) - set(hb):
        return [f"columns gone: {sorted(set(ha) - set(hb))}"]
    for k in sorted(set(hb) - set(ha)):
        ADDED.append(f"{a.name}: new column {k}")
    if len(ra) != len(rb):
        return [f"{len(ra)} rows against {len(rb)}"]
    out = []
    for j, k in enumerate(ha):
        if TIMING.search(k):
            continue
        jb = hb.index(k)
        ca, cb = [r[j] if j < len(r) else "" for r in ra], [r[jb] if jb < len(r) else "" for r in rb]
        xa, xb = _numbers(ca), _numbers(cb)
        if xa is None or xb is None:
            if [_text(x) for x in ca] != [_text(x) for x in cb]:
                out.append(f"column {k}: text differs")
            continue
        d = _close(xa, xb, exact)
        if d:
            out.append(f"column {k}: {d:.3g}")
    return out


def _json_diffs(x, y, exact: bool, where: str = "") -> list[str]:
    if isinstance(x, dict) and isinstance(y, dict):
        out = []
        for k in sorted(set(x) | set(y)):
            if TIMING.search(k):
                continue
            if k not in y:
                out.append(f"{where}{k}: gone")
                continue
            if k not in x:
                ADDED.append(f"new key {where}{k}")
                continue
            out += _json_diffs(x[k], y[k], exact, f"{where}{k}.")
        return out
    if isinstance(x, list) and isinstance(y, list):
        if len(x) != len(y):
            return [f"{where} length {len(x)} against {len(y)}"]
        out = []
        for i, (u, v) in enumerate(zip(x, y)):
            out += _json_diffs(u, v, exact, f"{where}[{i}].")
        return out
    if isinstance(x, (int, float)) and isinstance(y, (int, float)) and not isinstance(x, bool):
        d = _close(np.array([float(x)]), np.array([float(y)]), exact)
        return [f"{where.rstrip('.')}: {x!r} against {y!r}"] if d else []
    if isinstance(x, str) and isinstance(y, str):
        x, y = _text(x), _text(y)
    return [] if x == y else [f"{where.rstrip('.')}: {x!r} against {y!r}"]


def _h5_diffs(a: Path, b: Path) -> list[str]:
    import h5py
    out = []
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        na, nb = [], []
        fa.visititems(lambda n, o: na.append(n) if isinstance(o, h5py.Dataset) else None)
        fb.visititems(lambda n, o: nb.append(n) if isinstance(o, h5py.Dataset) else None)
        if sorted(na) != sorted(nb):
            return [f"datasets differ: {sorted(set(na) ^ set(nb))[:5]}"]
        for n in na:
            x, y = np.asarray(fa[n][()]), np.asarray(fb[n][()])
            if x.dtype.kind not in "fiu":
                continue
            d = _close(x.astype(float).ravel(), y.astype(float).ravel(), False)
            if d:
                out.append(f"{n}: {d:.3g}")
    return out


def compare(before: Path, after: Path) -> int:
    meta = json.loads((before / "recording.json").read_text())
    ROOTS[:] = [str(before), str(after)]
    dem = set(meta["dem"])
    names = sorted(p.name for p in before.iterdir() if p.is_dir())
    failed = 0
    for name in names:
        a, b = before / name, after / name
        if not b.is_dir():
            print(f"{name}: MISSING in {after}")
            failed += 1
            continue
        exact = name in dem
        # the recordings' folders as written into the files (a demo folder may be a link to another recording)
        ROOTS[:] = sorted({str(before), str(after), str(a.resolve().parent), str(b.resolve().parent)}, key=len,
                          reverse=True)
        fa = {str(f.relative_to(a)) for f in a.rglob("*") if f.suffix in (".csv", ".json", ".h5")
              and "checkpoint" not in str(f.relative_to(a)) and f.name != "run.json"}
        fb = {str(f.relative_to(b)) for f in b.rglob("*") if f.suffix in (".csv", ".json", ".h5")
              and "checkpoint" not in str(f.relative_to(b)) and f.name != "run.json"}
        diffs = [f"only before: {sorted(fa - fb)[:5]}"] if fa - fb else []
        diffs += [f"only after: {sorted(fb - fa)[:5]}"] if fb - fa else []
        for rel in sorted(fa & fb):
            if rel.endswith(".csv"):
                d = _csv_diffs(a / rel, b / rel, exact)
            elif rel.endswith(".h5"):
                d = _h5_diffs(a / rel, b / rel)
            else:
                d = _json_diffs(json.loads((a / rel).read_text()), json.loads((b / rel).read_text()), exact)
            diffs += [f"{rel}: {x}" for x in d]
        print(f"{name} ({'bit for bit' if exact else f'rtol {RTOL:g}'}, {len(fa & fb)} files): "
              + ("equal" if not diffs else f"{len(diffs)} differences")
              + (f" (new outputs: {len(ADDED)})" if ADDED else ""))
        for d in diffs[:20]:
            print("    " + d)
        for d in ADDED[:10]:
            print("    added: " + d)
        ADDED.clear()
        failed += bool(diffs)
    print("verdict:", "EQUAL" if not failed else f"{failed} demo(s) differ")
    return 1 if failed else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    r.add_argument("out", type=Path)
    r.add_argument("--root", type=Path, default=Path(__file__).resolve().parent.parent)
    r.add_argument("--only", nargs="*", default=[])
    c = sub.add_parser("compare")
    c.add_argument("before", type=Path)
    c.add_argument("after", type=Path)
    a = ap.parse_args(argv)
    if a.cmd == "record":
        return record(a.root.resolve(), a.out.resolve(), a.only)
    return compare(a.before.resolve(), a.after.resolve())


if __name__ == "__main__":
    sys.exit(main())
