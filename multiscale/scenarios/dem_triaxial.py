"""Scenario kind ``dem_triaxial``: a drained triaxial DNS on one DEM cell.

TOML layout (every key optional except ``kind``)::

    kind = "dem_triaxial"
    seed = 1                      # packing seed
    [cell]                        # any DEMParams field (multiscale.dem.params), SI units
    n_particles = 300
    engine = "library"            # or "process" (multiscale.dem.engine; run-level, not stored in cell.json)
    [triaxial]
    axial_strain = 0.1            # final axial (z) log strain, compression magnitude
    confining = 1e5               # Pa, lateral servo stress (default: cell.confining)
    n_records = 100               # history rows
    [grains]                      # optional: VTK files of the grains in grains/ (multiscale.dem.vtk)
    cells = ["cell:0"]            # the prepared packing and the DNS's end state

Writes ``history.csv`` (the material-point columns plus DEM columns), ``summary.json``,
``stress_ratio.png``, ``volumetric_strain.png`` and keeps the cell working directory in ``cell/``.
Sign conventions as in :mod:`multiscale.output` (tension positive, p compression positive).
``resume``: a previous output directory whose prepared ``cell/`` is reused (cloned) instead of
preparing a new packing (an interrupted preparation is redone; the DNS, one LIGGGHTS run, reruns).
``wall_time_prepare`` is the preparation's wall time whichever run made it (``prepare_clock.json``
beside ``cell/``, :mod:`multiscale.clock`), ``wall_time_triaxial`` the DNS's (always one whole run).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..clock import Clock
from ..output import pyplot, write_summary
from ..scenario import MAX_STEPS, Table
from ..dem import engine
from ..dem.cell import DEMCell
from ..dem.params import DEMParams


def run_scenario(root: Table, out: Path, *, resume: Path | None = None, check_only=False) -> dict | None:
    """``check_only``: read and validate the scenario, then return None (no LIGGGHTS run, nothing written)."""
    out = Path(out)
    seed = root.integer("seed", 0, lo=0)
    ct = root.table("cell", {})
    dem_engine = engine.read_table(ct)          # run-level: how the decks run (multiscale.dem.engine)
    params = DEMParams.from_table(ct)
    tri = root.table("triaxial", {})
    axial = tri.number("axial_strain", 0.1, positive=True, hi=0.5)
    confining = tri.number("confining", params.confining, positive=True)
    n_records = tri.integer("n_records", 100, lo=2, hi=MAX_STEPS)
    tri.finish()
    from ..dem.vtk import GrainOutput
    grains = GrainOutput.from_table(root.table("grains", None), ("cell",))
    root.raw("title", None)
    root.finish()
    if check_only:
        return None
    engine.configure(dem_engine)

    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    prep_clock = Clock()
    src = Path(resume) / "cell" if resume is not None else None
    if src is not None and (src / "cell.json").exists():   # a prepared cell of the run resumed
        folder = out / "cell" if src.resolve() == (out / "cell").resolve() else out / f"cell_resumed_{int(time.time())}"
        cell = DEMCell.open(folder, clone_of=src)
        prepared = "resumed"
    else:
        cell = DEMCell.open(out / "cell", params, seed=seed)
        prepared = "reused" if cell.opened == "loaded" else "prepared"
    t_prep = time.perf_counter() - t0
    if grains is not None:
        grains.attach(cell, "cell", 0, out)
    if prepared == "prepared":
        prep = prep_clock.write(out / "prepare_clock.json")
    else:   # the preparation of an earlier segment (an older folder without the file: the loading time)
        prep = Clock.read((src.parent if prepared == "resumed" else out) / "prepare_clock.json")
        if not prep["segments"]:
            prep = {"wall_s": t_prep}
    st = cell.state
    h = cell.triaxial(axial, confining=confining, n_records=n_records, history=out / "history.csv")
    t_tri = time.perf_counter() - t0 - t_prep
    meta = h.pop("_meta")

    ea = -h["eps_zz"]
    tail = ea >= ea[-1] * 0.8
    summary = {
        "kind": "dem_triaxial", "cell": str(cell.workdir), "prepared": prepared, "seed": seed,
        "params": cell.params.to_dict(), "confining": confining, "axial_strain": float(ea[-1]),
        "n_particles": int(st["record"]["n_particles"]),
        "solid_fraction_initial": st["record"]["solid_fraction"],
        "consolidation_error": float(np.max(np.abs(np.array(st["wall_stress"]) / -cell.params.confining - 1))),
        "dt": meta["dt"], "strain_rate": meta["rate"], "steps": meta["steps"],
        "inertial_number_max": float(np.max(h["inertial_number"][1:])),
        "quasi_static": bool(np.all(h["quasi_static"][1:] == 1)),
        "servo_error_max": float(max(np.max(h["servo_error_x"][1:]), np.max(h["servo_error_y"][1:]))),
        "peak_mu": float(np.max(h["mu"])), "peak_stress_ratio": float(np.max(h["stress_ratio"])),
        "peak_phi_deg": float(np.degrees(np.arcsin(3 * np.max(h["mu"]) / (6 + np.max(h["mu"]))))),
        "residual_mu": float(np.mean(h["mu"][tail])),
        "residual_phi_deg": float(np.degrees(np.arcsin(3 * np.mean(h["mu"][tail]) / (6 + np.mean(h["mu"][tail]))))),
        "eps_v_final": float(h["eps_v"][-1]), "max_beta": float(np.nanmax(h["beta"])),
        "wall_time_prepare": prep["wall_s"], "wall_time_triaxial": t_tri,
        "dem_memory": engine.memory_summary(),
    }
    plt = pyplot()
    for name, y, lab in (("stress_ratio", h["mu"], r"$\eta = q/p$"),
                         ("volumetric_strain", h["eps_v"], r"$\varepsilon_v$ (dilation +)")):
        fig, ax = plt.subplots(figsize=(5, 3.6))
        ax.plot(ea * 100, y, "-o", ms=2)
        ax.set_xlabel("axial strain $-\\varepsilon_{zz}$ [%]")
        ax.set_ylabel(lab)
        ax.set_title(f"DEM triaxial, N={summary['n_particles']}, p0={confining / 1e3:g} kPa")
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / f"{name}.png", dpi=120)
        plt.close(fig)
    write_summary(out / "summary.json", summary)
    return summary
