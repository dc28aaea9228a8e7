"""The shear_band scenario with a ``[dem]`` table: the band's material from DEM cells (docs/shear_band.md).

For each mesh of ``refinements``: the consolidated base cell (:func:`multiscale.shear_band.dem_source.base_cell`,
prepared once, in ``OUT/cells/base``) is cloned into one cell per band element and one cell for the
outside region (:class:`multiscale.shear_band.dem_source.TimedRegionLaw`, i.e. DEMRegionLaw), then the
same specimen, loads and measures as the tables version run through
:func:`multiscale.shear_band.run.run_case`. With ``[tables]`` beside ``[dem]`` the tables version runs on
the same meshes as the reference curve.

Outputs (beside the tables version's ``history_<n>_elements.csv``, ``stress_ratio``, ``lvdt_lateral_strains``,
``acoustic_determinant``, ``deviatoric_strain_deformed`` and the XDMF fields):

* ``cells.csv``: per mesh, load step and region: cells run, probed, advanced; wall time of the region's
  parameter update and CPU time of the LIGGGHTS processes it waited for (s); summed per-cell times;
* ``cell_parameters.csv``: per mesh, step, region and cell: the element it serves (-1: the whole
  region), the friction eta and dilatancy beta it gave;
* ``consolidation.csv``: the committed stress path of the base cell;
* ``dem_parameters.png/.csv``; ``stress_ratio_dem_vs_tables.png/.csv`` (with ``[tables]``);
* ``summary.json``: ``n_cells``, ``elasticity`` (the DEM run's E, nu and where they came from),
  ``dem_wall_time_s``, ``dem_cpu_time_s``, ``wall_time_s``, ``cpu_time_s``,
  ``peak_stress_ratio`` (first mesh) and per-run details.

SI units, tension positive; times in seconds; CPU times are user + system.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from ..constitutive.drucker_prager import DruckerPrager
from ..output import write_csv, write_summary
from ..clock import cpu_s
from ..shear_band.dem_source import REGION_NAMES, base_cell, continuum_elasticity, make_laws
from ..shear_band.mesh import band_mesh
from ..shear_band.outputs import HISTORY_COMMENTS, plots, write_xdmf
from ..shear_band.run import run_case


def run_dem(out: Path, geom, refs, material, src, load, tables=None, *, xdmf=True, png=True, t0=None,
            tables_map: str | None = None, rerun: bool = False) -> dict:
    """Run the DEM-backed band specimen on every refinement; returns (and writes) the summary.
    ``rerun`` (``--resume``): run again from the start in a folder a previous run used, reusing its
    consolidated base cell and clearing its region cells (:func:`multiscale.shear_band.dem_source.make_laws`)."""
    out = Path(out)
    t0 = time.perf_counter() if t0 is None else t0
    cpu0 = cpu_s()
    E_tab, nu_tab, _ = material          # the [material] elasticity: the [tables] reference run's
    base, base_info = base_cell(src, out / "cells" / "base", load.sigma_axial, load.sigma_lateral)
    elastic = continuum_elasticity(src, base)     # the DEM run's: by default the consolidated cell's
    E, nu = elastic["E"], elastic["nu"]
    print(f"[dem] continuum elasticity ({elastic['source']}): E = {E:.4g} Pa, nu = {nu:.3f}"
          + (f" (cell probe {elastic['probe']:g}: K = {elastic['K']:.4g} Pa, G = {elastic['G']:.4g} Pa)"
             if "K" in elastic else ""), flush=True)
    write_csv(out / "consolidation.csv", _path_columns(base_info["consolidation_path"]), [
        "committed stress path of the base DEM cell: x and z hold their wall stress, y shortened by deps_yy "
        "(log strain, tension positive); sig_* Love-Weber, wall_* wall stresses [Pa]; wall_s per advance [s]"])
    runs, ref_runs, laws_of, elements_of = _run_meshes(out, geom, refs, material, src, load, tables, base, E, nu,
                                                       rerun)
    _write_csvs(out, runs, ref_runs, laws_of, elements_of)
    summary = _summary(runs, ref_runs, laws_of, src, base_info, elastic, E_tab, nu_tab, tables_map)
    if xdmf:
        for n, res in runs.items():
            write_xdmf(res, out / f"deviatoric_strain_{n}.xdmf")
    if png:
        files = plots(out, runs, "band", geom)
        files.append(_parameter_plot(out, runs, laws_of))
        if ref_runs:
            files.append(_comparison_plot(out, runs, ref_runs))
        summary["plots"] = files
    summary["wall_time_s"] = time.perf_counter() - t0
    summary["cpu_time_s"] = cpu_s() - cpu0
    write_summary(out / "summary.json", summary)
    return summary


def _run_meshes(out, geom, refs, material, src, load, tables, base, E, nu, rerun=False):
    """The DEM runs (and the [tables] reference runs, ``tables`` not None) on every refinement: returns
    ``(runs, ref_runs, laws_of, elements_of)``, each keyed by the mesh name."""
    from ..fem import compat
    E_tab, nu_tab, crit = material          # the [material] elasticity: the [tables] reference run's
    comm = MPI.COMM_SELF   # serial kind: under mpirun rank 0 runs it alone (multiscale.runners.SERIAL)
    model = DruckerPrager(E, nu)
    runs, ref_runs, laws_of, elements_of = {}, {}, {}, {}
    crit_law = crit if src.mode == "stress_dilatancy" else None
    for r in refs:
        name = f"{geom.nx * geom.ny * r * r}_elements"
        mesh, tags = band_mesh(comm, geom, r)
        own = np.asarray(tags[: compat.num_owned_cells(mesh)])
        laws = make_laws(src, own, model, "drucker_prager", base.workdir, out / name, comm, crit_law, rerun)
        res = run_case(mesh, tags, geom.width, geom.height, laws, load, E=E, nu=nu,
                       lvdt_heights=geom.lvdt_heights(), progress=f"shear_band {name}")
        runs[name], laws_of[name] = res, laws
        if res.info["stopped"]:
            print(f"[dem] {name} stopped: {res.info['stopped']}", flush=True)
        elements_of[name] = {tag: np.nonzero(own == tag)[0] for tag in laws}
        _add_dem_columns(res, laws)
        if tables is not None:
            clock = [0.0]
            ref_runs[name] = run_case(mesh, tags, geom.width, geom.height, tables(clock), load, E=E_tab, nu=nu_tab,
                                      lvdt_heights=geom.lvdt_heights(), clock_ref=clock,
                                      progress=f"shear_band {name} tables")
    return runs, ref_runs, laws_of, elements_of


def _write_csvs(out, runs, ref_runs, laws_of, elements_of):
    """The histories (DEM and tables reference), cells.csv, cell_parameters.csv, element_parameters.csv."""
    for n, res in runs.items():
        write_csv(out / f"history_{n}.csv", res.columns, HISTORY_COMMENTS + [
            "dem_wall_s / dem_cpu_s: wall time of the step's cell updates and CPU time of their LIGGGHTS "
            "processes [s]; dem_probed: cells probed in the step; eta_band_mean / beta_band_mean: mean "
            "over the band cells, eta_outside / beta_outside: the outside cell"])
    for n, res in ref_runs.items():
        write_csv(out / f"history_tables_{n}.csv", res.columns, HISTORY_COMMENTS + [
            "reference: the same mesh with the [tables] dilatancy and eq. 2.9 friction"])
    _cells_csv(out, runs, laws_of, elements_of)
    _element_csv(out, runs, elements_of)


def _summary(runs, ref_runs, laws_of, src, base_info, elastic, E_tab, nu_tab, tables_map) -> dict:
    """summary.json without the plots and the run's wall and CPU times (module docstring)."""
    summary = {"kind": "shear_band", "mode": "band", "material_source": "dem", "dem_mode": src.mode,
               "cell_engine": src.cell_engine, **({"cell_kinematics": src.cell_kinematics, "cell_spin": src.cell_spin} if src.cell_kinematics else {}),
               "mappings": {"band": src.inside, "outside": src.outside}, "stress_axes": src.stress_axes,
               "base_cell": base_info, "elasticity": elastic,
               "tables_elasticity": {"E": E_tab, "nu": nu_tab}, "runs": {}}
    from ..dem import engine as dem_engine
    n_cells_total = 0
    dem_wall = base_info["prepare_wall_s"] + base_info.get("consolidation_wall_s", 0.0) + elastic.get("wall_s", 0.0)
    dem_cpu = base_info["prepare_cpu_s"] + base_info.get("consolidation_cpu_s", 0.0) + elastic.get("cpu_s", 0.0)
    for n, res in runs.items():
        laws = laws_of[n]
        nc = {REGION_NAMES[t]: laws[t].cells_used for t in laws}
        w = sum(s["wall_s"] for law in laws.values() for s in law.steps)
        c = sum(s["cpu_s"] for law in laws.values() for s in law.steps)
        info = dict(res.info, n_cells=sum(nc.values()), cells_per_region=nc,
                    band_elements=int(laws[1].n_elements), outside_elements=int(laws[0].n_elements),
                    dem_wall_time_s=w, dem_cpu_time_s=c,
                    dem_probes=int(sum(s["probed"] for law in laws.values() for s in law.steps)),
                    unmeasured_probes={REGION_NAMES[t]: int(sum(s.get("unmeasured", 0) for s in laws[t].steps))
                                       for t in laws},
                    inadmissible_kept=int(sum(s.get("inadmissible_kept", 0) for law in laws.values()
                                              for s in law.steps)),
                    initial_friction=laws[1].steps[0]["params"][0][0],
                    initial_dilatancy=laws[1].steps[0]["params"][0][1])
        summary["runs"][n] = info
        n_cells_total += info["n_cells"]
        dem_wall += w
        dem_cpu += c
    first = runs[next(iter(runs))]
    summary["n_cells"] = n_cells_total
    summary["dem_memory"] = dem_engine.memory_summary()
    summary["peak_stress_ratio"] = first.info["peak_stress_ratio"]
    summary["peak_axial_strain"] = first.info["peak_axial_strain"]
    summary["stopped_at_axial_strain"] = {n: (r.info["final_axial_strain"] if r.info["stopped"] else None)
                                          for n, r in runs.items()}
    summary["localization_onset_axial_strain_H0"] = first.info["localization_onset_axial_strain"]
    if ref_runs:
        summary["tables_dilatancy_map"] = tables_map   # psi -> beta of the [tables] reference (tables.py)
        summary["tables_reference"] = {n: {"peak_stress_ratio": r.info["peak_stress_ratio"],
                                           "peak_axial_strain": r.info["peak_axial_strain"],
                                           "final_axial_strain": r.info["final_axial_strain"]}
                                       for n, r in ref_runs.items()}
    summary["dem_wall_time_s"] = dem_wall
    summary["dem_cpu_time_s"] = dem_cpu
    return summary


