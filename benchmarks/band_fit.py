"""The DEM shear band's phenomenological baseline: a Drucker-Prager hardening law fitted to an element DNS.

Used by ``benchmarks/study_band.py`` (variants ``dp_hardening`` and ``stress_dilatancy``); see its docstring.

* :func:`element_dns`: the "DNS" of the band's material, a homogeneous plane-strain element test of the
  consolidated DEM cell the band's cells are cloned from (a clone of it): x (lateral) holds its committed
  wall stress, y (axial) is shortened by the demo's load step per step, z strain controlled with a zero
  increment; each step is a committed :meth:`multiscale.dem.cell.DEMCell.advance`, relaxed after its motion
  as the consolidation path (:func:`multiscale.shear_band.dem_source.consolidate`) is, and to a wall-stress
  tolerance of 1e-4 instead of the cell's 5e-3: an advance holds the *committed* wall stress, so what each
  step ends above it (within the tolerance, always on the same side) accumulates; at 5e-3 the held lateral
  stress drifted 8.3 % over the demo's 70 steps (to -114 kPa), at 1e-4 0.13 %, for 18 s of DEM CPU
  instead of 12 s (seed 1).
  Per step: accumulated log strains, Love-Weber stresses, the DP friction the coupled law takes from a cell
  stress in independent mode (``mu``), total and plastic dilatancy;
* :func:`critical_friction`: its critical-state DP friction eta_cv, the mean of mu - beta over the last
  third (as :func:`multiscale.coupling.triaxial.critical_friction_from` for the triaxial DNS) with the
  *plastic* dilatancy, the beta the stress-dilatancy law adds to eta_cv (``eta = eta_cv + beta``, beta of
  the cells' probes with the elastic part removed). In this plane-strain test the mean stress changes
  throughout (sigma_zz follows the axial stress), so the elastic volume change is not negligible even late
  in the test: the triaxial recipe's total beta gives an eta_cv about 0.1 off (0.81 against 0.72 for seed
  1, whose stresses still rise; 0.55 against 0.65 for seed 2, which softens); both are recorded;
* :func:`fit_and_check`: the piecewise-linear hardening law (``study_speed_accuracy.fit_dp_hardening``:
  friction and plastic dilatancy against eps_s) and its in-sample misfit, the fitted law driven along the
  same plane-strain path by the material-point return map (:class:`multiscale.material_point.MaterialPoint`);
* :func:`run_band`: the band specimen of a scenario file with one parameter law in both regions.

SI units, tension positive; axial strain reported as shortening.
"""
from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np

from study_speed_accuracy import fit_dp_hardening

#: wall-stress tolerance of the element DNS's relaxation (the cells' default is 5e-3; module docstring)
STRESS_TOL = 1e-4


def element_dns(base_cell: Path, folder: Path, deps: float, steps: int, K: float, G: float, log=print) -> dict:
    """The plane-strain element test of a clone of ``base_cell`` (``steps`` axial increments ``deps`` < 0),
    cached in ``folder`` (``element_dns.csv``, ``element_dns.json``; the clone in ``folder/cell``).
    Returns the columns and ``_meta`` (DEM CPU and wall time, eta_cv, the lateral stress drift)."""
    from multiscale.coupling.upscaling import parameters_from_probe
    from multiscale.constitutive.tensors import to_mandel
    from multiscale.dem import measures as M
    from multiscale.dem.cell import DEMCell
    from multiscale.output import read_csv, write_csv
    from multiscale.clock import children_cpu_s
    folder = Path(folder)
    meta_path = folder / "element_dns.json"
    if meta_path.exists():
        dns = read_csv(folder / "element_dns.csv")
        dns["_meta"] = json.loads(meta_path.read_text())
        return dns
    shutil.rmtree(folder / "cell", ignore_errors=True)      # an interrupted attempt
    cell = DEMCell.load(base_cell).clone(folder / "cell")
    # relaxed committed steps, as consolidate(), to a tight tolerance (module docstring)
    cell.update_params(advance_skip_relax=False, stress_tol=STRESS_TOL)
    eps, sig, wall, sf, cpu, wall_s, conv = [np.zeros(3)], [np.array(cell.stress)], \
        [np.array(cell.state["wall_stress"], float)], [float(cell.state["record"]["solid_fraction"])], [0.0], [0.0], [1]
    log(f"[element DNS] plane strain, {steps} x {deps:g} along y, x held at {wall[0][0]:.6g} Pa ...")
    for k in range(steps):
        c0, w0 = children_cpu_s(), time.perf_counter()
        rec = cell.advance([0.0, deps, 0.0], stress_controlled=(True, False, False))
        cpu.append(children_cpu_s() - c0)
        wall_s.append(time.perf_counter() - w0)
        eps.append(eps[-1] + np.asarray(rec["eps"], float))
        sig.append(np.asarray(rec["stress"], float))
        wall.append(np.asarray(rec["wall_stress"], float))
        sf.append(float(rec["solid_fraction"]))
        conv.append(int(rec["converged"]))
    eps, sig, wall = np.array(eps), np.array(sig), np.array(wall)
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
            "beta_plastic": np.array(bp), "solid_fraction": np.array(sf), "converged": np.array(conv), "dem_cpu_s": np.array(cpu),
            "dem_wall_s": np.array(wall_s)}
    write_csv(folder / "element_dns.csv", cols, [
        f"plane-strain element test of the consolidated DEM cell {base_cell} (a clone): x held at its committed "
        f"wall stress, y shortened by {deps:g} (log strain) per committed advance (relaxed), z zero strain",
        "SI, tension positive; eps_* accumulated log strains from the consolidated state; sig_* Love-Weber, "
        "wall_* wall stresses [Pa]; mu = q/p (the coupled law's DP friction in independent mode); beta = "
        "d eps_v/d eps_s of the step (total), beta_plastic with the elastic part removed (K, G of the run)",
        f"converged: the step's relaxation met the equilibrium criteria (wall stresses within {STRESS_TOL:g}); "
        "dem_cpu_s / dem_wall_s: CPU time of the step's LIGGGHTS process and its wall time [s]"])
    meta = {"base_cell": str(base_cell), "deps": deps, "steps": steps, "K": K, "G": G,
            "dem_cpu_s": float(np.sum(cpu)), "dem_wall_s": float(np.sum(wall_s)),
            "stress_tol": STRESS_TOL, "unconverged_steps": int(steps + 1 - sum(conv)),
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
    :func:`multiscale.coupling.triaxial.critical_friction_from` (whose axial axis is z; here it is y)."""
    from multiscale.coupling.triaxial import critical_friction_from
    return critical_friction_from({"eps_zz": dns["eps_yy"], "mu": dns["mu"], "beta": dns[beta]}, "drucker_prager")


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
    _plot(folder / "fit.png", dns, fit, ea, sr_fit)
    return law, fit


def _plot(path, dns, fit, ea, sr_fit):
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
    from multiscale.shear_band.scenario import _read
    r = _read(load(scenario))
    geom, refs, loading = r[1], r[2], r[7]
    mesh, tags = band_mesh(MPI.COMM_WORLD, geom, refs[0])
    return run_case(mesh, tags, geom.width, geom.height, {1: law, 0: law}, loading, E=E, nu=nu,
                    lvdt_heights=geom.lvdt_heights())
