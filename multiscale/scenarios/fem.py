"""Scenario kind ``fem``: a boundary value problem read from TOML (see ``docs/fem.md`` for every key).

    kind = "fem"
    [mesh]            type = "box" | "rectangle" | "file"; lower, upper, cells, cell; file; degree
    [regions.NAME]    box = [[lo...], [hi...]]  or  tag = N          (optional; default one region "all")
    [material]        one material for all cells (keys of kind material_point), or
    [material.NAME]   one table per region
    [initial_stress]  type = "isotropic" (pressure) | "geostatic" (unit_weight, K0, surface, surcharge)
    [[dirichlet]]     boundary, component = "x"|"y"|"z"|"all", value (number or {times, values}); omitted = 0
    [[traction]]      boundary, pressure (number or {times, values}) or vector = [...];
                      or follow = {b, minor} (pressure of a true-triaxial intermediate face)
    [body_force]      value = [bx, by(, bz)] [N/m^3]
    [stepping]        steps, min_step, max_iterations, rtol, cutback, grow, max_strain_increment
    [solver]          linear = "direct" | "cg" | "gmres"; line_search, elastic_fallback (false; with
                      fallback_after, fallback_max_iterations, anderson): options of the one Newton
    [path_following]  control = "band_slip": where displacement control fails, indirect displacement
                      control on the slip across the band found then (multiscale.fem.band_control); keys
                      direction, band_threshold, angle_deg, increment, max_steps, max_slip (docs/biaxial.md)
    [output]          xdmf, every, axis, localization (acoustic tensor at every Gauss point: XDMF fields
                      acoustic_det_min, band_inclination_deg per element; history columns; summary onset)
"""
from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from mpi4py import MPI

from .. import interrupt
from ..clock import Clock
from ..errors import ConvergenceError, DEMError, ScenarioError
from ..output import HISTORY_HEADER, write_csv, write_summary
from ..scenario import Table

COMPONENTS = {"x": 0, "y": 1, "z": 2}


def _history(t: Table, key: str, ramp: bool, default=...):
    from ..fem.problem import History
    if not t.has(key):
        if default is ...:
            t.raw(key)  # raises "missing"
        t.raw(key, None)
        return None if default is None else History(default)
    v = t.raw(key)
    if isinstance(v, dict):
        h = t.table(key)
        times = h.numbers("times")
        values = h.numbers("values", length=len(times))
        h.finish()
        if len(times) < 1 or np.any(np.diff(times) <= 0):
            raise h.error("times", "must be a non-empty, strictly increasing list")
        return History(times=times, values=values)
    v = t.number(key)
    return History(v, ramp=ramp)


def build_mesh(root: Table, comm):
    from ..fem import mesh as M
    base = Path(root.source).parent
    m = root.table("mesh")
    typ = m.string("type", choices=("box", "rectangle", "file"))
    ctags = ftags = None
    if typ in ("box", "rectangle"):
        dim = 3 if typ == "box" else 2
        lo = m.numbers("lower", [0.0] * dim, length=dim)
        hi = m.numbers("upper", length=dim)
        if any(h <= l for l, h in zip(lo, hi)):
            raise m.error("upper", f"must exceed lower {lo} in every coordinate, got {hi}")
        n = m.raw("cells", kind=list)
        if len(n) != dim or not all(isinstance(k, int) and not isinstance(k, bool) and k >= 1 for k in n):
            raise m.error("cells", f"must be a list of {dim} positive integers, got {n!r}")
        if typ == "box":
            cell = m.string("cell", "hexahedron", choices=("hexahedron", "tetrahedron"))
            mesh = M.box(comm, lo, hi, n, cell)
        else:
            cell = m.string("cell", "quadrilateral", choices=("quadrilateral", "triangle"))
            mesh = M.rectangle(comm, lo, hi, n, cell)
    else:
        f = m.path_value("file", base)
        try:
            mesh, ctags, ftags = M.read_mesh(comm, f)
        except (ValueError, KeyError, RuntimeError) as e:
            raise m.error("file", f"cannot read mesh: {e}") from None
    degree = m.integer("degree", 1, lo=1, hi=2)
    qdeg = m.integer("quadrature_degree", None, lo=1, hi=8)
    m.finish()
    return mesh, ctags, ftags, degree, qdeg


def region_cells(root: Table, mesh, ctags) -> dict:
    """``[regions]``: {name: this rank's owned cells}; one region ``"all"`` without the table. Earlier
    regions win where boxes overlap; cells in no region are an error."""
    from ..fem import compat
    from ..fem import mesh as M
    nloc = compat.num_owned_cells(mesh)
    regs = root.table("regions", None)
    specs = {}
    if regs is None:
        specs["all"] = np.arange(nloc)
        return specs
    for name in list(regs.data):
        r = regs.table(name)
        if r.has("box"):
            b = r.raw("box", kind=list)
            if len(b) != 2 or not all(isinstance(x, list) and len(x) == compat.gdim(mesh) for x in b):
                raise r.error("box", f"must be [[lower...], [upper...]] with {compat.gdim(mesh)} coordinates")
            cells = M.cells_in_box(mesh, b[0], b[1])
        elif r.has("tag"):
            tag = r.integer("tag")
            if ctags is None:
                raise r.error("tag", "the mesh has no cell tags (use box = ... or a tagged mesh file)")
            cells = np.nonzero(ctags == tag)[0]
        else:
            raise r.error("box", "missing: give box = [[lo], [hi]] or tag = N")
        r.finish()
        specs[name] = cells[cells < nloc]
    owner = np.full(nloc, -1)
    for k, (name, cells) in enumerate(specs.items()):
        free = cells[owner[cells] < 0]
        owner[free] = k
        specs[name] = free
    missing = mesh.comm.allreduce(int(np.sum(owner < 0)))
    if missing:
        raise regs.error(next(iter(specs)), f"{missing} cells lie in no region; add a region covering them")
    regs.finish()
    return specs


