"""Every shipped demo runs under ``mpirun -n 2`` and gives the serial result (issue 13, section 1).

Each demo of ``demos/`` is copied into ``tmp_path`` with fewer steps, smaller meshes or smaller DEM cells
(its structure kept: kind, regions, loads, modes, sweeps), run serially and on 2 ranks, and every history
CSV of the two runs is compared:

* kind ``fem`` is distributed: the histories agree to <= 1e-8 relative (per column, against the column's
  largest magnitude). The only differences are the summation order of the reductions and the
  distributed factorisation (measured ~1e-12, tests/test_fem_mpi.py). ``single_element_triaxial`` and
  ``true_triaxial`` have one cell for two ranks: rank 1 owns no cell, point or facet.
* the other kinds run on rank 0 alone (multiscale.runners.SERIAL): their histories must be identical
  (the same code on the same input; DEM runs are deterministic for a given deck), and the job must have
  written one set of files and run LIGGGHTS once per cell (one working folder each).

Also: an error found on every rank is printed once; an error or a bug on one rank ends the whole job
with that rank's message and a non-zero exit instead of a hang.
"""
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, mpirun_cmd, mpirun_env, triaxial_box_loading
from demo_reductions import DEMOS, REDUCE, reduced
from multiscale.output import read_csv

pytestmark = pytest.mark.mpi

FE_KINDS = {"fem"}


def test_every_demo_has_a_reduction():
    assert sorted(REDUCE) == sorted(p.stem for p in DEMOS.glob("*.toml"))


def _run(cmd, timeout=300):
    p = subprocess.run(cmd, cwd=ROOT, env=mpirun_env(), capture_output=True, text=True, timeout=timeout)
    return p


def _histories(out: Path) -> dict[str, Path]:
    """Every history-like CSV of a run folder (not the per-cell logs, which hold wall times)."""
    files = {}
    for f in sorted(out.rglob("*.csv")):
        rel = f.relative_to(out)
        if "cells" in rel.parts or rel.parts[0] == "prepared" or "cell" in rel.parts:
            continue
        files[str(rel)] = f
    return files


# measured times, the farm's ratios of them, and where the cells ran (dem_ranks_used, dem_slots = ranks x workers)
TIMING = re.compile(r"(wall|_s$|seconds|cpu|imbalance|ranks_used|slots)")


def _compare(a: dict, b: dict, exact: bool) -> float:
    assert list(a) == list(b)
    assert len(next(iter(a.values()))) == len(next(iter(b.values())))
    worst = 0.0
    for k in a:
        if TIMING.search(k):
            continue
        x, y = a[k], b[k]
        if x.dtype.kind not in "fi":
            assert list(x) == list(y), k
            continue
        if exact:
            assert np.array_equal(x, y, equal_nan=True), (k, x, y)
            continue
        scale = np.nanmax(np.abs(x)) if np.any(np.isfinite(x)) else 0.0
        if scale > 0:
            worst = max(worst, float(np.nanmax(np.abs(x - y)) / scale))
        assert np.array_equal(np.isnan(x), np.isnan(y)), k
    return worst


@pytest.mark.parametrize("name", [pytest.param(n, marks=[pytest.mark.dem] if REDUCE[n][1] else [])
                                  for n in REDUCE])
