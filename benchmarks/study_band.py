"""Speed against accuracy on the plane-strain shear band from DEM cells (issue 7, part 1, second specimen).

The specimen is ``demos/shear_band_dem.toml`` (paper section 5.3 geometry, 20 quadrilaterals, the band one
element row of 4 elements = 16 Gauss points, 400-grain cells consolidated to -210/-105/-105 kPa, 7 % axial
strain in 70 steps; the outside region is one shared cell in every variant). Each variant changes one
setting of that scenario; every run is compared with one reference, **one DEM cell per band Gauss point**
(mapping ``gauss``) at the shipped settings, the finest this machine affords in the study's time (a finer
reference, 140 steps per Gauss point, is the variant ``gauss_steps_140``):

* cell mapping of the band: ``element`` (one cell per element, the shipped demo), ``adaptive`` at several
  tolerances (``multiscale.coupling.adaptive``), ``region`` (one cell for the whole band);
* load-step size (35, 140 steps), probe strain increment (``probe_scale`` 0.5, 2), cell size (200 grains,
  its own packing prepared with the same seed), cell boundary (the periodic cell of ``docs/dem.md``, its own
  packing), all with the element mapping;
* the inertial number of the cells' motions (``element_I5e-4``, ``element_I1e-3``: the strain rate, the cost
  knob DEM users turn first; set with ``update_params(inertial_target=...)`` on a clone of the shared
  consolidated base cell, so packing and consolidated state are the reference's) and the engine that runs
  the decks (``element_process``, ``element_I1e-3_process``: one ``liggghts`` process per deck), all with the
  element mapping;
* coupling mode: ``stress_dilatancy`` (the demo, element mapping, with ``dem.mode = "stress_dilatancy"``:
  friction ``eta = eta_cv + beta`` from each probe's plastic dilatancy, eq. 2.9) with ``[material]
  critical_friction`` = the DP eta_cv of the element DNS below: the mean of q/p - beta (plastic) over its
  last third, as ``multiscale.coupling.triaxial.critical_friction_from`` does for the triaxial DNS;
* the phenomenological baseline a user would otherwise pick, twice:

  - ``dp_hardening``: a Drucker-Prager hardening law *fitted* to the "DNS" of the band's material. That DNS
    is a homogeneous plane-strain element test of the reference's consolidated base cell (a clone of
    ``runs/gauss/run/cells/base``; ``plane_strain_dns``): x holds its committed lateral wall stress
    (-105 kPa), y is shortened by the demo's load step (-1e-3 log strain) 70 times, z strain controlled with
    a zero increment; each step a committed, relaxed advance, recording the strains, stresses and the DP
    friction the coupled law takes from a cell stress in independent mode (q/p). The fit is
    ``multiscale.lab.hardening.fit_dp_hardening``: friction and plastic dilatancy (elastic part removed with the
    reference's K, G) averaged over bins of 0.005 in the deviatoric strain eps_s, as piecewise-linear
    tables against eps_s (``multiscale.parameters.TableLaw``). One such material fills both regions of the
    demo's mesh, with the reference's continuum E, nu (its cell's), the demo's loads and band-slip control
    (``multiscale.shear_band.run.run_case``, in this process). The fit is in sample for the band's
    material (the same cell, the same element path and step) but the band itself is never fitted. The
    fitted law is also driven along the DNS's own path (one material point, the DP return map) and its
    stress-ratio misfit printed. Its cost on the chart is the element DNS's DEM CPU, paid once per
    material (the band run then costs no DEM); ``runs/dp_hardening`` holds the element test
    (``element_dns.csv``/``.json``), the fit (``fit.json``, ``fit.png``, ``fit_check.csv``) and the band's
    ``history.csv``; the element DNS is run once per ``--out`` and shared with ``stress_dilatancy``;
  - ``tables``: the ``[tables]`` run of the same scenario, friction and dilatancy tables of the global axial
    strain (the ILLUSTRATIVE tables shipped with the demo, *not* fitted to these cells; its error says how
    far an unfitted hardening law is).

Error (global response): the stress ratio -I2/I1 of the specimen's average stress, compared along the
**band slip** (the relative tangential displacement across the band, m; strictly increasing in every run,
including the post-peak drop, which is nearly vertical against the axial strain: a drop one step early or
late there is a large vertical difference at the same axial strain but a small one at the same slip):

    error = max |SR - SR_other(slip)| / max SR_ref over the records of both runs

each run interpolated linearly in slip at the other's records, both up to the axial strain both reached
(a run that stopped early: up to its stop). Where one run has slipped less by that end, its final state is
held: the reference's last records are then compared with the variant's final stress ratio, so a drop that
one run shows and the other does not yet is counted in full (``slip_compared``, the variant's slip at the
common end over the reference's, says how much of the reference's slip the variant reached). The same
measure along the nominal axial strain is given beside it (``error_axial``), and both up to the
reference's peak only (``*_to_peak``).

The reference is one realisation: past the peak a cell's stress is not determined by its strain history to
better than several per cent (``benchmarks/cell_sensitivity.py``: copies of a band cell driven with
increments differing by 1e-9 relative agree to 1e-4 through the peak, and differ by 7-22 % of the peak q/p
once the increments jump at the band's drop).
The variant ``gauss_perturbed`` is the reference again with the axial strain multiplied by 1 + 1e-6
(increments that differ by 1e-6, physically the same run); its error is the **floor** of this measure, the
repeatability of the reference itself, drawn on the chart as a line. ``element_perturbed`` does the same to
the shipped element mapping (a point on the chart): its distance from ``element`` is how far a 4-cell
mapping repeats itself.
Cost: the CPU time of every LIGGGHTS process of the run's load steps (``runs.*.dem_cpu_time_s`` of its
summary.json; the cell's preparation and consolidation, paid once per packing, apart) relative to the
reference's; the whole run's CPU (FE, Python, preparation and the [tables] reference included) is also written.

    .venv/bin/python benchmarks/study_band.py --out results/study_band               # ~100 min CPU (the inertial and engine variants: ~17 of it), ~80-100 min wall on 2 cores
    .venv/bin/python benchmarks/study_band.py --out results/study_band --only element,adaptive_0.1
    .venv/bin/python benchmarks/study_band.py --out results/study_band_seed2 --seed 2 --only adaptive_0.1
    .venv/bin/python benchmarks/study_band.py --out results/study_band --only dp_hardening,stress_dilatancy
    .venv/bin/python benchmarks/study_band.py --out results/study_band --only element,element_I5e-4,element_I1e-3,element_process

Writes ``study_band.csv``, ``study_band.png`` (error against DEM cost, Pareto front marked, the issue's
target box; the fitted baseline a square), ``study_band.md`` (the table for docs/performance.md) and
prints both. Finished variants are
skipped (delete ``runs/NAME`` to rerun one). The packing is prepared once (by the reference run) and every
variant with the same cell size starts from that prepared cell. SI units, tension positive inside; axial
strain reported as shortening.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from multiscale.clock import children_cpu_s, self_cpu_s
from multiscale.lab.hardening import fit_dp_hardening
from multiscale.overrides import apply as apply_overrides, dump_toml
from multiscale.pareto import front as pareto

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "demos" / "shear_band_dem.toml"
REFERENCE = "gauss"
#: placeholder of an override known once the element DNS has run: its critical-state DP friction eta_cv
ETA_CV = "eta_cv of the element DNS"

DEMO_AXIAL_STRAIN = tomllib.loads(SCENARIO.read_text())["loading"]["axial_strain"]
PERTURBATION = 1e-6      # relative, of every increment of the variant gauss_perturbed

#: name -> (family, overrides of the scenario: "table.key" -> value)
VARIANTS = {
    "gauss": ("reference", {"dem.inside": "gauss"}),
    "element": ("mapping", {}),
    "region": ("mapping", {"dem.inside": "region"}),
    "adaptive_0.05": ("mapping", {"dem.inside": "adaptive", "dem.tolerance": 0.05}),
    "adaptive_0.1": ("mapping", {"dem.inside": "adaptive", "dem.tolerance": 0.1}),
    "adaptive_0.2": ("mapping", {"dem.inside": "adaptive", "dem.tolerance": 0.2}),
    "steps_35": ("load-step size", {"loading.steps": 35}),
    "steps_140": ("load-step size", {"loading.steps": 140}),
    "probe_0.5": ("probe increment", {"dem.probe_scale": 0.5}),
    "probe_2": ("probe increment", {"dem.probe_scale": 2.0}),
    "adaptive_0.075": ("mapping", {"dem.inside": "adaptive", "dem.tolerance": 0.075}),
    # the grouping's stop rules (issue 15: stop splitting once the spread is resolved), at tolerance 0.05
    "adaptive_0.05_growth_0.25": ("stop rule", {"dem.inside": "adaptive", "dem.tolerance": 0.05,
                                                "dem.split_growth": 0.25}),
    "adaptive_0.05_growth_0.5": ("stop rule", {"dem.inside": "adaptive", "dem.tolerance": 0.05,
                                               "dem.split_growth": 0.5}),
    "adaptive_0.05_max_4": ("stop rule", {"dem.inside": "adaptive", "dem.tolerance": 0.05, "dem.max_cells": 4}),
    "n_200": ("cell size", {"dem.cell.n_particles": 200}),
    "periodic": ("cell boundary", {"dem.cell.boundary": "periodic"}),
    "stress_dilatancy": ("mode", {"dem.mode": "stress_dilatancy", "material.critical_friction": ETA_CV}),
    "dp_hardening": ("baseline", {}),      # no scenario run: in this process (run_dp_hardening)
    "gauss_steps_140": ("reference refinement", {"dem.inside": "gauss", "loading.steps": 140}),
    # the reference with increments 1e-6 relative larger: how far the reference repeats itself
    "gauss_perturbed": ("reference repeatability",
                        {"dem.inside": "gauss", "loading.axial_strain": DEMO_AXIAL_STRAIN * (1 + PERTURBATION)}),
    # the demo's mapping rerun the same way: how far one cell-per-element realisation moves
    "element_perturbed": ("mapping repeatability", {"loading.axial_strain": DEMO_AXIAL_STRAIN * (1 + PERTURBATION)}),
    # the cost knob DEM users turn first: the inertial number of the cells' motions (CELL_PARAMS below; the
    # reference stays at 2.5e-4), and the engine that runs the decks, on the shipped element mapping
    "element_I5e-4": ("inertial number", {}),
    "element_I1e-3": ("inertial number", {}),
    "element_process": ("engine", {"dem.engine": "process"}),
    "element_I1e-3_process": ("engine", {"dem.engine": "process"}),
}
#: run-time parameters of the variant's cells, set with ``update_params`` on a clone of the shared consolidated
#: base cell (as ``study_speed_accuracy`` does on its clones): the same packing and consolidated state as the
#: reference, only the load steps' motions change (a [dem.cell] key would be ignored by a clone of a prepared
#: cell, which keeps the parameters it was prepared with)
CELL_PARAMS = {
    "element_I5e-4": {"inertial_target": 5e-4},
    "element_I1e-3": {"inertial_target": 1e-3},
    "element_I1e-3_process": {"inertial_target": 1e-3},
}
#: variants that are not run by default (their cost is that of several others together)
OPTIONAL = ("gauss_steps_140",)
#: variants run in this process instead of as a scenario subprocess
IN_PROCESS = ("dp_hardening",)


# -- scenario files -----------------------------------------------------------------------------------
#: overrides applied to every variant (``--seed``: another packing of the same cell parameters)
COMMON: dict = {}


def variant_scenario(name: str, prepared: Path | None, overrides: dict | None = None) -> dict:
    """The demo scenario with ``name``'s overrides (or ``overrides``: them resolved); relative paths made
    absolute; ``prepared`` (a prepared cell of the same size, or None to prepare one)."""
    sc = tomllib.loads(SCENARIO.read_text())
    for key in ("inside", "outside"):
        sc["tables"][key] = str((SCENARIO.parent / sc["tables"][key]).resolve())
    sc = apply_overrides(sc, {**COMMON, **(VARIANTS[name][1] if overrides is None else overrides)})
    if prepared is not None:     # absolute: the scenario file resolves a relative path from its own folder
        sc["dem"]["prepared"] = str(Path(prepared).resolve())
    sc["title"] = f"{sc['title']} (study_band variant {name})"
    return sc


def n_particles(name: str) -> int:
    return int(variant_scenario(name, None)["dem"].get("cell", {}).get("n_particles", 400))


def cell_key(name: str) -> str:
    """Variants with the same key (their [dem.cell] table and seed) start from the same prepared cell."""
    dem = variant_scenario(name, None)["dem"]
    return json.dumps([dem.get("cell", {}), dem.get("seed", 0)], sort_keys=True)


# -- running ------------------------------------------------------------------------------------------
def run_variant(name: str, out: Path, log) -> dict | None:
    d = out / "runs" / name
    res = d / "result.json"
    if res.exists():
        return json.loads(res.read_text())
    n = n_particles(name)
    # the prepared cell of these cell parameters: the first run with them that prepared and consolidated it
    # (finished, or past its consolidation: consolidation.csv is written once the base cell is final)
    prepared = None
    for other in VARIANTS:
        base = out / "runs" / other / "run" / "cells" / "base"
        done = (out / "runs" / other / "result.json").exists() or (out / "runs" / other / "run" / "consolidation.csv").exists()
        if other != name and done and cell_key(other) == cell_key(name) and (base / "cell.json").exists():
            prepared = base
            break
    if name in CELL_PARAMS:
        if prepared is None:
            log(f"[study_band] {name}: no finished run with its cell parameters to clone the base cell from "
                "(the reference runs first; rerun after it has finished)")
            return None
        from multiscale.dem.cell import DEMCell
        mine = d / "prepared"
        if not (mine / "cell.json").exists():
            if mine.exists():      # an interrupted clone
                import shutil
                shutil.rmtree(mine)
            DEMCell.load(prepared).clone(mine).update_params(**CELL_PARAMS[name])
        prepared = mine
    overrides = {k: (element_dns(out, log)["_meta"]["critical_friction"] if v == ETA_CV else v)
                 for k, v in VARIANTS[name][1].items()}
    sc = variant_scenario(name, prepared, overrides)
    d.mkdir(parents=True, exist_ok=True)
    (d / "scenario.toml").write_text(f"# written by benchmarks/study_band.py: variant {name}\n" + dump_toml(sc) + "\n")
    run_dir = d / "run"
    if run_dir.exists():       # an interrupted attempt: start it afresh
        import shutil
        shutil.rmtree(run_dir)
    log(f"[study_band] {name} ({VARIANTS[name][0]}) ...")
    c0, t0 = children_cpu_s(), time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "multiscale", "run", str(d / "scenario.toml"), "--out", str(run_dir)],
                       capture_output=True, text=True, cwd=ROOT)
    wall, cpu = time.perf_counter() - t0, children_cpu_s() - c0
    (d / "log.txt").write_text(r.stdout + r.stderr)
    if r.returncode:
        log(f"[study_band] {name} FAILED (rc {r.returncode}); see {d / 'log.txt'}:\n{r.stderr[-1500:]}")
        return None
    rec = {"name": name, "family": VARIANTS[name][0], "n_particles": n, "wall_s": wall, "cpu_s": cpu,
           "overrides": overrides, "cell_params": CELL_PARAMS.get(name, {}), "prepared_from": str(prepared) if prepared else None,
           **run_costs(run_dir)}
    res.write_text(json.dumps(rec, indent=1))
    # the phenomenological baseline comes with every run: the [tables] curve of the same mesh
    if not (out / "runs" / "tables").exists() and list(run_dir.glob("history_tables_*.csv")):
        (out / "runs" / "tables").mkdir(parents=True)
        t = next(run_dir.glob("history_tables_*.csv"))
        (out / "runs" / "tables" / "history.csv").write_bytes(t.read_bytes())
    return rec


def _reference_summary(out: Path) -> dict:
    return json.loads((out / "runs" / REFERENCE / "run" / "summary.json").read_text())


def element_dns(out: Path, log) -> dict:
    """The plane-strain element DNS of the reference's consolidated base cell (:func:`plane_strain_dns`,
    the demo's load step and step count), run once per ``out`` into ``runs/dp_hardening``."""
    summ = _reference_summary(out)
    ld, el = variant_scenario(REFERENCE, None)["loading"], summ["elasticity"]
    return plane_strain_dns(Path(summ["base_cell"]["folder"]), out / "runs" / "dp_hardening",
                                -ld["axial_strain"] / ld["steps"], ld["steps"], el["K"], el["G"], log)


