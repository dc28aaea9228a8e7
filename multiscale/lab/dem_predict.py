"""Coupled predictions of lab tests with a calibrated DEM cell (``multiscale dem-predict``).

Takes the output of ``multiscale dem-calibrate`` (its ``calibration.json``, whose ``cell_params`` are the
calibrated cell's full :class:`multiscale.dem.params.DEMParams`, or its ``cell.toml``, the ``[cell]``
table; or the folder that holds them) and, for every lab test given, runs the coupled triaxial scenario
(kind ``dem_multiscale_triaxial``, :mod:`multiscale.scenarios.dem_multiscale_triaxial`) on the test's
path: a fresh cell with the calibrated grains prepared at the test's confining stress, its DEM DNS of
the whole test and the coupled run (one mode, default ``stress_dilatancy`` with a Matsuoka-Nakai material
point). The path comes from the test file (:func:`multiscale.lab.data.read_test`: an axial strain that
ends negative in the lab's convention is a triaxial extension, run as ``path = "extension"``: z
stretched, radial stress held), the axial strain from the test's last point, the step count from
``step`` (axial strain per coupled step).

Measured against each test: the RMS of sigma1/sigma3 (coupled and DNS; :func:`rms_stress_ratio` of
:mod:`multiscale.lab.dem_calibrate`, over the test's points within the run's axial range, and up to
``upto`` if given, e.g. 0.08 where the extension test necks) and the largest difference
(:func:`multiscale.curves.max_difference`). sigma1/sigma3 of the coupled run comes from its continuum
stress (``sig_zz`` over the mean of ``sig_xx``, ``sig_yy``; inverted in extension, where sigma1 is
radial), that of the DNS from its wall stresses, as a lab cell measures it
(:func:`multiscale.lab.dem_calibrate.curve_of_history`).

Writes, in ``OUT/``: ``setup.json``; per test ``OUT/<test name>/scenario.toml`` (the scenario that ran:
``multiscale run`` takes it), ``run/`` (its output folder), ``curves.csv`` and ``curves.png`` (the test,
the DNS and the coupled run at the test's axial strains); over all tests ``rms.csv`` and
``prediction.png`` beside it, and ``summary.json``. SI units; the curves in the lab's magnitudes
(axial strain |eps_zz|, sigma1/sigma3 >= 1) with eps_v tension positive (dilation positive), as every
header says. Resumable: ``resume=True`` continues each test's scenario in its ``run/`` folder (a
finished preparation, DNS and coupled run are reused); another setup in the same ``OUT`` is refused.
Tests at the same confining stress share one preparation: a later test's ``run/prepared`` is a clone of
the first one's (the preparation is deterministic for given grains and seed), so its
``prepare_wall_time_s`` is 0 and ``prepared_cell_shared_with`` names the source.
"""
from __future__ import annotations

import json
import math
import time
import tomllib
from pathlib import Path

import numpy as np

from ..errors import ParameterError
from .data import read_test
from .dem_calibrate import Curve, curve_of_history, curve_of_test, rms_stress_ratio

#: the lateral servo gain of the coupled runs by default: the calibrated grains (E = 5.5 GPa) made the
#: default kp = 10 chatter in the first coupled step of TC 200 (chatter index 0.83 > 0.5); 2.5 ran it
#: (docs/lab.md)
DEFAULT_KP = 2.5
MODES = ("stress_dilatancy", "independent")


class PredictionError(ParameterError):
    """Bad input to ``dem-predict`` (the message says what to change)."""


