"""A cell farm: the DEM cell runs of one update, of every MPI rank, on one pool of workers balanced by cost.

A cell's state lives entirely in its folder (the committed restart, ``states/NNNN.json`` and
``cell.json``), so any rank can run any cell on a shared filesystem. One update of the cells of a
region is one collective call of :meth:`CellFarm.run` on every rank:

1. every rank gives the runs of its own cells as :class:`Job` descriptors (the cell folder, the
   operation and its increments, a cost estimate in seconds: the cell's last measured run);
2. the descriptors are all-gathered and every rank computes the same assignment (:func:`lpt`,
   longest processing time first) of the jobs to ``ranks x workers`` slots; slot ``s`` is thread
   ``s % workers`` of rank ``s // workers``;
3. each rank runs its jobs on ``workers`` threads (the LIGGGHTS runs are subprocesses), longest first:
   a cell owned elsewhere is loaded from its folder (``DEMCell.load``), one of its own is run in place;
   a failed run is retried once from the committed state, as before;
4. the results go back to the owners (all-to-all); an owner whose cell ran elsewhere reloads that
   cell's committed metadata (:func:`refresh`). The measured costs of all jobs are all-gathered, so
   every rank has the same :class:`FarmStats` (imbalance, makespan) for its records.

A kind that runs on rank 0 alone under ``mpirun`` (the shear band, :func:`multiscale.parallel.on_rank0`)
uses the other ranks as further slots: its farm (``comm=None``) sends the jobs of their slots to them
(:func:`multiscale.parallel.call_on`, :func:`serve` there), runs its own, and collects their results
and CPU time (counted by :func:`multiscale.clock.cpu_s` on rank 0). Only the main thread does so: farms
run from concurrent threads (the section 5.2 modes) keep their jobs on rank 0.

The history does not depend on where a cell ran: the same deck runs from the same committed restart in
the same folder, and LIGGGHTS is deterministic for a given restart and deck. A DEM failure of any job
(after its retry) is raised on every rank (the same message), so the job ends with one line.

The pure scheduling (:func:`lpt`, :func:`slot_loads`, :func:`imbalance`, :func:`schedule`) is numpy only
and knows neither MPI nor LIGGGHTS. Costs are wall seconds; imbalance = largest slot load / mean slot
load over all slots (1 = perfect; a lone job on 2 slots gives 2).
"""
from __future__ import annotations

import itertools
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import parallel
from ..clock import cpu_s, register_live_children
from ..errors import CellCollapseError, DEMError, ParameterError, ServoError, raised_on_every_rank


HISTORY = 64   # FarmStats kept in CellFarm.history

# -- pure scheduling ---------------------------------------------------------------------------------

def lpt(costs, n_slots: int) -> np.ndarray:
    """Longest processing time first: the slot (0..n_slots-1) of each job, deterministic.

    Jobs are taken by decreasing cost (equal costs: lower job index first) and each goes to the slot
    with the least load so far (equal loads: the lower slot). Graham's bound: the makespan is at most
    ``(4/3 - 1/(3 n_slots))`` times the optimum. ``costs`` [s] must be finite and non-negative."""
    c = np.asarray(costs, float).reshape(-1)
    if n_slots < 1:
        raise ParameterError(f"a schedule needs at least one slot, got {n_slots}")
    if not np.all(np.isfinite(c)) or np.any(c < 0):
        raise ParameterError(f"job costs must be finite and non-negative, got {c}")
    order = sorted(range(c.size), key=lambda j: (-c[j], j))
    load = np.zeros(n_slots)
    slot = np.empty(c.size, int)
    for j in order:
        s = int(np.argmin(load))        # argmin returns the first (lowest) slot among equal loads
        slot[j] = s
        load[s] += c[j]
    return slot


def slot_loads(costs, slots, n_slots: int) -> np.ndarray:
    """Summed cost [s] of every slot."""
    return np.bincount(np.asarray(slots, int), weights=np.asarray(costs, float), minlength=n_slots)[:n_slots]