def run_dp_hardening(out: Path, log) -> dict:
    """The fitted baseline: the DP hardening law fitted to the element DNS (in sample for the band's material)
    in both regions of the demo's band specimen, the reference's continuum elasticity (E, nu of its cell)."""
    from multiscale.output import write_csv
    from multiscale.shear_band.outputs import HISTORY_COMMENTS
    d = out / "runs" / "dp_hardening"
    if (d / "result.json").exists():
        return json.loads((d / "result.json").read_text())
    dns = element_dns(out, log)
    meta, el = dns["_meta"], _reference_summary(out)["elasticity"]
    law, fit = fit_and_check(dns, el["E"], el["nu"], el["K"], el["G"], d)
    ins = fit["in_sample"]
    log(f"[study_band] dp_hardening: {len(fit['eps_s'])} knots, friction table within "
        f"{ins['max_friction_table_misfit']:.4f} of the DNS's mu; in sample (element path) max |SR - SR_DNS| "
        f"{ins['max_abs_stress_ratio_misfit']:.4f} ({100 * ins['max_relative_misfit']:.2f} % of the peak) at "
        f"{100 * ins['at_axial_strain']:.2f} % axial strain, mean {ins['mean_abs_stress_ratio_misfit']:.4f}; "
        "the band run ...")
    (d / "scenario.toml").write_text("# written by benchmarks/study_band.py: the demo whose [specimen] and [loading] "
                                     "the dp_hardening run uses (its material: fit.json)\n"
                                     + dump_toml(variant_scenario("dp_hardening", None)) + "\n")
    c0, t0 = self_cpu_s(), time.perf_counter()
    res = run_band(d / "scenario.toml", law, el["E"], el["nu"])
    fe_wall, fe_cpu = time.perf_counter() - t0, self_cpu_s() - c0
    write_csv(d / "history.csv", res.columns, HISTORY_COMMENTS + [
        "dp_hardening: friction and dilatancy tables against eps_s fitted to the element DNS (fit.json), both "
        f"regions; E = {el['E']!r} Pa, nu = {el['nu']!r} (the reference's cell)"])
    info = res.info
    rec = {"name": "dp_hardening", "family": "baseline", "n_particles": n_particles(REFERENCE),
           "wall_s": meta["dem_wall_s"] + fe_wall, "cpu_s": meta["dem_cpu_s"] + fe_cpu, "fe_wall_s": fe_wall,
           "fe_cpu_s": fe_cpu, "dem_cpu_s": meta["dem_cpu_s"], "dem_wall_s": meta["dem_wall_s"], "prepare_cpu_s": 0.0,
           "cells_end": 0, "band_cells_end": 0, "dem_probes": 0, "steps": info["steps"],
           "peak_stress_ratio": info["peak_stress_ratio"], "peak_axial_strain": info["peak_axial_strain"],
           "final_axial_strain": info["final_axial_strain"], "stopped": info["stopped"],
           "critical_friction": meta["critical_friction"], "in_sample": ins, "knots": len(fit["eps_s"])}
    (d / "result.json").write_text(json.dumps(rec, indent=1))
    return rec