def _path_columns(path):
    keys = ["advance", "deps_yy", "eps_yy_measured", "sig_xx", "sig_yy", "sig_zz", "wall_xx", "wall_yy",
            "wall_zz", "eta", "solid_fraction", "wall_s"]
    return {k: [p[k] for p in path] for k in keys}


def _add_dem_columns(res, laws):
    """History columns from the laws' per-call records (row k = call k: 0 initial, then one per step)."""
    n = len(res.columns["step"])
    band, outside = laws[1].steps, laws[0].steps
    if res.info["stopped"]:
        # a run stopped by failing cells: a region updated before the failing one has a record of that step
        band, outside = band[:n], outside[:n]
    if len(band) != n or len(outside) != n:
        raise RuntimeError(f"DEM law calls ({len(band)}, {len(outside)}) do not match the {n} history rows")
    cols = res.columns
    cols["dem_wall_s"] = np.array([b["wall_s"] + o["wall_s"] for b, o in zip(band, outside)])
    cols["dem_cpu_s"] = np.array([b["cpu_s"] + o["cpu_s"] for b, o in zip(band, outside)])
    cols["dem_probed"] = np.array([b["probed"] + o["probed"] for b, o in zip(band, outside)])
    cols["eta_band_mean"] = np.array([np.mean([p[0] for p in b["params"]]) for b in band])
    cols["beta_band_mean"] = np.array([np.mean([p[1] for p in b["params"]]) for b in band])
    cols["eta_outside"] = np.array([o["params"][0][0] for o in outside])
    cols["beta_outside"] = np.array([o["params"][0][1] for o in outside])


