"""Scenario kind ``dem_multiscale_triaxial``: the paper's section 5.2 (drained triaxial compression or extension).

One DEM cell is prepared (or reused); a clone of it runs the direct numerical simulation (DNS) of the
whole test; other clones couple to the continuum, one per mode (:func:`multiscale.coupling.triaxial.run_mode`),
and the runs are compared.

TOML layout (SI units, compression magnitudes for ``confining`` and ``axial_strain``)::

    kind = "dem_multiscale_triaxial"
    seed = 1
    [cell]                      # any DEMParams field (multiscale.dem.params)
    n_particles = 300
    [test]
    confining = 1e5             # Pa (default: the cell's consolidation stress), the held radial stress
    axial_strain = 0.1          # final axial strain magnitude (log strain): shortening, or stretching
    steps = 50                  # coupled load steps
    path = "compression"        # or "extension": z stretched (eps_zz > 0) with x, y held at -confining,
                                #   in the DNS and in every coupled run (the lab's TE: axial stress reduced)
    [continuum]
    model = "drucker_prager"    # or "matsuoka_nakai"
    element = "brick"           # "brick": one 8-node hexahedron (FE); "point": the material-point driver
    [coupling]                  # the DEM coupling keys (multiscale.coupling.config, kind dem_multiscale_triaxial)
    modes = ["independent", "stress_dilatancy"]
    probe_scale = 1.0           # probe increment = probe_scale x the converged increment
    stress_axes = ["x", "y"]    # axes held at the committed stress during a probe (the default)
    dilatancy = "plastic"       # or "total", or "paper" (total in independent, plastic in stress_dilatancy)
    moduli = "fixed"            # elastic part with the K, G below (the continuum's); "unloading": measured by
                                #   3 unloading probes per step; "hertz": K, G x (p/p0)^(1/3)
    acceptance = "fraction"     # beta used when d eps_s^p >= min_plastic_fraction * d eps_s; "bound": when its
    min_plastic_fraction = 0.1  #   half range over modulus_uncertainty <= beta_tolerance
    modulus_uncertainty = 0.1   #   (multiscale.coupling.dilatancy_estimate, law.py; docs/coupling.md)
    beta_tolerance = 0.05
    workers = 2                 # the modes run concurrently

The continuum's elastic constants come from an elastic probe of the prepared cell
(:func:`multiscale.coupling.triaxial.elastic_probe`), the critical-state friction of the stress-dilatancy
mode from the DNS (:func:`multiscale.coupling.triaxial.critical_friction_from`).

In extension every record keeps the package's signs (tension positive: eps_zz > 0, sigma_zz > -confining);
the comparison's ``axial_strain`` column is then +eps_zz (stretching positive) and the plots' abscissa too.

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
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from .. import interrupt
from ..clock import Clock
from ..constitutive.elasticity import Elasticity
from ..coupling.config import read_coupling
from ..coupling.triaxial import PATHS, axial_sign, compare, critical_friction_from, elastic_probe, run_mode
from ..errors import ScenarioError
from ..materials import MODELS
from ..output import pyplot, read_csv, write_csv, write_summary
from ..scenario import Table

TIME_ACCOUNTING = ("wall_time_s / cpu_time_s are summed over the segments of the run (segments = 1: "
                   "uninterrupted; each --resume adds one), up to each phase's last committed step; work "
                   "lost in an interruption is not counted, work redone is; cpu = this process + its "
                   "LIGGGHTS children (concurrent modes, workers > 1, see each other's CPU)")


def _read(root: Table) -> SimpleNamespace:
    """Every key of the scenario (the table is finished)."""
    from ..dem import engine as dem_engine
    from ..dem.params import DEMParams
    from ..dem.vtk import GrainOutput
    r = SimpleNamespace(seed=root.integer("seed", 0, lo=0))
    ct = root.table("cell", {})
    r.engine = dem_engine.read_table(ct)          # run-level: how the decks run (multiscale.dem.engine)
    r.params = DEMParams.from_table(ct)
    test = root.table("test", {})
    r.confining = test.number("confining", r.params.confining, positive=True)
    r.axial = test.number("axial_strain", 0.1, positive=True, hi=0.5)
    r.steps = test.steps("steps", 50)
    r.path = test.string("path", "compression", choices=PATHS)
    test.finish()
    cont = root.table("continuum", {})
    r.model_name = cont.string("model", "drucker_prager", choices=sorted(MODELS))
    r.element = cont.string("element", "brick", choices=("brick", "point"))
    cont.finish()
    cp = root.table("coupling", {})
    r.modes = cp.raw("modes", ["independent", "stress_dilatancy"], list)
    for m in r.modes:
        if m not in ("independent", "stress_dilatancy"):
            raise cp.error("modes", f"unknown mode {m!r}")
    r.coupling = read_coupling(cp, "dem_multiscale_triaxial")
    r.workers = cp.integer("workers", 2, lo=1)    # this kind's own key: the modes run concurrently
    cp.finish()
    r.grains = GrainOutput.from_table(root.table("grains", None), ("dns", *r.modes))
    root.raw("title", None)
    root.finish()
    return r


def _dns(r: SimpleNamespace, base, out: Path, save_run_clock):
    """The DNS of the whole test on a clone of ``base`` in ``out/dns`` (reused on resume when it finished;
    one LIGGGHTS run: an interrupted DNS starts again). Returns (history columns, its clock)."""
    from ..dem.cell import DEMCell
    dns_dir = out / "dns"
    if (dns_dir / "history.csv").exists() and (dns_dir / "done.json").exists():
        dns = read_csv(dns_dir / "history.csv")
        dns_clock = json.loads((dns_dir / "done.json").read_text())
        dns_clock.setdefault("wall_s", dns_clock["wall_time_s"])
        return dns, dns_clock
    interrupt.phase("dns")
    c_dns = Clock()
    c = DEMCell.open(dns_dir / "cell", clone_of=base)
    if r.grains is not None:
        r.grains.attach(c, "dns", 0, dns_dir)
    c.triaxial(r.axial, confining=r.confining, n_records=max(r.steps, 50), history=dns_dir / "history.csv",
               extension=r.path == "extension")
    dns_clock = c_dns.totals()
    dns_clock["wall_time_s"] = dns_clock["wall_s"]
    (dns_dir / "done.json").write_text(json.dumps(dns_clock))
    dns = read_csv(dns_dir / "history.csv")
    save_run_clock()
    return dns, dns_clock


def run_scenario(root: Table, out: Path, *, resume: Path | None = None, check_only=False) -> dict | None:
    """``check_only``: read and validate the scenario, then return None (no LIGGGHTS run, nothing written)."""
    from ..dem import engine as dem_engine
    from ..dem.cell import DEMCell
    out = Path(out)
    r = _read(root)
    if check_only:
        return None
    dem_engine.configure(r.engine)

    if resume is None and any((out / d).exists() for d in ("prepared", "dns", *r.modes)):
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
    base = DEMCell.open(out / "prepared", r.params, seed=r.seed)
    if base.opened == "prepared":
        prep = c_prep.write(out / "prepare_clock.json")
        save_run_clock()
    else:
        prep = Clock.read(out / "prepare_clock.json")
    print(f"[prepare] {r.params.n_particles} grains at {r.confining:g} Pa in {prep['wall_s']:.1f} s", flush=True)
    interrupt.phase("elastic probe")
    K, G = elastic_probe(base)
    print(f"[elastic] K = {K:.4g} Pa, G = {G:.4g} Pa from a 1e-5 probe", flush=True)
    dns, dns_clock = _dns(r, base, out, save_run_clock)
    print(f"[dns] done in {dns_clock['wall_s']:.1f} s", flush=True)
    crit = critical_friction_from(dns, r.model_name, path=r.path)
    if "stress_dilatancy" in r.modes and not crit > 0:
        raise ScenarioError(f"the critical-state friction from the DNS's last third is {crit:.4g} "
                            f"({'eta' if r.model_name == 'drucker_prager' else 'phi [rad]'}) <= 0: the DNS "
                            f"({r.path} to {r.axial:g}) is not near a critical state there (an elastic "
                            "dilatancy dominates); raise [test] axial_strain, or run only the independent mode")

    def one(mode):
        return mode, run_mode(mode, base, out / mode, r.model_name, K, G, r.confining, r.axial, r.steps, crit,
                              r.coupling, r.element, resume=resume is not None, on_commit=save_run_clock,
                              grains=r.grains, path=r.path)

    if r.workers > 1 and len(r.modes) > 1:
        with ThreadPoolExecutor(max_workers=r.workers) as ex:
            results = dict(ex.map(one, r.modes))
    else:
        results = dict(map(one, r.modes))
    summary = _summary(r, K, G, crit, prep, dns, dns_clock, results)
    interrupt.phase("comparison")
    axial_note = ("(axial_strain = -eps_zz, shortening positive)" if r.path == "compression" else
                  "(triaxial extension: axial_strain = +eps_zz, stretching positive)")
    write_csv(out / "comparison.csv", _comparison(dns, results, r.path),
              [f"DNS and multiscale runs interpolated at the DNS axial strains {axial_note}; SI, tension positive"])
    _plots(out, dns, results, r.path)
    tot = run_clock.write(out / "clock.json")
    summary.update(wall_time_s=tot["wall_s"], cpu_time_s=tot["cpu_s"], segments=tot["segments"],
                   dem_memory=dem_engine.memory_summary())
    write_summary(out / "summary.json", summary)
    return summary


def _summary(r, K, G, crit, prep, dns, dns_clock, results) -> dict:
    """summary.json without the run's totals: the elasticity, the DNS and one object per mode."""
    el = Elasticity.from_bulk_shear(K, G)
    t_dns = dns_clock["wall_s"]
    est = r.coupling.estimator()
    summary = {"kind": "dem_multiscale_triaxial", "path": r.path, "model": r.model_name, "element": r.element,
               "n_particles": r.params.n_particles, "confining": r.confining, "steps": r.steps,
               "elastic": {"K": K, "G": G, "E": el.E, "nu": el.nu},
               "dilatancy_estimator": {k: est[k] for k in ("dilatancy", "moduli", "elastic_pressure", "acceptance",
                                                           "modulus_uncertainty", "beta_tolerance",
                                                           "min_plastic_fraction")},
               "critical_friction": crit if r.model_name == "drucker_prager" else np.degrees(crit),
               "time_accounting": TIME_ACCOUNTING,
               "prepare_wall_time_s": prep["wall_s"], "prepare_cpu_time_s": prep["cpu_s"],
               "dns": {"wall_time_s": t_dns, "cpu_time_s": dns_clock.get("cpu_s"),
                       "segments": dns_clock.get("segments", 1),
                       "peak_stress_ratio": float(dns["stress_ratio"].max())}}
    for mode, (h, cost) in results.items():
        e_sr, e_ev = compare(h, dns, path=r.path)
        wall = cost["wall_s"]
        summary[mode] = {"wall_time_s": wall, "cpu_time_s": cost["cpu_s"], "segments": cost["segments"],
                         "max_stress_ratio_error": e_sr,
                         "max_volumetric_strain_error_relative": e_ev,
                         "cost_relative_to_dns": wall / t_dns if t_dns > 0 else None,
                         "peak_stress_ratio": float(h["stress_ratio"].max())}
    return summary


