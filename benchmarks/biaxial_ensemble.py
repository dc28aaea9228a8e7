"""The reference ensemble of the biaxial DEM scene (issue 15): ``demos/biaxial_dem.toml`` with one DEM cell
per Gauss point (the sand region's mapping ``"gauss"``, the demo's stop rules removed: 508 + 4 = 512
cells), member k with every load
increment multiplied by 1 + k * 1e-6 (the top displacement scaled; the steps unchanged), and the variants of
the adaptive mapping (tolerance, stop rules) on the same scene.

Each run is an ordinary ``multiscale run`` of a TOML this script writes into ``OUT/<name>/scene.toml``;
it is resumable like any run (``--resume`` continues a run folder that holds a checkpoint, else starts it):

    .venv/bin/python benchmarks/biaxial_ensemble.py reference --member 0 --out results/biaxial_ensemble
    .venv/bin/python benchmarks/biaxial_ensemble.py reference --member 0 --out results/biaxial_ensemble --resume
    .venv/bin/python benchmarks/biaxial_ensemble.py adaptive --tolerance 0.05 --max-cells 32 --out ...
    .venv/bin/python benchmarks/biaxial_ensemble.py adaptive --tolerance 0.05 --max-cells 64 --split-growth 0.25 \
        --mesh 16 32 --out ...                     # the second mesh (mesh dependence): 2048 Gauss points
    .venv/bin/python benchmarks/biaxial_ensemble.py adaptive --tolerance 0.05 --max-cells 64 --split-growth 0.25 \
        --cell-engine yade --out ...               # sheared YADE cells (issue 16) instead of LIGGGHTS' principal ones
    mpirun -n 2 .venv/bin/python benchmarks/biaxial_ensemble.py reference --member 1 --out ...   # any run, MPI

``--print`` writes the TOML and prints the ``multiscale run`` command instead of running it.
"""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "demos" / "biaxial_dem.toml"
TOP = -0.008          # the demo's top displacement [m]
PERTURBATION = 1e-6   # member k: every increment x (1 + k * PERTURBATION)


def scene(kind: str, member: int = 0, tolerance: float = 0.05, max_cells: int | None = None,
          split_growth: float | None = None, steps: int | None = None, mesh: tuple | None = None,
          cell_engine: str = "liggghts", cell_kinematics: str | None = None) -> str:
    """The TOML text of one run (``mesh``: the element counts (nx, ny) instead of the demo's 8 x 16; the
    loose region keeps its box, so its imperfection is the same patch of the specimen; ``cell_engine =
    "yade"``: both regions' cells are YADE periodic cells given the whole strain increment, the same grain
    counts and preparation keys, without the grain VTK tables, which are written for LIGGGHTS cells only;
    ``cell_kinematics = "principal"`` with them: the same YADE cells given only the principal values of their
    increment in fixed axes, as LIGGGHTS cells get them, so that the frame error alone is measured)."""
    text = DEMO.read_text()

    def sub(pat, rep):
        nonlocal text
        text, n = re.subn(pat, rep, text, count=1)
        if n != 1:
            raise SystemExit(f"{DEMO}: {pat!r} not found (the demo changed; update benchmarks/biaxial_ensemble.py)")
    top = TOP * (1.0 + member * PERTURBATION)
    sub(r"value = -0\.008 ", f"value = {top!r} ")
    sub(r"split_growth = 0\.25 [^\n]*\n", "")
    sub(r"max_cells = 64 [^\n]*\n", "")
    if kind == "reference":
        sub(r'mapping = "adaptive"\ntolerance = 0\.05\n', 'mapping = "gauss"\n')
    else:
        rule = f"tolerance = {tolerance!r}\n"
        if max_cells is not None:
            rule += f"max_cells = {int(max_cells)}\n"
        if split_growth is not None:
            rule += f"split_growth = {split_growth!r}\n"
        sub(r"tolerance = 0\.05\n", rule)
    if mesh is not None:
        sub(r"cells = \[8, 16\]", f"cells = [{int(mesh[0])}, {int(mesh[1])}]")
    if steps is not None:
        sub(r"steps = 24 ", f"steps = {int(steps)} ")
        sub(r"initial_probe = \[0\.0, -3\.333e-3, 0\.0\]", f"initial_probe = [0.0, {-0.08 / steps!r}, 0.0]")
    if cell_kinematics is not None and cell_engine != "yade":
        raise SystemExit("--cell-kinematics is for YADE cells only (give --cell-engine yade)")
    if cell_engine == "yade":
        for region in ("sand", "loose"):
            kin = f'cell_kinematics = "{cell_kinematics}"\n' if cell_kinematics else ""
            sub(rf"\[material\.{region}\.dem\]\n", f'[material.{region}.dem]\ncell_engine = "yade"\n{kin}')
            sub(rf"\[material\.{region}\.dem\.grains\]\ncells = [^\n]*\n", "")
    return f"# written by benchmarks/biaxial_ensemble.py ({kind}, member {member})\n" + text


def name_of(a) -> str:
    if a.kind == "reference":
        return (f"reference_k{a.member}" + (f"_mesh{a.mesh[0]}x{a.mesh[1]}" if a.mesh else "")
                + ("_yade" if a.cell_engine == "yade" else ""))
    n = f"adaptive_tol{a.tolerance:g}"
    if a.max_cells is not None:
        n += f"_max{a.max_cells}"
    if a.split_growth is not None:
        n += f"_growth{a.split_growth:g}"
    n += f"_mesh{a.mesh[0]}x{a.mesh[1]}" if a.mesh else ""
    n += "_yade" if a.cell_engine == "yade" else ""
    n += f"_{a.cell_kinematics}" if a.cell_kinematics else ""
    return n + (f"_k{a.member}" if a.member else "")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("kind", choices=("reference", "adaptive"))
    ap.add_argument("--member", type=int, default=0)
    ap.add_argument("--tolerance", type=float, default=0.05)
    ap.add_argument("--max-cells", type=int, default=None)
    ap.add_argument("--split-growth", type=float, default=None)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--mesh", type=int, nargs=2, metavar=("NX", "NY"), default=None,
                    help="element counts instead of the demo's 8 x 16 (e.g. 16 32: the mesh-dependence run)")
    ap.add_argument("--cell-engine", choices=("liggghts", "yade"), default="liggghts",
                    help="the cells' DEM engine: LIGGGHTS' principal-axis cells (the demo's) or YADE's sheared cells")
    ap.add_argument("--cell-kinematics", choices=("full", "principal"), default=None,
                    help="YADE cells only: the whole increment (full, the default) or its principal values")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "biaxial_ensemble")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--print", action="store_true", help="write the TOML, print the command, run nothing")
    a = ap.parse_args(argv)
    text = scene(a.kind, a.member, a.tolerance, a.max_cells, a.split_growth, a.steps, a.mesh, a.cell_engine,
                 a.cell_kinematics)   # refuses bad combinations before any folder is made
    run_dir = a.out / name_of(a)
    run_dir.mkdir(parents=True, exist_ok=True)
    toml = a.out / f"{name_of(a)}.toml"
    toml.write_text(text)
    has_ck = any(run_dir.glob("checkpoint_*ranks_rank*.npz"))
    cmd = [sys.executable, "-m", "multiscale", "run", str(toml)] + (
        ["--resume", str(run_dir)] if (a.resume and has_ck) or (run_dir / "run.json").exists() else ["--out", str(run_dir)])
    if a.print:
        print(" ".join(cmd))
        return 0
    from multiscale import cli
    return cli.main(cmd[3:])


if __name__ == "__main__":
    sys.exit(main())