# -- the fitted baseline: the band material's plane-strain element DNS and the DP hardening law fitted to it
#    (was benchmarks/band_fit.py):
#
#  The DEM shear band's phenomenological baseline: a Drucker-Prager hardening law fitted to an element DNS.
#
#  Used by ``benchmarks/study_band.py`` (variants ``dp_hardening`` and ``stress_dilatancy``); see its docstring.
#
#  * :func:`element_dns`: the "DNS" of the band's material, a homogeneous plane-strain element test of the
#    consolidated DEM cell the band's cells are cloned from (a clone of it): x (lateral) holds its committed
#    wall stress, y (axial) is shortened by the demo's load step per step, z strain controlled with a zero
#    increment; each step is a committed :meth:`multiscale.dem.cell.DEMCell.advance` (the path driver
#    :func:`multiscale.dem.stress_path.drive_path`, as the consolidation's), relaxed after its motion
#    as the consolidation path (:func:`multiscale.shear_band.dem_source.consolidate`) is, and to a wall-stress
#    tolerance of 1e-4 instead of the cell's 5e-3: an advance holds the *committed* wall stress, so what each
#    step ends above it (within the tolerance, always on the same side) accumulates; at 5e-3 the held lateral
#    stress drifted 8.3 % over the demo's 70 steps (to -114 kPa), at 1e-4 0.13 %, for 18 s of DEM CPU
#    instead of 12 s (seed 1).
#    Per step: accumulated log strains, Love-Weber stresses, the DP friction the coupled law takes from a cell
#    stress in independent mode (``mu``), total and plastic dilatancy;
#  * :func:`critical_friction`: its critical-state DP friction eta_cv, the mean of mu - beta over the last
#    third (as :func:`multiscale.coupling.triaxial.critical_friction_from` for the triaxial DNS) with the
#    *plastic* dilatancy, the beta the stress-dilatancy law adds to eta_cv (``eta = eta_cv + beta``, beta of
#    the cells' probes with the elastic part removed). In this plane-strain test the mean stress changes
#    throughout (sigma_zz follows the axial stress), so the elastic volume change is not negligible even late
#    in the test: the triaxial recipe's total beta gives an eta_cv about 0.1 off (0.81 against 0.72 for seed
#    1, whose stresses still rise; 0.55 against 0.65 for seed 2, which softens); both are recorded;
#  * :func:`fit_and_check`: the piecewise-linear hardening law (``multiscale.lab.hardening.fit_dp_hardening``:
#    friction and plastic dilatancy against eps_s) and its in-sample misfit, the fitted law driven along the
#    same plane-strain path by the material-point return map (:class:`multiscale.material_point.MaterialPoint`);
#  * :func:`run_band`: the band specimen of a scenario file with one parameter law in both regions.
#
#  SI units, tension positive; axial strain reported as shortening.
#: wall-stress tolerance of the element DNS's relaxation (the cells' default is 5e-3; module docstring)
DNS_STRESS_TOL = 1e-4