def test_demo_serial_and_two_ranks_agree(name, tmp_path):
    if REDUCE[name][1] and shutil.which("liggghts") is None:
        pytest.skip("liggghts binary not installed")
    sc = reduced(name, tmp_path)
    kind = re.search(r'^kind = "(\w+)"', sc.read_text(), re.M).group(1)
    py = sys.executable
    p1 = _run([py, "-m", "multiscale", "run", str(sc), "--out", str(tmp_path / "serial")])
    assert p1.returncode == 0, p1.stdout[-2000:] + p1.stderr[-3000:]
    p2 = _run(mpirun_cmd(2) + [py, "-m", "multiscale", "run", str(sc), "--out", str(tmp_path / "mpi")])
    assert p2.returncode == 0, p2.stdout[-2000:] + p2.stderr[-3000:]
    assert p2.stdout.count(f"multiscale: {kind} finished") == 1      # rank 0 reports, once
    a, b = _histories(tmp_path / "serial"), _histories(tmp_path / "mpi")
    assert a and list(a) == list(b)
    worst = 0.0
    for rel in a:
        worst = max(worst, _compare(read_csv(a[rel]), read_csv(b[rel]), exact=kind not in FE_KINDS))
    assert worst <= 1e-8, worst
    # one set of files: the same file names (checkpoints are per rank count and rank, and so are the DEM
    # snapshots under checkpoint_dem/step_N/REGION/rank<r>/)
    # A library worker's in-memory artefacts are not runs of the cell's deck and not outputs: the restore
    # of a committed state after a probe (restore.lmp, .log, _screen.txt, .restart) and the continuation
    # of a resident cell (resume.lmp). Whether they are written depends on where the cell ran (a cell
    # opened on another rank has a fresh runner: no restore and no affinity, multiscale.coupling.farm)
    # and on the restores' back-off, so they are left out of both comparisons; the records above are
    # compared whichever path ran (the engine's exactness: tests/test_dem_resident.py).
    restore = re.compile(r"(^|/)(restore(\.lmp|\.log|_screen\.txt|\.restart)|resume\.lmp)$")

    def listing(d):
        return sorted(str(f.relative_to(d)) for f in d.rglob("*")
                      if "checkpoint_" not in str(f.relative_to(d)) and not restore.search(str(f.relative_to(d))))
    assert listing(tmp_path / "mpi") == listing(tmp_path / "serial")
    if kind in FE_KINDS:
        ranks = sorted(f.name for f in (tmp_path / "mpi").rglob("checkpoint_*ranks_rank*.npz"))
        assert ranks and all("2ranks" in r for r in ranks)
    if name == "shear_band_dem":
        # the band runs on rank 0, and the other rank serves its cells (multiscale.coupling.farm): the
        # history above is the serial one although the band's 4 cells ran 2 and 2 on the two ranks
        cells = read_csv(tmp_path / "mpi" / "cells.csv")
        band = [r for r, g in zip(cells["dem_ranks_used"], cells["region"]) if g == 1]
        assert band and max(band) == 2, cells
        assert max(read_csv(tmp_path / "serial" / "cells.csv")["dem_ranks_used"]) == 1
    if REDUCE[name][1]:
        # LIGGGHTS ran once per cell: as many working folders (deck + log) as serially
        decks = lambda d: sorted(str(f.relative_to(d)) for f in d.rglob("*.log")  # noqa: E731
                                 if not restore.search(str(f.relative_to(d))))
        assert decks(tmp_path / "mpi") == decks(tmp_path / "serial")


# -- failures under MPI ---------------------------------------------------------------------------

INJECT = """
import sys
from mpi4py import MPI
import multiscale.parallel
from multiscale import cli
import multiscale.scenarios.fem as S
from multiscale.errors import ScenarioError
multiscale.parallel.AGREE_S = 2.0
what, bad = sys.argv[1], int(sys.argv[2])
orig = S.initial_stress
def initial_stress(*a, **k):
    if MPI.COMM_WORLD.rank == bad:
        if what == "expected":
            raise ScenarioError("injected failure on rank %d" % bad)
        raise RuntimeError("injected bug on rank %d" % bad)
    return orig(*a, **k)
S.initial_stress = initial_stress
sys.exit(cli.main(sys.argv[3:]))
"""


@pytest.mark.parametrize("demo, line", [("single_element_triaxial", "nu = 0.2"),
                                        ("material_point_triaxial", "nu = 0.25")])
