"""Scenario kind ``shear_band``: the plane-strain specimen of paper section 5.3 (see docs/shear_band.md).

    kind = "shear_band"
    mode = "band"            # "band": prescribed band, coarse mesh and its refinements;
                             # "imperfection": homogeneous meshes with one weak zone (Remark 8)
    [specimen]   width, height [m], angle [deg] = 63, thickness [m] (normal to the band), cells = [nx, ny]
                 (coarse band mesh), band_row, refinements = [1, 2]   (mode band)
    [imperfection] meshes = [[nx, ny], ...], box = [[x0, y0], [x1, y1]], weak_factor (psi multiplier)
    [material]   E [Pa], nu, critical_friction (eta_cv)
    [tables]     inside, outside (CSV: axial_strain, dilatancy_deg), measure = "global_axial" | "gamma_p",
                 dilatancy_map = "plane_strain" (default) | "triaxial" | "paper" (psi -> beta, tables.py)
    [dem]        instead of the tables (mode band): the band's material from DEM cells, one per band element,
                 one shared cell outside (multiscale.shear_band.dem_source); [tables] given beside [dem] is
                 run on the same meshes as the reference curve of the comparison plot
    [loading]    sigma_axial, sigma_lateral [Pa, tension positive], axial_strain (compression positive),
                 steps, platens = "rough" | "smooth", top_sliding = true,
                 control = "displacement" | "band_slip" (path following past a snap-back, see run.py),
                 max_strain_increment = 0.01 (optional: the largest principal strain increment of a
                 step at any Gauss point; larger converged steps are redone smaller, see run.Loading)
    [output]     xdmf = true, png = true
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from ..errors import ScenarioError
from ..output import write_csv, write_summary
from ..scenario import Table
from .mesh import BandGeometry, band_mesh, rectangle_mesh
from .run import CONTROLS, Loading, compare_curves, run_case
from .tables import DILATANCY_MAPS, MEASURES, psi_table_law, read_table


def _read(root: Table):
    base = Path(root.source).parent
    root.raw("title", None)
    root.raw("description", None)
    mode = root.string("mode", "band", choices=("band", "imperfection"))
    sp = root.table("specimen")
    cells = sp.raw("cells", [4, 5], kind=list)
    if len(cells) != 2 or not all(isinstance(k, int) and not isinstance(k, bool) and k >= 1 for k in cells):
        raise sp.error("cells", f"must be [nx, ny] positive integers, got {cells!r}")
    try:
        geom = BandGeometry(width=sp.number("width", 0.04, positive=True),
                            height=sp.number("height", 0.14, positive=True),
                            angle_deg=sp.number("angle", 63.0, lo=1.0, hi=89.0),
                            thickness=sp.number("thickness", 0.005, positive=True),
                            nx=cells[0], ny=cells[1], band_row=sp.integer("band_row", 2, lo=1))
    except ValueError as e:
        raise sp.error("cells", str(e)) from None
    refs = sp.raw("refinements", [1, 2], kind=list)
    if not refs or not all(isinstance(k, int) and not isinstance(k, bool) and 1 <= k <= 8 for k in refs):
        raise sp.error("refinements", f"must be a non-empty list of integers in 1..8, got {refs!r}")
    sp.finish()
    mat = root.table("material")
    E = mat.number("E", 4e7, positive=True)
    nu = mat.number("nu", 0.2, lo=0.0, hi=0.499)
    crit = mat.number("critical_friction", 1.15, positive=True)
    mat.finish()
    has_dem = root.has("dem")
    tb = root.table("tables", None if has_dem else ...)
    inside = outside = None
    measure = "global_axial"
    dmap = "plane_strain"
    if tb is not None:
        inside = read_table(tb.path_value("inside", base))
        outside = read_table(tb.path_value("outside", base))
        measure = tb.string("measure", "global_axial", choices=MEASURES)
        dmap = tb.string("dilatancy_map", "plane_strain", choices=DILATANCY_MAPS)
        tb.finish()
    ld = root.table("loading")
    sa = ld.number("sigma_axial", -210e3)
    sl = ld.number("sigma_lateral", -105e3)
    if sa >= 0 or sl >= 0:
        raise ld.error("sigma_axial", f"consolidation stresses must be compressive (negative), got {sa}, {sl}")
    load = Loading(sigma_axial=sa, sigma_lateral=sl,
                   axial_strain=ld.number("axial_strain", 0.07, positive=True, hi=0.5),
                   steps=ld.steps("steps", 70),
                   platens=ld.string("platens", "rough", choices=("rough", "smooth")),
                   top_sliding=ld.boolean("top_sliding", True),
                   control=ld.string("control", "displacement", choices=CONTROLS),
                   max_strain_increment=ld.number("max_strain_increment", None, positive=True, hi=1.0))
    ld.finish()
    imp = None
    if mode == "imperfection":
        it = root.table("imperfection")
        meshes = it.raw("meshes", kind=list)
        if not meshes or not all(isinstance(m, list) and len(m) == 2 and all(isinstance(k, int) and k >= 1 for k in m)
                                 for m in meshes):
            raise it.error("meshes", f"must be a list of [nx, ny], got {meshes!r}")
        box = it.raw("box", kind=list)
        if len(box) != 2 or not all(isinstance(b, list) and len(b) == 2 for b in box):
            raise it.error("box", "must be [[x0, y0], [x1, y1]]")
        imp = {"meshes": meshes, "box": box, "weak_factor": it.number("weak_factor", 0.8, positive=True)}
        it.finish()
    dem = None
    if has_dem:
        if mode != "band":
            raise root.error("dem", "DEM cells are supported in mode = \"band\" only (the imperfection mode "
                                    "softens against gamma_p tables)")
        from .dem_source import DEMSource
        dem = DEMSource.from_table(root.table("dem"), base, sl)
    oo = root.table("output", None)
    xdmf = png = True
    if oo is not None:
        xdmf, png = oo.boolean("xdmf", True), oo.boolean("png", True)
        oo.finish()
    root.finish()
    return mode, geom, refs, (E, nu, crit), inside, outside, (measure, dmap), load, imp, xdmf, png, dem


HISTORY_COMMENTS = [
    "shear_band: SI, tension positive; axial_strain nominal (-u_top/H, compression positive)",
    "stress_ratio = -I2/I1 of the global stress (sig_yy = F_y(top)/W, sig_xx = sigma_lateral, "
    "sig_zz volume average); lvdt_* = (u_x(W,h) - u_x(0,h))/W at the lower/upper LVDT heights",
    "det_probe = min over band normals of det A(n)/det A_el (continuum tangent, H = 0) at the probe "
    "Gauss point (inside the band); det_min_all = the minimum over all Gauss points; "
    "det_probe_table_H the same with H = H_table = pressure * d eta/d gamma_p over the step [Pa]"]


def _laws(inside, outside, crit, measure, clock, factor_in=1.0):
    """``measure``: (abscissa, dilatancy map) of the tables."""
    ck = (lambda: clock[0])
    m, dmap = measure
    return {1: psi_table_law(inside[0], factor_in * inside[1], crit, m, ck, dilatancy_map=dmap),
            0: psi_table_law(outside[0], outside[1], crit, m, ck, dilatancy_map=dmap)}


def run_scenario(root: Table, out: Path, *, resume=None, check_only=False) -> dict | None:
    """``check_only``: read and validate the scenario and its tables, then return None (nothing run)."""
    if check_only:
        _read(root)
        return None
    from .. import interrupt
    interrupt.rerun_only()      # the Ctrl-C hint: --resume reruns from the start
    if resume is not None:      # no checkpoints: --resume finishes the job by running it again
        print("shear_band: this kind keeps no checkpoints; --resume reruns the band from the start", flush=True)
    mode, geom, refs, (E, nu, crit), inside, outside, measure, load, imp, xdmf, png, dem = _read(root)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    comm = MPI.COMM_SELF   # a serial kind (meshes of 20-1000 cells): under mpirun, rank 0 runs it alone
    if dem is not None:
        from .dem_scenario import run_dem
        tables = None
        if inside is not None:
            def tables(clock):
                return _laws(inside, outside, crit, measure, clock)
        return run_dem(out, geom, refs, (E, nu, crit), dem, load, tables, xdmf=xdmf, png=png, t0=t0,
                       tables_map=measure[1] if inside is not None else None)
    runs = {}
    if mode == "band":
        for r in refs:
            mesh, tags = band_mesh(comm, geom, r)
            clock = [0.0]
            res = run_case(mesh, tags, geom.width, geom.height, _laws(inside, outside, crit, measure, clock),
                           load, E=E, nu=nu, lvdt_heights=geom.lvdt_heights(), clock_ref=clock,
                           progress=f"shear_band {geom.nx * geom.ny * r * r} elements")
            runs[f"{geom.nx * geom.ny * r * r}_elements"] = res
    else:
        for nx, ny in imp["meshes"]:
            mesh, tags = rectangle_mesh(comm, geom.width, geom.height, nx, ny, imp["box"])
            clock = [0.0]
            # softening everywhere (the 'inside' table); the imperfection has its dilatancy scaled
            laws = _laws(inside, inside, crit, measure, clock, factor_in=imp["weak_factor"])
            res = run_case(mesh, tags, geom.width, geom.height, laws, load, E=E, nu=nu,
                           probe=tuple(np.mean(np.asarray(imp["box"], float), axis=0)), clock_ref=clock,
                           progress=f"shear_band {nx}x{ny}")
            runs[f"{nx}x{ny}"] = res
    names = list(runs)
    for n, res in runs.items():
        write_csv(out / f"history_{n}.csv", res.columns, HISTORY_COMMENTS)
    summary = {"kind": "shear_band", "mode": mode, "runs": {n: r.info for n, r in runs.items()},
               "illustrative_tables": True, "table_measure": measure[0], "dilatancy_map": measure[1]}
    # common-range comparison of the global load curves
    ref = runs[names[0]].columns
    diffs = {}
    for n in names[1:]:
        diffs[n] = compare_curves(ref, runs[n].columns)     # along the band slip past a snap-back
    first = runs[names[0]].info
    summary["peak_stress_ratio"] = first["peak_stress_ratio"]
    # onset: first step where the min determinant at the band Gauss point is <= 0 for the frozen-parameter
    # (H = 0) continuum tangent, the tangent of the problem solved (docs/shear_band.md); the one with the
    # hardening modulus implied by the tables is reported alongside (None/extrapolated if never reached)
    summary["localization_onset_axial_strain"] = first["localization_onset_axial_strain"]
    summary["localization_onset_definition"] = ("first step with min_n det A(n)/det A_el <= 0 at the band Gauss "
                                                "point, continuum tangent with H = 0 (parameters frozen in the step)")
    summary["localization_onset_axial_strain_table_H"] = first["localization_onset_axial_strain_table_H"]
    summary["localization_onset_axial_strain_H0"] = first["localization_onset_axial_strain"]
    summary["localization_onset_axial_strain_H0_extrapolated"] = _extrapolated_onset(runs[names[0]].columns)
    summary["critical_band_angle_deg_last_step"] = first["critical_band_angle_deg_last_step"]
    summary["stopped_at_axial_strain"] = {n: (r.info["final_axial_strain"] if r.info["stopped"] else None)
                                          for n, r in runs.items()}
    if mode == "band":
        summary["coarse_fine_max_relative_difference"] = (diffs[names[-1]]["max_relative_difference"]
                                                          if diffs else None)
    else:
        summary["mesh_max_relative_difference"] = diffs[names[-1]]["max_relative_difference"] if diffs else None
    summary["comparisons"] = diffs
    if xdmf:
        for n, res in runs.items():
            _write_xdmf(res, out / f"deviatoric_strain_{n}.xdmf")
    if png:
        summary["plots"] = _plots(out, runs, mode, geom)
    summary["wall_time_s"] = time.perf_counter() - t0
    write_summary(out / "summary.json", summary)
    return summary


def _extrapolated_onset(c):
    """Axial strain where det_probe, extrapolated linearly from its last two converged steps, reaches 0
    (None if it already reached 0 or is not decreasing)."""
    d, a = c["det_probe"], c["axial_strain"]
    if np.any(d <= 0) or d.size < 3 or d[-1] >= d[-2]:
        return None
    return float(a[-1] + d[-1] * (a[-1] - a[-2]) / (d[-2] - d[-1]))


def _write_xdmf(res, path):
    """The final state of a run as a one-step XDMF time series (multiscale.fem.output.XDMFWriter: the
    displacement, the cell averages of the state and the cell deviatoric strain, read whole by meshio
    and ParaView)."""
    from ..fem.output import XDMFWriter
    pb = res.problem
    w = XDMFWriter(pb, path, {"all": "drucker_prager"},
                   extra_units={"deviatoric_strain": "-, eps_s of the cell, sqrt(2/3)|dev eps|"})
    try:
        w.write(res.columns["t"][-1], {"deviatoric_strain": np.asarray(res.fields["eps_s_cell"], float)})
    finally:
        w.close()


def _deformed_quads(res, scale):
    pb = res.problem
    mesh = pb.mesh
    X = mesh.geometry.x[:, :2]
    dm = mesh.geometry.dofmap
    conn = np.asarray(dm.array if hasattr(dm, "array") else dm).reshape(-1, 4)[: pb.qmap.ncells]
    # nodal displacement at geometry nodes (Q1 space shares the vertex positions)
    Vx = pb.V.tabulate_dof_coordinates()[:, :2]
    u = pb.u.x.array.reshape(-1, 2)
    from scipy.spatial import cKDTree
    idx = cKDTree(Vx).query(X)[1]
    Y = X + scale * u[idx]
    return Y[conn[:, [0, 1, 3, 2]]]


def _long_csv(path, runs, keys, comment):
    cols = {"mesh_cells": [], "step": [], "axial_strain": [], **{k: [] for k in keys}}
    for res in runs.values():
        c = res.columns
        cols["mesh_cells"] += [res.info["cells"]] * len(c["step"])
        cols["step"] += list(c["step"])
        cols["axial_strain"] += list(c["axial_strain"])
        for k in keys:
            cols[k] += list(c[k])
    write_csv(path, cols, [comment, "one block of rows per mesh (mesh_cells = number of elements)"])


def _history_plot(out, runs, lab, geom):
    """history.png beside the history_<mesh>.csv files: the top platen force per unit thickness
    (-sig_yy W [N/m], compression positive) against the top displacement (axial_strain H [mm],
    shortening positive), and the global stress ratio against the axial strain, every mesh."""
    from ..output import pyplot
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for n, res in runs.items():
        c = res.columns
        a = np.asarray(c["axial_strain"], float)
        ax[0].plot(1e3 * a * geom.height, -np.asarray(c["sig_yy"], float) * geom.width / 1e3, "-", label=lab(n))
        ax[1].plot(100 * a, c["stress_ratio"], "-", label=lab(n))
    ax[0].set_xlabel("top displacement [mm] (shortening positive)")
    ax[0].set_ylabel("top platen force [kN/m] (compression +)")
    ax[0].set_title("reaction against displacement")
    ax[1].set_xlabel("axial strain [%] (compression positive)")
    ax[1].set_ylabel("stress ratio -I2/I1 (global)")
    ax[1].set_title("stress ratio against axial strain")
    for a_ in ax:
        a_.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "history.png", dpi=120)
    plt.close(fig)
    return "history.png"


def _plots(out, runs, mode, geom=None):
    from ..output import pyplot
    plt = pyplot()
    from matplotlib.collections import PolyCollection
    files = []
    names = list(runs)
    lab = (lambda n: n.replace("_", " ")) if mode == "band" else (lambda n: f"{n} elements")
    if geom is not None:
        files.append(_history_plot(out, runs, lab, geom))
    # Fig. 20 / 22: global stress ratio, all meshes on the same axes
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for n in names:
        c = runs[n].columns
        ax.plot(100 * c["axial_strain"], c["stress_ratio"], "-o", ms=2, label=lab(n))
    ax.set_xlabel("axial strain [%]")
    ax.set_ylabel("stress ratio -I2/I1")
    ax.set_title("global stress ratio" + (" (coarse vs fine)" if mode == "band" else " (mesh dependence)"))
    ax.legend()
    fn = "stress_ratio.png" if mode == "band" else "stress_ratio_meshes.png"
    _long_csv(out / fn.replace(".png", ".csv"), runs, ["stress_ratio", "sig_yy", "sig_zz"],
              "global stress ratio -I2/I1 (sig_yy = F_y(top)/W, sig_xx = sigma_lateral, sig_zz volume average)")
    fig.tight_layout()
    fig.savefig(out / fn, dpi=120)
    plt.close(fig)
    files.append(fn)
    # Fig. 21: LVDT lateral strains
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for n in names:
        c = runs[n].columns
        ax.plot(100 * c["axial_strain"], 100 * c["lvdt_upper"], "-", label=f"{lab(n)}: upper")
        ax.plot(100 * c["axial_strain"], 100 * c["lvdt_lower"], "--", label=f"{lab(n)}: lower")
    ax.set_xlabel("axial strain [%]")
    ax.set_ylabel("lateral strain [%] (expansion +)")
    ax.set_title("LVDT-pair lateral strains")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "lvdt_lateral_strains.png", dpi=120)
    plt.close(fig)
    files.append("lvdt_lateral_strains.png")
    _long_csv(out / "lvdt_lateral_strains.csv", runs, ["lvdt_lower", "lvdt_upper"],
              "lateral strains (u_x(W,h) - u_x(0,h))/W, tension (expansion) positive, of the LVDT pairs")
    # Fig. 19: acoustic tensor determinant at the band point
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for n in names:
        c = runs[n].columns
        ln, = ax.plot(100 * c["axial_strain"], c["det_probe"], "-o", ms=2, label=f"{lab(n)}, H = 0")
        ax.plot(100 * c["axial_strain"], c["det_probe_table_H"], "--", color=ln.get_color(),
                label=f"{lab(n)}, H from the tables")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("axial strain [%]")
    ax.set_ylabel("min det A / det A_el (band Gauss point)")
    ax.set_title("acoustic tensor of the continuum tangent")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "acoustic_determinant.png", dpi=120)
    _long_csv(out / "acoustic_determinant.csv", runs, ["det_probe", "det_probe_table_H", "H_table",
                                                       "band_normal_angle_deg", "det_min_all"],
              "min over normals of det A/det A_el at the band Gauss point: H = 0 and H = H_table [Pa]; "
              "band_normal_angle_deg: critical normal (H = 0) from the x axis")
    plt.close(fig)
    files.append("acoustic_determinant.png")
    # Fig. 18: deformed meshes coloured by the deviatoric strain at the end of the run
    fig, axs = plt.subplots(1, len(names), figsize=(3 * len(names) + 1, 5.5))
    axs = np.atleast_1d(axs)
    for ax, n in zip(axs, names):
        res = runs[n]
        polys = _deformed_quads(res, 1.0)
        pc = PolyCollection(polys, array=res.fields["eps_s_cell"], cmap="viridis", edgecolors="k", linewidths=0.3)
        ax.add_collection(pc)
        ax.autoscale()
        ax.set_aspect("equal")
        ax.set_title(f"{lab(n)}\naxial strain {100 * res.columns['axial_strain'][-1]:.2f} %", fontsize=9)
        fig.colorbar(pc, ax=ax, label="deviatoric strain eps_s")
    fig.tight_layout()
    fn = "deviatoric_strain_deformed.png"
    fig.savefig(out / fn, dpi=120)
    cols = {"mesh_cells": [], "cell": [], "x_deformed": [], "y_deformed": [], "eps_s": []}
    for n in names:
        res = runs[n]
        polys = _deformed_quads(res, 1.0)
        m = polys.mean(axis=1)
        k = len(m)
        cols["mesh_cells"] += [k] * k
        cols["cell"] += list(range(k))
        cols["x_deformed"] += list(m[:, 0])
        cols["y_deformed"] += list(m[:, 1])
        cols["eps_s"] += list(res.fields["eps_s_cell"])
    write_csv(out / "deviatoric_strain_deformed.csv", cols,
              ["deviatoric strain eps_s = sqrt(2/3)|dev eps| per cell (cell average) at the end of each run; "
               "x/y_deformed: deformed cell centroid [m]"])
    plt.close(fig)
    files.append(fn)
    return files
