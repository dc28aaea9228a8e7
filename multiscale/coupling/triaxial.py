"""Scenario kind ``dem_multiscale_triaxial``: the paper's section 5.2 (drained triaxial compression).

One DEM cell is prepared (or reused); a clone of it runs the direct numerical simulation (DNS) of the
whole test; other clones couple to the continuum, one per mode, and the runs are compared.

TOML layout (SI units, compression magnitudes for ``confining`` and ``axial_strain``)::

    kind = "dem_multiscale_triaxial"
    seed = 1
    [cell]                      # any DEMParams field (multiscale.dem.params)
    n_particles = 300
    [test]
    confining = 1e5             # Pa (default: the cell's consolidation stress)
    axial_strain = 0.1          # final axial shortening (log strain)
    steps = 50                  # coupled load steps
    [continuum]
    model = "drucker_prager"    # or "matsuoka_nakai"
    element = "brick"           # "brick": one 8-node hexahedron (FE); "point": the material-point driver
    [coupling]
    modes = ["independent", "stress_dilatancy"]
    probe_scale = 1.0           # probe increment = probe_scale x the converged increment
    dilatancy = "plastic"       # or "total", or "paper" (total in independent, plastic in stress_dilatancy)
    moduli = "fixed"            # elastic part with the K, G below (the continuum's); "unloading": measured by
                                #   3 unloading probes per step; "hertz": K, G x (p/p0)^(1/3)
    acceptance = "fraction"     # beta used when d eps_s^p >= min_plastic_fraction * d eps_s; "bound": when its
    min_plastic_fraction = 0.1  #   half range over modulus_uncertainty <= beta_tolerance
    modulus_uncertainty = 0.1   #   (multiscale.coupling.dilatancy_estimate, law.py; docs/coupling.md)
    beta_tolerance = 0.05
    workers = 2                 # the modes run concurrently

The continuum's elastic constants come from an elastic probe of the prepared cell (an all-strain-controlled
axial increment of 1e-5: ``K = (ds_zz + 2 ds_xx)/(3 de)``, ``G = (ds_zz - ds_xx)/(2 de)``), and the
critical-state friction of the stress-dilatancy mode from the DNS (the mean of ``eta - beta``, eq. 2.9,
over the last third of the test; for Matsuoka-Nakai the same in ``tan phi - tan psi``).

Writes ``dns/``, ``independent/``, ``stress_dilatancy/`` (each with ``history.csv``), the comparison
``comparison.csv`` and ``stress_ratio.png`` (paper Fig. 15), ``volumetric_strain.png`` (Fig. 16),
``dilatancy.png`` (Fig. 14), and ``summary.json`` with one object per run.

``--resume OUT`` continues an interrupted run: a finished preparation and DNS are reused, each mode
continues from its last committed load step (one that committed nothing starts afresh). Times in the
summary (``wall_time_s``, ``cpu_time_s``, ``cost_relative_to_dns``) are summed over the segments of the
run (``segments``; see ``time_accounting`` in the summary and :mod:`multiscale.clock`).
"""
from __future__ import annotations

import json
import shutil
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from .. import interrupt
from ..clock import Clock
from ..constitutive import invariants as inv
from ..constitutive.drucker_prager import DruckerPrager
from ..constitutive.elasticity import Elasticity
from ..constitutive.matsuoka_nakai import MatsuokaNakai
from ..errors import ScenarioError
from ..material_point import MaterialPoint, dp_equivalent, state_columns
from ..output import HISTORY_HEADER, pyplot, read_csv, write_csv, write_summary
from ..scenario import Table
from .law import CellLawConfig, DEMCellLaw, estimator_options
from .run import run_steps

MODELS = {"drucker_prager": DruckerPrager, "matsuoka_nakai": MatsuokaNakai}
ERROR_LIMIT = 0.10  # errors are measured up to 10 % axial strain
TIME_ACCOUNTING = ("wall_time_s / cpu_time_s are summed over the segments of the run (segments = 1: "
                   "uninterrupted; each --resume adds one), up to each phase's last committed step; work "
                   "lost in an interruption is not counted, work redone is; cpu = this process + its "
                   "LIGGGHTS children (concurrent modes, workers > 1, see each other's CPU)")


def elastic_probe(cell, de: float = 1e-5):
    """Bulk and shear moduli [Pa] of the cell from an uncommitted all-strain-controlled axial probe
    (:func:`multiscale.dem.elastic.elastic_moduli` along z)."""
    from ..dem.elastic import elastic_moduli
    m = elastic_moduli(cell, "z", de)
    return m["K"], m["G"]


