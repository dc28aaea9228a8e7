"""Speed against accuracy of the multiscale triaxial element (issue 7, part 1): one chart.

Every variant is a drained triaxial compression test (paper section 5.2: one 8-node brick, Drucker-Prager,
confining 100 kPa, 10 % axial strain) whose error is measured against one reference, the DEM direct numerical
simulation (DNS) of a 1000-grain specimen, and whose cost is measured on this machine. The variants trade one
for the other along the axes a user can turn:

* cell size N (300, 500, 1000, 2000 grains; cells other than 1000 are their own packings, so their error
  includes the specimen-to-cell difference a user would get by modelling a specimen with a smaller cell);
* probe strain increment (``probe_scale`` x the converged increment);
* load-step size (10 ... 100 steps);
* cell mapping on the brick: one shared cell (the exact choice, homogeneous test) against one per Gauss point;
* cell boundary: rigid servo walls (default) and, when available, the periodic cell;
* relaxation of the cell after each motion (old default) against none once in equilibrium (default), and
  the relaxation chunk (``relax_fraction``; ``demo_settings`` is the shipped demo: 25 steps, 0.25);
* independent against stress-dilatancy mode;
* the inertial number of the cells' motions (2.5e-4 default, 5e-4, 1e-3: the strain rate, the cost knob DEM
  users turn first) and the engine (library default against one ``liggghts`` process per deck);
* the baseline a user would otherwise pick: a phenomenological Drucker-Prager hardening law (friction and
  plastic dilatancy as piecewise-linear functions of the deviatoric strain) fitted to the DNS. In-sample its
  error is small by construction, so it is also run *out of sample*: fitted at 100 kPa, predicting a DNS at
  200 kPa, beside the multiscale model at 200 kPa (which needs no refit).

Error measures (the issue-5 ones, up to 10 % axial strain): ``max |stress ratio - DNS|`` (-I2/I1) and
``max |eps_v - DNS| / max |eps_v,DNS|``. Cost: wall time and CPU time (Python + LIGGGHTS children) of the run,
excluding the one-off preparation of the packing (shared with the DNS). Each variant runs in its own process
so its CPU time is its own; the study resumes (finished variants are skipped).

    .venv/bin/python benchmarks/study_speed_accuracy.py --out results/speed_accuracy          # ~25 min
    .venv/bin/python benchmarks/study_speed_accuracy.py --out results/speed_accuracy --only default,steps_10

Writes ``speed_accuracy.csv``, ``speed_accuracy.png`` (error against cost, Pareto front marked),
``speed_accuracy.md`` (the table for docs/performance.md) and prints the table and the Pareto front.
SI units; tension positive inside, axial strain reported as shortening.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

CONFINING = 1e5
AXIAL = 0.10

#: name -> (family, options); options override DEFAULT
DEFAULT = {"n": 1000, "steps": 50, "probe_scale": 1.0, "mode": "independent", "mapping": "region",
           "boundary": "walls", "relax": False, "relax_fraction": 1.0, "confining": CONFINING,
           "model": "multiscale", "inertial": 2.5e-4, "engine": "library"}
VARIANTS = {
    "default": ("default", {}),
    "demo_settings": ("default", {"steps": 25, "relax_fraction": 0.25}),   # demos/dem_triaxial_multiscale.toml
    "steps_10": ("load-step size", {"steps": 10}),
    "steps_25": ("load-step size", {"steps": 25}),
    "steps_100": ("load-step size", {"steps": 100}),
    "steps_100_probe_4": ("load-step size", {"steps": 100, "probe_scale": 4.0}),
    "probe_0.5": ("probe increment", {"probe_scale": 0.5}),
    "probe_2": ("probe increment", {"probe_scale": 2.0}),
    "n_300": ("cell size", {"n": 300}),
    "n_500": ("cell size", {"n": 500}),
    "n_2000": ("cell size", {"n": 2000}),
    "stress_dilatancy": ("mode", {"mode": "stress_dilatancy"}),
    "gauss_cells": ("mapping", {"mapping": "gauss"}),
    "relaxed": ("relaxation", {"relax": True}),
    "periodic": ("boundary", {"boundary": "periodic"}),
    "dp_hardening": ("baseline", {"model": "dp_hardening"}),
    # the cost knob DEM users turn first: the strain rate of the cells' motions, as an inertial number
    # (the DNS reference stays at 2.5e-4; DEMCell refuses I > 1e-3), and the engine that runs the decks
    "inertial_5e-4": ("inertial number", {"inertial": 5e-4}),
    "inertial_1e-3": ("inertial number", {"inertial": 1e-3}),
    "engine_process": ("engine", {"engine": "process"}),
    "inertial_5e-4_process": ("engine", {"inertial": 5e-4, "engine": "process"}),
    "inertial_1e-3_process": ("engine", {"inertial": 1e-3, "engine": "process"}),
    "default_200kPa": ("out of sample", {"confining": 2e5}),
    "dp_hardening_200kPa": ("out of sample", {"model": "dp_hardening", "confining": 2e5}),
}


def _options(name):
    fam, o = VARIANTS[name]
    d = dict(DEFAULT)
    d.update(o)
    return fam, d


def _dem_params(n, boundary, relax, confining, relax_fraction=1.0):
    from multiscale.dem.params import DEMParams
    p = DEMParams(n_particles=n, confining=confining, relax_fraction=relax_fraction)
    p.advance_skip_relax = not relax
    p.probe_skip_relax = not relax
    if boundary != "walls":
        if not hasattr(p, "boundary"):
            raise SystemExit(f"this build has no DEM cell boundary {boundary!r}")
        p.boundary = boundary
    return p


def reference(out: Path, confining: float, n=1000, boundary="walls"):
    """Prepared cell, elastic moduli and DNS at ``confining`` (cached in ``out/ref_*``)."""
    from multiscale.coupling.triaxial import elastic_probe
    from multiscale.dem.cell import DEMCell
    from multiscale.output import read_csv
    d = out / f"ref_{boundary}_n{n}_p{confining / 1e3:g}kPa"
    info = d / "info.json"
    if info.exists():
        meta = json.loads(info.read_text())
        cell = DEMCell.load(d / "prepared")
        return cell, meta, read_csv(d / "dns.csv") if (d / "dns.csv").exists() else None
    d.mkdir(parents=True, exist_ok=True)
    p = _dem_params(n, boundary, False, confining)
    t0 = time.perf_counter()
    cell = DEMCell.open(d / "prepared", p, seed=1)
    K, G = elastic_probe(cell)
    meta = {"K": K, "G": G, "prepare_wall_s": time.perf_counter() - t0}
    dns = None
    if n == 1000 and boundary == "walls":      # the reference DNS of the study
        c0 = _cpu()
        t0 = time.perf_counter()
        c = cell.clone(d / "dns_cell")
        c.triaxial(AXIAL, confining=confining, n_records=100, history=d / "dns.csv")
        meta.update(dns_wall_s=time.perf_counter() - t0, dns_cpu_s=_cpu() - c0)
        dns = read_csv(d / "dns.csv")
    info.write_text(json.dumps(meta))
    return cell, meta, dns


from multiscale.clock import cpu_s as _cpu  # noqa: E402  (this process + its LIGGGHTS children and workers)
from multiscale.lab.hardening import fit_dp_hardening  # noqa: E402
from multiscale.pareto import front as pareto  # noqa: E402


def run_one(name: str, out: Path) -> dict:
    """Run variant ``name`` (in this process) and return its result record."""
    from multiscale.constitutive.drucker_prager import DruckerPrager
    from multiscale.constitutive.elasticity import Elasticity
    from multiscale.coupling.law import CellLawConfig, DEMCellLaw
    from multiscale.coupling.steppers import triaxial_brick
    from multiscale.coupling.triaxial import compare, critical_friction_from, run_coupled
    fam, o = _options(name)
    conf = o["confining"]
    _, ref_meta, dns = reference(out, conf)          # the DNS this variant is compared with
    _, ref100, dns100 = reference(out, CONFINING)
    d = out / "runs" / name
    d.mkdir(parents=True, exist_ok=True)
    if o["model"] == "dp_hardening":
        law, fit = fit_dp_hardening(dns100, ref100["K"], ref100["G"])
        K, G = ref100["K"], ref100["G"]
        (d / "fit.json").write_text(json.dumps(fit))
        cells = None
    else:
        base, meta, _ = reference(out, conf, o["n"], o["boundary"])
        K, G = meta["K"], meta["G"]
    el = Elasticity.from_bulk_shear(K, G)
    model = DruckerPrager(el.E, el.nu, allow_dilatancy_above_friction=True)
    stepper = triaxial_brick(model, conf, -AXIAL, o["steps"])
    c0, t0 = _cpu(), time.perf_counter()
    if o["model"] == "multiscale":
        from multiscale.dem import engine
        engine.configure(o["engine"])               # read when the clones below are made
        p = _dem_params(o["n"], o["boundary"], o["relax"], conf, o["relax_fraction"])
        n_cells = 1 if o["mapping"] == "region" else stepper.n_points
        cells = []
        for i in range(n_cells):
            c = base.clone(d / f"cell_{i}")
            # the relaxation switches and the motions' inertial number are run-time parameters of the
            # (cloned) cell
            c.update_params(advance_skip_relax=p.advance_skip_relax, probe_skip_relax=p.probe_skip_relax,
                            relax_fraction=p.relax_fraction, inertial_target=o["inertial"])
            cells.append(c)
        groups = [np.arange(stepper.n_points)] if n_cells == 1 else [np.array([i]) for i in range(n_cells)]
        crit = critical_friction_from(dns, "drucker_prager")
        cfg = CellLawConfig(model="drucker_prager", mode=o["mode"], critical_friction=crit, elastic=(K, G),
                            probe_scale=o["probe_scale"], workers=2 if n_cells > 1 else 1)
        law = DEMCellLaw(cfg, cells, groups, stepper.n_points)
        law.initial_from_probe([0.0, 0.0, -AXIAL / o["steps"]])
    h = run_coupled(stepper, law, o["steps"], d, "drucker_prager", label=name, progress=False, comments=())
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    e_sr, e_ev = compare(h, dns)
    rec = {"name": name, "family": fam, **o, "wall_s": wall, "cpu_s": cpu, "stress_ratio_error": e_sr,
           "eps_v_error_relative": e_ev, "dns_wall_s": ref_meta["dns_wall_s"], "dns_cpu_s": ref_meta["dns_cpu_s"],
           "n_cells": 0 if cells is None else len(cells)}
    (d / "result.json").write_text(json.dumps(rec, indent=1))
    return rec


def chart(out: Path, recs: list[dict]):
    from multiscale.output import pyplot, write_csv
    keys = ["name", "family", "n", "steps", "probe_scale", "mode", "mapping", "boundary", "relax", "confining",
            "model", "inertial", "engine", "n_cells", "wall_s", "cpu_s", "stress_ratio_error", "eps_v_error_relative", "dns_wall_s",
            "dns_cpu_s"]
    cols = {k: [r.get(k) for r in recs] for k in keys}
    cols = {k: (np.array(v, float) if all(isinstance(x, (int, float, bool, np.floating)) for x in v) else v)
            for k, v in cols.items()}
    write_csv(out / "speed_accuracy.csv", cols,
              ["speed against accuracy of the section 5.2 triaxial element; SI; errors up to 10 % axial strain",
               f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores; times indicative",
               "stress_ratio_error = max |-I2/I1 - DNS|; eps_v_error_relative = max |eps_v - DNS| / max |eps_v,DNS|"])
    plt = pyplot()
    fig, axs = plt.subplots(1, 2, figsize=(12, 5))
    fams = sorted({r["family"] for r in recs})
    cmap = plt.get_cmap("tab10")
    for ax, key, lab in ((axs[0], "stress_ratio_error", "max |stress ratio - DNS|"),
                         (axs[1], "eps_v_error_relative", "max |eps_v - DNS| / max |eps_v,DNS|")):
        ins = [r for r in recs if r["confining"] == CONFINING]
        for r in recs:
            c = cmap(fams.index(r["family"]) % 10)
            oos = r["confining"] != CONFINING
            ax.plot(r["cpu_s"], r[key], "o", mfc="none" if oos else c, mec=c, ms=8)
            ax.annotate(r["name"], (r["cpu_s"], r[key]), fontsize=7, xytext=(4, 3), textcoords="offset points")
        front = pareto([(r["cpu_s"], r[key]) for r in ins])
        ax.plot([ins[i]["cpu_s"] for i in front], [ins[i][key] for i in front], "k--", lw=0.8, label="Pareto front")
        dns_cpu = recs[0]["dns_cpu_s"]
        ax.axvline(dns_cpu, color="grey", ls=":", label=f"DNS cost ({dns_cpu:.0f} s)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("cost: CPU time [s] (Python + LIGGGHTS)")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3, which="both")
        for f in fams:
            ax.plot([], [], "o", color=cmap(fams.index(f) % 10), label=f)
        ax.plot([], [], "o", mfc="none", mec="k", label="200 kPa (out of sample)")
        ax.legend(fontsize=7)
    fig.suptitle(f"Triaxial element (N=1000 DNS reference, 100 kPa, 10 %): error against cost on "
                 f"{platform.machine()} {os.cpu_count()} cores, Debian; absolute times indicative", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "speed_accuracy.png", dpi=120)
    plt.close(fig)
    return {key: [ins[i]["name"] for i in pareto([(r["cpu_s"], r[key]) for r in ins])]
            for key in ("stress_ratio_error", "eps_v_error_relative")
            for ins in [[r for r in recs if r["confining"] == CONFINING]]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("results/speed_accuracy"))
    ap.add_argument("--only", default="", help="comma-separated variant names (default: all)")
    ap.add_argument("--one", default="", help=argparse.SUPPRESS)     # internal: run one variant here
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    if a.one:
        run_one(a.one, a.out)
        return 0
    names = [n for n in (a.only.split(",") if a.only else VARIANTS) if n]
    for n in names:
        if n not in VARIANTS:
            ap.error(f"unknown variant {n!r}; known: {', '.join(VARIANTS)}")
    reference(a.out, CONFINING)
    for n in names:
        res = a.out / "runs" / n / "result.json"
        if res.exists():
            continue
        print(f"[study] {n} ...", flush=True)
        r = subprocess.run([sys.executable, __file__, "--out", str(a.out), "--one", n], capture_output=True, text=True)
        if r.returncode:
            print(f"[study] {n} FAILED (rc {r.returncode}):\n{r.stderr[-1500:]}", flush=True)
            continue
        rec = json.loads(res.read_text())
        print(f"[study] {n}: cpu {rec['cpu_s']:.1f} s wall {rec['wall_s']:.1f} s  stress-ratio error "
              f"{rec['stress_ratio_error']:.4f}  eps_v error {rec['eps_v_error_relative']:.3f}", flush=True)
    recs = [json.loads((a.out / "runs" / n / "result.json").read_text()) for n in VARIANTS
            if (a.out / "runs" / n / "result.json").exists()]
    if not recs:
        return 1
    fronts = chart(a.out, recs)
    dns = recs[0]
    lines = ["| variant | family | cells | CPU s | wall s | CPU / DNS | max stress-ratio error | eps_v error |",
             "|---|---|---|---|---|---|---|---|"]
    for r in recs:
        lines.append(f"| {r['name']} | {r['family']} | {r['n_cells']} | {r['cpu_s']:.1f} | {r['wall_s']:.1f} | "
                     f"{r['cpu_s'] / r['dns_cpu_s']:.2f} | {r['stress_ratio_error']:.4f} | "
                     f"{100 * r['eps_v_error_relative']:.1f} % |")
    lines.append(f"\nDNS (100 kPa, 1000 grains): CPU {dns['dns_cpu_s']:.1f} s, wall {dns['dns_wall_s']:.1f} s.")
    for k, f in fronts.items():
        lines.append(f"Pareto front ({k}): {' -> '.join(f)}.")
    (a.out / "speed_accuracy.md").write_text("\n".join(lines) + "\n")
    print(f"\n{'variant':22s} {'cpu s':>7s} {'wall s':>7s} {'SR err':>8s} {'eps_v err':>9s}")
    for r in recs:
        print(f"{r['name']:22s} {r['cpu_s']:7.1f} {r['wall_s']:7.1f} {r['stress_ratio_error']:8.4f} "
              f"{r['eps_v_error_relative']:9.3f}")
    print(f"DNS (100 kPa): cpu {recs[0]['dns_cpu_s']:.1f} s, wall {recs[0]['dns_wall_s']:.1f} s")
    for k, f in fronts.items():
        print(f"Pareto front ({k}): {' -> '.join(f)}")
    (a.out / "pareto.json").write_text(json.dumps(fronts, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
