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
* the phenomenological baseline a user would otherwise pick: the ``[tables]`` run of the same scenario,
  friction and dilatancy tables of the global axial strain (the ILLUSTRATIVE tables shipped with the
  demo, *not* fitted to these cells; its error says how far an unfitted hardening law is, not how good a
  fitted one could be).

Error (global response): the stress ratio -I2/I1 of the specimen's average stress, compared along the
**band slip** (the relative tangential displacement across the band, m; strictly increasing in every run,
including the post-peak drop, which is nearly vertical against the axial strain: a drop one step early or
late there is a large vertical difference at the same axial strain but a small one at the same slip):

    error = max over the reference's records of |SR(slip) - SR_ref(slip)| / max SR_ref

with the variant interpolated linearly in slip over the common range. The same measure along the nominal
axial strain is printed beside it (``error_axial``), and both up to the peak only (``*_to_peak``).
Cost: the CPU time of every LIGGGHTS process of the run's load steps (``runs.*.dem_cpu_time_s`` of its
summary.json; the cell's preparation and consolidation, paid once per packing, apart) relative to the
reference's; the whole run's CPU (FE, Python, preparation and the [tables] reference included) is also written.

    .venv/bin/python benchmarks/study_band.py --out results/study_band               # ~60 min CPU, ~45-60 min wall on 2 cores
    .venv/bin/python benchmarks/study_band.py --out results/study_band --only element,adaptive_0.1
    .venv/bin/python benchmarks/study_band.py --out results/study_band_seed2 --seed 2 --only adaptive_0.1

Writes ``study_band.csv``, ``study_band.png`` (error against DEM cost, Pareto front marked, the issue's
target box), ``study_band.md`` (the table for docs/performance.md) and prints both. Finished variants are
skipped (delete ``runs/NAME`` to rerun one). The packing is prepared once (by the reference run) and every
variant with the same cell size starts from that prepared cell. SI units, tension positive inside; axial
strain reported as shortening.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from study_speed_accuracy import pareto  # noqa: E402  (the triaxial element's chart: same front rule)

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "demos" / "shear_band_dem.toml"
REFERENCE = "gauss"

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
    "n_200": ("cell size", {"dem.cell.n_particles": 200}),
    "periodic": ("cell boundary", {"dem.cell.boundary": "periodic"}),
    "gauss_steps_140": ("reference refinement", {"dem.inside": "gauss", "loading.steps": 140}),
}
#: variants that are not run by default (their cost is that of several others together)
OPTIONAL = ("gauss_steps_140",)


# -- scenario files -----------------------------------------------------------------------------------
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} to TOML")