def test_a_scenario_error_of_every_rank_is_printed_once(tmp_path, demo, line):
    """fem: every rank finds the error (printed by rank 0 only); material_point (a serial kind): rank 0
    finds it and the other ranks raise it too. Non-zero exit, one line, no traceback."""
    sc = reduced(demo, tmp_path)
    text, n = re.subn(rf"^{line}\b", "nuu" + line[2:], sc.read_text(), flags=re.M)
    assert n == 1
    sc.write_text(text)
    p = _run(mpirun_cmd(2) + [sys.executable, "-m", "multiscale", "run", str(sc), "--out", str(tmp_path / "o")],
             timeout=120)
    assert p.returncode != 0
    assert p.stderr.count("multiscale: error:") == 1, p.stderr
    assert "nu: missing" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.parametrize("what, message", [("expected", "injected failure on rank 1"),
                                           ("bug", "injected bug on rank 1")])
def test_a_failure_on_one_rank_ends_the_job(tmp_path, what, message):
    """Rank 1 fails while rank 0 goes on into the first collective call: before the fix, rank 0 waited
    for ever. The job must end (timeout 120 s, the run itself takes seconds), non-zero, with rank 1's
    message; an expected error without a traceback."""
    sc = reduced("single_element_triaxial", tmp_path)
    script = tmp_path / "inject.py"
    script.write_text(INJECT)
    t0 = time.monotonic()
    p = _run(mpirun_cmd(2) + [sys.executable, str(script), what, "1", "run", str(sc), "--out", str(tmp_path / "o")],
             timeout=120)
    assert p.returncode != 0
    assert message in p.stderr, p.stderr[-3000:]
    assert ("Traceback" in p.stderr) == (what == "bug")
    assert "rank 1 of 2" in p.stderr
    assert time.monotonic() - t0 < 120


@pytest.mark.dem
def test_a_dem_region_on_a_rank_without_cells(coupling_cell, tmp_path):
    """kind fem with a DEM region (mapping element) on a one-element mesh: rank 1 owns no cell and no
    point but takes part in the region law's collective calls (whichever rank the partitioner leaves
    empty); the history equals the serial one up to round-off of the reductions (<= 1e-8; the DEM cell
    sees the same strain increments, and LIGGGHTS is deterministic), the cell ran once."""
    sc = tmp_path / "dem_region.toml"
    sc.write_text(DEM_REGION.format(prepared=coupling_cell.workdir))
    py = sys.executable
    p1 = _run([py, "-m", "multiscale", "run", str(sc), "--out", str(tmp_path / "serial")])
    assert p1.returncode == 0, p1.stdout[-2000:] + p1.stderr[-3000:]
    p2 = _run(mpirun_cmd(2) + [py, "-m", "multiscale", "run", str(sc), "--out", str(tmp_path / "mpi")])
    assert p2.returncode == 0, p2.stdout[-2000:] + p2.stderr[-3000:]
    a, b = read_csv(tmp_path / "serial" / "history.csv"), read_csv(tmp_path / "mpi" / "history.csv")
    assert _compare(a, b, exact=False) <= 1e-8
    assert a["plastic_points"][-1] > 0          # the comparison covers plastic, DEM-driven states
    # the one element's cell ran on the rank that owns the element (the partitioner's choice), once
    ranks = sorted((tmp_path / "mpi" / "cells" / "all").glob("rank*"))
    assert len(ranks) == 1
    assert [p.name for p in sorted(ranks[0].iterdir())] == \
        [p.name for p in sorted((tmp_path / "serial" / "cells" / "all" / "rank0").iterdir())] == ["g00000"]


DEM_REGION = """
kind = "fem"
[mesh]
type = "box"
upper = [1.0, 1.0, 1.0]
cells = [1, 1, 1]
[material]
model = "drucker_prager"
E = 40e6
nu = 0.2
[material.dem]
mapping = "element"
prepared = "{prepared}"
initial_probe = [0.0, 0.0, -2e-3]
""" + triaxial_box_loading(-0.006, 3, xdmf=False)
