"""Identity check of DEMCell's outputs between two versions of the code (a refactoring must not move them).

    python tools/compare_dem_outputs.py run OUT [--n 150]     # run the cells with the multiscale on sys.path
    python tools/compare_dem_outputs.py compare OUT_A OUT_B   # byte-compare two such outputs

``run`` prepares a small wall cell and a small periodic cell in ``OUT/walls`` and ``OUT/periodic`` and
takes each through ``advance``, ``probe`` (stress-controlled x, y), ``advance_and_probe``, ``clone``,
``dump_grains``, ``contact_stress`` and a short ``triaxial`` DNS; it writes ``OUT/records.json`` (every
returned record, floats as ``repr``, so equal text means equal bits). ``compare`` checks, file by file,
that both outputs hold the same files and that every deck (``runs/*/in.lmp``), ``cell.json``,
``states/*.json``, restart, thermo table of ``log.lammps`` and ``records.json`` is identical once the
output root (absolute paths in decks and records) is replaced by ``ROOT``. Exit status 1 on any difference.

To check the current tree against another commit::

    git worktree add /tmp/base <commit>
    PYTHONPATH=/tmp/base .venv/bin/python tools/compare_dem_outputs.py run /tmp/cmp_base
    .venv/bin/python tools/compare_dem_outputs.py run /tmp/cmp_new
    .venv/bin/python tools/compare_dem_outputs.py compare /tmp/cmp_base /tmp/cmp_new

SI units, tension positive (as DEMCell). Wall times and LIGGGHTS' cpu column are excluded.
"""
from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
from pathlib import Path

import numpy as np


def _plain(x):
    """JSON-able, floats as repr strings (bitwise comparison by text)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items() if k not in ("wall_time",)}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return repr(float(x))
    return str(x)


def run(out: Path, n: int) -> None:
    import multiscale
    from multiscale.dem import DEMCell, DEMParams
    print(f"multiscale from {Path(multiscale.__file__).parent}", flush=True)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    recs = {}
    for boundary in ("walls", "periodic"):
        p = DEMParams(n_particles=n, boundary=boundary, max_chunks=200)
        cell = DEMCell.prepare(out / boundary, p, seed=2)
        r = {"prepare": cell.state}
        r["advance"] = cell.advance([0.0, 0.0, -1e-3])
        r["advance_sc"] = cell.advance([0.0, 0.0, -5e-4], stress_controlled=(True, True, False))
        r["probe"] = cell.probe([0.0, 0.0, -1e-3], stress_controlled=(True, True, False), elastic=(5e7, 3e7))
        r["advance_and_probe"] = cell.advance_and_probe([0.0, 0.0, -1e-3], [0.0, 0.0, -1e-3],
                                                        stress_controlled=(True, True, False), elastic=(5e7, 3e7))
        c2 = cell.clone(out / f"{boundary}_clone", state=1)
        r["clone_probe"] = c2.probe([0.0, -5e-4, 0.0], stress_controlled=(True, False, True))
        cols, _, _ = cell.dump_grains(1)
        r["grains"] = cols
        cs = cell.contact_stress()
        r["contact_stress"] = {k: v for k, v in cs.items() if k != "rundir"}
        h = cell.triaxial(0.004, n_records=20, history=out / f"{boundary}_triaxial.csv")
        r["triaxial"] = h
        recs[boundary] = r
        print(f"[{boundary}] done: state {cell.meta['state']}", flush=True)
    text = json.dumps(_plain(recs), indent=1, sort_keys=True)
    (out / "records.json").write_text(text.replace(str(out.resolve()), "ROOT").replace(str(out), "ROOT"))


def _thermo_rows(log_text: str) -> str:
    """The log without timing lines and LIGGGHTS' cpu column (the last thermo column)."""
    keep = []
    for ln in log_text.splitlines():
        if re.match(r"^(Loop time|Pair|Neigh|Comm|Output|Modify|Other|Total wall time|Nlocal|Nghost|"
                    r"Neighs|Histogram|Ave neighs|Neighbor list builds|Dangerous builds|Memory usage|"
                    r"Section|-----|Performance|Setting up run at|\s*$)", ln) or "%" in ln or "CPU" in ln:
            continue
        tok = ln.split()
        if len(tok) > 5 and tok[0].isdigit():
            try:
                [float(t) for t in tok]
                ln = " ".join(tok[:-1])     # drop the cpu column
            except ValueError:
                pass
        keep.append(ln)
    return "\n".join(keep)


def compare(a: Path, b: Path) -> int:
    def files(root):
        return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    fa, fb = files(a), files(b)
    bad = []
    if fa != fb:
        bad.append(f"file lists differ: only in {a}: {sorted(set(fa) - set(fb))}; only in {b}: "
                   f"{sorted(set(fb) - set(fa))}")
    n = {"deck": 0, "json": 0, "restart": 0, "log": 0, "other": 0}
    for rel in sorted(set(fa) & set(fb)):
        pa, pb = a / rel, b / rel
        if rel.endswith(".restart"):
            kind, ta, tb = "restart", pa.read_bytes(), pb.read_bytes()
        elif rel.endswith("log.lammps"):
            kind = "log"
            ta, tb = (_thermo_rows(p.read_text(errors="replace").replace(str(r.resolve()), "ROOT"))
                      for p, r in ((pa, a), (pb, b)))
        elif rel.endswith(("screen.txt", ".csv")) or "clock" in rel:
            continue   # screen: timings; csv: the triaxial history is compared through records.json
        else:
            kind = "deck" if rel.endswith(".lmp") else "json" if rel.endswith(".json") else "other"
            ta, tb = (p.read_bytes().replace(str(r.resolve()).encode(), b"ROOT") for p, r in ((pa, a), (pb, b)))
        n[kind] += 1
        if ta != tb:
            bad.append(f"{rel} differs")
    print(f"compared {n['deck']} decks, {n['json']} json files (cell.json, states, records), "
          f"{n['restart']} restarts, {n['log']} logs (thermo rows), {n['other']} other files")
    for m in bad:
        print("DIFFERENT:", m)
    print("IDENTICAL" if not bad else f"{len(bad)} differences")
    return 1 if bad else 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("out", type=Path)
    r.add_argument("--n", type=int, default=150)
    c = sub.add_parser("compare")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    a = ap.parse_args(argv)
    if a.cmd == "run":
        run(a.out, a.n)
        return 0
    return compare(a.a, a.b)


if __name__ == "__main__":
    sys.exit(main())