def build_regions(root: Table, mesh, ctags, out: Path | None = None, quadrature_degree: int | None = None,
                  bind: bool = True):
    """[regions] and [material]: a list of quadrature.Region plus model names per region.

    A material with a sub-table of :data:`multiscale.materials.LAWS` (``dem``: DEM cells,
    :mod:`multiscale.coupling.region_law`) takes that law; DEM cells live under ``out/cells/REGION/``."""
    from ..fem import compat
    from ..fem.quadrature import Region
    from ..materials import LAWS, build_material, build_model, registered_law
    base = Path(root.source).parent
    mat = root.table("material")
    specs = region_cells(root, mesh, ctags)
    single = mat.has("model")
    regions, names, dem_laws = [], {}, []
    for name, cells in specs.items():
        if single:
            t = mat
        else:
            if not mat.has(name):
                raise mat.error(name, f"missing: region {name!r} needs a [material.{name}] table")
            t = mat.table(name)
        law = None
        if any(t.has(key) for key in LAWS):
            mname, model = build_model(t)
            law = registered_law(t, name, mname, model, base)
        if getattr(law, "is_dem", False):
            _check_engine(t, law, dem_laws)
            # partition-independent point keys (input cell index x points per cell + k) for the
            # adaptive grouping under MPI; the points per cell from the mesh's quadrature rule
            nq = len(compat.quadrature_rule(mesh, quadrature_degree)[1]) if quadrature_degree else None
            orig = compat.original_cell_index(mesh)[np.asarray(cells, np.int64)]
            keys = (orig[:, None] * nq + np.arange(nq)[None, :]).reshape(-1) if nq else None
            dem_laws.append((law, len(cells), keys))
            t.finish()
        elif law is None:
            mname, model, law = build_material(t, base, t.where("friction"))
        else:
            t.finish()
        regions.append(Region(name, np.asarray(cells, np.int64), model, law))
        names[name] = mname
    if not single:
        mat.finish()
    # the cells are prepared or loaded only now, once every table has been read and checked (and not at
    # all when the scenario is only checked: that prepares no cell)
    for law, n, keys in (dem_laws if bind else []):
        law.bind(n, out if out is not None else Path("results"), mesh.comm, point_keys=keys)
    return regions, names


def _check_engine(t: Table, law, dem_laws):
    """The engine is run-level (multiscale.dem.engine): one for every region."""
    engines = {lw.engine: lw.name for lw, _, _ in dem_laws}
    if engines and law.engine not in engines:
        other = next(iter(engines.items()))
        raise t.error("dem", f"engine is {law.engine!r} here but {other[0]!r} in region {other[1]!r} "
                             f"(a key not given means \"library\"); the engine is one per run: set the same "
                             f"engine in every [material.REGION.dem] table")


def build_loads(root: Table, mesh, ftags):
    from ..fem import compat
    from ..fem import mesh as M
    from ..fem.problem import Dirichlet, History, Traction
    gd = compat.gdim(mesh)
    valid = M.boundary_names(mesh)

    def check_boundary(t):
        b = t.string("boundary")
        if not (b in valid or b.startswith("tag:")):
            raise t.error("boundary", f"unknown boundary {b!r}; one of {', '.join(valid)} or tag:N")
        if b.startswith("tag:"):
            if ftags is None:
                raise t.error("boundary", "tag:N needs a mesh file with facet tags")
            try:
                int(b[4:])
            except ValueError:
                raise t.error("boundary", f"tag:N needs an integer N, got {b!r}") from None
        return b

    dirichlet = []
    for k, d in enumerate(root.raw("dirichlet", [], kind=list)):
        t = Table(d, f"dirichlet.{k}", root.source)
        b = check_boundary(t)
        comp = t.string("component", choices=["all"] + list("xyz"[:gd]))
        h = _history(t, "value", ramp=True, default=0.0)
        t.finish()
        comps = range(gd) if comp == "all" else [COMPONENTS[comp]]
        dirichlet += [Dirichlet(b, c, h) for c in comps]
    tractions, follow = [], []
    for k, d in enumerate(root.raw("traction", [], kind=list)):
        t = Table(d, f"traction.{k}", root.source)
        b = check_boundary(t)
        if t.has("follow"):
            f = t.table("follow")
            bval = f.number("b", lo=0.0, hi=1.0)
            f.finish()
            follow.append((b, bval))
            t.finish()
            continue
        p = _history(t, "pressure", ramp=False, default=None)
        vec = t.numbers("vector", None, length=gd)
        if p is None and vec is None:
            raise t.error("pressure", "missing: give pressure (compression positive) or vector")
        t.finish()
        tractions.append(Traction(b, pressure=p,
                                  vector=None if vec is None else [History(v) for v in vec]))
    bf = root.table("body_force", None)
    body = None
    if bf is not None:
        body = [History(v) for v in bf.numbers("value", length=gd)]
        bf.finish()
    if not dirichlet:
        raise root.error("dirichlet", "missing: at least one [[dirichlet]] support is needed")
    return dirichlet, tractions, body, follow


def initial_stress(root: Table, qmap, gd: int):
    t = root.table("initial_stress", None)
    if t is None:
        return None
    typ = t.string("type", choices=("isotropic", "geostatic"))
    s = np.zeros((qmap.n, 6))
    if typ == "isotropic":
        p = t.number("pressure", nonnegative=True)
        s[:, :3] = -p
        info = {"type": typ, "pressure": p}
    else:
        gamma = t.number("unit_weight", nonnegative=True)
        K0 = t.number("K0", positive=True)
        surf = t.number("surface")
        q0 = t.number("surcharge", 0.0, nonnegative=True)
        z = qmap.coordinates()[:, gd - 1]
        sv = -(q0 + gamma * np.maximum(surf - z, 0.0))
        vert = gd - 1
        for i in range(3):
            s[:, i] = sv if i == vert else K0 * sv
        info = {"type": typ, "unit_weight": gamma, "K0": K0, "surface": surf, "surcharge": q0}
    t.finish()
    qmap.set_initial_stress(s)
    return info


class StoppedAfter(Exception):
    """Raised by ``run_scenario(..., stop_after=k)`` once step k is checkpointed (as if killed there)."""


def run_scenario(root: Table, out: Path, *, resume=None, check_only=False,
                 stop_after: int | None = None) -> dict | None:
    """Kind ``fem``: writes history.csv, history.png, summary.json and results.xdmf (+ .h5) into ``out``.

    ``check_only``: read and validate the scenario (the mesh and the problem are built, forms compiled),
    then return None: no step solved, nothing written.
    ``resume``: continue from the last checkpoint in ``out`` (a run that wrote none starts afresh).
    ``stop_after``: raise :class:`StoppedAfter` once step ``stop_after`` is checkpointed (the resume
    tests' stand-in for a kill).

    Distributed over the MPI ranks (a rank may own no cell). An exception on one rank ends the whole
    job through the command line (:mod:`multiscale.parallel`), never a hang.
    """
    if root.has("sweep"):
        return _sweep(root, Path(out), resume, check_only)
    return _run(root, out, resume, check_only, stop_after)