def critical_friction_from(h: dict, model: str, start_fraction=2.0 / 3.0, axis: str = "z"):
    """Critical-state friction implied by a triaxial history through stress-dilatancy (see module doc),
    over the records whose shortening along ``axis`` (x, y or z: column ``eps_<axis><axis>``) is at least
    ``start_fraction`` of its largest."""
    ea = -h[f"eps_{axis}{axis}"]
    late = ea >= start_fraction * ea.max()
    beta = h["beta"][late]
    if model == "drucker_prager":
        return float(np.mean(h["mu"][late] - beta))
    sig = np.stack([h["sig_xx"], h["sig_yy"], h["sig_zz"], 0 * h["sig_xx"], 0 * h["sig_xx"], 0 * h["sig_xx"]], 1)
    from .upscaling import psi_from_ratio
    phi = inv.mn_friction_angle(sig[late])
    psi = psi_from_ratio(sig[late], beta)
    return float(np.arctan(np.mean(np.tan(phi) - np.tan(psi))))


def _history_row(k, mp, fr, di, model_name):
    mu, beta = dp_equivalent(model_name, fr, di)
    cols = state_columns([k], mp.eps, mp.sig, [np.mean(mu)], [np.mean(beta)])
    return {key: float(v[0]) for key, v in cols.items()}


def run_mode(mode, base_cell, out: Path, model_name, K, G, confining, axial, steps, crit, cfg_kw,
             element="point", resume=False, on_commit=None, grains=None):
    """One coupled run in ``out``; returns (history columns, cost clock totals, :mod:`multiscale.clock`).

    ``resume``: a run that committed all its steps is read back from its checkpoint (nothing is run);
    one with committed steps continues from the last; one that committed nothing (not started, or
    interrupted in its first step) starts afresh from a new clone of ``base_cell``. ``grains``: the
    scenario's ``[grains]`` choice (:mod:`multiscale.dem.vtk`), VTK files in ``out/grains``."""
    from ..dem.cell import DEMCell
    from .run import committed_step, finished
    if resume:
        done = finished(out, steps)
        if done is not None:
            return done
    clock = Clock()
    interrupt.phase(mode, steps)
    cell_dir = out / "cell"
    cont = resume and committed_step(out) is not None
    if cont:
        cell = DEMCell.load(cell_dir)   # replaced by the checkpoint's snapshot in run_steps
    else:
        shutil.rmtree(cell_dir, ignore_errors=True)   # a clone that may have advanced in an uncommitted step
        cell = base_cell.clone(cell_dir)
    if grains is not None:   # [grains] cells = ["MODE:0"]: VTK files in out/grains (multiscale.dem.vtk)
        grains.attach(cell, mode, 0, out)
    el = Elasticity.from_bulk_shear(K, G)
    model = MODELS[model_name](el.E, el.nu, allow_dilatancy_above_friction=True)
    cfg = CellLawConfig(model=model_name, mode=mode, critical_friction=crit, elastic=(K, G), **cfg_kw)
    if element == "brick":
        from .steppers import triaxial_brick
        stepper = triaxial_brick(model, confining, -axial, steps)
    else:
        stepper = MaterialPoint(model, "triaxial_compression", confining, -axial, steps)
    law = DEMCellLaw(cfg, [cell], [np.arange(stepper.n_points)], stepper.n_points)
    if not cont:
        law.initial_from_probe([0.0, 0.0, -axial / steps])
    h = run_steps(stepper, law, steps, out, lambda k, st, fr, di: _history_row(k, st, fr, di, model_name),
                  label=mode, resume=cont, clock=clock, on_commit=on_commit,
                  comments=HISTORY_HEADER + [f"multiscale triaxial, mode {mode}, model {model_name}"])
    return h, clock.totals()


def compare(h, dns, limit=ERROR_LIMIT):
    """Largest |stress-ratio| difference and relative eps_v difference (over the DNS's largest |eps_v|)
    up to ``limit`` axial strain: the records of ``h`` against the DNS interpolated there
    (:func:`multiscale.curves.max_difference`)."""
    from ..curves import max_difference
    ea_d, ea = -dns["eps_zz"], -h["eps_zz"]
    m = ea <= limit + 1e-12
    dm = ea_d <= limit + 1e-12
    return (max_difference(ea_d, dns["stress_ratio"], ea[m], h["stress_ratio"][m]),
            max_difference(ea_d, dns["eps_v"], ea[m], h["eps_v"][m], scale=np.max(np.abs(dns["eps_v"][dm]))))


