"""tools/run_digest.py: a digest keeps a run's records (CSV, JSON, small HDF5) and leaves out what only a
resume needs (the DEM cells' own folders, checkpoints, per-step states, large files). Exact file checks on
a synthetic run folder (no numbers involved)."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _write(p: Path, n: int = 10) -> None:
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(b"x" * n)


def test_digest_keeps_records_and_leaves_out_resume_state(tmp_path):
    run, out = tmp_path / "run", tmp_path / "digest"
    kept = ["history.csv", "summary.json", "results.h5", "results.xdmf", "band.png", "run.json",
            "cells/sand/cells.csv", "cells/sand/held.csv", "scene.toml"]
    left = ["checkpoint_1ranks_rank0.npz", "checkpoint_history.json", "states/0003/a.restart",
            "cells/sand/g00001/advance.lmp", "cells/sand/g00001/state.json", "cells/sand/g00001/log.csv",
            "fields.h5"]
    for f in kept + left:
        _write(run / f, 2_000_000 if f == "fields.h5" else 10)
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "run_digest.py"), str(run), str(out),
                        "--max-mb", "1"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    got = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert got == sorted(kept)
    assert f"copied {len(kept)} files" in r.stdout and f"left out {len(left)}" in r.stdout


def test_digest_refuses_a_missing_run_folder(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "run_digest.py"), str(tmp_path / "nope"),
                        str(tmp_path / "d")], capture_output=True, text=True)
    assert r.returncode != 0 and "is not a folder" in r.stderr and "Traceback" not in r.stderr