def read_cell(source) -> tuple[dict, int, str]:
    """``(cell settings, seed, what)`` of a dem-calibrate output: ``calibration.json`` (its
    ``cell_params`` and ``setup.seed``), ``cell.toml`` (its ``[cell]`` table, seed 1) or a folder holding
    either (calibration.json first). PredictionError naming the file otherwise."""
    p = Path(source)
    if p.is_dir():
        for name in ("calibration.json", "cell.toml"):
            if (p / name).is_file():
                return read_cell(p / name)
        raise PredictionError(f"{p}: holds neither calibration.json nor cell.toml (a dem-calibrate output)")
    if not p.is_file():
        raise PredictionError(f"{p}: calibration not found (give dem-calibrate's calibration.json, its cell.toml "
                              "or its output folder)")
    if p.suffix == ".toml":
        try:
            d = tomllib.loads(p.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise PredictionError(f"{p}: not a TOML file: {e}") from None
        if not isinstance(d.get("cell"), dict):
            raise PredictionError(f"{p}: no [cell] table (dem-calibrate's cell.toml has one)")
        return dict(d["cell"]), 1, str(p)
    try:
        d = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise PredictionError(f"{p}: not a JSON file: {e}") from None
    if not isinstance(d, dict) or not isinstance(d.get("cell_params"), dict):
        raise PredictionError(f"{p}: no \"cell_params\" (dem-calibrate's calibration.json has them)")
    return dict(d["cell_params"]), int(d.get("setup", {}).get("seed", 1)), str(p)


def parse_test(spec: str) -> tuple[Path, float]:
    """``"FILE:PA"`` (the test file and its confining stress magnitude in Pa) -> (path, confining)."""
    path, sep, pa = str(spec).rpartition(":")
    try:
        c = float(pa)
    except ValueError:
        c = float("nan")
    if not sep or not path or not (math.isfinite(c) and c > 0):
        raise PredictionError(f"test {spec!r}: give FILE:PA, the test file and its confining stress in Pa "
                              "(e.g. TE_e604_s200.csv:2e5)")
    return Path(path), c


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def scenario_text(cell: dict, *, seed: int, confining: float, axial: float, steps: int, path: str, kp: float,
                  model: str, element: str, mode: str, title: str) -> str:
    """The ``dem_multiscale_triaxial`` scenario of one prediction (TOML text). The ``[cell]`` table holds
    the calibrated settings that differ from the DEMParams defaults (the rolling model always), the
    test's confining stress and the servo gain ``kp``."""
    from ..dem.params import DEMParams
    default = DEMParams().to_dict()
    keep = {k: v for k, v in cell.items() if k not in ("confining", "kp")
            and (k not in default or default[k] != v or k == "rolling_model")}
    lines = [f"# {title}", "# written by multiscale dem-predict; SI units (Pa, m/m), tension positive inside",
             'kind = "dem_multiscale_triaxial"', f"title = {_toml_value(title)}", f"seed = {int(seed)}", "",
             "[cell]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in keep.items()]
    lines += [f"kp = {kp!r}", f"confining = {confining!r}", "", "[test]", f"confining = {confining!r}",
              f"axial_strain = {axial!r}", f"steps = {int(steps)}", f"path = {_toml_value(path)}", "",
              "[continuum]", f"model = {_toml_value(model)}", f"element = {_toml_value(element)}", "",
              "[coupling]", f"modes = [{_toml_value(mode)}]", "workers = 1", ""]
    return "\n".join(lines)


def curve_of_coupled(h: dict, confining: float, extension: bool) -> Curve:
    """The lab-convention curve of a coupled history (tension positive columns ``eps_zz``, ``eps_v``,
    ``sig_xx``, ``sig_yy``, ``sig_zz``): axial = |eps_zz|, sigma1/sigma3 = sig_zz/sig_rr in compression,
    sig_rr/sig_zz in extension (sig_rr the mean of x and y; both negative), at least 1."""
    srr = 0.5 * (np.asarray(h["sig_xx"], float) + np.asarray(h["sig_yy"], float))
    szz = np.asarray(h["sig_zz"], float)
    sr = srr / szz if extension else szz / srr
    return Curve(np.abs(np.asarray(h["eps_zz"], float)), np.maximum(sr, 1.0), np.asarray(h["eps_v"], float),
                 float(confining))


def _strictly_increasing(c: Curve) -> Curve:
    """The records of ``c`` whose axial strain exceeds every earlier one (interpolation needs it)."""
    keep = np.concatenate([[True], c.axial[1:] > np.maximum.accumulate(c.axial)[:-1]])
    return Curve(c.axial[keep], c.sr[keep], c.eps_v[keep], c.confining)


def errors(test: Curve, run: Curve, upto: float | None = None) -> dict:
    """RMS and largest |difference| of sigma1/sigma3 (``rms_stress_ratio``, ``max_difference``) and RMS of
    eps_v [-] of ``run`` against ``test`` over the test's points within the run's axial range (and up to
    ``upto`` axial strain if given)."""
    from ..curves import max_difference
    t = test
    if upto is not None:
        m = t.axial <= upto + 1e-12
        t = Curve(t.axial[m], t.sr[m], t.eps_v[m], t.confining)
    m = t.axial <= run.axial[-1] + 1e-12
    ev = np.interp(t.axial[m], run.axial, run.eps_v) - t.eps_v[m]
    return {"rms_stress_ratio": rms_stress_ratio(t, run),
            "max_stress_ratio_difference": max_difference(run.axial, run.sr, t.axial[m], t.sr[m]),
            "rms_eps_v": float(np.sqrt(np.mean(ev ** 2))), "n_points": int(m.sum()),
            "axial_range": [float(t.axial[m][0]), float(t.axial[m][-1])]}


def predict(calibration, tests, out, *, step: float = 0.005, kp: float = DEFAULT_KP, model: str = "matsuoka_nakai",
            element: str = "point", mode: str = "stress_dilatancy", upto: float | None = None,
            n_particles: int | None = None, resume: bool = False, progress=print) -> dict:
    """Run the coupled prediction of every test of ``tests`` ((path, confining [Pa]) pairs) with the cell of
    ``calibration`` (:func:`read_cell`) in ``out`` (module doc). ``step``: axial strain per coupled step;
    ``kp``: the servo gain (:data:`DEFAULT_KP`); ``upto``: a second RMS up to this axial strain;
    ``n_particles``: override the calibrated cell's size. Returns the summary (also ``out/summary.json``)."""
    from ..output import write_summary
    out = Path(out)
    cell, seed, source = read_cell(calibration)
    if n_particles is not None:
        cell["n_particles"] = int(n_particles)
    _check_settings(step=step, kp=kp, model=model, mode=mode, element=element, upto=upto, tests=tests)
    plans = _plans(tests, cell, kp, source, step)
    setup = {"calibration": source, "cell": cell, "seed": seed, "kp": kp, "step": step, "model": model,
             "element": element, "mode": mode, "upto": upto, "tests": plans}
    sf = out / "setup.json"
    if sf.exists() and not resume:
        raise PredictionError(f"{out} holds a prediction already: continue it with --resume, or give another --out")
    if resume and not sf.exists():
        raise PredictionError(f"--resume: {out} holds no prediction (no setup.json); start it without --resume")
    if resume and json.loads(sf.read_text()) != json.loads(json.dumps(setup)):
        raise PredictionError(f"--resume: {out} was started with other settings ({sf}); resume with the same "
                              "command line, or give another --out")
    titles = _write_scenarios(out, plans, cell, seed=seed, source=source, kp=kp, model=model, element=element,
                              mode=mode)
    sf.write_text(json.dumps(setup, indent=1))
    say = (lambda m: progress(f"[dem-predict] {m}")) if progress else (lambda m: None)
    results = []
    prepared = {}       # confining -> the run folder whose prepared cell later tests at that stress share
    for k, (pl, title) in enumerate(zip(plans, titles), start=1):
        results.append(_run_test(out / pl["name"], pl, title, prepared, mode=mode, model=model, element=element,
                                 upto=upto, say=say, label=f"test {k}/{len(plans)}"))
    _write_rms(out, results, source, upto)
    summary = {"what": "coupled DEM predictions of lab tests with a calibrated cell (multiscale.lab.dem_predict)",
               "units": "SI (Pa, m/m, s); sr = sigma1/sigma3; eps_v tension positive (dilation positive); "
                        "axial strains as magnitudes |eps_zz|",
               "calibration": source, "setup": setup, "tests": results}
    write_summary(out / "summary.json", summary)
    return summary


def _check_settings(*, step, kp, model, mode, element, upto, tests) -> None:
    """Refuse bad prediction settings before any work, naming the setting and what it must be."""
    from ..materials import MODELS
    if not (isinstance(step, (int, float)) and 0 < step <= 0.05):
        raise PredictionError(f"step (axial strain per coupled step) must be in (0, 0.05], got {step!r}")
    if not (isinstance(kp, (int, float)) and math.isfinite(kp) and kp > 0):
        raise PredictionError(f"kp (servo gain) must be a positive number, got {kp!r}")
    if model not in MODELS:
        raise PredictionError(f"model must be one of {', '.join(sorted(MODELS))}, got {model!r}")
    if mode not in MODES:
        raise PredictionError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    if element not in ("point", "brick"):
        raise PredictionError(f"element must be point or brick, got {element!r}")
    if upto is not None and not (isinstance(upto, (int, float)) and upto > 0):
        raise PredictionError(f"upto (axial strain) must be positive, got {upto!r}")
    if not tests:
        raise PredictionError("no test to predict: give at least one FILE:PA")


def _plans(tests, cell: dict, kp: float, source: str, step: float) -> list[dict]:
    """One plan per test (name, file, confining stress [Pa], path, axial strain, steps); every test file read
    and the cell checked at every confining stress, so a bad file or cell stops before any run."""
    from ..dem.params import DEMParams
    plans = []
    for path, confining in tests:
        test = read_test(path, confining)               # LabDataError naming the file and row
        try:
            DEMParams.from_dict(dict(cell, confining=confining, kp=kp)).check()
        except (ParameterError, TypeError, ValueError) as e:
            raise PredictionError(f"{source}: the calibrated cell is refused: {e}") from None
        axial = float(f"{float(test.axial[-1]):.6g}")
        steps = max(int(round(axial / step)), 1)
        kind = "extension" if test.is_extension else "compression"
        name = test.name
        if any(p["name"] == name for p in plans):
            raise PredictionError(f"two tests named {name}: give each test once")
        plans.append({"name": name, "test": str(path), "confining": float(confining), "path": kind,
                      "axial_strain": axial, "steps": steps})
    return plans


def _write_scenarios(out: Path, plans: list, cell: dict, *, seed, source, kp, model, element, mode) -> list[str]:
    """Write every test's ``scenario.toml`` and read it with the kind's own reader before any DEM run (a key
    the kind refuses stops here, not after the first test's run). Returns the titles."""
    from ..runners import runner
    from ..scenario import load
    texts = []
    for pl in plans:
        title = (f"{pl['name']} predicted with the DEM cell of {Path(source).name} ({pl['path']}, "
                 f"{pl['confining']:g} Pa)")
        texts.append((title, scenario_text(cell, seed=seed, confining=pl["confining"], axial=pl["axial_strain"],
                                           steps=pl["steps"], path=pl["path"], kp=kp, model=model,
                                           element=element, mode=mode, title=title)))
    out.mkdir(parents=True, exist_ok=True)
    for pl, (_, text) in zip(plans, texts):
        (out / pl["name"]).mkdir(exist_ok=True)
        (out / pl["name"] / "scenario.toml").write_text(text)
        runner("dem_multiscale_triaxial")(load(out / pl["name"] / "scenario.toml"), out / pl["name"] / "run",
                                          resume=None, check_only=True)
    return [t for t, _ in texts]


def _run_test(d: Path, pl: dict, title: str, prepared: dict, *, mode, model, element, upto, say, label) -> dict:
    """Run (or resume) one test's coupled scenario in ``d/run`` (sharing the prepared cell of an earlier test at
    the same confining stress, recorded in ``prepared``), then write its ``curves.csv`` and ``curves.png``.
    Returns its result (errors of the coupled run and of the DNS against the test; ``_curves`` for the
    summary's figure)."""
    from ..output import pyplot, read_csv, write_csv
    from ..runners import runner
    from ..scenario import load
    scen = d / "scenario.toml"
    run = d / "run"
    shared = prepared.get(pl["confining"])
    if shared is not None and not run.exists():
        # the same grains at the same confining stress: the first such test's prepared cell (preparation
        # is deterministic, so this is the cell a new preparation would give, without its cost)
        from ..dem.cell import DEMCell
        DEMCell.load(shared / "prepared").clone(run / "prepared")
        (run / "prepared_from.txt").write_text(f"{shared / 'prepared'}\n")
        say(f"{pl['name']}: prepared cell shared with {shared}")
    again = run.exists()
    say(f"{label} {pl['name']}: coupled triaxial {pl['path']} at {pl['confining']:g} Pa to "
        f"{pl['axial_strain']:.4g} in {pl['steps']} steps ({'resumed' if again else 'new'} in {run})")
    t0 = time.perf_counter()
    s = runner("dem_multiscale_triaxial")(load(scen), run, resume=run if again else None)
    wall = time.perf_counter() - t0
    prepared.setdefault(pl["confining"], run)
    ext = pl["path"] == "extension"
    lab = curve_of_test(read_test(pl["test"], pl["confining"]))
    dns = _strictly_increasing(curve_of_history(read_csv(run / "dns" / "history.csv"), pl["confining"],
                                                extension=ext))
    cpl = _strictly_increasing(curve_of_coupled(read_csv(run / mode / "history.csv"), pl["confining"], ext))
    res = {"name": pl["name"], "test": pl["test"], "path": pl["path"], "confining": pl["confining"],
           "axial_strain": pl["axial_strain"], "steps": pl["steps"], "scenario": str(scen), "run": str(run),
           "coupled": errors(lab, cpl), "dns": errors(lab, dns),
           "peak_stress_ratio": {"test": float(lab.sr.max()), "coupled": float(cpl.sr.max()),
                                 "dns": float(dns.sr.max())},
           "end_stress_ratio": {"test": float(lab.sr[-1]), "coupled": float(cpl.sr[-1]),
                                "dns": float(dns.sr[-1])},
           "prepared_cell_shared_with": ((run / "prepared_from.txt").read_text().strip()
                                         if (run / "prepared_from.txt").exists() else None),
           "wall_time_s": wall, "scenario_wall_time_s": s.get("wall_time_s"),
           "prepare_wall_time_s": s.get("prepare_wall_time_s"), "dns_wall_time_s": s["dns"]["wall_time_s"],
           "coupled_wall_time_s": s[mode]["wall_time_s"],
           "coupled_wall_time_per_step_s": s[mode]["wall_time_s"] / pl["steps"],
           "elastic": s["elastic"], "critical_friction": s["critical_friction"]}
    if upto is not None:
        res["coupled_upto"] = errors(lab, cpl, upto)
        res["dns_upto"] = errors(lab, dns, upto)
    cols = {"axial_strain": lab.axial, "test_sr": lab.sr, "test_eps_v": lab.eps_v}
    for tag, c in (("dns", dns), ("coupled", cpl)):
        cols[f"{tag}_sr"] = np.interp(lab.axial, c.axial, c.sr, right=np.nan)
        cols[f"{tag}_eps_v"] = np.interp(lab.axial, c.axial, c.eps_v, right=np.nan)
    write_csv(d / "curves.csv", cols, [
        f"{title}: the lab test, the DEM DNS and the coupled run ({mode}, {model} {element}) at the test's "
        "axial strains", "units: SI (m/m); axial_strain = |eps_zz| (shortening in compression, stretching "
        "in extension); sr = sigma1/sigma3 (effective, >= 1; sigma1 radial in extension)",
        "eps_v = tr(eps), tension positive (dilation positive); nan beyond a run's end",
        f"RMS sr error: coupled {res['coupled']['rms_stress_ratio']:.4f}, "
        f"DNS {res['dns']['rms_stress_ratio']:.4f}"])
    _plot(pyplot(), d / "curves.png", [(pl["name"], lab, dns, cpl, res)])
    say(f"{pl['name']}: RMS sigma1/sigma3 coupled {res['coupled']['rms_stress_ratio']:.3f}, DNS "
        f"{res['dns']['rms_stress_ratio']:.3f} (run {wall:.0f} s, {res['coupled_wall_time_per_step_s']:.2f} "
        "s per coupled step)")
    res["_curves"] = (lab, dns, cpl)
    return res


def _write_rms(out: Path, results: list, source: str, upto) -> None:
    """``rms.csv`` (one row per test) and ``prediction.png`` (all tests); drops the results' ``_curves``."""
    from ..output import pyplot, write_csv
    rows = {"test": [r["name"] for r in results], "confining": [r["confining"] for r in results],
            "rms_sr_coupled": [r["coupled"]["rms_stress_ratio"] for r in results],
            "rms_sr_dns": [r["dns"]["rms_stress_ratio"] for r in results],
            "max_sr_difference_coupled": [r["coupled"]["max_stress_ratio_difference"] for r in results],
            "rms_eps_v_coupled": [r["coupled"]["rms_eps_v"] for r in results],
            "rms_eps_v_dns": [r["dns"]["rms_eps_v"] for r in results]}
    if upto is not None:
        rows["rms_sr_coupled_upto"] = [r["coupled_upto"]["rms_stress_ratio"] for r in results]
        rows["rms_sr_dns_upto"] = [r["dns_upto"]["rms_stress_ratio"] for r in results]
    write_csv(out / "rms.csv", {k: np.asarray(v, dtype=object if k == "test" else float) for k, v in rows.items()}, [
        f"coupled DEM predictions (multiscale dem-predict) with the cell of {source}",
        "units: SI (Pa); sr = sigma1/sigma3; eps_v tension positive (dilation positive), RMS in m/m",
        f"upto = {upto!r} (the *_upto columns: the test's points up to that axial strain)"])
    _plot(pyplot(), out / "prediction.png", [(r["name"], *r["_curves"], r) for r in results])
    for r in results:
        del r["_curves"]


def _plot(plt, path: Path, panels):
    """sigma1/sigma3 and eps_v against axial strain: one column per (name, test, dns, coupled, result)."""
    n = len(panels)
    fig, axs = plt.subplots(2, n, figsize=(4.6 * n, 6.4), squeeze=False)
    for j, (name, lab, dns, cpl, res) in enumerate(panels):
        a, b = axs[0, j], axs[1, j]
        a.plot(100 * lab.axial, lab.sr, "ko", ms=2.5, label=f"test {name}")
        a.plot(100 * dns.axial, dns.sr, "-", color="0.5", label=f"DEM DNS (RMS {res['dns']['rms_stress_ratio']:.2f})")
        a.plot(100 * cpl.axial, cpl.sr, "r-", label=f"coupled (RMS {res['coupled']['rms_stress_ratio']:.2f})")
        b.plot(100 * lab.axial, 100 * lab.eps_v, "ko", ms=2.5)
        b.plot(100 * dns.axial, 100 * dns.eps_v, "-", color="0.5")
        b.plot(100 * cpl.axial, 100 * cpl.eps_v, "r-")
        a.set_title(f"{name} ({res['path']}, {res['confining'] / 1e3:g} kPa)", fontsize=9)
        a.set_ylabel(r"$\sigma_1/\sigma_3$")
        b.set_ylabel(r"$\varepsilon_v$ [%] (dilation +)")
        for ax in (a, b):
            ax.set_xlabel("axial strain |eps_zz| [%]")
            ax.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
