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
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mpi4py import MPI

from ..output import write_csv, write_summary
from ..curves import compare_curves
from ..scenario import Table
from ..shear_band.mesh import BandGeometry, band_mesh, rectangle_mesh
from ..shear_band.outputs import HISTORY_COMMENTS, plots, write_xdmf
from ..shear_band.run import CONTROLS, Loading, run_case
from ..shear_band.tables import DILATANCY_MAPS, MEASURES, psi_table_law, read_table


@dataclass
class BandScenario:
    """A ``shear_band`` scenario file, read and validated (:func:`read_scenario`). Stresses in Pa
    (tension positive), lengths in m. ``inside``/``outside``: the ``[tables]`` (abscissa, dilatancy in
    degrees) or None (``[dem]`` alone); ``dem``: the :class:`multiscale.shear_band.dem_source.DEMSource`
    of ``[dem]`` or None; ``imperfection``: ``{"meshes", "box", "weak_factor"}`` (mode imperfection)."""
    mode: str
    geometry: BandGeometry
    refinements: list
    E: float
    nu: float
    critical_friction: float
    inside: tuple | None
    outside: tuple | None
    measure: str
    dilatancy_map: str
    loading: Loading
    imperfection: dict | None
    xdmf: bool
    png: bool
    dem: object | None

    @property
    def table_measure(self) -> tuple[str, str]:
        """(abscissa, psi -> beta map) of the tables."""
        return self.measure, self.dilatancy_map


def read_scenario(root: Table) -> BandScenario:
    """Read and validate every key of a ``shear_band`` scenario (and the table files it names)."""
    base = Path(root.source).parent
    root.raw("title", None)
    root.raw("description", None)
    mode = root.string("mode", "band", choices=("band", "imperfection"))
    geom, refs = _read_specimen(root.table("specimen"))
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
    imp = _read_imperfection(root.table("imperfection")) if mode == "imperfection" else None
    dem = None
    if has_dem:
        if mode != "band":
            raise root.error("dem", "DEM cells are supported in mode = \"band\" only (the imperfection mode "
                                    "softens against gamma_p tables)")
        from ..shear_band.dem_source import DEMSource
        dem = DEMSource.from_table(root.table("dem"), base, sl)
    oo = root.table("output", None)
    xdmf = png = True
    if oo is not None:
        xdmf, png = oo.boolean("xdmf", True), oo.boolean("png", True)
        oo.finish()
    root.finish()
    return BandScenario(mode, geom, refs, E, nu, crit, inside, outside, measure, dmap, load, imp, xdmf, png, dem)


def _read_specimen(sp: Table):
    """``[specimen]``: the band geometry and the refinements."""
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
    return geom, refs


def _read_imperfection(it: Table) -> dict:
    """``[imperfection]`` (mode imperfection): the meshes, the weak box and its dilatancy factor."""
    meshes = it.raw("meshes", kind=list)
    if not meshes or not all(isinstance(m, list) and len(m) == 2 and all(isinstance(k, int) and k >= 1 for k in m)
                             for m in meshes):
        raise it.error("meshes", f"must be a list of [nx, ny], got {meshes!r}")
    box = it.raw("box", kind=list)
    if len(box) != 2 or not all(isinstance(b, list) and len(b) == 2 for b in box):
        raise it.error("box", "must be [[x0, y0], [x1, y1]]")
    imp = {"meshes": meshes, "box": box, "weak_factor": it.number("weak_factor", 0.8, positive=True)}
    it.finish()
    return imp


def _laws(inside, outside, crit, measure, clock, factor_in=1.0):
    """``measure``: (abscissa, dilatancy map) of the tables."""
    ck = (lambda: clock[0])
    m, dmap = measure
    return {1: psi_table_law(inside[0], factor_in * inside[1], crit, m, ck, dilatancy_map=dmap),
            0: psi_table_law(outside[0], outside[1], crit, m, ck, dilatancy_map=dmap)}