def plane_strain_dns(base_cell: Path, folder: Path, deps: float, steps: int, K: float, G: float, log=print) -> dict:
    """The plane-strain element test of a clone of ``base_cell`` (``steps`` axial increments ``deps`` < 0),
    cached in ``folder`` (``element_dns.csv``, ``element_dns.json``; the clone in ``folder/cell``).
    Returns the columns and ``_meta`` (DEM CPU and wall time, eta_cv, the lateral stress drift)."""
    from multiscale.coupling.upscaling import parameters_from_probe
    from multiscale.constitutive.tensors import to_mandel
    from multiscale.dem import measures as M
    from multiscale.dem.cell import DEMCell
    from multiscale.dem.stress_path import drive_path, fixed_increments, path_columns
    from multiscale.output import read_csv, write_csv
    folder = Path(folder)
    meta_path = folder / "element_dns.json"
    if meta_path.exists():
        dns = read_csv(folder / "element_dns.csv")
        dns["_meta"] = json.loads(meta_path.read_text())
        return dns
    shutil.rmtree(folder / "cell", ignore_errors=True)      # an interrupted attempt
    cell = DEMCell.load(base_cell).clone(folder / "cell")
    # relaxed committed steps, as consolidate(), to a tight tolerance (module docstring)
    cell.update_params(advance_skip_relax=False, stress_tol=DNS_STRESS_TOL)
    state0 = copy.deepcopy(cell.state)
    log(f"[element DNS] plane strain, {steps} x {deps:g} along y, x held at {state0['wall_stress'][0]:.6g} Pa ...")
    c = path_columns(drive_path(cell, fixed_increments([0.0, deps, 0.0], steps), (True, False, False)), state0)
    eps, sig, wall, sf, conv, cpu, wall_s = (c[k] for k in ("eps", "stress", "wall_stress", "solid_fraction",
                                                           "converged", "cpu_s", "wall_s"))
    s6 = to_mandel(sig)
    # the DP friction the coupled law gives a cell stress in independent mode (eta = q/p)
    mu, _ = parameters_from_probe("drucker_prager", s6, np.zeros(len(s6)))
    ev, es = M.vol_dev(eps)
    fr = M.friction(sig)
    d_eps, d_sig = np.diff(eps, axis=0), np.diff(sig, axis=0)
    bp = [np.nan]
    for de, ds in zip(d_eps, d_sig):
        evp, esp, _ = M.plastic_increments(de, ds, K, G)
        bp.append(evp / esp if esp > 0 else np.nan)
    cols = {"step": np.arange(steps + 1), "eps_xx": eps[:, 0], "eps_yy": eps[:, 1], "eps_zz": eps[:, 2],
            "eps_v": ev, "eps_s": es, "sig_xx": sig[:, 0, 0], "sig_yy": sig[:, 1, 1], "sig_zz": sig[:, 2, 2],
            "wall_xx": wall[:, 0], "wall_yy": wall[:, 1], "wall_zz": wall[:, 2], "p": fr["p"], "q": fr["q"],
            "stress_ratio": fr["stress_ratio"], "mu": mu, "beta": M.incremental_beta(eps),
            "beta_plastic": np.array(bp), "solid_fraction": sf, "converged": conv, "dem_cpu_s": cpu, "dem_wall_s": wall_s}
    write_csv(folder / "element_dns.csv", cols, [
        f"plane-strain element test of the consolidated DEM cell {base_cell} (a clone): x held at its committed "
        f"wall stress, y shortened by {deps:g} (log strain) per committed advance (relaxed), z zero strain",
        "SI, tension positive; eps_* accumulated log strains from the consolidated state; sig_* Love-Weber, "
        "wall_* wall stresses [Pa]; mu = q/p (the coupled law's DP friction in independent mode); beta = "
        "d eps_v/d eps_s of the step (total), beta_plastic with the elastic part removed (K, G of the run)",
        f"converged: the step's relaxation met the equilibrium criteria (wall stresses within {DNS_STRESS_TOL:g}); "
        "dem_cpu_s / dem_wall_s: CPU time of the step's LIGGGHTS process and its wall time [s]"])
    meta = {"base_cell": str(base_cell), "deps": deps, "steps": steps, "K": K, "G": G,
            "dem_cpu_s": float(np.sum(cpu)), "dem_wall_s": float(np.sum(wall_s)),
            "stress_tol": DNS_STRESS_TOL, "unconverged_steps": int(steps + 1 - sum(conv)),
            "lateral_drift": float(wall[-1, 0] / wall[0, 0] - 1.0)}
    meta["critical_friction"] = critical_friction(cols)
    meta["critical_friction_total_beta"] = critical_friction(cols, "beta")
    meta_path.write_text(json.dumps(meta, indent=1))
    log(f"[element DNS] DEM CPU {meta['dem_cpu_s']:.1f} s, peak mu {mu.max():.4f} at eps_yy "
        f"{eps[np.argmax(mu), 1]:.4f}, eta_cv {meta['critical_friction']:.4f} (with the total dilatancy "
        f"{meta['critical_friction_total_beta']:.4f}), lateral drift {100 * meta['lateral_drift']:.3f} %, "
        f"{meta['unconverged_steps']} unconverged steps")
    cols["_meta"] = meta
    return cols


