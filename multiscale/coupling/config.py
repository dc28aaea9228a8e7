"""One DEM coupling configuration: the keys of a scenario's DEM coupling table, read and checked once.

Three scenario kinds couple DEM cells to a continuum, each from its own table; :func:`read_coupling`
reads every one of them into the one frozen :class:`DEMCoupling`, which the kind then hands, as an
object, to the parameter laws (:class:`multiscale.coupling.region_law.DEMRegionLaw`,
:class:`multiscale.coupling.law.CellLawConfig` through :meth:`DEMCoupling.cell_law_options`):

==========================  ==========================  ==============================================
kind                        table                       reader
==========================  ==========================  ==============================================
``fem``                     ``[material.REGION.dem]``   :meth:`DEMRegionLaw.from_material`
``shear_band``              ``[dem]``                   :meth:`multiscale.shear_band.dem_source.DEMSource.from_table`
``dem_multiscale_triaxial`` ``[coupling]``              :mod:`multiscale.scenarios.dem_multiscale_triaxial`
==========================  ==========================  ==============================================

The keys and their meaning are the same in every kind (docs/coupling.md, docs/shear_band.md). Which keys a
kind's table has and some defaults differ, because the specimens differ (:data:`KIND_DEFAULTS`):

* ``initial_probe`` (principal increment x, y, z of the probe giving the initial parameters): ``fem``
  ``[0, 0, -1e-3]`` (z, the FE specimens' axial axis); ``shear_band`` ``[0, -1e-3, 0]`` (y, the
  plane-strain band specimen's driven axis); ``dem_multiscale_triaxial`` has no key (the first load
  step's axial increment, along z);
* ``stress_axes`` (axes held at the committed stress during a probe): ``fem`` and
  ``dem_multiscale_triaxial`` ``["x", "y"]`` (the lateral axes of a triaxial test); ``shear_band``
  ``["x"]`` (the in-plane lateral axis; z is the plane-strain axis, y the driven one, which it may not
  hold);
* mappings: ``fem`` ``mapping = "element"``; ``shear_band`` ``inside = "element"`` (the band) and
  ``outside = "region"`` (one shared cell); ``dem_multiscale_triaxial`` none (one cell per mode). The
  adaptive keys ``tolerance`` (0.05), ``max_cells``, ``split_growth`` are accepted only when a mapping
  is ``"adaptive"``;
* the cell keys ``prepared``, ``seed``, ``workers`` (cells per MPI rank), ``engine``, ``[cell]``,
  ``[grains]``: in ``fem`` and ``shear_band``; the triaxial kind's cell, seed and engine are its DNS's
  top-level ``seed`` and ``[cell]`` (and its ``[coupling] workers`` counts concurrent modes: its own key).

The collapse policy (``on_collapse``: ``"stop"``, the default, or ``"hold"``; with ``"hold"`` also
``collapse_fraction`` (0.01) and ``max_holds`` (3); :mod:`multiscale.coupling.law`) is a key of the
``fem`` kind's LIGGGHTS cells only; the other kinds refuse these keys by name.

``cell_engine`` (``"liggghts"``, the default: principal-axis cells; or ``"yade"``: sheared cells given the
whole increment, :mod:`multiscale.coupling.sheared_law`) is a key of ``fem`` and ``shear_band``. With
``"yade"`` a ``[grains]`` table and ``moduli = "unloading"`` are refused at reading, and ``prepared`` must
be a YADE cell folder. ``cell_kinematics`` (YADE cells only: ``"full"``, the default, the whole increment;
or ``"principal"``: its principal values in the cell's fixed axes, as a LIGGGHTS cell gets them,
:class:`multiscale.coupling.sheared_law.PrincipalShearedCellLaw`) is refused by name with ``"liggghts"``.
``cell_spin`` (``false``, the default, or ``true``: YADE cells with ``cell_kinematics = "full"`` also get
their points' spin ``skew(grad du)`` from the FE displacement increment, so their fabric turns with the
material) is refused by name with ``"liggghts"`` and with ``cell_kinematics = "principal"``.

Common to all: ``mode`` (``fem``, ``shear_band``; the triaxial kind runs ``modes``), ``probe_scale``
(1.0) and the dilatancy estimator's keys (:func:`multiscale.coupling.law.estimator_options`).
Messages name the file, the table and the key.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from ..errors import DEMError, ScenarioError
from .law import AXIS_INDEX, estimator_options
from .mapping import MAPPINGS

DEFAULT_TOLERANCE = 0.05   # adaptive: <= 1.2 % error at 0.32-0.41 of the gauss cell runs (benchmarks/bench_adaptive.py)
ADAPTIVE_KEYS = ("tolerance", "max_cells", "split_growth")
ESTIMATOR_KEYS = ("dilatancy", "moduli", "unloading_probe", "elastic_pressure", "acceptance",
                  "modulus_uncertainty", "beta_tolerance", "min_plastic_fraction")

#: The per-kind differences of the one reader (see the module docstring). ``mappings``: key -> default;
#: ``initial_probe``: default (None: not a key); ``driven_axis``: an axis ``stress_axes`` may not hold;
#: ``cells``: whether the table has the cell keys (prepared, seed, workers, engine, [cell], [grains]);
#: ``modes``: whether it has ``mode``; ``cell_engine``: whether it has ``cell_engine`` (the sheared YADE
#: cell of issue 16: the fem kind's regions and the shear band's band and outside cells);
#: ``collapse``: whether it has the collapse policy (``on_collapse`` and its keys).
KIND_DEFAULTS = {
    "fem": dict(mappings={"mapping": "element"}, initial_probe=(0.0, 0.0, -1e-3), stress_axes=("x", "y"),
                driven_axis=None, cells=True, modes=True, cell_engine=True, collapse=True),
    "shear_band": dict(mappings={"inside": "element", "outside": "region"}, initial_probe=(0.0, -1e-3, 0.0),
                       stress_axes=("x",), driven_axis="y", cells=True, modes=True, cell_engine=True, collapse=False),
    "dem_multiscale_triaxial": dict(mappings={}, initial_probe=None, stress_axes=("x", "y"), driven_axis=None,
                                    cells=False, modes=False, cell_engine=False, collapse=False),
}


@dataclass(frozen=True)
class DEMCoupling:
    """The DEM coupling keys of one scenario table (:func:`read_coupling`); SI units, tension positive.

    ``mapping`` is the mapping of the region the config is for (``fem``: the table's region; the
    shear band's reader gives each region its own with :meth:`for_region`); ``mappings`` holds the
    table's mapping keys as read, e.g. ``(("inside", "element"), ("outside", "region"))``."""

    kind: str
    source: str                              # the scenario file
    path: str                                # the table, e.g. "material.band.dem"
    mapping: str | None = None
    mappings: tuple = ()
    tolerance: float | None = None           # adaptive only (multiscale.coupling.adaptive)
    max_cells: int | None = None
    split_growth: float | None = None
    mode: str = "independent"                # or "stress_dilatancy"
    prepared: Path | None = None             # a prepared cell to clone (else one is prepared)
    seed: int = 0
    initial_probe: tuple | None = None       # principal log-strain increment (x, y, z)
    stress_axes: tuple = ("x", "y")
    probe_scale: float = 1.0
    workers: int = 1                         # cells run concurrently per MPI rank
    frame_warning_deg: float = 10.0          # warn once per region above this cell-frame angle (coupling.frame)
    cell_engine: str = "liggghts"            # "liggghts" (principal axes) or "yade" (sheared; fem, shear_band)
    cell_kinematics: str | None = None       # yade only: "full" (default) or "principal"; None: LIGGGHTS cells
    cell_spin: bool = False                  # yade, full kinematics only: the cells also get the points' spin
    yade_cell: dict | None = None            # yade only: the [cell] keys of YADE's cell alone (YadeParams)
    engine: str | None = None                # multiscale.dem.engine ("library" or "process"); None: not here
    params: object = None                    # multiscale.dem.params.DEMParams of the prepared cell
    grains: object = None                    # multiscale.dem.vtk.GrainOutput or None
    dilatancy: str = "plastic"               # the dilatancy estimator (multiscale.coupling.law.CellLawConfig)
    moduli: str = "fixed"
    unloading_probe: float = 1e-5
    elastic_pressure: float | None = None
    acceptance: str = "fraction"
    modulus_uncertainty: float = 0.1
    beta_tolerance: float = 0.05
    min_plastic_fraction: float = 0.1
    on_collapse: str = "stop"                # the collapse policy (multiscale.coupling.law; fem kind only)
    collapse_fraction: float = 0.01
    max_holds: int = 3

    def error(self, key: str, msg: str) -> ScenarioError:
        """An error naming the file, this table and ``key`` (as :meth:`multiscale.scenario.Table.error`)."""
        return ScenarioError(f"{self.source}: [{self.path}] {key}: {msg}")

    def mapping_of(self, key: str) -> str:
        return dict(self.mappings)[key]

    def for_region(self, key: str, **changes) -> "DEMCoupling":
        """This config with ``mapping`` the one of mapping key ``key`` (and the adaptive keys only if it is
        adaptive), plus ``changes`` (e.g. ``prepared``)."""
        m = self.mapping_of(key)
        adaptive = {} if m == "adaptive" else {k: None for k in ADAPTIVE_KEYS}
        return dataclasses.replace(self, mapping=m, **adaptive, **changes)

    def estimator(self) -> dict:
        """The dilatancy estimator's options (keyword arguments of CellLawConfig)."""
        return {k: getattr(self, k) for k in ESTIMATOR_KEYS}

    def cell_law_options(self) -> dict:
        """Keyword arguments of :class:`multiscale.coupling.law.CellLawConfig` (beside model, mode,
        critical_friction, elastic): stress_axes, probe_scale, workers and the estimator's."""
        return {"stress_axes": tuple(self.stress_axes), "probe_scale": self.probe_scale,
                "workers": self.workers, "frame_warning_deg": self.frame_warning_deg, **self.estimator(),
                "on_collapse": self.on_collapse, "collapse_fraction": self.collapse_fraction,
                "max_holds": self.max_holds}


COLLAPSE_KEYS = ("collapse_fraction", "max_holds")


def _collapse(t, cell_engine: str) -> dict:
    """``on_collapse`` ("stop" or "hold") and, with "hold" only, ``collapse_fraction`` and ``max_holds``."""
    from .law import ON_COLLAPSE
    policy = t.string("on_collapse", "stop", choices=ON_COLLAPSE)
    if policy == "stop":
        for key in COLLAPSE_KEYS:
            if t.has(key):
                raise t.error(key, "only used with on_collapse = \"hold\" (the default \"stop\" ends the run at "
                                   "a cell's failure)")
        return {"on_collapse": policy}
    if cell_engine != "liggghts":
        raise t.error("on_collapse", f"\"hold\" is for LIGGGHTS cells (cell_engine = \"liggghts\"), not {cell_engine!r}")
    return {"on_collapse": policy,
            "collapse_fraction": t.number("collapse_fraction", 0.01, positive=True, hi=0.5),
            "max_holds": t.integer("max_holds", 3, lo=1)}


def _refuse_for_yade(t) -> None:
    """The keys YADE (sheared) cells cannot honour, refused with ``cell_engine = "yade"``: a ``[grains]``
    table (grain VTK files are written for LIGGGHTS cells only), ``moduli = "unloading"`` (a principal-axis
    compliance: :class:`multiscale.coupling.sheared_law.ShearedCellLaw`). ``on_collapse = "hold"`` (a
    LIGGGHTS wall-loss policy) is refused by :func:`_collapse` in the fem kind and as no key elsewhere."""
    if t.has("grains"):
        raise t.error("grains", "grain VTK output is written for LIGGGHTS cells only (cell_engine = \"yade\"): "
                                "remove the grains table or use cell_engine = \"liggghts\"")
    if t.has("moduli") and t.raw("moduli", None) == "unloading":
        raise t.error("moduli", "\"unloading\" measures a principal-axis compliance: not available with "
                                "cell_engine = \"yade\" (use \"fixed\" or \"hertz\")")


def _kinematics(t, cell_engine: str) -> dict:
    """``cell_kinematics`` of YADE cells (``"full"`` or ``"principal"``); refused by name for LIGGGHTS cells."""
    from .sheared_law import CELL_KINEMATICS
    if cell_engine == "yade":
        return {"cell_kinematics": t.string("cell_kinematics", "full", choices=CELL_KINEMATICS)}
    if t.has("cell_kinematics"):
        raise t.error("cell_kinematics", f"only used with cell_engine = \"yade\" (cell_engine = {cell_engine!r}: a "
                                         "LIGGGHTS cell always takes the principal values of its increment); remove "
                                         "the key or set cell_engine = \"yade\"")
    return {}


def _spin(t, cell_engine: str, kinematics: str | None) -> dict:
    """``cell_spin`` (boolean, default false): YADE cells with ``cell_kinematics = "full"`` also get their
    points' spin ``skew(grad du)`` (:class:`multiscale.coupling.sheared_law.ShearedCellLaw`); refused by name
    with LIGGGHTS cells and with principal-only YADE cells (neither can turn)."""
    if not t.has("cell_spin"):
        return {}
    spin = t.boolean("cell_spin", False)
    if cell_engine != "yade":
        raise t.error("cell_spin", f"only used with cell_engine = \"yade\" (cell_engine = {cell_engine!r}: a "
                                   "LIGGGHTS cell takes principal values in fixed axes and cannot turn); remove the "
                                   "key or set cell_engine = \"yade\"")
    if kinematics == "principal":
        raise t.error("cell_spin", "only used with cell_kinematics = \"full\" (principal-only cells take "
                                   "principal values in fixed axes and cannot turn); remove the key or set "
                                   "cell_kinematics = \"full\"")
    return {"cell_spin": spin}


def _stress_axes(t, default: tuple, driven: str | None) -> tuple:
    axes = t.raw("stress_axes", list(default), list)
    for a in axes:
        if a not in AXIS_INDEX:
            raise t.error("stress_axes", f"axes are 'x', 'y', 'z', got {a!r}")
    if driven is not None and driven in axes:
        raise t.error("stress_axes", f"{driven} is the axial (driven) axis of the specimen: it must stay strain "
                                     "controlled; hold 'x' (the lateral faces' pressure)")
    return tuple(axes)


def _adaptive(t, mappings: dict) -> dict:
    if "adaptive" not in mappings.values():
        for key in ADAPTIVE_KEYS:
            if t.has(key):
                given = ", ".join(f"{k} = {v!r}" for k, v in mappings.items())
                raise t.error(key, f"only used with mapping = \"adaptive\" ({given})" if len(mappings) == 1
                              else f"only used with an \"adaptive\" mapping ({given})")
        return {}
    # the stop rules of the grouping (multiscale.coupling.adaptive, "Stopping the splits"); off by default
    return {"tolerance": t.number("tolerance", DEFAULT_TOLERANCE, nonnegative=True),
            "max_cells": t.integer("max_cells", None, lo=1),
            "split_growth": t.number("split_growth", None, nonnegative=True)}


def _yade_cell_keys(ct) -> dict:
    """The ``[cell]`` keys of a YADE cell's own (:class:`multiscale.yade.YadeParams` fields that a
    LIGGGHTS cell has not: ``avoid_ratcheting``, ``prep_shear_servo``, ``servo_every``, ...), read with
    their types; the keys of LIGGGHTS cells alone (rolling resistance, ``boundary``, the bisection on the
    solid fraction, ...) are refused by name, since a YADE cell would ignore them. The shared keys are
    read as DEMParams and copied (:meth:`multiscale.yade.YadeParams.from_dem`)."""
    from dataclasses import fields
    from ..dem.params import DEMParams
    from ..yade.params import YadeParams
    from ..yade.principal import PARAM_NAMES
    dem = {f.name for f in fields(DEMParams)}
    both = {f.name: f.type for f in fields(YadeParams)}
    yade = {k: typ for k, typ in both.items() if k not in dem and k != "binary"}
    for key in sorted(ct.data):
        if key in dem and key not in both and key not in PARAM_NAMES:
            raise ct.error(key, f"a key of LIGGGHTS cells only: a YADE cell (cell_engine = \"yade\") does not use it; "
                                f"remove it (the YADE cell's own keys: {', '.join(sorted(yade))})")
    out = {}
    for key, typ in yade.items():
        if not ct.has(key):
            continue
        if typ in ("bool", bool):
            out[key] = ct.boolean(key)
        elif typ in ("int", int):
            out[key] = ct.integer(key, lo=1)
        else:
            out[key] = ct.number(key, positive=True)
    return out


def _cell_keys(t, base: Path, regions, cell_defaults, cell_engine: str = "liggghts") -> dict:
    from ..dem import engine as dem_engine
    from ..dem.params import DEMParams
    from ..dem.vtk import GrainOutput
    from ..scenario import Table
    prepared = t.path_value("prepared", base, None)
    if prepared is not None:
        if not (prepared / "cell.json").exists():
            raise t.error("prepared", f"{prepared} is not a DEM cell directory (no cell.json)")
        if cell_engine == "liggghts":
            from ..dem.cell import DEMCell
            DEMCell.load(prepared).check_contact_model()   # refused at reading, before any run
        else:   # a YADE cell has no LIGGGHTS contact-model string; a LIGGGHTS folder is refused
            from ..yade import YadeCell
            try:
                YadeCell.load(prepared).check_contact_model()
            except (DEMError, KeyError, TypeError, ValueError) as e:   # e.g. a LIGGGHTS cell.json
                raise t.error("prepared", f"{e}") from None
    out = {"prepared": prepared, "seed": t.integer("seed", 0, lo=0), "workers": t.integer("workers", 1, lo=1),
           "engine": dem_engine.read_table(t),   # run-level (multiscale.dem.engine)
           "frame_warning_deg": t.number("frame_warning_deg", 10.0, lo=0.0, hi=90.0)}
    ct = t.table("cell", None)
    if cell_engine == "yade" and ct is not None:
        out["yade_cell"] = _yade_cell_keys(ct)
        ct = Table({k: v for k, v in ct.data.items() if k not in out["yade_cell"]}, ct.path, ct.source)
    if cell_defaults:
        data = {**cell_defaults, **(ct.data if ct is not None else {})}
        out["params"] = DEMParams.from_table(Table(data, f"{t.path}.cell", t.source))
    else:
        out["params"] = DEMParams.from_table(ct)
    out["grains"] = GrainOutput.from_table(t.table("grains", None), tuple(regions))
    return out


def read_coupling(t, kind: str, base: Path = Path("."), *, regions=(), cell_defaults: dict | None = None,
                  mode_default: str = "independent") -> DEMCoupling:
    """The :class:`DEMCoupling` of a kind's table ``t`` (a :class:`multiscale.scenario.Table`) with the
    defaults of :data:`KIND_DEFAULTS` ``[kind]``. ``base``: the folder relative paths are taken from;
    ``regions``: the region names the ``[grains]`` cells may name; ``cell_defaults``: defaults of
    ``[cell]`` keys (the shear band's confining). Reads only; the caller finishes ``t`` (it may hold
    the kind's own keys)."""
    spec = KIND_DEFAULTS[kind]
    kw: dict = {}
    mappings = {k: t.string(k, d, choices=MAPPINGS) for k, d in spec["mappings"].items()}
    if mappings:
        kw.update(mappings=tuple(mappings.items()), mapping=next(iter(mappings.values())), **_adaptive(t, mappings))
    if spec["modes"]:
        kw["mode"] = t.string("mode", mode_default, choices=("independent", "stress_dilatancy"))
    if spec["cell_engine"]:
        from .sheared_law import CELL_ENGINES
        kw["cell_engine"] = t.string("cell_engine", "liggghts", choices=CELL_ENGINES)
        kw.update(_kinematics(t, kw["cell_engine"]))
        kw.update(_spin(t, kw["cell_engine"], kw.get("cell_kinematics")))
    if kw.get("cell_engine") == "yade":
        _refuse_for_yade(t)   # before any reading that would accept them, and before any cell runs
    if spec["cells"]:
        kw.update(_cell_keys(t, base, regions, cell_defaults, kw.get("cell_engine", "liggghts")))
    if spec["initial_probe"] is not None:
        probe = t.numbers("initial_probe", list(spec["initial_probe"]), length=3)
        if not any(probe):
            raise t.error("initial_probe", "must not be all zero")
        kw["initial_probe"] = tuple(probe)
    kw["stress_axes"] = _stress_axes(t, spec["stress_axes"], spec["driven_axis"])
    kw["probe_scale"] = t.number("probe_scale", 1.0, positive=True)
    kw.update(estimator_options(t))   # dilatancy, moduli, acceptance, ... (coupling.dilatancy_estimate)
    if spec["collapse"]:
        kw.update(_collapse(t, kw.get("cell_engine", "liggghts")))
    else:
        for key in ("on_collapse",) + COLLAPSE_KEYS:
            if t.has(key):
                raise t.error(key, f"not a key of kind {kind!r}: the collapse policy is for the LIGGGHTS cells of "
                                   "the fem kind's [material.REGION.dem] only (a failed cell stops this run)")
    return DEMCoupling(kind=kind, source=t.source, path=t.path, **kw)