def imbalance(loads) -> float:
    """Largest load / mean load (1.0 when nothing ran)."""
    loads = np.asarray(loads, float)
    m = loads.mean() if loads.size else 0.0
    return float(loads.max() / m) if m > 0 else 1.0


def schedule(costs, n_slots: int) -> dict:
    """``{"slots", "loads", "makespan", "imbalance"}`` of the LPT schedule of ``costs`` on ``n_slots``."""
    s = lpt(costs, n_slots)
    ld = slot_loads(costs, s, n_slots)
    return {"slots": s, "loads": ld, "makespan": float(ld.max()) if ld.size else 0.0, "imbalance": imbalance(ld)}


def fill_estimates(estimates, grains) -> np.ndarray:
    """Cost estimates [s] with the unknown ones (nan: a cell that never ran here) filled in: its grains
    times the median seconds per grain of the known ones, or (none known) the grain count itself, so the
    first update is balanced by grain count (equal cells: equal costs)."""
    e = np.asarray(estimates, float).copy()
    g = np.maximum(np.asarray(grains, float), 1.0)
    known = np.isfinite(e)
    if np.all(known):
        return e
    e[~known] = g[~known] * (float(np.median(e[known] / g[known])) if np.any(known) else 1.0)
    return e


# -- the farm ----------------------------------------------------------------------------------------

@dataclass
class Job:
    """One cell run: ``op`` is "advance" (args: the principal increment), "advance_probe" (advance,
    probe increment, stress-controlled flags) or "probe" (increment, flags); ``estimate`` [s] (nan if
    unknown); ``label`` names the cell in error messages. ``hold`` (the coupling's ``on_collapse =
    "hold"``): a failure of a known kind (:data:`HELD_ERRORS`) is returned as a :class:`CellFailure`
    instead of stopping the run, and not retried; ``min_wall_stress`` [Pa]: the advance's end state
    must carry at least this on every wall (:meth:`multiscale.dem.cell.DEMCell.advance`)."""

    workdir: str
    op: str
    args: tuple
    estimate: float = float("nan")
    grains: int = 1
    label: str = ""
    hold: bool = False
    min_wall_stress: float | None = None


#: The failures a ``hold`` job returns instead of raising: the cell lost a wall or its servo could not
#: hold its target. Anything else (a LIGGGHTS error, a timeout, an incomplete log) stops the run as before.
HELD_ERRORS = (CellCollapseError, ServoError)


@dataclass
class CellFailure:
    """A ``hold`` job's known failure (nothing committed: the cell keeps its committed state).
    ``kind``: "open_wall", "non_compressive" (:class:`multiscale.errors.CellCollapseError`),
    "servo_chatter" or "servo_not_converged" (:class:`multiscale.errors.ServoError`); ``axis``;
    ``wall_stress`` and ``limit`` [Pa, compression positive; for a servo failure the servo's target as
    the limit] where known (else nan); ``message``: the error's text."""

    kind: str
    axis: str
    wall_stress: float
    limit: float
    message: str

    @classmethod
    def of(cls, e: DEMError) -> "CellFailure":
        def num(v):
            return float("nan") if v is None else float(v)
        if isinstance(e, ServoError):
            kind = "servo_chatter" if e.kind == "chatter" else "servo_not_converged"
            return cls(kind, str(e.axis), num(e.wall_stress), num(e.target), str(e))
        return cls(str(e.kind), str(e.axis), num(e.wall_stress), num(e.limit), str(e))

    @property
    def summary(self) -> str:
        """One line: the first line of the message."""
        return self.message.splitlines()[0] if self.message else self.kind