def _sweep(root: Table, out: Path, resume, check_only=False) -> dict | None:
    """``[sweep] b = [...]``: one run per value of the follower-face b (true triaxial), in ``out/b_<b>``,
    then deviatoric- and meridian-plane plots of all paths (the runs: :func:`multiscale.overrides.sweep`)."""
    from ..overrides import sweep
    sw = root.table("sweep")
    bs = sw.numbers("b")
    if not bs or any(not 0.0 <= b <= 1.0 for b in bs):
        raise sw.error("b", f"must be a non-empty list of values in [0, 1], got {bs}")
    plot = sw.boolean("plot", True)
    sw.finish()
    trs = root.data.get("traction", [])
    k = [i for i, t in enumerate(trs) if isinstance(t, dict) and "follow" in t]
    if not k:
        raise sw.error("b", "needs a [[traction]] with follow = {b = ...} (the intermediate face)")
    subs = {}
    for name, data in sweep(root.data, f"traction.{k[0]}.follow.b", [float(b) for b in bs], lambda b: f"b_{b:g}",
                            drop=("sweep",)):
        sub = Table(data, "", root.source)
        sub.string("kind")
        subs[name] = _run(sub, out / name, None if resume is None else out / name, check_only)
    if check_only:
        return None
    rank = MPI.COMM_WORLD.rank
    summary = {"kind": "fem", "sweep_b": bs, "runs": subs,
               "peak_stress_ratio": {n: s["peak_stress_ratio"] for n, s in subs.items()}}
    if rank == 0:
        if plot:
            from ..fem.plots import true_triaxial_plots
            summary["plots"] = true_triaxial_plots(out, list(subs), bs)
        write_summary(out / "summary.json", summary)
    MPI.COMM_WORLD.barrier()
    return summary


class _NotProbed:
    """The parameter law of a DEM region under ``multiscale check``: its cells are neither prepared nor
    probed, so the checked problem is built with friction and dilatancy 0 there (never stepped)."""

    def initial(self, n):
        return np.zeros(n), np.zeros(n)


def _newton_options(so: Table, nopt):
    """``[solver]`` ``line_search`` (false) and ``elastic_fallback`` (false; ``fallback_after`` 15,
    ``fallback_max_iterations`` 120, ``anderson`` 0: the depth of the Anderson acceleration of the elastic
    iterations, 0 none): the options of the one Newton (:class:`multiscale.fem.newton.
    NewtonOptions`). With the fallback, a failed solve with the consistent tangent (singular past a limit
    point) switches to the elastic stiffness at once (``ElasticFallback.on_singular``)."""
    import dataclasses
    from ..fem.newton import ElasticFallback
    ls = so.boolean("line_search", False)
    fb = None
    if so.boolean("elastic_fallback", False):
        fb = ElasticFallback(after=so.integer("fallback_after", 15, lo=0),
                             max_iterations=so.integer("fallback_max_iterations", 120, lo=1), on_singular=True,
                             anderson=so.integer("anderson", 0, lo=0, hi=50))
    else:
        for key in ("fallback_after", "fallback_max_iterations", "anderson"):
            if so.has(key):
                raise so.error(key, "only used with elastic_fallback = true")
    return dataclasses.replace(nopt, line_search=ls, elastic_fallback=fb)


def _read_options(root: Table, gdim: int):
    """``[stepping]``, ``[solver]``, ``[output]``: (steps, Newton options, stepper options, linear solver,
    output settings {xdmf, every, axis, verbose, localize})."""
    from ..fem.newton import NewtonOptions, StepperOptions
    st = root.table("stepping")
    steps = st.steps("steps")
    nopt = NewtonOptions(rtol=st.number("rtol", 1e-10, positive=True),
                         max_iterations=st.integer("max_iterations", 20, lo=1))
    sopt = StepperOptions(dt=1.0 / steps, dt_min=st.number("min_step", 1e-4 / steps, positive=True),
                          cutback=st.number("cutback", 0.5, lo=0.05, hi=0.9),
                          grow=st.number("grow", 1.5, lo=1.0, hi=4.0),
                          max_strain_increment=st.number("max_strain_increment", None, positive=True))
    st.finish()
    so = root.table("solver", None)
    linear = "direct"
    if so is not None:
        linear = so.string("linear", "direct", choices=("direct", "cg", "gmres"))
        nopt = _newton_options(so, nopt)
        so.finish()
    oo = root.table("output", None)
    o = {"xdmf": True, "every": 1, "axis": gdim - 1, "verbose": False, "localize": False}
    if oo is not None:
        o["xdmf"] = oo.boolean("xdmf", True)
        o["localize"] = oo.boolean("localization", False)
        o["every"] = oo.integer("every", 1, lo=1)
        o["axis"] = COMPONENTS[oo.string("axis", "xyz"[o["axis"]], choices=list("xyz"[:gdim]))]
        o["verbose"] = oo.boolean("verbose", False)
        oo.finish()
    o["path_following"] = _path_following_options(root, steps, gdim)
    return steps, nopt, sopt, linear, o


def _path_following_options(root: Table, steps: int, gdim: int) -> dict | None:
    """``[path_following]`` (None without the table): ``control = "band_slip"`` (the one control);
    ``switch`` "failure" (when displacement control fails, default) or "localization" (after the first
    committed step where the acoustic tensor loses positive definiteness somewhere); either needs one
    committed step (the slip's sign and first increment come from it: a failure at step 1 is raised);
    ``direction`` "band" (tangential slip, default) or "increment" (along the jump's last increment);
    ``band_measure`` "increment" (the strip from the last step's deviatoric strain increment, default) or
    "total" (from the total deviatoric strain); ``max_load_change`` (the largest load-factor change of one
    controlled step, a larger one is redone with a smaller slip increment; default none: past a snap-back
    the cells' update can move the equilibrium by a finite load change at any slip increment);
    ``band_threshold`` (0.5: the strip's elements reach lo + threshold (hi - lo) of the deviatoric
    strain); ``angle_deg`` (the band inclination from +x [deg]; default measured); ``increment`` (the first
    slip increment [m]; default half the last displacement-controlled step's slip); ``max_steps``
    (controlled steps, default 10 x [stepping] steps); ``max_slip`` [m] (none); ``rebuild`` (false: the band
    found at the switch is kept; true: found again in the committed state before every controlled step,
    the band that is active then; ``band_slip`` is then the current functional's value); ``t_end`` (the
    load factor the band-slip control goes to, default 1; above 1 the prescribed displacements ramp on
    linearly, e.g. 1.25 for 10 % where the history ends at 8 %; displacement control still ends at 1). See
    :mod:`multiscale.fem.band_control`."""
    pf = root.table("path_following", None)
    if pf is None:
        return None
    if gdim != 2:
        raise pf.error("control", "band-slip path following needs a plane-strain (2D) mesh")
    o = {"control": pf.string("control", "band_slip", choices=("band_slip",)),
         "switch": pf.string("switch", "failure", choices=("failure", "localization")),
         "direction": pf.string("direction", "band", choices=("band", "increment")),
         "band_threshold": pf.number("band_threshold", 0.5, lo=0.0, hi=1.0),
         "band_measure": pf.string("band_measure", "increment", choices=("increment", "total")),
         "max_load_change": pf.number("max_load_change", None, positive=True),
         "angle_deg": pf.number("angle_deg", None, lo=0.0, hi=180.0),
         "increment": pf.number("increment", None, positive=True),
         "max_steps": pf.integer("max_steps", 10 * steps, lo=1),
         "max_slip": pf.number("max_slip", None, positive=True),
         "rebuild": pf.boolean("rebuild", False),
         "t_end": pf.number("t_end", 1.0, positive=True)}
    pf.finish()
    return o