def critical_friction(dns: dict, beta: str = "beta_plastic") -> float:
    """DP eta_cv of the element DNS: the mean of mu - ``dns[beta]`` over its last third (eq. 2.9), by
    :func:`multiscale.coupling.triaxial.critical_friction_from` along y (the axial axis here)."""
    from multiscale.coupling.triaxial import critical_friction_from
    return critical_friction_from({"eps_yy": dns["eps_yy"], "mu": dns["mu"], "beta": dns[beta]}, "drucker_prager",
                                  axis="y")


def fit_and_check(dns: dict, E: float, nu: float, K: float, G: float, folder: Path):
    """Fit the DP hardening law to ``dns``, drive it along the DNS's path, write ``fit.json``,
    ``fit_check.csv`` and ``fit.png``; returns ``(law, fit)`` (``fit["in_sample"]`` holds the misfit).

    Two misfits: the friction table against the DNS's q/p at the DNS's own eps_s (the fit alone), and the
    stress ratio of the material point against the DNS's along the axial strain (fit and continuum). The
    second is larger where DP's plane strain differs from the cell's: DP's circular cone puts the
    out-of-plane stress near the middle (seed 2 at 6 %: -235 kPa against the cell's -144 kPa), so the
    mean stress, the elastic compaction (K of the cell's small-strain probe) and hence the lateral strain
    differ and the point's eps_s lags the DNS's (by 0.01 at 6 %), delaying its softening."""
    from multiscale.constitutive.drucker_prager import DruckerPrager
    from multiscale.material_point import drive
    from multiscale.output import write_csv
    law, fit = fit_dp_hardening(dns, K, G)
    # in sample: the fitted law, one material point on the DNS's path (return map of the FE's DP model),
    # from the DNS's initial (consolidated) stress; material-point axes: x lateral (held), z axial, y the
    # zero-strain axis (the band's z)
    ea = -np.asarray(dns["eps_yy"])
    steps = len(ea) - 1
    h = drive(DruckerPrager(E, nu), law, "plane_strain", -float(dns["sig_xx"][0]), -float(ea[-1]), steps,
              initial_stress=[dns["sig_xx"][0], dns["sig_zz"][0], dns["sig_yy"][0]])
    ea_mp, sr, es_mp, s_out = -h["eps_zz"], h["stress_ratio"], h["eps_s"], h["sig_yy"]
    sr_fit = np.interp(ea, ea_mp, sr)
    diff = np.abs(sr_fit - dns["stress_ratio"])
    # the table alone, at the DNS's own deviatoric strains (no continuum: what the fit itself misses)
    table_diff = np.abs(np.interp(dns["eps_s"], fit["eps_s"], fit["friction"]) - dns["mu"])
    fit["in_sample"] = {"max_abs_stress_ratio_misfit": float(diff.max()),
                        "max_relative_misfit": float(diff.max() / np.max(dns["stress_ratio"])),
                        "at_axial_strain": float(ea[np.argmax(diff)]),
                        "mean_abs_stress_ratio_misfit": float(diff.mean()),
                        "max_friction_table_misfit": float(table_diff.max()),
                        "mean_friction_table_misfit": float(table_diff.mean()),
                        "peak_stress_ratio_dns": float(np.max(dns["stress_ratio"])),
                        "peak_stress_ratio_fit": float(np.max(sr))}
    fit.update(E=E, nu=nu, K=K, G=G, measure="eps_s", knots=0.005)
    (folder / "fit.json").write_text(json.dumps(fit, indent=1))
    write_csv(folder / "fit_check.csv", {"axial_strain": ea, "stress_ratio_dns": dns["stress_ratio"],
                                         "stress_ratio_fit": sr_fit, "eps_s_dns": dns["eps_s"],
                                         "eps_s_fit": np.interp(ea, ea_mp, es_mp), "sig_zz_dns": dns["sig_zz"],
                                         "sig_zz_fit": np.interp(ea, ea_mp, s_out)},
              ["in-sample check: the fitted DP hardening law on one material point along the element DNS's "
               "plane-strain path (lateral stress held, axial shortening, zero out-of-plane strain); stress ratio "
               "-I2/I1; axial_strain = -eps_yy of the DNS (shortening positive); eps_s deviatoric strain; "
               "sig_zz the out-of-plane stress [Pa] (the material point's y axis); *_fit interpolated at the DNS's "
               "axial strains"])
    _plot_fit(folder / "fit.png", dns, fit, ea, sr_fit)
    return law, fit


