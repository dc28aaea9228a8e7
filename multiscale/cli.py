"""Command line: ``multiscale run SCENARIO.toml [--out DIR] [--resume DIR]`` and the lab tools."""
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


def cmd_run(args) -> int:
    from .runners import runner
    from .scenario import load
    root = load(args.scenario)
    kind = root.string("kind")
    out = Path(args.out) if args.out else Path("results") / Path(args.scenario).stem
    if args.resume:
        out = Path(args.resume)
    t0 = time.perf_counter()
    summary = runner(kind)(root, out, resume=Path(args.resume) if args.resume else None)
    if _rank() == 0:
        print(f"multiscale: {kind} finished in {time.perf_counter() - t0:.1f} s; results in {out}/")
        if isinstance(summary, dict):
            for k, v in summary.items():
                if isinstance(v, (int, float, str)):
                    print(f"  {k}: {v}")
    return 0


def cmd_lab_calibrate(args) -> int:
    from .lab.calibrate import calibrate_file
    settings = {} if args.limit is None else {"limit": args.limit}
    calibrate_file(Path(args.test), args.confining, Path(args.out), **settings)
    print(f"multiscale: calibration written to {args.out}")
    return 0


def cmd_lab_predict(args) -> int:
    from .lab.predict import predict_file
    s = predict_file(Path(args.test), args.confining, Path(args.calibration), args.model, Path(args.out))
    print(f"multiscale: prediction in {args.out}/: rms_stress_ratio_error = {s['rms_stress_ratio_error']:.4f}, "
          f"rms_volumetric_strain_error = {s['rms_volumetric_strain_error']:.3e}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="multiscale", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run a scenario file (any kind)")
    r.add_argument("scenario")
    r.add_argument("--out", help="output folder (default results/<scenario name>)")
    r.add_argument("--resume", help="resume an interrupted run from its output folder")
    r.set_defaults(func=cmd_run)

    c = sub.add_parser("lab-calibrate", help="calibrate E, nu and the critical-state friction from a test")
    c.add_argument("test", help="test CSV (eps_a_pct, sr, eps_v_pct; compression positive)")
    c.add_argument("--confining", type=float, required=True, help="confining stress magnitude [Pa]")
    c.add_argument("--out", required=True, help="calibration JSON to write")
    c.add_argument("--limit", type=float, default=None,
                   help="use the test only up to this axial strain magnitude (e.g. 0.08 before necking)")
    c.set_defaults(func=cmd_lab_calibrate)

    q = sub.add_parser("lab-predict", help="predict a test with calibrated constants")
    q.add_argument("test")
    q.add_argument("--confining", type=float, required=True, help="confining stress magnitude [Pa]")
    q.add_argument("--calibration", required=True)
    q.add_argument("--model", choices=["matsuoka_nakai", "drucker_prager"], default="matsuoka_nakai")
    q.add_argument("--out", required=True)
    q.set_defaults(func=cmd_lab_predict)
    return p


def main(argv=None) -> int:
    from .errors import MultiscaleError
    from . import parallel
    args = build_parser().parse_args(argv)
    parallel.start()   # under mpirun: a failure on any rank ends the whole job (multiscale/parallel.py)
    try:
        return args.func(args)
    except (MultiscaleError, FileNotFoundError) as e:
        # expected failures: say what happened and what to change, no traceback (once under MPI)
        return parallel.expected_error(f"multiscale: error: {e}")
    except Exception:
        parallel.unexpected_error()   # under MPI: traceback with the rank, then abort all ranks
        raise