def dump_toml(d: dict, prefix: str = "") -> str:
    """TOML text of nested dicts of scalars and lists (what a scenario holds)."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, dict)]
    for k, v in d.items():
        if isinstance(v, dict):
            name = f"{prefix}{k}"
            lines += ["", f"[{name}]", dump_toml(v, name + ".")]
    return "\n".join(lines)


#: overrides applied to every variant (``--seed``: another packing of the same cell parameters)
COMMON: dict = {}


def variant_scenario(name: str, prepared: Path | None) -> dict:
    """The demo scenario with ``name``'s overrides; relative paths made absolute; ``prepared`` (a prepared
    cell of the same size, or None to prepare one)."""
    sc = tomllib.loads(SCENARIO.read_text())
    for key in ("inside", "outside"):
        sc["tables"][key] = str((SCENARIO.parent / sc["tables"][key]).resolve())
    for dotted, v in {**COMMON, **VARIANTS[name][1]}.items():
        *tables, key = dotted.split(".")
        t = sc
        for tt in tables:
            t = t.setdefault(tt, {})
        t[key] = v
    if prepared is not None:
        sc["dem"]["prepared"] = str(prepared)
    sc["title"] = f"{sc['title']} (study_band variant {name})"
    return sc


def n_particles(name: str) -> int:
    return int(variant_scenario(name, None)["dem"].get("cell", {}).get("n_particles", 400))


def cell_key(name: str) -> str:
    """Variants with the same key (their [dem.cell] table and seed) start from the same prepared cell."""
    dem = variant_scenario(name, None)["dem"]
    return json.dumps([dem.get("cell", {}), dem.get("seed", 0)], sort_keys=True)


# -- running ------------------------------------------------------------------------------------------
def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_variant(name: str, out: Path, log) -> dict | None:
    d = out / "runs" / name
    res = d / "result.json"
    if res.exists():
        return json.loads(res.read_text())
    n = n_particles(name)
    # the prepared cell of these cell parameters: the first finished run with them prepared it
    prepared = None
    for other in VARIANTS:
        base = out / "runs" / other / "run" / "cells" / "base"
        if other != name and (out / "runs" / other / "result.json").exists() and cell_key(other) == cell_key(name) \
                and (base / "cell.json").exists():
            prepared = base
            break
    sc = variant_scenario(name, prepared)
    d.mkdir(parents=True, exist_ok=True)
    (d / "scenario.toml").write_text(f"# written by benchmarks/study_band.py: variant {name}\n" + dump_toml(sc) + "\n")
    run_dir = d / "run"
    if run_dir.exists():       # an interrupted attempt: start it afresh
        import shutil
        shutil.rmtree(run_dir)
    log(f"[study_band] {name} ({VARIANTS[name][0]}) ...")
    c0, t0 = _children_cpu(), time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "multiscale", "run", str(d / "scenario.toml"), "--out", str(run_dir)],
                       capture_output=True, text=True, cwd=ROOT)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
    (d / "log.txt").write_text(r.stdout + r.stderr)
    if r.returncode:
        log(f"[study_band] {name} FAILED (rc {r.returncode}); see {d / 'log.txt'}:\n{r.stderr[-1500:]}")
        return None
    rec = {"name": name, "family": VARIANTS[name][0], "n_particles": n, "wall_s": wall, "cpu_s": cpu,
           "overrides": VARIANTS[name][1], "prepared_from": str(prepared) if prepared else None,
           **run_costs(run_dir)}
    res.write_text(json.dumps(rec, indent=1))
    # the phenomenological baseline comes with every run: the [tables] curve of the same mesh
    if not (out / "runs" / "tables").exists() and list(run_dir.glob("history_tables_*.csv")):
        (out / "runs" / "tables").mkdir(parents=True)
        t = next(run_dir.glob("history_tables_*.csv"))
        (out / "runs" / "tables" / "history.csv").write_bytes(t.read_bytes())
    return rec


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
    if name == "tables":
        return read_csv(out / "runs" / "tables" / "history.csv")
    return read_csv(next((out / "runs" / name / "run").glob("history_*_elements.csv")))


# -- error measures -----------------------------------------------------------------------------------
def curve_error(ref: dict, other: dict, along: str, upto: float | None = None) -> float:
    """max over ref's records (up to ``upto`` along ``along``) of |SR - SR_ref| / max SR_ref, ``other``
    interpolated linearly along ``along`` (which must increase strictly in both) over the common range."""
    a, b = np.asarray(ref[along], float), np.asarray(other[along], float)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(np.diff(a) > 0) and np.all(np.diff(b) > 0)):
        return float("nan")
    top = min(a[-1], b[-1]) if upto is None else min(a[-1], b[-1], upto)
    m = a <= top * (1 + 1e-12)
    r = np.asarray(ref["stress_ratio"], float)
    o = np.interp(a[m], b, np.asarray(other["stress_ratio"], float))
    return float(np.max(np.abs(o - r[m])) / np.max(r))


def errors(ref: dict, other: dict) -> dict:
    k = int(np.argmax(ref["stress_ratio"]))
    return {"error": curve_error(ref, other, "band_slip"),
            "error_axial": curve_error(ref, other, "axial_strain"),
            "error_to_peak": curve_error(ref, other, "band_slip", float(ref["band_slip"][k])),
            "error_axial_to_peak": curve_error(ref, other, "axial_strain", float(ref["axial_strain"][k]))}


# -- outputs ------------------------------------------------------------------------------------------
def report(out: Path, recs: list[dict]):
    from multiscale.output import pyplot, write_csv
    keys = ["name", "family", "n_particles", "steps", "cells_end", "band_cells_end", "dem_probes", "wall_s",
            "cpu_s", "dem_cpu_s", "prepare_cpu_s", "cost", "error", "error_axial", "error_to_peak", "error_axial_to_peak",
            "peak_stress_ratio", "peak_axial_strain"]
    cols = {k: [r.get(k, float("nan")) for r in recs] for k in keys}
    cols = {k: (np.array(v, float) if all(isinstance(x, (int, float)) for x in v) else v) for k, v in cols.items()}
    write_csv(out / "study_band.csv", cols,
              ["speed against accuracy of the DEM shear band (demos/shear_band_dem.toml); SI; reference: one cell "
               "per band Gauss point", f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores; "
               "times indicative", "error = max |SR - SR_ref| / max SR_ref along the band slip; error_axial the same "
               "along the axial strain; cost = DEM CPU / the reference's"])
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 5.5))
    fams = sorted({r["family"] for r in recs})
    cmap = plt.get_cmap("tab10")
    pts = [r for r in recs if np.isfinite(r["error"]) and r["name"] not in (REFERENCE, "tables")]
    for r in pts:
        c = cmap(fams.index(r["family"]) % 10)
        ax.plot(r["cost"], 100 * r["error"], "o", color=c, ms=8)
        ax.annotate(f"{r['name']} ({r['band_cells_end']})", (r["cost"], 100 * r["error"]), fontsize=7,
                    xytext=(4, 3), textcoords="offset points")
    front = pareto([(r["cost"], r["error"]) for r in pts])
    ax.plot([pts[i]["cost"] for i in front], [100 * pts[i]["error"] for i in front], "k--", lw=0.8,
            label="Pareto front")
    ax.add_patch(plt.Rectangle((0, 0), 0.25, 2.0, color="g", alpha=0.12, label="issue target (<= 1/4, <= 2 %)"))
    tab = next((r for r in recs if r["name"] == "tables"), None)
    if tab is not None and np.isfinite(tab["error"]):
        ax.axhline(100 * tab["error"], color="grey", ls=":", label=f"[tables] baseline ({100 * tab['error']:.0f} %)")
    for f in fams:
        if f not in ("reference", "baseline"):
            ax.plot([], [], "o", color=cmap(fams.index(f) % 10), label=f)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("cost: DEM CPU time / one cell per Gauss point")
    ax.set_ylabel("max |SR - SR_ref| / max SR_ref along the band slip [%]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ref = next(r for r in recs if r["name"] == REFERENCE)
    ax.set_title(f"Shear band from DEM cells (reference: 16 Gauss-point cells, DEM CPU {ref['dem_cpu_s']:.0f} s);\n"
                 f"{platform.machine()} {os.cpu_count()} cores, Debian; absolute times indicative; (n) = band cells",
                 fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "study_band.png", dpi=120)
    plt.close(fig)
    names = [pts[i]["name"] for i in front]
    lines = ["| variant | family | band cells (end) | steps | ends at | DEM CPU s | cost | error (slip) | error (axial) "
             "| error to the peak (slip) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in recs:
        if r["name"] == "tables":
            lines.append(f"| tables | baseline | – | – | – | 0 | 0 | {100 * r['error']:.1f} % | "
                         f"{100 * r['error_axial']:.1f} % | {100 * r['error_to_peak']:.1f} % |")
            continue
        end = f"{100 * r['final_axial_strain']:.2f} %" + (" (stopped)" if r.get("stopped") else "")
        lines.append(f"| {r['name']} | {r['family']} | {r['band_cells_end']} | {r['steps']} | {end} | {r['dem_cpu_s']:.0f} | "
                     f"{r['cost']:.2f} | {100 * r['error']:.2f} % | {100 * r['error_axial']:.2f} % | "
                     f"{100 * r['error_to_peak']:.2f} % |")
    lines.append("\nRuns that stopped early are compared over the range they share with the reference.")
    lines.append(f"Pareto front (error along the slip against DEM cost): {' -> '.join(names)}.")
    met = [r["name"] for r in pts if r["cost"] <= 0.25 and r["error"] <= 0.02]
    lines.append(f"Within the issue's target (cost <= 1/4, error <= 2 %): {', '.join(met) if met else 'none'}.")
    (out / "study_band.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return names


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "study_band")
    ap.add_argument("--only", default="", help="comma-separated variant names (default: all but "
                                               f"{', '.join(OPTIONAL)}); the reference always runs first")
    ap.add_argument("--seed", type=int, default=None, help="packing seed of every variant (default: the demo's)")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    if a.seed is not None:
        COMMON["dem.seed"] = a.seed
    names = [n for n in (a.only.split(",") if a.only else [v for v in VARIANTS if v not in OPTIONAL]) if n]
    for n in names:
        if n not in VARIANTS:
            ap.error(f"unknown variant {n!r}; known: {', '.join(VARIANTS)}")
    names = [REFERENCE] + [n for n in names if n != REFERENCE]
    log = lambda s: print(s, flush=True)      # noqa: E731
    for n in names:
        rec = run_variant(n, a.out, log)
        if rec:
            log(f"[study_band] {n}: DEM CPU {rec['dem_cpu_s']:.0f} s, wall {rec['wall_s']:.0f} s, "
                f"band cells {rec['band_cells_end']}")
    if not (a.out / "runs" / REFERENCE / "result.json").exists():
        log("[study_band] the reference did not run; nothing to compare")
        return 1
    ref = history(a.out, REFERENCE)
    ref_cpu = run_costs(a.out / "runs" / REFERENCE / "run")["dem_cpu_s"]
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
            rec.update(run_costs(a.out / "runs" / n / "run"))
            rec["cost"] = rec["dem_cpu_s"] / ref_cpu
        rec.update(errors(ref, history(a.out, n)))
        recs.append(rec)
    report(a.out, recs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