def run_scenario(root: Table, out: Path, *, resume=None, check_only=False) -> dict | None:
    """``check_only``: read and validate the scenario and its tables, then return None (nothing run)."""
    if check_only:
        read_scenario(root)
        return None
    from .. import interrupt
    interrupt.rerun_only()      # the Ctrl-C hint: --resume reruns from the start
    if resume is not None:      # no checkpoints: --resume finishes the job by running it again
        print("shear_band: this kind keeps no checkpoints; --resume reruns the band from the start", flush=True)
    sc = read_scenario(root)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if sc.dem is not None:
        from .shear_band_dem import run_dem
        tables = None
        if sc.inside is not None:
            def tables(clock):
                return _laws(sc.inside, sc.outside, sc.critical_friction, sc.table_measure, clock)
        return run_dem(out, sc.geometry, sc.refinements, (sc.E, sc.nu, sc.critical_friction), sc.dem, sc.loading,
                       tables, xdmf=sc.xdmf, png=sc.png, t0=t0,
                       tables_map=sc.dilatancy_map if sc.inside is not None else None, rerun=resume is not None)
    runs = _run_meshes(sc)
    for n, res in runs.items():
        write_csv(out / f"history_{n}.csv", res.columns, HISTORY_COMMENTS)
    summary = _summary(sc, runs)
    if sc.xdmf:
        for n, res in runs.items():
            write_xdmf(res, out / f"deviatoric_strain_{n}.xdmf")
    if sc.png:
        summary["plots"] = plots(out, runs, sc.mode, sc.geometry)
    summary["wall_time_s"] = time.perf_counter() - t0
    write_summary(out / "summary.json", summary)
    return summary


def _run_meshes(sc: BandScenario) -> dict:
    """Every mesh of the scenario with the tables: ``{name: CaseResult}`` (band: the refinements of the
    band mesh; imperfection: the homogeneous meshes with the weak box)."""
    geom, load, crit, measure = sc.geometry, sc.loading, sc.critical_friction, sc.table_measure
    comm = MPI.COMM_SELF   # a serial kind (meshes of 20-1000 cells): under mpirun, rank 0 runs it alone
    runs = {}
    if sc.mode == "band":
        for r in sc.refinements:
            mesh, tags = band_mesh(comm, geom, r)
            clock = [0.0]
            res = run_case(mesh, tags, geom.width, geom.height, _laws(sc.inside, sc.outside, crit, measure, clock),
                           load, E=sc.E, nu=sc.nu, lvdt_heights=geom.lvdt_heights(), clock_ref=clock,
                           progress=f"shear_band {geom.nx * geom.ny * r * r} elements")
            runs[f"{geom.nx * geom.ny * r * r}_elements"] = res
    else:
        imp = sc.imperfection
        for nx, ny in imp["meshes"]:
            mesh, tags = rectangle_mesh(comm, geom.width, geom.height, nx, ny, imp["box"])
            clock = [0.0]
            # softening everywhere (the 'inside' table); the imperfection has its dilatancy scaled
            laws = _laws(sc.inside, sc.inside, crit, measure, clock, factor_in=imp["weak_factor"])
            res = run_case(mesh, tags, geom.width, geom.height, laws, load, E=sc.E, nu=sc.nu,
                           probe=tuple(np.mean(np.asarray(imp["box"], float), axis=0)), clock_ref=clock,
                           progress=f"shear_band {nx}x{ny}")
            runs[f"{nx}x{ny}"] = res
    return runs


def _summary(sc: BandScenario, runs: dict) -> dict:
    """summary.json of the tables runs (without plots and wall time): per-run details, the peak and onset of
    the first mesh, and the mesh comparison of the global load curves."""
    mode = sc.mode
    names = list(runs)
    summary = {"kind": "shear_band", "mode": mode, "runs": {n: r.info for n, r in runs.items()},
               "illustrative_tables": True, "table_measure": sc.measure, "dilatancy_map": sc.dilatancy_map}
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
    key = "coarse_fine_max_relative_difference" if mode == "band" else "mesh_max_relative_difference"
    summary[key] = diffs[names[-1]]["max_relative_difference"] if diffs else None
    summary["comparisons"] = diffs
    return summary


def _extrapolated_onset(c):
    """Axial strain where det_probe, extrapolated linearly from its last two converged steps, reaches 0
    (None if it already reached 0 or is not decreasing)."""
    d, a = c["det_probe"], c["axial_strain"]
    if np.any(d <= 0) or d.size < 3 or d[-1] >= d[-2]:
        return None
    return float(a[-1] + d[-1] * (a[-1] - a[-2]) / (d[-2] - d[-1]))