def run_scenario(root: Table, out: Path, *, resume: Path | None = None, check_only=False) -> dict | None:
    """``check_only``: read and validate the scenario, then return None (no LIGGGHTS run, nothing written)."""
    from ..dem.cell import DEMCell
    from ..dem.params import DEMParams
    out = Path(out)
    seed = root.integer("seed", 0, lo=0)
    from ..dem import engine as dem_engine
    ct = root.table("cell", {})
    engine = dem_engine.read_table(ct)          # run-level: how the decks run (multiscale.dem.engine)
    params = DEMParams.from_table(ct)
    test = root.table("test", {})
    confining = test.number("confining", params.confining, positive=True)
    axial = test.number("axial_strain", 0.1, positive=True, hi=0.5)
    steps = test.steps("steps", 50)
    test.finish()
    cont = root.table("continuum", {})
    model_name = cont.string("model", "drucker_prager", choices=sorted(MODELS))
    element = cont.string("element", "brick", choices=("brick", "point"))
    cont.finish()
    cp = root.table("coupling", {})
    modes = cp.raw("modes", ["independent", "stress_dilatancy"], list)
    for m in modes:
        if m not in ("independent", "stress_dilatancy"):
            raise cp.error("modes", f"unknown mode {m!r}")
    cfg_kw = {"probe_scale": cp.number("probe_scale", 1.0, positive=True),
              "stress_axes": tuple(cp.raw("stress_axes", ["x", "y"], list)), **estimator_options(cp)}
    for a in cfg_kw["stress_axes"]:
        if a not in ("x", "y", "z"):
            raise cp.error("stress_axes", f"axes are 'x', 'y', 'z', got {a!r}")
    workers = cp.integer("workers", 2, lo=1)
    cp.finish()
    from ..dem.vtk import GrainOutput
    grains = GrainOutput.from_table(root.table("grains", None), ("dns", *modes))
    root.raw("title", None)
    root.finish()
    if check_only:
        return None
    dem_engine.configure(engine)

    if resume is None and any((out / d).exists() for d in ("prepared", "dns", *modes)):
        raise ScenarioError(f"{out} already holds a run of this scenario; continue it with --resume {out}, "
                            "or give another --out (or remove the folder) to start afresh")
    out.mkdir(parents=True, exist_ok=True)
    # cost clocks (multiscale.clock): totals over the segments of an interrupted and resumed run
    run_clock = Clock(Clock.read(out / "clock.json") if resume is not None else None)
    lock = threading.Lock()

    def save_run_clock(*_):
        with lock:
            run_clock.write(out / "clock.json")

    interrupt.phase("prepare")
    c_prep = Clock()
    base = DEMCell.open(out / "prepared", params, seed=seed)
    if base.opened == "prepared":
        prep = c_prep.write(out / "prepare_clock.json")
        save_run_clock()
    else:
        prep = Clock.read(out / "prepare_clock.json")
    print(f"[prepare] {params.n_particles} grains at {confining:g} Pa in {prep['wall_s']:.1f} s", flush=True)
    interrupt.phase("elastic probe")
    K, G = elastic_probe(base)
    print(f"[elastic] K = {K:.4g} Pa, G = {G:.4g} Pa from a 1e-5 probe", flush=True)

    # the DNS (reused on resume when it finished; one LIGGGHTS run: an interrupted DNS starts again)
    dns_dir = out / "dns"
    if (dns_dir / "history.csv").exists() and (dns_dir / "done.json").exists():
        dns = read_csv(dns_dir / "history.csv")
        dns_clock = json.loads((dns_dir / "done.json").read_text())
        dns_clock.setdefault("wall_s", dns_clock["wall_time_s"])
    else:
        interrupt.phase("dns")
        c_dns = Clock()
        c = DEMCell.open(dns_dir / "cell", clone_of=base)
        if grains is not None:
            grains.attach(c, "dns", 0, dns_dir)
        c.triaxial(axial, confining=confining, n_records=max(steps, 50), history=dns_dir / "history.csv")
        dns_clock = c_dns.totals()
        dns_clock["wall_time_s"] = dns_clock["wall_s"]
        (dns_dir / "done.json").write_text(json.dumps(dns_clock))
        dns = read_csv(dns_dir / "history.csv")
        save_run_clock()
    t_dns = dns_clock["wall_s"]
    print(f"[dns] done in {t_dns:.1f} s", flush=True)
    crit = critical_friction_from(dns, model_name)
    el = Elasticity.from_bulk_shear(K, G)

    def one(mode):
        return mode, run_mode(mode, base, out / mode, model_name, K, G, confining, axial, steps, crit,
                              cfg_kw, element, resume=resume is not None, on_commit=save_run_clock,
                              grains=grains)

    if workers > 1 and len(modes) > 1:
        with ThreadPoolExecutor(max_workers=workers) as ex:
            results = dict(ex.map(one, modes))
    else:
        results = dict(map(one, modes))

    summary = {"kind": "dem_multiscale_triaxial", "model": model_name, "element": element,
               "n_particles": params.n_particles, "confining": confining, "steps": steps,
               "elastic": {"K": K, "G": G, "E": el.E, "nu": el.nu},
               "dilatancy_estimator": {k: cfg_kw[k] for k in ("dilatancy", "moduli", "elastic_pressure", "acceptance",
                                                              "modulus_uncertainty", "beta_tolerance",
                                                              "min_plastic_fraction")},
               "critical_friction": crit if model_name == "drucker_prager" else np.degrees(crit),
               "time_accounting": TIME_ACCOUNTING,
               "prepare_wall_time_s": prep["wall_s"], "prepare_cpu_time_s": prep["cpu_s"],
               "dns": {"wall_time_s": t_dns, "cpu_time_s": dns_clock.get("cpu_s"),
                       "segments": dns_clock.get("segments", 1),
                       "peak_stress_ratio": float(dns["stress_ratio"].max())}}
    cmp_cols = {"axial_strain": -dns["eps_zz"], "dns_stress_ratio": dns["stress_ratio"], "dns_eps_v": dns["eps_v"],
                "dns_beta": dns["beta"]}
    for mode, (h, cost) in results.items():
        e_sr, e_ev = compare(h, dns)
        wall = cost["wall_s"]
        summary[mode] = {"wall_time_s": wall, "cpu_time_s": cost["cpu_s"], "segments": cost["segments"],
                         "max_stress_ratio_error": e_sr,
                         "max_volumetric_strain_error_relative": e_ev,
                         "cost_relative_to_dns": wall / t_dns if t_dns > 0 else None,
                         "peak_stress_ratio": float(h["stress_ratio"].max())}
        ea = -dns["eps_zz"]
        cmp_cols[f"{mode}_stress_ratio"] = np.interp(ea, -h["eps_zz"], h["stress_ratio"], right=np.nan)
        cmp_cols[f"{mode}_eps_v"] = np.interp(ea, -h["eps_zz"], h["eps_v"], right=np.nan)
        cmp_cols[f"{mode}_beta"] = np.interp(ea, -h["eps_zz"], h["beta"], right=np.nan)
    interrupt.phase("comparison")
    write_csv(out / "comparison.csv", cmp_cols, ["DNS and multiscale runs interpolated at the DNS axial strains "
                                                 "(axial_strain = -eps_zz, shortening positive); SI, tension positive"])
    _plots(out, dns, results)
    tot = run_clock.write(out / "clock.json")
    summary.update(wall_time_s=tot["wall_s"], cpu_time_s=tot["cpu_s"], segments=tot["segments"],
                   dem_memory=dem_engine.memory_summary())
    write_summary(out / "summary.json", summary)
    return summary


def _plots(out, dns, results):
    plt = pyplot()
    for key, ylabel, fname, scale in (("stress_ratio", "stress ratio -I2/I1", "stress_ratio.png", 1.0),
                                      ("eps_v", "volumetric strain eps_v [%] (dilation +)", "volumetric_strain.png", 100.0),
                                      ("beta", "dilatancy beta = d eps_v / d eps_s", "dilatancy.png", 1.0)):
        fig, ax = plt.subplots(figsize=(6, 4.2))
        ax.plot(-100 * dns["eps_zz"], scale * dns[key], "k.", ms=3, label="DEM DNS")
        for mode, (h, _) in results.items():
            ax.plot(-100 * h["eps_zz"], scale * h[key], "-", label=f"multiscale, {mode.replace('_', '-')}")
        ax.set_xlabel("axial strain -eps_zz [%]")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / fname, dpi=120)
        plt.close(fig)