def _setup(root: Table, out: Path, resume, check_only: bool):
    """Read the scenario and build the problem; None under ``check_only`` (then nothing is bound)."""
    from ..fem import compat
    from ..fem.problem import MechanicsProblem, default_quadrature_degree
    comm = MPI.COMM_WORLD
    r = SimpleNamespace(title=root.raw("title", None))
    root.raw("description", None)
    mesh, ctags, ftags, r.degree, qdeg = build_mesh(root, comm)
    r.mesh = mesh
    regions, r.model_names = build_regions(root, mesh, ctags, out,
                                           qdeg or default_quadrature_degree(compat.cell_name(mesh), r.degree),
                                           bind=not check_only)
    if check_only:
        # a check runs no DEM cell: the forms are built with the parameters unknown (zero) in DEM regions
        regions = [dataclasses.replace(g, law=_NotProbed()) if getattr(g.law, "is_dem", False) else g
                   for g in regions]
    r.regions = regions
    r.dem_laws = [g.law for g in regions if getattr(g.law, "is_dem", False)]
    if resume is not None:
        resume = resume if _has_checkpoint(out, comm) else None   # nothing committed yet: start afresh
    r.resume = resume
    for law in r.dem_laws:
        law.resuming = resume is not None
    r.dirichlet, tractions, body, follow = build_loads(root, mesh, ftags)
    r.steps, r.nopt, r.sopt, r.linear, r.o = _read_options(root, compat.gdim(mesh))
    try:
        r.pb = MechanicsProblem(mesh, regions, degree=r.degree, quadrature_degree=qdeg, dirichlet=r.dirichlet,
                                tractions=tractions, body_force=body, facet_tags=ftags, linear_solver=r.linear,
                                follow=follow, axis=r.o["axis"])
    except ValueError as e:
        raise ScenarioError(f"{root.source}: {e}") from None
    r.init = initial_stress(root, r.pb.qmap, compat.gdim(mesh))
    root.finish()
    if check_only:
        return None
    kinds = set(r.model_names.values())
    r.mname = kinds.pop() if len(kinds) == 1 else "mixed"
    return r


def _open_writer(pb, out: Path, r, o: dict, rows: list, localization, first_row, path_columns):
    """The XDMF writer (None without ``[output] xdmf``), and the state at the start written: on a fresh run
    the history's row 0 (``first_row()``, the localization columns, ``path_columns()``) appended to ``rows``."""
    from ..fem.output import XDMFWriter
    writer = (XDMFWriter(pb, out / "results.xdmf", r.model_names, resume_t=pb.t if r.resume is not None else None,
                         extra_units=LOCALIZATION_UNITS if o["localize"] else None)
              if o["xdmf"] else None)
    if not rows:
        ex, cols0 = localization()
        rows.append({**first_row(), **cols0, **path_columns()})
        if writer is not None:
            writer.write(pb.t, ex)
    elif writer is not None:
        writer.write(pb.t, localization()[0])
    return writer


def _drive(pb, stepper, pf, steps: int, rows: list, on_step):
    """Displacement control through the remaining load steps to t = 1; where it fails (after at least one
    committed step) or the state localizes, with ``[path_following]``, band-slip control from there on
    (:class:`_PathControl`). ConvergenceError as the controls raise it."""
    if pf.follower is None:
        try:
            targets = [(i + 1) / steps for i in range(steps) if (i + 1) / steps > pb.t + 1e-12]
            if not pf.localized(rows):
                for tt in targets:
                    stepper.advance(tt)
        except _Switched:
            pass
        except ConvergenceError as e:
            if pf.options is None or stepper.step == 0:
                raise
            pf.switch(str(e), rows)
    if pf.follower is not None:
        pf.follow(on_step)


def _stepped(pb, stepper, pf, steps: int, rows: list, on_step, comm):
    """:func:`_drive`; returns None, or the error that stopped it after the committed steps ``rows``
    (their outputs are still written, then it is raised): a ConvergenceError, or a DEMError raised on
    every rank (a cell failure or a max_holds stop); a DEMError of one MPI rank only is raised at once
    (the other ranks cannot join the outputs' collectives)."""
    try:
        _drive(pb, stepper, pf, steps, rows, on_step)
    except ConvergenceError as e:
        return e
    except DEMError as e:
        if not (e.collective or comm.size == 1):
            raise
        return e
    return None