def _group_elements(law):
    """Region element index served by each cell (-1 for a cell serving more than one element)."""
    nq = law.n // law.n_elements
    return [int(g[0] // nq) if np.unique(np.asarray(g) // nq).size == 1 else -1 for g in law.inner.groups]


def _element_csv(out, runs, elements_of):
    """The FE side: friction and dilatancy in force at the end of each run, per element (Gauss-point
    average of the quadrature state), to compare with what the cells reported (cell_parameters.csv)."""
    cols = {k: [] for k in ("mesh_cells", "element", "region", "friction", "dilatancy")}
    for n, res in runs.items():
        q = res.problem.qmap
        fr, di = q.cell_average(q.committed["friction"]), q.cell_average(q.committed["dilatancy"])
        region = np.full(q.ncells, -1)
        for tag, cells in elements_of[n].items():
            region[cells] = tag
        cols["mesh_cells"] += [res.info["cells"]] * q.ncells
        cols["element"] += list(range(q.ncells))
        cols["region"] += list(region)
        cols["friction"] += list(fr)
        cols["dilatancy"] += list(di)
    write_csv(out / "element_parameters.csv", cols, [
        "FE quadrature state at the end of each run: friction eta and dilatancy beta per mesh element "
        "(average of its Gauss points); region 1 band, 0 outside"])


def _cells_csv(out, runs, laws_of, elements_of):
    a = {k: [] for k in ("mesh_cells", "step", "axial_strain", "region", "cells", "probed", "advanced",
                         "dem_wall_s", "dem_cpu_s", "cells_advance_s", "cells_advance_probe_s", "unmeasured",
                         "inadmissible_kept", "dem_imbalance", "dem_makespan_s", "dem_ranks_used")}
    b = {k: [] for k in ("mesh_cells", "step", "axial_strain", "region", "cell", "element", "mesh_element",
                         "friction", "dilatancy", "cost_s")}
    for n, res in runs.items():
        mc = res.info["cells"]
        ax = res.columns["axial_strain"]
        for tag, law in laws_of[n].items():
            elems = _group_elements(law)
            mesh_el = [int(elements_of[n][tag][e]) if e >= 0 else -1 for e in elems]
            for k, s in enumerate(law.steps):
                a["mesh_cells"].append(mc)
                a["step"].append(k)
                a["axial_strain"].append(float(ax[k]))
                a["region"].append(tag)
                a["cells"].append(s["cells"])
                a["probed"].append(s["probed"])
                a["advanced"].append(s["advanced"])
                a["dem_wall_s"].append(s["wall_s"])
                a["dem_cpu_s"].append(s["cpu_s"])
                a["cells_advance_s"].append(s["advance_s"])
                a["cells_advance_probe_s"].append(s["advance_probe_s"])
                a["unmeasured"].append(s.get("unmeasured", 0))
                a["inadmissible_kept"].append(s.get("inadmissible_kept", 0))
                a["dem_imbalance"].append(s.get("imbalance", 1.0))
                a["dem_makespan_s"].append(s.get("makespan_s", 0.0))
                a["dem_ranks_used"].append(s.get("ranks_used", 1))
                costs = s.get("cell_costs", [])
                for i, (f, d) in enumerate(s["params"]):
                    b["mesh_cells"].append(mc)
                    b["step"].append(k)
                    b["axial_strain"].append(float(ax[k]))
                    b["region"].append(tag)
                    b["cell"].append(i)
                    b["element"].append(elems[i])
                    b["mesh_element"].append(mesh_el[i] if i < len(mesh_el) else -1)
                    b["friction"].append(f)
                    b["dilatancy"].append(d)
                    b["cost_s"].append(costs[i] if i < len(costs) else float("nan"))
    write_csv(out / "cells.csv", a, [
        "DEM cells per mesh, load step and region (1 band, 0 outside); step 0 = the initial probe",
        "cells: cells of the region; probed: cells probed (unloading cells are only advanced); dem_wall_s: "
        "wall time of the region's update; dem_cpu_s: CPU time of its LIGGGHTS processes; cells_advance*_s: "
        "summed per-cell run times (> dem_wall_s when cells run concurrently) [s]; unmeasured: probes whose "
        "plastic dilatancy was not measurable (nearly elastic, or unloading the cell: the last value kept); "
        "inadmissible_kept: points whose cell gave dilatancy > friction, kept at their previous parameters; "
        "dem_imbalance: the cell farm's largest worker slot load / mean slot load, dem_makespan_s: largest "
        "slot load [s], dem_ranks_used: MPI ranks that ran cells (multiscale.coupling.farm)"])
    write_csv(out / "cell_parameters.csv", b, [
        "friction eta and dilatancy beta (Drucker-Prager) each DEM cell gave its points after the step; "
        "element = index of the element among the region's elements, mesh_element its mesh cell index "
        "(-1: the cell serves several elements); cost_s: wall seconds of the cell's run in that step (the "
        "farm's estimate for the next; nan for step 0)"])


def _parameter_plot(out, runs, laws_of):
    from ..output import pyplot
    plt = pyplot()
    n = next(iter(runs))
    res, laws = runs[n], laws_of[n]
    ax_s = 100 * res.columns["axial_strain"]
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    cols = {"axial_strain": res.columns["axial_strain"]}
    for tag, law in laws.items():
        m = max(len(s["params"]) for s in law.steps)           # cells may be added (adaptive mapping)
        P = np.full((len(law.steps), m, 2), np.nan)              # (steps, cells, [eta, beta])
        for k, s in enumerate(law.steps):
            P[k, :len(s["params"])] = s["params"]
        for i in range(P.shape[1]):
            lab = f"{REGION_NAMES[tag]} cell {i}" if P.shape[1] > 1 else REGION_NAMES[tag]
            style = "-" if tag == 1 else "k--"
            axs[0].plot(ax_s, P[:, i, 0], style, lw=1.2 if tag == 1 else 2, label=lab)
            axs[1].plot(ax_s, P[:, i, 1], style, lw=1.2 if tag == 1 else 2, label=lab)
            cols[f"eta_{REGION_NAMES[tag]}_{i}"] = P[:, i, 0]
            cols[f"beta_{REGION_NAMES[tag]}_{i}"] = P[:, i, 1]
    axs[0].set_ylabel("friction eta (Drucker-Prager)")
    axs[1].set_ylabel("dilatancy beta")
    for a in axs:
        a.set_xlabel("axial strain [%]")
        a.legend(fontsize=7)
    fig.suptitle(f"parameters from the DEM cells ({n.replace('_', ' ')})")
    fig.tight_layout()
    fig.savefig(out / "dem_parameters.png", dpi=120)
    plt.close(fig)
    write_csv(out / "dem_parameters.csv", cols, [
        f"{n}: friction eta and dilatancy beta given by each DEM cell after each step (0 = initial probe)"])
    return "dem_parameters.png"


def _comparison_plot(out, runs, ref_runs):
    from ..output import pyplot
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    cols = {"source": [], "mesh_cells": [], "axial_strain": [], "stress_ratio": []}
    for n in runs:
        for src, res in (("dem", runs[n]), ("tables", ref_runs[n])):
            c = res.columns
            ax.plot(100 * c["axial_strain"], c["stress_ratio"], "-o" if src == "dem" else "--", ms=2,
                    label=f"{n.replace('_', ' ')}: {'DEM cells' if src == 'dem' else 'tables'}")
            k = len(c["step"])
            cols["source"] += [1 if src == "dem" else 0] * k
            cols["mesh_cells"] += [res.info["cells"]] * k
            cols["axial_strain"] += list(c["axial_strain"])
            cols["stress_ratio"] += list(c["stress_ratio"])
    ax.set_xlabel("axial strain [%]")
    ax.set_ylabel("stress ratio -I2/I1")
    ax.set_title("global stress ratio: DEM cells vs tables")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "stress_ratio_dem_vs_tables.png", dpi=120)
    plt.close(fig)
    write_csv(out / "stress_ratio_dem_vs_tables.csv", cols,
              ["global stress ratio -I2/I1; source 1 = DEM cells, 0 = tables (illustrative)"])
    return "stress_ratio_dem_vs_tables.png"