def _plot_fit(path, dns, fit, ea, sr_fit):
    from multiscale.output import pyplot
    plt = pyplot()
    fig, axs = plt.subplots(1, 3, figsize=(12, 3.6))
    es = dns["eps_s"]
    axs[0].plot(100 * es, dns["mu"], "k.", ms=4, label="element DNS: mu = q/p")
    axs[0].plot(100 * np.array(fit["eps_s"]), fit["friction"], "r-o", ms=3, label="fitted table")
    axs[0].set_ylabel("friction eta (DP)")
    mid = 100 * 0.5 * (es[1:] + es[:-1])
    axs[1].plot(mid, dns["beta_plastic"][1:], "k.", ms=4, label="element DNS: plastic d eps_v / d eps_s")
    axs[1].plot(mid, dns["beta"][1:], ".", color="0.6", ms=3, label="element DNS: total")
    axs[1].plot(100 * np.array(fit["eps_s"]), fit["dilatancy"], "r-o", ms=3, label="fitted table")
    axs[1].set_ylabel("dilatancy beta (DP)")
    for a in axs[:2]:
        a.set_xlabel("deviatoric strain eps_s [%]")
    axs[2].plot(100 * ea, dns["stress_ratio"], "k.", ms=4, label="element DNS")
    axs[2].plot(100 * ea, sr_fit, "r-", label="fitted law (material point)")
    axs[2].set_xlabel("axial strain [%]")
    axs[2].set_ylabel("stress ratio -I2/I1")
    axs[2].set_title(f"in sample: max misfit {fit['in_sample']['max_abs_stress_ratio_misfit']:.4f}", fontsize=9)
    for a in axs:
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle("DP hardening law fitted to the plane-strain element DNS of the band's consolidated cell", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_band(scenario: Path, law, E: float, nu: float):
    """The band specimen of ``scenario`` (its mesh, loads and control; first refinement) with ``law`` in both
    regions and elasticity E [Pa], nu: :func:`multiscale.shear_band.run.run_case` in this process."""
    from mpi4py import MPI
    from multiscale.scenario import load
    from multiscale.shear_band.mesh import band_mesh
    from multiscale.shear_band.run import run_case
    from multiscale.scenarios.shear_band import read_scenario
    sc = read_scenario(load(scenario))
    geom, refs, loading = sc.geometry, sc.refinements, sc.loading
    mesh, tags = band_mesh(MPI.COMM_WORLD, geom, refs[0])
    return run_case(mesh, tags, geom.width, geom.height, {1: law, 0: law}, loading, E=E, nu=nu,
                    lvdt_heights=geom.lvdt_heights())


def run_costs(run_dir: Path) -> dict:
    """What the run's summary.json says it cost: the DEM CPU and wall time of the load steps (the cells'
    preparation and consolidation, shared by variants with the same cell, excluded; given apart)."""
    summ = json.loads((run_dir / "summary.json").read_text())
    run = next(iter(summ["runs"].values()))
    base = summ.get("base_cell", {})
    return {"dem_cpu_s": run["dem_cpu_time_s"], "dem_wall_s": run["dem_wall_time_s"],
            "prepare_cpu_s": base.get("prepare_cpu_s", 0.0) + base.get("consolidation_cpu_s", 0.0),
            "cells_end": run["n_cells"], "band_cells_end": run["cells_per_region"]["band"],
            "dem_probes": run["dem_probes"], "steps": run["steps"], "peak_stress_ratio": run["peak_stress_ratio"],
            "peak_axial_strain": run["peak_axial_strain"], "final_axial_strain": run["final_axial_strain"],
            "stopped": run.get("stopped")}


def history(out: Path, name: str) -> dict:
    from multiscale.output import read_csv
    if name in ("tables", *IN_PROCESS):
        return read_csv(out / "runs" / name / "history.csv")
    return read_csv(next((out / "runs" / name / "run").glob("history_*_elements.csv")))


# -- error measures -----------------------------------------------------------------------------------
def errors(ref: dict, other: dict) -> dict:
    """The study's measures (module docstring): :func:`multiscale.curves.compare_curves` relative to
    the reference's peak, along the slip and along the axial strain, over the whole run and to its peak."""
    from multiscale.curves import compare_curves

    def err(along, upto=None):
        try:
            return compare_curves(ref, other, along, relative_to="peak", upto=upto)
        except ValueError:         # not monotone along ``along`` (a path-following run's axial strain)
            return {"max_relative_difference": float("nan"), "coverage": float("nan")}
    k = int(np.argmax(ref["stress_ratio"]))
    slip = err("band_slip")
    return {"error": slip["max_relative_difference"],
            "error_axial": err("axial_strain")["max_relative_difference"],
            "error_to_peak": err("band_slip", float(ref["band_slip"][k]))["max_relative_difference"],
            "error_axial_to_peak": err("axial_strain", float(ref["axial_strain"][k]))["max_relative_difference"],
            # the variant's slip at the common end over the reference's: below 1, the reference's last
            # records are compared with the variant's final state (held)
            "slip_compared": slip["coverage"]}


# -- outputs ------------------------------------------------------------------------------------------
def report(out: Path, recs: list[dict], against: str = REFERENCE):
    """The chart and tables of ``recs``, compared with ``against`` (the reference, or another finished
    variant: then the files are ``study_band_vs_<against>.*`` and the title says so)."""
    stem = "study_band" if against == REFERENCE else f"study_band_vs_{against}"
    from multiscale.output import pyplot, write_csv
    keys = ["name", "family", "n_particles", "steps", "cells_end", "band_cells_end", "dem_probes", "wall_s",
            "cpu_s", "dem_cpu_s", "prepare_cpu_s", "cost", "error", "error_axial", "error_to_peak", "error_axial_to_peak",
            "slip_compared", "peak_stress_ratio", "peak_axial_strain"]
    cols = {k: [r.get(k, float("nan")) for r in recs] for k in keys}
    cols = {k: (np.array(v, float) if all(isinstance(x, (int, float)) for x in v) else v) for k, v in cols.items()}
    write_csv(out / f"{stem}.csv", cols,
              ["speed against accuracy of the DEM shear band (demos/shear_band_dem.toml); SI; reference: "
               + ("one cell per band Gauss point" if against == REFERENCE else f"the variant {against}"), f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores; "
               "times indicative", "error = max |SR - SR_ref| / max SR_ref along the band slip; error_axial the same "
               "along the axial strain (both over both runs' records, the shorter curve's last value held); "
               "slip_compared = the variant's slip at the common end over the reference's; cost = DEM CPU / the "
               "reference's"])
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(10, 5.5))
    fams = sorted({r["family"] for r in recs})
    cmap = plt.get_cmap("tab10")
    pts = [r for r in recs if np.isfinite(r["error"]) and r["name"] not in (against, "tables", "gauss_perturbed")]
    placed = []
    for r in pts:
        c = cmap(fams.index(r["family"]) % 10)
        fitted = r["name"] in IN_PROCESS
        ax.plot(r["cost"], 100 * r["error"], "s" if fitted else "o", color=c, ms=8)
        near = sum(abs(np.log(r["cost"] / x)) < 0.15 and abs(np.log(r["error"] / y)) < 0.1 for x, y in placed)
        placed.append((r["cost"], r["error"]))
        ax.annotate(f"{r['name']}" + ("" if fitted else f" ({r['band_cells_end']})"), (r["cost"], 100 * r["error"]),
                    fontsize=7, xytext=(4, 3 - 9 * near), textcoords="offset points")
    front = pareto([(r["cost"], r["error"]) for r in pts])
    ax.plot([pts[i]["cost"] for i in front], [100 * pts[i]["error"] for i in front], "k--", lw=0.8,
            label="Pareto front")
    ax.add_patch(plt.Rectangle((0, 0), 0.25, 2.0, color="g", alpha=0.12, label="issue target (<= 1/4, <= 2 %)"))
    tab = next((r for r in recs if r["name"] == "tables"), None)
    if tab is not None and np.isfinite(tab["error"]):
        ax.axhline(100 * tab["error"], color="grey", ls=":", label=f"[tables] baseline ({100 * tab['error']:.0f} %)")
    floor = next((r for r in recs if r["name"] == "gauss_perturbed"), None)
    if floor is not None and np.isfinite(floor["error"]):
        ax.axhline(100 * floor["error"], color="k", ls="-.", lw=0.9,
                   label=f"reference repeatability ({100 * floor['error']:.1f} %: the reference\n"
                         f"rerun with increments x (1 + {PERTURBATION:g}))")
    for f in fams:
        if f not in ("reference", "baseline", "reference repeatability"):
            ax.plot([], [], "o", color=cmap(fams.index(f) % 10), label=f)
    if any(r["name"] == "dp_hardening" for r in pts):
        ax.plot([], [], "s", color=cmap(fams.index("baseline") % 10),
                label="DP hardening fitted to the element DNS\n(cost: that DNS, paid once)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("cost: DEM CPU time / one cell per Gauss point")
    ax.set_ylabel("max |SR - SR_ref| / max SR_ref along the band slip [%]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ref = next(r for r in recs if r["name"] == against)
    what = "16 Gauss-point cells" if against == REFERENCE else f"the variant {against}"
    ax.set_title(f"Shear band from DEM cells (reference: {what}, DEM CPU {ref['dem_cpu_s']:.0f} s);\n"
                 f"{platform.machine()} {os.cpu_count()} cores, Debian; absolute times indicative; (n) = band cells",
                 fontsize=8)
    fig.tight_layout()
    fig.savefig(out / f"{stem}.png", dpi=120)
    plt.close(fig)
    names = [pts[i]["name"] for i in front]
    lines = ["| variant | family | band cells (end) | steps | ends at | DEM CPU s | cost | error (slip) | slip reached "
             "| error (axial) | error to the peak (slip) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in recs:
        if r["name"] == "tables":
            lines.append(f"| tables | baseline | – | – | – | 0 | 0 | {100 * r['error']:.1f} % | "
                         f"{100 * r['slip_compared']:.0f} % | {100 * r['error_axial']:.1f} % | "
                         f"{100 * r['error_to_peak']:.1f} % |")
            continue
        end = f"{100 * r['final_axial_strain']:.2f} %" + (" (stopped)" if r.get("stopped") else "")
        fitted = r["name"] in IN_PROCESS
        lines.append(f"| {r['name']} | {r['family']} | {'–' if fitted else r['band_cells_end']} | {r['steps']} | {end} | "
                     f"{r['dem_cpu_s']:.0f}{' (DNS)' if fitted else ''} | {r['cost']:.2f}{' (once)' if fitted else ''} | "
                     f"{100 * r['error']:.2f} % | {100 * r['slip_compared']:.0f} % | {100 * r['error_axial']:.2f} % | "
                     f"{100 * r['error_to_peak']:.2f} % |")
    lines.append("\nBoth runs are compared up to the axial strain both reached (a run that stopped early: up to its "
                 "stop). Slip reached: the variant's slip there over the reference's; below 100 % the reference's "
                 "last records are compared with the variant's final state.")
    dp = next((r for r in recs if r["name"] == "dp_hardening"), None)
    if dp is not None:
        ins = dp["in_sample"]
        lines.append(f"dp_hardening: a Drucker-Prager hardening law ({dp['knots']} knots in eps_s) fitted to the "
                     "plane-strain element DNS of the consolidated cell, in both regions; its cost is that DNS's DEM "
                     f"CPU, paid once per material. Its friction table is within {ins['max_friction_table_misfit']:.3f} "
                     "of the DNS's q/p at the DNS's deviatoric strains; in sample (the fitted law on one material "
                     "point along the DNS's own path) its stress ratio is within "
                     f"{ins['max_abs_stress_ratio_misfit']:.4f} ({100 * ins['max_relative_misfit']:.1f} % of the peak; "
                     f"mean {ins['mean_abs_stress_ratio_misfit']:.4f}) of the DNS (runs/dp_hardening/fit.png); "
                     "the band itself is never fitted.")
    sd = next((r for r in recs if r["name"] == "stress_dilatancy"), None)
    if sd is not None:
        lines.append(f"stress_dilatancy: the demo (element mapping) with eta = eta_cv + beta, eta_cv = "
                     f"{sd['overrides']['material.critical_friction']:.4f} from the same element DNS.")
    if floor is not None:
        lines.append(f"gauss_perturbed: the reference rerun with every increment x (1 + {PERTURBATION:g}); its error "
                     f"({100 * floor['error']:.2f} % along the slip, {100 * floor['error_axial']:.2f} % along the "
                     "axial strain) is how far the reference repeats itself: no variant can be judged closer.")
    lines.append(f"Pareto front (error along the slip against DEM cost): {' -> '.join(names)}.")
    met = [r["name"] for r in pts if r["cost"] <= 0.25 and r["error"] <= 0.02]
    lines.append(f"Within the issue's target (cost <= 1/4, error <= 2 %): {', '.join(met) if met else 'none'}.")
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return names


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "study_band")
    ap.add_argument("--only", default="", help="comma-separated variant names (default: all but "
                                               f"{', '.join(OPTIONAL)}); the reference (or --against) runs first")
    ap.add_argument("--seed", type=int, default=None, help="packing seed of every variant (default: the demo's)")
    ap.add_argument("--against", default=REFERENCE,
                    help="compare with this finished variant instead of the reference, without running the reference "
                         "(e.g. element while the reference runs); writes study_band_vs_NAME.{csv,png,md}")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    if a.seed is not None:
        COMMON["dem.seed"] = a.seed
    names = [n for n in (a.only.split(",") if a.only else [v for v in VARIANTS if v not in OPTIONAL]) if n]
    for n in names:
        if n not in VARIANTS:
            ap.error(f"unknown variant {n!r}; known: {', '.join(VARIANTS)}")
    ref_name = a.against
    if ref_name not in VARIANTS or ref_name in IN_PROCESS:
        ap.error(f"--against: unknown or unsuitable variant {ref_name!r}")
    names = [ref_name] + [n for n in names if n != ref_name]
    log = lambda s: print(s, flush=True)      # noqa: E731
    for n in names:
        rec = run_dp_hardening(a.out, log) if n in IN_PROCESS else run_variant(n, a.out, log)
        if rec:
            log(f"[study_band] {n}: DEM CPU {rec['dem_cpu_s']:.0f} s, wall {rec['wall_s']:.0f} s, "
                f"band cells {rec['band_cells_end']}")
    if not (a.out / "runs" / ref_name / "result.json").exists():
        log(f"[study_band] {ref_name} did not run; nothing to compare")
        return 1
    ref = history(a.out, ref_name)
    ref_cpu = run_costs(a.out / "runs" / ref_name / "run")["dem_cpu_s"]
    recs = []
    for n in list(VARIANTS) + ["tables"]:
        if n == "tables":
            if not (a.out / "runs" / "tables" / "history.csv").exists():
                continue
            rec = {"name": "tables", "family": "baseline", "cost": 0.0, "dem_cpu_s": 0.0}
        else:
            p = a.out / "runs" / n / "result.json"
            if not p.exists():
                continue
            rec = json.loads(p.read_text())
            if n not in IN_PROCESS:
                rec.update(run_costs(a.out / "runs" / n / "run"))
            rec["cost"] = rec["dem_cpu_s"] / ref_cpu
        rec.update(errors(ref, history(a.out, n)))
        recs.append(rec)
    report(a.out, recs, ref_name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