def _run(root: Table, out: Path, resume, check_only=False, stop_after=None) -> dict | None:
    from ..fem.newton import LoadStepper
    from ..fem.output import history_row
    from ..materials import dp_equivalent
    from ..progress import ProgressLine
    comm = MPI.COMM_WORLD
    rank = comm.rank
    out = Path(out)
    r = _setup(root, out, resume, check_only)
    if r is None:
        return None
    pb, o, steps, dem_laws = r.pb, r.o, r.steps, r.dem_laws
    every, axis, verbose = o["every"], o["axis"], o["verbose"]

    def dp_eq(fr, di):
        return dp_equivalent(r.mname, fr, di) if r.mname != "mixed" else (fr, di)

    def log(msg):
        if rank == 0:
            print(msg, flush=True)

    stepper = LoadStepper(pb, r.nopt, r.sopt, log=log if verbose else None)
    rows = []
    ck_path = out / f"checkpoint_{comm.size}ranks_rank{rank}.npz"
    out.mkdir(parents=True, exist_ok=True) if rank == 0 else None
    comm.barrier()
    clock = Clock()
    pf = _PathControl(pb, stepper, o["path_following"], r.sopt, steps, r.nopt, out, log if verbose else None)
    if o["path_following"] is not None:
        for d in r.dirichlet:          # a controlled step's iterations may pass t = 1: ramps go on linearly
            d.value.extend = True
    if r.resume is not None:
        rows = _load_checkpoint(pb, stepper, ck_path, out, dem_laws, clock, pf)
        log(f"fem: resumed at t = {pb.t:.6g} (step {stepper.step}"
            + (", band-slip control)" if pf.follower is not None else ")"))
    interrupt.committed("fem", stepper.step)
    localization = _localization(pb, o["localize"])
    writer = _open_writer(pb, out, r, o, rows, localization,
                          lambda: history_row(pb, 0, 0.0, 0, axis, r.model_names, dp_eq), pf.columns)

    def on_step(step, t, res):
        ex, lcols = localization()
        rows.append({**history_row(pb, step, t, res.iterations, axis, r.model_names, dp_eq), **lcols,
                     **pf.columns()})
        pf.committed()
        if writer is not None and (step % every == 0 or t >= 1.0 - 1e-12):   # and always the final state
            writer.write(t, ex)
        if step % every == 0 or t >= 1.0 - 1e-12:
            _save_checkpoint(pb, stepper, ck_path, out, rows, dem_laws, clock, pf)
            interrupt.committed("fem", step)
            if stop_after is not None and step >= stop_after:
                raise StoppedAfter(step)
        if pf.follower is None and pf.localized(rows):
            raise _Switched(step)
        text = f"t = {t:.4f} newton {res.iterations} |R| {res.residuals[-1]:.2e}"
        if verbose:
            log(f"fem: step {step} {text}")
        else:   # the load step reached (cut-back sub-steps share it), with the time left
            progress.step(min(steps, int(t * steps + 1e-9)), text)

    progress = ProgressLine(steps, "fem", enabled=not verbose)
    stepper.on_step = on_step
    try:
        stopped = _stepped(pb, stepper, pf, steps, rows, on_step, comm)
    finally:
        progress.close()
        if writer is not None:
            writer.close()
    summary = _outputs(out, root, pb, stepper, clock, rows, r.mesh, r.regions, r.dirichlet, r.model_names, r.mname,
                       r.init, r.linear, r.degree, o["localize"], o["xdmf"], dem_laws, r.title, stopped,
                       pf.summary() if pf.options is not None else None)
    if stopped is not None:
        kind = DEMError if isinstance(stopped, DEMError) else ConvergenceError
        raise kind(f"{stopped}\n(the {len(rows) - 1} committed load step(s) are written to {out}: "
                   "history.csv, history.png, summary.json with \"completed\": false)") from None
    return summary


class _Switched(Exception):
    """Raised from a displacement-controlled step's ``on_step`` when ``[path_following] switch =
    "localization"`` switches to band-slip control after that step."""