@dataclass
class FarmStats:
    """One :meth:`CellFarm.run`, the same on every rank. Per job (in the global order: rank by rank,
    each rank's jobs in its order): ``owner``, ``index`` (in the owner's list), ``rank``, ``slot`` that
    ran it, ``estimate_s`` (after :func:`fill_estimates`), ``cost_s`` (measured wall time of the run,
    retries included). ``makespan_s`` = the largest measured slot load, ``imbalance`` = that / the mean
    slot load, ``planned_imbalance`` the same from the estimates, ``wall_s`` the longest rank's wall time
    of running its jobs."""

    n_slots: int = 1
    jobs: list = field(default_factory=list)
    makespan_s: float = 0.0
    imbalance: float = 1.0
    planned_imbalance: float = 1.0
    wall_s: float = 0.0

    @property
    def total_s(self) -> float:
        return float(sum(j["cost_s"] for j in self.jobs))

    def ranks_used(self) -> list[int]:
        return sorted({j["rank"] for j in self.jobs})


def execute(cell, op: str, args, min_wall_stress: float | None = None):
    """Run one job on a :class:`multiscale.dem.cell.DEMCell` (commits as the operation does);
    ``min_wall_stress`` (an advance's least wall stress, Pa) is passed on only when given."""
    kw = {} if min_wall_stress is None else {"min_wall_stress": float(min_wall_stress)}
    if op == "advance":
        return cell.advance(args[0], **kw)
    if op == "advance_probe":
        return cell.advance_and_probe(args[0], args[1], args[2], **kw)
    if op == "probe":
        return cell.probe(args[0], args[1])
    raise ParameterError(f"unknown cell operation {op!r}")


def refresh(cell):
    """After a cell ran on another rank: its owner's object takes the committed metadata from disk."""
    fresh = load_cell(cell.workdir)
    cell.meta, cell.params = fresh.meta, fresh.params


def load_cell(workdir):
    """The committed cell of a folder: a :class:`multiscale.yade.YadeCell` when its ``cell.json`` says
    ``"engine": "yade"``, else a :class:`multiscale.dem.cell.DEMCell` (LIGGGHTS)."""
    import json
    from pathlib import Path
    f = Path(workdir) / "cell.json"
    try:
        yade = json.loads(f.read_text()).get("meta", {}).get("engine") == "yade"
    except (OSError, ValueError):
        yade = False   # DEMCell.load reports the missing or unreadable folder
    if yade:
        from ..yade import YadeCell
        return YadeCell.load(workdir)
    from ..dem.cell import DEMCell
    return DEMCell.load(workdir)


def _open(workdir: str):
    return load_cell(workdir)


def run_jobs(todo, workers: int, retries: int, rank: int) -> dict:
    """Run ``todo`` = ``[(g, descriptor, cell or None)]`` (longest first) on ``workers`` threads of this
    rank: ``{g: (ok, value or error message, cost_s, slot)}``, slot = ``rank * workers + thread``. A
    cell given is run in place; otherwise it is loaded from its folder. A failed run is retried
    ``retries`` times from its committed state; the last failure becomes the message. A ``hold`` job's
    known failure (:data:`HELD_ERRORS`) is not retried (the same deck from the same restart repeats
    it) and comes back as ``(True, CellFailure, cost_s, slot)``."""
    outcomes = {}
    counter = itertools.count()
    local = threading.local()

    def one(item):
        g, (wd, op, args, _, _, label, *opts), cell = item
        hold, min_wall = (bool(opts[0]), opts[1]) if opts else (False, None)
        if not hasattr(local, "thread"):
            local.thread = next(counter)
        slot = rank * workers + local.thread
        ta = time.perf_counter()
        try:
            if cell is None:    # a cell of another rank, opened for this one run
                cell = _open(wd)
                if hasattr(cell.runner, "restores"):
                    cell.runner.restores = False    # no later run of this object could use a restore
        except DEMError as e:
            import socket
            outcomes[g] = (False, f"cell {label or g} ({wd}) cannot be opened on rank {rank} "
                                  f"({socket.gethostname()}): {e}\nEvery rank runs cells of every rank: the cell "
                                  "folders (under --out) must be on a filesystem that all ranks see at the "
                                  "same path.", time.perf_counter() - ta, slot)
            return
        for attempt in range(retries + 1):
            try:
                val = execute(cell, op, args, min_wall)
                outcomes[g] = (True, val, time.perf_counter() - ta, slot)
                return
            except DEMError as e:
                if hold and isinstance(e, HELD_ERRORS):
                    outcomes[g] = (True, CellFailure.of(e), time.perf_counter() - ta, slot)
                    return
                if attempt == retries:
                    msg = (f"cell {label or g} ({wd}) failed {attempt + 1} times; the run stops at its last "
                           f"committed step. Last error:\n{e}")
                    outcomes[g] = (False, msg, time.perf_counter() - ta, slot)

    if workers > 1 and len(todo) > 1:
        with ThreadPoolExecutor(max_workers=workers) as ex:
            list(ex.map(one, todo))
    else:
        for item in todo:
            one(item)
    return outcomes