def _comparison(dns, results, path="compression") -> dict:
    """comparison.csv: the DNS and every mode at the DNS's axial strains (magnitudes along ``path``)."""
    sign = axial_sign(path)
    ea = sign * dns["eps_zz"]
    cols = {"axial_strain": ea, "dns_stress_ratio": dns["stress_ratio"], "dns_eps_v": dns["eps_v"],
            "dns_beta": dns["beta"]}
    for mode, (h, _) in results.items():
        cols[f"{mode}_stress_ratio"] = np.interp(ea, sign * h["eps_zz"], h["stress_ratio"], right=np.nan)
        cols[f"{mode}_eps_v"] = np.interp(ea, sign * h["eps_zz"], h["eps_v"], right=np.nan)
        cols[f"{mode}_beta"] = np.interp(ea, sign * h["eps_zz"], h["beta"], right=np.nan)
    return cols


def _plots(out, dns, results, path="compression"):
    plt = pyplot()
    sign = axial_sign(path)
    xlabel = "axial strain -eps_zz [%]" if path == "compression" else "axial strain eps_zz [%] (extension)"
    for key, ylabel, fname, scale in (("stress_ratio", "stress ratio -I2/I1", "stress_ratio.png", 1.0),
                                      ("eps_v", "volumetric strain eps_v [%] (dilation +)", "volumetric_strain.png", 100.0),
                                      ("beta", "dilatancy beta = d eps_v / d eps_s", "dilatancy.png", 1.0)):
        fig, ax = plt.subplots(figsize=(6, 4.2))
        ax.plot(sign * 100 * dns["eps_zz"], scale * dns[key], "k.", ms=3, label="DEM DNS")
        for mode, (h, _) in results.items():
            ax.plot(sign * 100 * h["eps_zz"], scale * h[key], "-", label=f"multiscale, {mode.replace('_', '-')}")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / fname, dpi=120)
        plt.close(fig)