class _PathControl:
    """The ``[path_following]`` switch of a fem run (inert without the table: no columns, no copies).

    Under displacement control it keeps the last two committed displacements; when the stepper fails
    (:class:`ConvergenceError`), or with ``switch = "localization"`` once a point has localized
    (:meth:`localized`), :meth:`switch` finds the band of the committed state and builds its slip
    functional (:mod:`multiscale.fem.band_control`), and :meth:`follow` continues by indirect displacement
    control (:class:`multiscale.fem.path_following.PathFollower`) until the load factor ``t`` reaches
    ``t_end`` (1 by default: the nominal prescribed displacement), the step budget or ``max_slip``.
    Committed steps run the same ``commit`` (DEM cells update their parameters after each step, staggered); the load factor may
    decrease. History columns ``control`` (0 displacement, 1 band slip) and ``band_slip`` [m] (NaN before the
    switch); ``t`` is the load factor. Checkpoints hold the functional (this rank's dofs and weights) and the
    follower's state, so a resume continues either side of the switch."""

    def __init__(self, pb, stepper, options, sopt, steps, nopt, out, log):
        from ..fem.band_control import displacement
        self.pb, self.stepper, self.options, self.sopt, self.steps = pb, stepper, options, sopt, steps
        self.nopt, self.out, self.log = nopt, Path(out), log
        self.follower = self.functional = self.info = None
        self.base = 0
        self.u_last = self.u_prev = self.e_last = self.e_prev = None
        self.stopped = None
        if options is not None:
            self.u_last = displacement(pb)
            self.u_prev = self.u_last.copy()
            self.e_last = pb.qmap.committed["strain"].copy()
            self.e_prev = self.e_last.copy()

    def columns(self) -> dict:
        if self.options is None:
            return {}
        return {"control": int(self.follower is not None),
                "band_slip": self.functional.value() if self.functional is not None else float("nan")}

    def localized(self, rows: list) -> bool:
        """``switch = "localization"``: switch now (True) if the acoustic tensor of the committed state has
        lost positive definiteness (det <= 0) at some Gauss point; checked at the start and after each
        committed displacement-controlled step (not on a resumed state: a checkpoint keeps no plastic flags,
        so the first step after a resume decides)."""
        if self.options is None or self.options["switch"] != "localization" or self.stepper.step == 0:
            return False
        from ..fem import localization_field as LF
        det, _ = LF.point_localization(self.pb.qmap)
        n = self.pb.comm.allreduce(int(np.sum(det <= 0.0)))
        if not n:
            return False
        self.switch(f"localization: det A <= 0 at {n} Gauss points at t = {self.pb.t:.6g}", rows)
        return True

    def committed(self):
        from ..fem.band_control import displacement
        if self.options is not None:
            self.u_prev, self.u_last = self.u_last, displacement(self.pb)
            self.e_prev, self.e_last = self.e_last, self.pb.qmap.committed["strain"].copy()

    def _follower(self, increment):
        import dataclasses
        from ..fem.path_following import PathFollower, PathOptions
        popt = PathOptions(increment=increment, min_increment=1e-4 * increment, max_increment=50.0 * increment,
                           max_dt=self.options["max_load_change"], end_tolerance=1e-3 / self.steps,
                           max_strain_increment=self.sopt.max_strain_increment)
        nopt = dataclasses.replace(self.nopt, max_iterations=max(self.nopt.max_iterations, 40))
        return PathFollower(self.pb, self.functional, popt, nopt, log=self.log,
                            control_fallback=self.nopt.elastic_fallback)

    def switch(self, reason: str, rows: list):
        """Displacement control failed at the committed state (``reason``): build the band's slip functional
        and the follower. ConvergenceError if no band can be followed (the reason kept)."""
        from ..fem.band_control import BandNotFound, find_band, slip_functional
        pb, o = self.pb, self.options
        try:
            band = find_band(pb, o["band_threshold"], o["angle_deg"],
                             self.e_prev if o["band_measure"] == "increment" else None)
            self.functional, finfo = slip_functional(pb, band, self.u_prev, o["direction"])
        except BandNotFound as e:
            raise ConvergenceError(f"{reason}\n[path_following]: no band to follow ({e})") from None
        inc = o["increment"] or 0.5 * finfo["last_step_slip_m"]
        self.base = self.stepper.step
        self.info = {"switched_at_step": self.base, "t": float(pb.t), "reason": reason.splitlines()[0],
                     "band": band, "functional": finfo, "first_increment_m": float(inc),
                     "slip_at_switch_m": self.functional.value()}
        if pb.comm.rank == 0:
            (self.out / "band_control.json").write_text(json.dumps(self.info, indent=1))
        rows[-1]["band_slip"] = self.info["slip_at_switch_m"]
        self.follower = self._follower(inc)
        if pb.comm.rank == 0:
            why = "localization" if reason.startswith("localization") else "displacement control failed"
            print(f"fem: {why} at t = {pb.t:.6g} (step {self.base}); band-slip control on "
                  f"{band['elements']} elements at {band['inclination_deg']:.1f} deg ({band['angle_source']}), "
                  f"slip {self.info['slip_at_switch_m']:.4g} m, first increment {inc:.3g} m", flush=True)

    def follow(self, on_step):
        """Controlled steps to t = t_end; ConvergenceError when the follower fails or a budget is exhausted."""
        fol, o, pb = self.follower, self.options, self.pb

        def step_done(step, t, res):
            self.stepper.step = self.base + step
            on_step(self.base + step, t, res)
        fol.on_step = step_done
        t_end = o["t_end"]
        while pb.t < t_end - fol.options.end_tolerance:
            if fol.step >= o["max_steps"]:
                self.stopped = (f"band-slip control: the budget of {o['max_steps']} controlled steps "
                                f"([path_following] max_steps) is used up at t = {pb.t:.6g}, slip "
                                f"{self.functional.value():.6g} m")
                raise ConvergenceError(self.stopped)
            if o["max_slip"] is not None and self.functional.value() >= o["max_slip"]:
                self.stopped = (f"band-slip control: the slip {self.functional.value():.6g} m reached "
                                f"[path_following] max_slip = {o['max_slip']:.6g} m at t = {pb.t:.6g}")
                raise ConvergenceError(self.stopped)
            try:
                if o["rebuild"] and fol.step > 0:
                    self._rebuild()
                if not self._finish():
                    fol.advance(t_end)
            except ConvergenceError as e:
                self.stopped = str(e)
                raise

    def _rebuild(self):
        """``rebuild = true``: the band of the committed state and its slip functional in place of the
        follower's (its increment and secant kept); recorded in band_control.json under "rebuilt"."""
        from ..fem.band_control import BandNotFound, find_band, slip_functional
        o, pb = self.options, self.pb
        try:
            band = find_band(pb, o["band_threshold"], o["angle_deg"],
                             self.e_prev if o["band_measure"] == "increment" else None)
            phi, finfo = slip_functional(pb, band, self.u_prev, o["direction"])
        except BandNotFound as e:
            raise ConvergenceError(f"band-slip control: no band to follow at t = {pb.t:.6g} ({e})") from None
        self.functional = self.follower.functional = phi
        self.info.setdefault("rebuilt", []).append(
            {"step": self.stepper.step, "t": float(pb.t), "elements": band["elements"],
             "inclination_deg": band["inclination_deg"], "centroid_m": band["centroid_m"],
             "angle_source": band["angle_source"], "side_nodes": finfo["side_nodes"]})
        if pb.comm.rank == 0:
            (self.out / "band_control.json").write_text(json.dumps(self.info, indent=1))
        if self.log:
            self.log(f"  band rebuilt: {band['elements']} elements at {band['inclination_deg']:.1f} deg")

    def _finish(self) -> bool:
        """Within half a nominal step of t_end with the load factor rising: one prescribed step to t_end
        (the follower's secant landing approaches t_end geometrically, never within its tolerance);
        True if it converged and was committed as the follower's step."""
        from ..fem.newton import newton_step
        from ..fem.path_following import ControlResult
        fol, pb = self.follower, self.pb
        t_end = self.options["t_end"]
        if not (fol._last_dt and fol._last_dt > 0 and t_end - pb.t <= 0.5 / self.steps):
            return False
        ck = pb.checkpoint()
        pb.set_time(t_end)
        res = newton_step(pb, fol.newton, self.log)
        fol.iterations += res.iterations
        if not res.converged:
            pb.restore(ck)
            return False
        dt = pb.t - ck["t"]
        fol.fallbacks += res.fallback
        pb.commit()
        fol._committed(ControlResult(True, res.iterations, res.residuals, "finished under prescribed t",
                                     res.fallback, t=pb.t, phi=self.functional.value()), dt,
                       abs(fol.options.max_increment or fol.increment))
        return True

    def checkpoint(self) -> dict:
        if self.options is None:
            return {}
        d = {"pf_switched": int(self.follower is not None), "pf_u_prev": self.u_prev, "pf_e_prev": self.e_prev}
        fol = self.follower
        if fol is not None:
            nan = float("nan")
            d.update(pf_base=self.base, pf_dofs=self.functional.dofs, pf_weights=self.functional.weights,
                     pf_step=fol.step, pf_increment=fol.increment, pf_easy=fol._easy,
                     pf_last_dt=nan if fol._last_dt is None else fol._last_dt,
                     pf_last_inc=nan if fol._last_inc is None else fol._last_inc,
                     pf_iterations=fol.iterations, pf_cutbacks=fol.cutbacks,
                     pf_increment_cutbacks=fol.increment_cutbacks, pf_fallbacks=fol.fallbacks)
        return d

    def restore(self, d, rows: list, previous=None):
        """From a loaded checkpoint ``d`` (an npz). A checkpoint written without ``[path_following]``
        gives the previous step's displacement from the rank's previous checkpoint file (``previous``;
        zero if there is none) and fills the history columns (displacement control, no slip)."""
        if self.options is None:
            return
        from ..fem.band_control import displacement
        from ..fem.path_following import DisplacementFunctional
        self.u_last = displacement(self.pb)
        self.e_last = self.pb.qmap.committed["strain"].copy()
        if "pf_u_prev" in d.files:
            self.u_prev, self.e_prev = d["pf_u_prev"].copy(), d["pf_e_prev"].copy()
        elif previous is not None and Path(previous).exists():
            p = np.load(previous)
            self.u_prev, self.e_prev = p["u"].copy(), p["q_strain"].copy()
        else:
            self.u_prev, self.e_prev = np.zeros_like(self.u_last), np.zeros_like(self.e_last)
        for r in rows:
            r.setdefault("control", 0)
            r.setdefault("band_slip", float("nan"))
        if "pf_switched" in d.files and int(d["pf_switched"]):
            self.base = int(d["pf_base"])
            self.functional = DisplacementFunctional(self.pb, d["pf_dofs"], d["pf_weights"], label="band slip")
            self.info = self.pb.comm.bcast(json.loads((self.out / "band_control.json").read_text())
                                           if self.pb.comm.rank == 0 else None)
            fol = self.follower = self._follower(self.info["first_increment_m"])
            fol.step, fol.increment, fol._easy = int(d["pf_step"]), float(d["pf_increment"]), int(d["pf_easy"])
            ld, li = float(d["pf_last_dt"]), float(d["pf_last_inc"])
            fol._last_dt, fol._last_inc = (None, None) if not np.isfinite(ld) else (ld, li)
            fol.iterations, fol.cutbacks = int(d["pf_iterations"]), int(d["pf_cutbacks"])
            fol.increment_cutbacks, fol.fallbacks = int(d["pf_increment_cutbacks"]), int(d["pf_fallbacks"])

    def summary(self) -> dict:
        fol = self.follower
        return {"switched": self.info, "controlled_steps": fol.step if fol else 0,
                "controlled_iterations": fol.iterations if fol else 0,
                "controlled_cutbacks": fol.cutbacks if fol else 0,
                "final_t": float(self.pb.t),
                "final_slip_m": self.functional.value() if self.functional is not None else None,
                "stopped": self.stopped.splitlines()[0] if self.stopped else None}


