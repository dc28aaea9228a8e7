"""The coupled load-step loop, with checkpoints that let a killed run resume from its last committed step.

Per load step k: the continuum (a :class:`multiscale.material_point.MaterialPoint` or the FE problem,
anything with ``step(k, friction, dilatancy) -> (strain, stress, gamma_p)``, ``commit()``,
``save() -> dict`` and ``load(dict)``) solves with the current friction and dilatancy frozen; once it has
converged the law (:class:`multiscale.coupling.law.DEMCellLaw`, or any parameter law) updates them from
the converged state. The step is then committed to ``OUT/checkpoint/step_NNNNN/`` (continuum state,
parameters, history rows and, for DEM laws, a snapshot of every cell), and only then is
``OUT/checkpoint/latest.json`` replaced, atomically: a run killed at any moment resumes from the last
step whose ``latest.json`` was written, and re-runs the same DEM decks from the same restart files.
The two newest checkpoints are kept. A ``--resume`` of a run that committed nothing yet starts it
at step 1. The phase's cost clock (wall and CPU seconds, segments: :class:`multiscale.clock.Clock`)
is committed with every step, so the costs of an interrupted and resumed run add up over segments.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path
from typing import Callable

import numpy as np

from .. import interrupt
from ..clock import Clock
from ..output import write_csv
from ..progress import ProgressLine


def _atomic_json(path: Path, obj):
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(obj))
    os.replace(tmp, path)


def run_steps(stepper, law, steps: int, out: Path, row: Callable[[int, object, np.ndarray, np.ndarray], dict],
              *, label: str = "run", resume: bool = False, comments=(), progress=True,
              stop_after: int | None = None, clock: "Clock | None" = None,
              on_commit: Callable[[int], None] | None = None):
    """Run load steps 1..steps; returns the history as a dict of columns (also ``out/history.csv``).

    ``row(k, stepper, friction, dilatancy)`` gives the history columns of the committed step k (k = 0 is
    the initial state). ``resume``: continue from the last committed step in ``out/checkpoint``; with no
    committed step the run starts at step 1 (the caller must then give a fresh stepper and law, see
    :func:`committed_step`). ``clock`` (:class:`multiscale.clock.Clock`, default: one started here)
    is the phase's cost clock: its totals are committed with every step and, on resume, the next segment
    continues from the committed totals. ``on_commit(k)`` is called after step k was committed.
    ``stop_after`` stops (as if killed) after that step has been committed: used by the resume tests.
    """
    out = Path(out)
    ck = out / "checkpoint"
    ck.mkdir(parents=True, exist_ok=True)
    latest = ck / "latest.json"
    if clock is None:
        clock = Clock()
    if resume and latest.exists():
        info = json.loads(latest.read_text())
        d = ck / info["dir"]
        start = info["step"] + 1
        state = np.load(d / "stepper.npz")
        stepper.load({k: state[k] for k in state.files})
        par = np.load(d / "params.npz")
        fr, di = par["friction"], par["dilatancy"]
        if hasattr(law, "load"):
            law.load(d / "law")
        rows = json.loads((d / "rows.json").read_text())
        clock.resume_from(Clock.read(d / "clock.json"))
    else:
        # nothing committed yet (also on --resume: a phase that had not started, or was interrupted in
        # its first step, simply starts; the caller gives a fresh stepper and law)
        fr, di = law.initial(stepper.n_points)
        start = 1
        rows = [_floats(row(0, stepper, fr, di))]
    pl = ProgressLine(steps, label, enabled=progress, every=0.0, min_interval=0.0)   # a line per coupled step
    interrupt.committed(label, start - 1, steps)
    for k in range(start, steps + 1):
        t0 = time.perf_counter()
        strain, stress, gamma_p = stepper.step(k, fr, di)
        stepper.commit()
        t1 = time.perf_counter()
        fr, di = law.update(strain, stress, gamma_p, fr, di)
        fr, di = np.asarray(fr, float), np.asarray(di, float)
        t2 = time.perf_counter()
        r = row(k, stepper, fr, di)
        log = getattr(law, "log", None)
        if hasattr(log, "columns"):
            r.update(log.columns())
        for key in ("advance_s", "advance_probe_s"):
            if hasattr(log, key):
                r[f"dem_{key}"] = getattr(log, key)
        r.update({"continuum_wall_s": t1 - t0, "law_wall_s": t2 - t1,
                  "n_probes": getattr(log, "n_probed", 0), "n_cells_run": getattr(log, "n_advanced", 0),
                  "newton_iterations": getattr(stepper, "iterations", 0)})
        rows.append(_floats(r))
        _commit(ck, k, stepper, law, fr, di, rows, clock)
        interrupt.committed(label, k, steps)
        if on_commit is not None:
            on_commit(k)
        write_csv(out / "history.csv", _columns(rows), comments)
        pl.step(k, f"eps_zz {r.get('eps_zz', float('nan')):+.4e} stress_ratio {r.get('stress_ratio', float('nan')):.4f} "
                   f"newton {r['newton_iterations']} dem {t2 - t1:.2f}s cells run {r['n_cells_run']:.0f} "
                   f"probes {r['n_probes']:.0f}"
                   + (f" imbalance {r['dem_imbalance']:.2f}" if "dem_imbalance" in r else ""))
        if stop_after is not None and k >= stop_after:
            break
    pl.close()
    return _columns(rows)


def committed_step(out: Path) -> int | None:
    """The last committed step of a :func:`run_steps` run in ``out`` (None: nothing committed)."""
    latest = Path(out) / "checkpoint" / "latest.json"
    return json.loads(latest.read_text())["step"] if latest.exists() else None


def finished(out: Path, steps: int):
    """``(history columns, phase clock totals)`` of a :func:`run_steps` run in ``out`` that committed all
    ``steps``, read from its checkpoint; None when it has not finished."""
    out = Path(out)
    if committed_step(out) != steps:
        return None
    ck = out / "checkpoint"
    d = ck / json.loads((ck / "latest.json").read_text())["dir"]
    return _columns(json.loads((d / "rows.json").read_text())), Clock.read(d / "clock.json")


def _commit(ck: Path, k: int, stepper, law, fr, di, rows, clock):
    name = f"step_{k:05d}"
    d = ck / name
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    np.savez(d / "stepper.npz", **stepper.save())
    np.savez(d / "params.npz", friction=fr, dilatancy=di)
    if hasattr(law, "save"):
        law.save(d / "law")
    (d / "rows.json").write_text(json.dumps(rows))
    clock.write(d / "clock.json")
    _atomic_json(ck / "latest.json", {"step": k, "dir": name})
    for old in sorted(p for p in ck.glob("step_*") if p.name != name)[:-1]:
        shutil.rmtree(old, ignore_errors=True)


def _floats(r: dict) -> dict:
    return {k: float(v) for k, v in r.items()}


def _columns(rows):
    keys = list(rows[-1])
    for r in rows:
        for kk in r:
            if kk not in keys:
                keys.append(kk)
    return {k: np.array([r.get(k, np.nan) for r in rows], dtype=float) for k in keys}
