"""Command line: ``multiscale run SCENARIO.toml [--out DIR] [--resume DIR]``, ``check SCENARIO.toml``,
``demos``, and the lab tools."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def _rank() -> int:
    try:
        from mpi4py import MPI
        return MPI.COMM_WORLD.rank
    except Exception:  # mpi4py missing: serial
        return 0


def _collective(fn):
    """Run ``fn`` on MPI rank 0 only; an expected failure there is raised on every rank (same message)."""
    try:
        from mpi4py import MPI
        comm = MPI.COMM_WORLD
    except Exception:  # mpi4py missing: serial
        comm = None
    if comm is None or comm.size == 1:
        return fn()
    from .errors import MultiscaleError
    from .outdir import OutputError
    value, msg = None, None
    if comm.rank == 0:
        try:
            value = fn()
        except MultiscaleError as e:
            msg = str(e)
    msg = comm.bcast(msg)
    if msg is not None:
        raise OutputError(msg)
    return value


def run_folder(args) -> tuple[Path, Path | None]:
    """The output folder of ``multiscale run`` and the folder resumed (or None), checked: ``--out`` and
    ``--resume`` must not name different folders, and a resumed folder must exist."""
    from .outdir import OutputError
    if args.resume:
        resume = Path(args.resume)
        if args.out and Path(args.out).resolve() != resume.resolve():
            raise OutputError(f"--out {args.out} and --resume {args.resume} name different folders; a resumed "
                              f"run continues in its own folder: give only --resume {args.resume} (or only "
                              f"--out {args.out} to start afresh)")
        if not resume.is_dir():
            raise OutputError(f"--resume {resume}: no such folder, so there is no run to resume; start the run "
                              f"with --out {resume} (without --resume)")
        return resume, resume
    return (Path(args.out) if args.out else Path("results") / Path(args.scenario).stem), None


def cmd_run(args) -> int:
    from . import outdir
    from .output import headline
    from .runners import runner
    from .scenario import load
    root = load(args.scenario)
    kind = root.string("kind")
    out, resume = run_folder(args)
    from . import interrupt
    interrupt.started(args.scenario, out)
    opt = "--resume" if resume else "--out"

    def prepare():
        outdir.check_out_dir(out, opt)
        return outdir.claim(out, kind, args.scenario, resume=resume is not None)

    created = _collective(prepare)
    t0 = time.perf_counter()
    try:
        summary = runner(kind)(root, out, resume=resume)
    except BaseException:
        if _rank() == 0:
            outdir.release(out, created)
        raise
    if _rank() == 0:
        print(f"multiscale: {kind} finished in {time.perf_counter() - t0:.1f} s; results in {out}/")
        if isinstance(summary, dict):
            print("\n".join(headline(summary)))
    return 0


def cmd_check(args) -> int:
    from .runners import runner
    from .scenario import load
    root = load(args.scenario)
    kind = root.string("kind")
    runner(kind)(root, Path("results") / Path(args.scenario).stem, resume=None, check_only=True)
    if _rank() == 0:
        print(f"multiscale: {args.scenario}: a valid {kind} scenario (checked only, nothing run or written)")
    return 0


def cmd_demos(args) -> int:
    from .demos import list_demos
    demos = list_demos()
    import os
    folder = demos[0]["file"].parent if demos else None
    # paths as they can be typed from here: relative below the working folder, else absolute
    shown = os.path.relpath(folder) if folder and Path.cwd() in (folder, *folder.parents) else str(folder)
    rows = [(os.path.join(shown, d["file"].name), d["run_time"] or "?", d["kind"], d["title"]) for d in demos]
    w = [max(len(r[i]) for r in rows) for i in range(3)]
    for r in rows:
        print(f"{r[0]:<{w[0]}}  {r[1]:<{w[1]}}  {r[2]:<{w[2]}}  {r[3]}")
    print(f"run one with: multiscale run {os.path.join(shown, 'NAME.toml')} [--out DIR]   "
          "(times: 2 cores, nothing else running)")
    return 0


def cmd_lab_calibrate(args) -> int:
    from .lab.calibrate import calibrate_file
    from .outdir import check_out_file
    from .lab.predict import check_void_ratio
    check_void_ratio(args.void_ratio)
    check_out_file(args.out)
    settings = {} if args.limit is None else {"limit": args.limit}
    if args.void_ratio is not None:
        settings["void_ratio"] = args.void_ratio
    if args.csl_slope is not None:
        settings["csl_slope"] = args.csl_slope
    calibrate_file(Path(args.test), args.confining, Path(args.out), **settings)
    print(f"multiscale: calibration written to {args.out}")
    return 0


def cmd_lab_predict(args) -> int:
    from .lab.laws import check_law
    from .lab.predict import check_void_ratio, predict_file
    from .outdir import check_out_dir, claim, release
    check_law(args.dilatancy_law, args.model)       # before any work: a clear error naming the laws
    check_void_ratio(args.void_ratio)
    check_out_dir(args.out)
    created = claim(args.out, "lab-predict", args.test, resume=True, option="--out")  # refuses another kind
    try:
        s = predict_file(Path(args.test), args.confining, Path(args.calibration), args.model, Path(args.out),
                         law=args.dilatancy_law, void_ratio=args.void_ratio)
    except BaseException:
        release(args.out, created)
        raise
    print(f"multiscale: prediction in {args.out}/: rms_stress_ratio_error = {s['rms_stress_ratio_error']:.4f}, "
          f"rms_volumetric_strain_error = {s['rms_volumetric_strain_error']:.3e}")
    return 0


def cmd_dem_calibrate(args) -> int:
    from .lab.dem_calibrate import calibrate, parse_cell, parse_start
    from .outdir import check_out_dir
    check_out_dir(args.out)
    start = parse_start(args.start)
    base = dict({"n_particles": args.n_particles}, **parse_cell(args.cell))
    if args.rolling_model:
        base["rolling_model"] = args.rolling_model
    base.setdefault("rolling_torsion", base.get("rolling_model", "epsd2") == "epsd2")
    r = calibrate(Path(args.test), args.confining, Path(args.out), start=start, base=base,
                  seed=args.seed, axial_strain=args.axial_strain, resume=args.resume, max_runs=args.max_runs)
    print(f"multiscale: DEM calibration in {args.out}/ (calibration.json, runs.csv, dns_vs_test.png, cell/): "
          + ", ".join(f"{k} = {v:.4g}" for k, v in r["best"]["params"].items())
          + f"; RMS sigma1/sigma3 error {r['rms_stress_ratio_best']:.3f}")
    return 0


def cmd_dem_predict(args) -> int:
    from .lab.dem_predict import parse_test, predict
    from .outdir import check_out_dir
    check_out_dir(args.out)
    tests = [parse_test(t) for t in args.tests]
    s = predict(Path(args.calibration), tests, Path(args.out), step=args.step, kp=args.kp, model=args.model,
                mode=args.mode, upto=args.upto, n_particles=args.n_particles, resume=args.resume)
    print(f"multiscale: coupled predictions in {args.out}/ (summary.json, rms.csv, prediction.png): "
          + ", ".join(f"{r['name']} RMS sigma1/sigma3 {r['coupled']['rms_stress_ratio']:.3f} "
                      f"(DNS {r['dns']['rms_stress_ratio']:.3f})" for r in s["tests"]))
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__
    p = argparse.ArgumentParser(prog="multiscale", description=__doc__)
    p.add_argument("--version", action="version", version=f"multiscale {__version__}")
    p.add_argument("-v", "--verbose", action="store_true",
                   help="also show the log of the libraries (e.g. the compiler lines of FFCx form compilation)")
    sub = p.add_subparsers(dest="cmd", required=True)
    _add_scenario_commands(sub)
    _add_lab_commands(sub)
    _add_dem_commands(sub)
    return p


def _add_scenario_commands(sub):
    """``run``, ``check``, ``demos``."""
    r = sub.add_parser("run", help="run a scenario file (any kind)")
    r.add_argument("scenario")
    r.add_argument("--out", help="output folder (default results/<scenario name>)")
    r.add_argument("--resume", help="resume an interrupted run from its output folder")
    r.set_defaults(func=cmd_run)

    k = sub.add_parser("check", help="read and validate a scenario file only (nothing is run or written)")
    k.add_argument("scenario")
    k.set_defaults(func=cmd_check)

    d = sub.add_parser("demos", help="list the shipped demos, with their expected run times")
    d.set_defaults(func=cmd_demos)


def _add_lab_commands(sub):
    """``lab-calibrate``, ``lab-predict`` (the continuum laws of a lab test)."""
    c = sub.add_parser("lab-calibrate", help="calibrate E, nu and the critical-state friction from a test")
    c.add_argument("test", help="test CSV (eps_a_pct, sr, eps_v_pct; compression positive)")
    c.add_argument("--confining", type=float, required=True, help="confining stress magnitude [Pa]")
    c.add_argument("--out", required=True, help="calibration JSON to write")
    c.add_argument("--limit", type=float, default=None,
                   help="use the test only up to this axial strain magnitude (e.g. 0.08 before necking)")
    c.add_argument("--void-ratio", type=float, default=None,
                   help="the test's initial void ratio e0 (needed for the state-dependent law li_dafalias)")
    c.add_argument("--csl-slope", type=float, default=None,
                   help="slope lam of the critical-state line e_c = e_c_ref - lam ln(p/p_ref) for li_dafalias "
                        "(default 0: one test cannot measure it)")
    c.set_defaults(func=cmd_lab_calibrate)

    q = sub.add_parser("lab-predict", help="predict a test with calibrated constants")
    q.add_argument("test")
    q.add_argument("--confining", type=float, required=True, help="confining stress magnitude [Pa]")
    q.add_argument("--calibration", required=True)
    q.add_argument("--model", choices=["matsuoka_nakai", "drucker_prager"], default="matsuoka_nakai")
    q.add_argument("--dilatancy-law", default="paper",
                   help="stress-dilatancy law: paper (eq. 2.14 / 2.9, default), linear (tan phi = tan phi_cv "
                        "+ k tan psi), rowe (Rowe 1962), li_dafalias (state-dependent, needs --void-ratio); "
                        "matsuoka_nakai only except paper")
    q.add_argument("--void-ratio", type=float, default=None,
                   help="the predicted test's initial void ratio e0 (li_dafalias only)")
    q.add_argument("--out", required=True)
    q.set_defaults(func=cmd_lab_predict)


def _add_dem_commands(sub):
    """``dem-calibrate``, ``dem-predict`` (DEM cells calibrated to a lab test, and their predictions)."""
    e = sub.add_parser("dem-calibrate", help="fit a DEM cell's mu, rolling resistance and E to one compression "
                                             "test (a few DEM triaxial runs, resumable)")
    e.add_argument("test", help="test CSV (eps_a_pct, sr, eps_v_pct; compression positive)")
    e.add_argument("--confining", type=float, required=True, help="confining stress magnitude [Pa]")
    e.add_argument("--out", required=True, help="output folder (runs/, cell/, calibration.json, runs.csv, PNG)")
    e.add_argument("--resume", action="store_true", help="continue the calibration in --out (finished runs kept)")
    e.add_argument("--n-particles", type=int, default=200, help="grains per cell (default 200)")
    e.add_argument("--seed", type=int, default=1, help="packing seed (default 1)")
    e.add_argument("--max-runs", type=int, default=10, help="DEM runs at most (default 10, >= 5)")
    e.add_argument("--axial-strain", type=float, default=None,
                   help="DNS axial strain magnitude (default: the test's last)")
    e.add_argument("--start", default=None, help="start values, e.g. mu=0.5,rolling=0.1,E=1e8 (the default)")
    e.add_argument("--cell", default=None, help="other cell settings, e.g. inertial_target=5e-4,dt_factor=0.1 "
                                                "(multiscale.dem.params.DEMParams fields)")
    e.add_argument("--rolling-model", choices=["epsd2", "epsd3"], default=None,
                   help="epsd2 with torsionTorque on (default) or epsd3 (viscous rolling damping)")
    e.set_defaults(func=cmd_dem_calibrate)

    f = sub.add_parser("dem-predict", help="coupled triaxial predictions of lab tests (compression or extension) "
                                           "with a dem-calibrate cell, and their RMS errors")
    f.add_argument("calibration", help="dem-calibrate's calibration.json (cell_params), its cell.toml, or its folder")
    f.add_argument("tests", nargs="+", help="FILE:PA, a lab test and its confining stress in Pa (path read from "
                                            "the file: extension when its axial strain ends negative)")
    f.add_argument("--out", required=True, help="output folder (per test scenario.toml, run/, curves.csv/png; "
                                                "rms.csv, prediction.png, summary.json)")
    f.add_argument("--resume", action="store_true", help="continue the predictions in --out (finished parts kept)")
    f.add_argument("--step", type=float, default=0.005, help="axial strain per coupled step (default 0.005)")
    f.add_argument("--kp", type=float, default=2.5,
                   help="servo gain of the cells (default 2.5: calibrated stiff grains chatter at 10)")
    f.add_argument("--model", choices=["matsuoka_nakai", "drucker_prager"], default="matsuoka_nakai")
    f.add_argument("--mode", choices=["stress_dilatancy", "independent"], default="stress_dilatancy")
    f.add_argument("--upto", type=float, default=None,
                   help="also the RMS up to this axial strain (e.g. 0.08: the extension test necks beyond)")
    f.add_argument("--n-particles", type=int, default=None, help="grains per cell (default: the calibrated cell's)")
    f.set_defaults(func=cmd_dem_predict)


def quiet_logging(verbose: bool):
    """Library log records below WARNING are dropped unless ``verbose``: FFCx configures the root logger
    and cffi lowers its level while compiling forms, which printed dozens of ``INFO:root:running
    build_ext`` lines per FE run. The level is set on the handler, so a logger level changed later by a
    library does not bring them back."""
    import logging
    level = logging.DEBUG if verbose else logging.WARNING
    root = logging.getLogger()
    if not root.handlers:
        logging.basicConfig(format="%(levelname)s:%(name)s:%(message)s")
    for h in root.handlers:
        if type(h) is logging.StreamHandler:    # ours or FFCx's basicConfig; not pytest's capture handlers
            h.setLevel(level)


def main(argv=None) -> int:
    from . import interrupt
    from .errors import MultiscaleError
    from . import parallel
    args = build_parser().parse_args(argv)
    interrupt.install()     # Ctrl-C: children killed first, then KeyboardInterrupt
    quiet_logging(args.verbose)
    parallel.start()   # under mpirun: a failure on any rank ends the whole job (multiscale/parallel.py)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        # one line (where the run stood and how to continue), the children ended, exit 130 = 128 + SIGINT
        interrupt.stop_children()
        print(interrupt.message(), file=sys.stderr, flush=True)
        return 130
    except (MultiscaleError, FileNotFoundError) as e:
        # expected failures: say what happened and what to change, no traceback (once under MPI)
        return parallel.expected_error(f"multiscale: error: {e}")
    except Exception:
        parallel.unexpected_error()   # under MPI: traceback with the rank, then abort all ranks
        raise