LOCALIZATION_UNITS = {"acoustic_det_min": "-, min over the element's Gauss points of min_n det A(n)/det A_el (H = 0; "
                                          "1 elastic, <= 0 a band can form)",
                      "band_inclination_deg": "degrees from +x of the band at that point (NaN: elastic)"}


def _localization(pb, localize: bool):
    """A function giving (extra XDMF cell fields, history columns) of the acoustic tensor at every point,
    or ({}, {}) without ``[output] localization``."""
    coords = pb.qmap.coordinates() if localize else None

    def localization():
        if not localize:
            return {}, {}
        from ..fem import localization_field as LF
        det, incl = LF.point_localization(pb.qmap)
        return LF.cell_fields(pb.qmap, det, incl), LF.global_summary(pb.qmap, det, incl, coords)
    return localization


def _outputs(out, root, pb, stepper, clock, rows, mesh, regions, dirichlet, model_names, mname, init, linear,
             degree, localize, xdmf, dem_laws, title, stopped, path_following=None) -> dict:
    """history.csv + history.png, the band report, summary.json of the committed steps ``rows``;
    ``stopped``: the error that ended the stepping early (None: the run finished)."""
    from ..fem import compat
    from ..fem.output import angle_units
    from ..fem.plots import history_plot
    comm = MPI.COMM_WORLD
    rank = comm.rank
    cost = clock.totals()
    cols = {k: [r[k] for r in rows] for k in rows[0]}
    npts = pb.qmap.global_counts()["points"]
    driven = [(d.boundary, d.component, d.value) for d in dirichlet if np.any(d.value.values != 0.0)]
    if rank == 0:
        force_unit = "N" if compat.gdim(mesh) == 3 else "N/m, per unit thickness (plane strain)"
        write_csv(out / "history.csv", cols, HISTORY_HEADER + [
            f"fem: {compat.num_global_cells(mesh)} cells, degree {degree}, {npts} "
            f"Gauss points, {comm.size} MPI ranks; averages over the volume; F<c>_<boundary> = int sigma n ds "
            f"[{force_unit}]",
            f"friction, dilatancy: {angle_units(model_names)}; mu, beta: their Drucker-Prager equivalents [-]"])
        history_plot(cols, out / "history.png", driven, compat.gdim(mesh), title or "")
    summary = {
        "kind": "fem", "model": mname, "cells": compat.num_global_cells(mesh),
        "gauss_points": npts, "degree": degree, "quadrature_degree": pb.qdeg,
        "dofs": pb.num_global_dofs, "mpi_ranks": comm.size,
        "steps": stepper.step, "cutbacks": stepper.cutbacks, "newton_iterations": stepper.iterations,
        "elastic_fallback_steps": stepper.fallbacks,
        # (a DEMError stops the run inside a step's commit: pb.t is then the uncommitted step's time)
        "final_t": rows[-1]["t"] if isinstance(stopped, DEMError) else pb.t, "final_stress_ratio": cols["stress_ratio"][-1],
        "peak_stress_ratio": float(np.max(cols["stress_ratio"])), "final_eps_v": cols["eps_v"][-1],
        "initial_stress": init, "linear_solver": linear, "wall_time_s": cost["wall_s"],
        "cpu_time_s": cost["cpu_s"], "segments": cost["segments"],
        "time_accounting": ("wall/cpu time of the load stepping (rank 0; cpu incl. its LIGGGHTS children), "
                            "summed over the segments of an interrupted and resumed run (segments = 1: "
                            "uninterrupted) up to the last checkpoint of each"),
        "dolfinx": compat.VERSION_TEXT,
        "completed": stopped is None,
    }
    if stopped is not None:
        summary["stopped"] = str(stopped).splitlines()[0]
        if isinstance(stopped, DEMError):   # its first line may only say which cell: the reason follows
            summary["stopped_by"] = "dem"
            summary["stopped_message"] = _dem_reason(stopped)
    if path_following is not None:
        summary["path_following"] = path_following
        summary["steps"] = int(rows[-1]["step"])
    if localize:
        summary["localization_onset"] = localization_onset(cols)
        if rank == 0 and xdmf and compat.gdim(mesh) == 2 and driven:
            from ..fem.band_report import band_report
            el = regions[0].model.elastic
            rep = band_report(out, (el.E, el.nu), driven[0])
            summary["band"] = {"inclination_deg": rep["band_increment_since_reference"]["inclination_deg"],
                               "classical": {k: rep.get("band_elements_at_reference", {}).get(k)
                                             for k in ("coulomb_deg", "roscoe_deg", "arthur_deg")},
                               "report": "band.json, band.png"}
    if dem_laws:
        from ..dem import engine as dem_engine
        summary["dem_memory"] = dem_engine.memory_summary()
        # (rank 0 only: it alone writes held.csv, which this reads, and the summary)
        held = {law.name: law.collapse_summary() for law in dem_laws if hasattr(law, "collapse_summary")} \
            if rank == 0 else {}
        held = {k: v for k, v in held.items() if v is not None}
        if held:   # on_collapse = "hold": the cells held (multiscale.coupling.region_law, held.csv)
            summary["dem_collapse"] = held
    if rank == 0:
        write_summary(out / "summary.json", summary)
    comm.barrier()
    return summary