#: CPU seconds [s] that helper ranks spent on this rank's cells (counted by multiscale.clock.cpu_s)
_REMOTE_CPU = [0.0]
register_live_children(lambda: _REMOTE_CPU[0])


def serve(payload: dict) -> dict:
    """On a helper rank (:func:`multiscale.parallel.call_on`): run rank 0's jobs ``payload["jobs"]`` with
    its engine settings; returns ``{"outcomes": run_jobs(...), "cpu_s": CPU spent here}``."""
    from ..dem import engine
    engine.configure(payload["engine"], memory_budget_mb=payload["memory_budget_mb"])
    c0 = cpu_s()
    out = run_jobs([(g, d, None) for g, d in payload["jobs"]], payload["workers"], payload["retries"],
                   payload["rank"])
    return {"outcomes": out, "cpu_s": cpu_s() - c0}


class CellFarm:
    """Runs the cell jobs of all ranks of ``comm`` (None: this process alone) on ``workers`` threads per
    rank; see the module docstring. ``retries``: reruns of a failed job from its committed state."""

    def __init__(self, comm=None, workers: int = 1, retries: int = 1, helpers=None):
        if workers < 1:
            raise ParameterError(f"workers must be >= 1, got {workers}")
        self.comm = comm if (comm is not None and comm.size > 1) else None
        # a farm of rank 0 alone while the other ranks of the job wait for it (a serial kind under
        # mpirun, multiscale.parallel.on_rank0): they serve as its further slots
        self.helpers = list(parallel.helper_ranks() if helpers is None else helpers) if self.comm is None else []
        self.workers, self.retries = int(workers), int(retries)
        self.last = FarmStats(n_slots=self.n_slots)
        self.history = deque(maxlen=HISTORY)   # the last runs' stats (benchmarks)

    @property
    def size(self) -> int:
        """Ranks whose slots the farm uses."""
        return self.comm.size if self.comm is not None else 1 + len(self.helpers)

    @property
    def rank(self) -> int:
        return self.comm.rank if self.comm is not None else 0

    @property
    def n_slots(self) -> int:
        return self.size * self.workers

    def run(self, jobs: list[Job], cells=None) -> list:
        """Collective: run ``jobs`` (this rank's) and those of every other rank; returns the results of
        this rank's jobs in order. ``cells[i]`` (optional): this rank's cell object of job i, run in
        place when the job is assigned here and refreshed from disk when it ran elsewhere."""
        comm = self.comm
        mine = [(j.workdir, j.op, j.args, float(j.estimate), int(j.grains), j.label)
                + ((True, j.min_wall_stress) if j.hold else ()) for j in jobs]
        every = comm.allgather(mine) if comm is not None else [mine]
        glob = [(r, i, d) for r, lst in enumerate(every) for i, d in enumerate(lst)]
        est = fill_estimates([d[3] for _, _, d in glob], [d[4] for _, _, d in glob])
        # the helper ranks answer the main thread only: farms run from concurrent threads stay on this rank
        helped = bool(self.helpers) and threading.current_thread() is threading.main_thread()
        n_slots = self.n_slots if helped or not self.helpers else self.workers
        slots = lpt(est, n_slots)
        planned = imbalance(slot_loads(est, slots, n_slots))
        here = [g for g, s in enumerate(slots) if s // self.workers == self.rank]
        here.sort(key=lambda g: (-est[g], g))    # longest first on this rank's threads

        t0 = time.perf_counter()
        asked = self._send_to_helpers(glob, slots, est) if helped else []
        outcomes = run_jobs([(g, glob[g][2], cells[glob[g][1]] if cells is not None and glob[g][0] == self.rank
                              else None) for g in here], self.workers, self.retries, self.rank)
        for r in asked:
            got = parallel.result_of(r)
            outcomes.update(got["outcomes"])
            _REMOTE_CPU[0] += got["cpu_s"]
        wall = time.perf_counter() - t0

        # results to their owners, costs to everybody
        ran = [(g, o[2], o[3]) for g, o in outcomes.items()]
        if comm is not None:
            box = [[] for _ in range(self.size)]
            for g, o in outcomes.items():
                box[glob[g][0]].append((glob[g][1], o[:2]))
            got = comm.alltoall(box)
            back = {i: o for lst in got for i, o in lst}
            ran_all = [x for lst in comm.allgather(ran) for x in lst]
            wall = max(comm.allgather(wall))
            errors = [m for lst in comm.allgather([o[1] for o in outcomes.values() if not o[0]]) for m in lst]
        else:
            back = {glob[g][1]: o[:2] for g, o in outcomes.items()}
            ran_all = ran
            errors = [o[1] for o in outcomes.values() if not o[0]]

        cost = np.zeros(len(glob))
        slot_ran = np.zeros(len(glob), int)
        for g, c, s in ran_all:
            cost[g], slot_ran[g] = c, s
        loads = slot_loads(cost, slot_ran, n_slots)
        self.last = FarmStats(
            n_slots=n_slots, makespan_s=float(loads.max()) if loads.size else 0.0, imbalance=imbalance(loads),
            planned_imbalance=planned, wall_s=float(wall),
            jobs=[{"owner": r, "index": i, "rank": int(slot_ran[g] // self.workers), "slot": int(slot_ran[g]),
                   "estimate_s": float(est[g]), "cost_s": float(cost[g]), "op": d[1]}
                  for g, (r, i, d) in enumerate(glob)])
        self.history.append(self.last)
        if errors:
            raise raised_on_every_rank(DEMError(errors[0]))   # (the errors are all-gathered above)
        # an owner's cell that ran on another rank: take its new committed state from disk
        if cells is not None:
            for g, (r, i, _) in enumerate(glob):
                if r == self.rank and slot_ran[g] // self.workers != self.rank:
                    refresh(cells[i])
        return [back[i][1] for i in range(len(jobs))]

    def _send_to_helpers(self, glob, slots, est) -> list[int]:
        """Rank 0 of a serial kind: the jobs of the slots beyond its own go to the helper ranks (:func:`serve`
        there, longest first), without waiting; returns the ranks asked, whose results :meth:`run` collects."""
        from ..dem import engine
        w = self.workers
        asked = []
        for k, r in enumerate(self.helpers, start=1):
            part = sorted((g for g, s in enumerate(slots) if s // w == k), key=lambda g: (-est[g], g))
            if part:
                parallel.call_on(r, "multiscale.coupling.farm:serve", {
                    "jobs": [(g, glob[g][2]) for g in part], "workers": w, "retries": self.retries,
                    "rank": k, "engine": engine.settings.engine,
                    "memory_budget_mb": engine.settings.memory_budget_mb})
                asked.append(r)
        return asked

    def last_cost(self, owner: int | None = None) -> dict:
        """``{index: measured cost_s}`` of the last run's jobs owned by ``owner`` (default: this rank)."""
        o = self.rank if owner is None else owner
        return {j["index"]: j["cost_s"] for j in self.last.jobs if j["owner"] == o}


def cost_rows(stats: FarmStats, update: int) -> dict:
    """Columns of the per-job cost log (``costs.csv``) for one update."""
    keys = ("owner", "index", "rank", "slot", "estimate_s", "cost_s")
    out = {"update": [update] * len(stats.jobs)}
    for k in keys:
        out[k] = [j[k] for j in stats.jobs]
    return out


def as_path(p) -> str:
    return str(Path(p).resolve())
