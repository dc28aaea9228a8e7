"""Scenario kind ``material_point``: one homogeneous material point along a laboratory path.

    kind = "material_point"
    [material]   model, E, nu, friction/dilatancy | critical_friction | [material.table]
                 (multiscale.materials.build_material)
    [loading]    path (multiscale.material_point.PATHS), confining [Pa, magnitude], axial_strain
                 (tension positive), steps, b (true_triaxial)

Writes history.csv, summary.json and stress_strain.png (:func:`multiscale.material_point.drive`).
"""
from __future__ import annotations

import time
from pathlib import Path

from ..materials import build_material
from ..material_point import PATHS, drive
from ..output import HISTORY_HEADER, pyplot, write_csv, write_summary
from ..scenario import Table


def read_loading(load: Table):
    path = load.string("path", choices=PATHS)
    confining = load.number("confining", positive=True)
    axial = load.number("axial_strain")
    steps = load.steps("steps")
    b = load.number("b", None, lo=0.0, hi=1.0)
    if path == "true_triaxial" and b is None:
        raise load.error("b", "missing (required for path = 'true_triaxial')")
    if path == "triaxial_compression" and axial >= 0:
        raise load.error("axial_strain", f"must be negative for triaxial compression (tension positive), got {axial}")
    if path == "triaxial_extension" and axial <= 0:
        raise load.error("axial_strain", f"must be positive for triaxial extension (tension positive), got {axial}")
    return path, confining, axial, steps, b


def run_scenario(root: Table, out: Path, *, resume=None, check_only=False) -> dict | None:
    """Kind ``material_point``: writes history.csv, summary.json and stress_strain.png to ``out``.
    ``check_only``: read and validate the scenario, then return None (nothing run or written)."""
    from ..progress import ProgressLine
    base = Path(root.source).parent
    mat = root.table("material")
    load = root.table("loading")
    name, model, law = build_material(mat, base, f"{root.source}: [material]")
    path, confining, axial, steps, b = read_loading(load)
    load.finish()
    root.raw("title", None)
    root.finish()
    if check_only:
        return None
    t0 = time.perf_counter()
    h = drive(model, law, path, confining, axial, steps, b, progress=ProgressLine(steps, "material_point"))
    wall = time.perf_counter() - t0
    out = Path(out)
    write_csv(out / "history.csv", h, HISTORY_HEADER + [f"material-point {path}, model {name}"])
    summary = {
        "kind": "material_point", "model": name, "path": path, "steps": steps,
        "peak_stress_ratio": float(h["stress_ratio"].max()),
        "final_stress_ratio": float(h["stress_ratio"][-1]),
        "final_eps_v": float(h["eps_v"][-1]),
        "max_newton_iterations": int(h["newton_iterations"].max()),
        "wall_time_s": wall,
    }
    write_summary(out / "summary.json", summary)
    plot_history(h, out / "stress_strain.png", f"{name}, {path}")
    return summary


def plot_history(h, png: Path, title: str):
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ea = -100 * h["eps_zz"]
    ax[0].plot(ea, h["stress_ratio"])
    ax[0].set_xlabel("axial strain -eps_zz [%]")
    ax[0].set_ylabel("stress ratio -I2/I1")
    ax[1].plot(ea, 100 * h["eps_v"])
    ax[1].set_xlabel("axial strain -eps_zz [%]")
    ax[1].set_ylabel("volumetric strain eps_v [%] (dilation +)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)