def _dem_reason(err) -> str:
    """The message of a DEMError that stopped a run, up to its deck and log tail (at most 8 lines)."""
    lines = []
    for ln in str(err).splitlines():
        if ln.startswith(("deck:", "log tail:")):
            break
        lines.append(ln)
    return "\n".join(lines[:8])


def localization_onset(cols: dict) -> dict | None:
    """The first record of a history (columns of :func:`localization_field.global_summary`) with
    det <= 0 somewhere: step, t, axial strain, where (coordinates [m]) and the band inclination there; None
    if the acoustic tensor stayed positive definite everywhere."""
    det = np.asarray(cols["acoustic_det_min"], float)
    k = np.nonzero(det <= 0.0)[0]
    if not k.size:
        return None
    i = int(k[0])
    out = {"step": int(cols["step"][i]), "t": float(cols["t"][i]), "axial_strain": float(cols["axial_strain"][i]),
           "acoustic_det_min": float(det[i]), "localized_points": int(cols["localized_points"][i]),
           "band_inclination_deg": float(cols["det_min_band_inclination_deg"][i])}
    out["where_m"] = [float(cols[f"det_min_{a}"][i]) for a in "xyz" if f"det_min_{a}" in cols]
    return out


def _has_checkpoint(out: Path, comm) -> bool:
    """Whether ``out`` holds an FE checkpoint (of any rank count): a ``--resume`` of a run that wrote
    none (interrupted before its first checkpoint) simply starts it."""
    found = any(Path(out).glob("checkpoint_*ranks_rank*.npz")) if comm.rank == 0 else None
    return bool(comm.bcast(found, root=0))


DEM_CHECKPOINTS = "checkpoint_dem"   # OUT/checkpoint_dem/step_NNNNN/REGION/rank<r>/: DEM snapshots


def _save_checkpoint(pb, stepper, path, out, rows, dem_laws=(), clock=None, pf=None):
    """FE checkpoint of this rank (``u``, point state, stepper counters, cost clock). With DEM regions the
    cells' snapshot of this step is written first, into its own folder, so the checkpoint names a
    complete snapshot; the two newest snapshots are kept."""
    name = f"step_{stepper.step:05d}"
    if dem_laws:
        for law in dem_laws:
            law.save(out / DEM_CHECKPOINTS / name)
    ck = pb.checkpoint()
    tot = clock.totals() if clock is not None else {}
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, u=ck["u"], t=ck["t"], step=stepper.step, dt=stepper.dt,
             cutbacks=stepper.cutbacks, iterations=stepper.iterations, easy=stepper._easy,
             increment_cutbacks=stepper.increment_cutbacks,
             **(pf.checkpoint() if pf is not None else {}),
             **{f"clock_{k}": v for k, v in tot.items()},
             **{f"q_{k}": v for k, v in ck["q"].items()})
    if path.exists():   # the previous checkpoint stays, for a rank killed before the others wrote theirs
        path.replace(_previous(path))
    tmp.replace(path)
    if pb.comm.rank == 0:
        (out / "checkpoint_history.json").write_text(json.dumps(rows))
        if dem_laws:
            for old in sorted((out / DEM_CHECKPOINTS).glob("step_*"))[:-2]:
                shutil.rmtree(old, ignore_errors=True)


def _previous(path: Path) -> Path:
    return path.with_name(path.stem + "_previous.npz")


def _load_checkpoint(pb, stepper, path, out, dem_laws=(), clock=None, pf=None):
    files = {int(np.load(p)["step"]): p for p in (_previous(path), path) if p.exists()}
    if not pb.comm.allreduce(int(bool(files)), op=MPI.MIN):
        raise ScenarioError(f"--resume {out}: no checkpoint for {pb.comm.size} MPI ranks ({path.name}); "
                            "resume with the number of ranks of the interrupted run")
    # the newest step every rank has (a run killed between two ranks' checkpoints: the previous one)
    common = set.intersection(*pb.comm.allgather(set(files)))
    if not common:
        raise ScenarioError(f"--resume {out}: the ranks' checkpoints are of different steps "
                            f"({sorted(files)} on rank {pb.comm.rank}); start afresh in a new --out")
    d = np.load(files[max(common)])
    q = {k[2:]: d[k] for k in d.files if k.startswith("q_")}
    if d["u"].shape != pb.local_u_shape or q["stress"].shape != pb.qmap.committed["stress"].shape:
        raise ScenarioError(f"--resume {out}: the checkpoint does not match this mesh")
    pb.restore({"u": d["u"], "t": float(d["t"]), "q": q})
    stepper.step, stepper.dt = int(d["step"]), float(d["dt"])
    stepper.cutbacks, stepper.iterations = int(d["cutbacks"]), int(d["iterations"])
    if "easy" in d.files:
        stepper._easy, stepper.increment_cutbacks = int(d["easy"]), int(d["increment_cutbacks"])
    if clock is not None and "clock_wall_s" in d.files:
        clock.resume_from({k: float(d[f"clock_{k}"]) for k in ("wall_s", "cpu_s", "segments")})
    for law in dem_laws:
        law.load(out / DEM_CHECKPOINTS / f"step_{stepper.step:05d}")
    rows = pb.comm.bcast(json.loads((out / "checkpoint_history.json").read_text()) if pb.comm.rank == 0 else None)
    rows = [r for r in rows if r["step"] <= stepper.step]
    if pf is not None:
        pf.restore(d, rows, _previous(path) if files[max(common)] == path else None)
    return rows
