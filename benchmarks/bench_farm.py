"""The cell farm (multiscale.coupling.farm, issue 14 item 3): measured speed-ups and the predicted scaling.

1. Pool: ``--cells`` equal cells (default 8: clones of one cell driven by the same increments) x 3
   updates on 1 worker against 2 workers, in one run; prints the ratio (target >= 1.9 on 2 cores).
2. Ranks: the same cells, all owned by rank 0 (as a band on one rank's partition), 1 worker per rank,
   under ``mpirun -n 1`` against ``mpirun -n 2`` (this script relaunched with ``--ranks-child``); the
   farm spreads rank 0's cells over both ranks. Prints the ratio of the farm's wall times.
3. Scaling beyond this machine: from the per-cell, per-step costs of a DEM shear band run (``--band OUT``
   of ``multiscale run demos/shear_band_dem.toml --out OUT``: ``OUT/*/cells/REGION/costs.csv`` as the
   farm writes them, or, for a run made before the farm, the time stamps of every cell run folder), the
   predicted DEM wall time of the run on 1, 2, 8 and 64 ranks x ``--workers`` under the farm's LPT
   schedule with the last step's cost as each cell's estimate (the makespan of the measured costs
   under the assignment made from the previous step's costs), summed over steps and regions (the
   regions update one after the other), against the owner-computes rule (every cell on the rank of
   its points: a band on one partition runs on one rank, so its time never drops) and the ideal
   (total / slots, not below the longest cell). The demo's band has 4 + 1 cells, so it saturates
   at 4 slots; ``--replicate R`` also predicts a band R times finer (R x the cells, each a copy of
   a measured cell's cost history, the refined mesh's band). Writes ``--fig`` (PNG + CSV).

Run:  .venv/bin/python benchmarks/bench_farm.py [--n 300] [--cells 8] [--band /tmp/band_costs]
      [--fig docs/figures/farm_scaling] [--repeat 3] [--skip-pool] [--skip-ranks]
All times are wall-clock on this machine and indicative only (other jobs may share the cores).
"""
import argparse
import csv
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from multiscale.coupling.farm import CellFarm, lpt, slot_loads
from multiscale.coupling.law import CellLawConfig, DEMCellLaw

K_, G_ = 2.3e6, 2.4e6   # a 300-grain cell's elastic constants (as in tests/test_coupling.py)


def equal_updates(law, n, updates=3):
    """``updates`` coupled updates of n cells with the same loading strain path (equal cells)."""
    stress = np.zeros((n, 6))
    stress[:, :3] = -1e5
    for k in range(1, updates + 1):
        strain = np.zeros((n, 6))
        strain[:, 2] = -2e-3 * k
        strain[:, 0] = strain[:, 1] = 4e-4 * k
        law.update(strain, stress, np.full(n, 1e-4 * k), np.full(n, 0.5), np.zeros(n))


def make_base(tmp, n):
    from multiscale.dem.cell import DEMCell
    from multiscale.dem.params import DEMParams
    return DEMCell.prepare(tmp / "base", DEMParams(n_particles=n), seed=1)


def pool(base, tmp, cells, workers):
    law = DEMCellLaw(CellLawConfig(model="drucker_prager", elastic=(K_, G_), workers=workers),
                     [base.clone(tmp / f"pool{workers}" / f"c{i}") for i in range(cells)],
                     [np.array([i]) for i in range(cells)], cells, initial=(0.5, 0.0))
    t, cpu = time.perf_counter(), _own_cpu()
    equal_updates(law, cells)
    return time.perf_counter() - t, law.farm.history, _own_cpu() - cpu


def _own_cpu() -> float:
    """CPU seconds of this process (all its threads: the farm's dispatch, parsing and commits), not of its
    LIGGGHTS workers."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def ranks_child(base_dir, tmp, cells):
    """Run under mpirun: rank 0 owns every cell, the farm spreads them; rank 0 prints the wall time."""
    from mpi4py import MPI
    from multiscale.dem.cell import DEMCell
    comm = MPI.COMM_WORLD
    base = DEMCell.load(base_dir)
    farm = CellFarm(comm, workers=1)
    mine = cells if comm.rank == 0 else 0
    cl = [base.clone(Path(tmp) / f"r{comm.size}" / f"c{i}") for i in range(mine)]
    law = DEMCellLaw(CellLawConfig(model="drucker_prager", elastic=(K_, G_)), cl,
                     [np.array([i]) for i in range(mine)], mine, initial=(0.5, 0.0), farm=farm)
    comm.barrier()
    t = time.perf_counter()
    equal_updates(law, mine)
    wall = comm.allreduce(time.perf_counter() - t, op=MPI.MAX)
    if comm.rank == 0:
        used = sorted({j["rank"] for s in farm.history for j in s.jobs})
        print(f"RESULT {wall:.6f} {','.join(map(str, used))} "
              f"{np.mean([s.imbalance for s in farm.history]):.4f}", flush=True)


def mpirun(n, args):
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("OMPI_", "PMIX_", "PMI_", "ORTE_", "OPAL_", "HYDRA_"))}
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OMPI_MCA_rmaps_base_oversubscribe="1")
    cmd = ["mpirun", "--oversubscribe"] + (["--allow-run-as-root"] if os.geteuid() == 0 else []) + \
          ["-n", str(n), sys.executable, __file__] + args
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=1800)
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT")]
    if p.returncode != 0 or not line:
        raise SystemExit(f"mpirun -n {n} failed:\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}")
    w, used, imb = line[0].split()[1:]
    return float(w), used, float(imb)


# -- 3. the band's costs and the prediction ----------------------------------------------------------

def band_costs(out: Path) -> dict:
    """{region: (steps, cells) array of cost seconds} of a shear band DEM run (the first mesh)."""
    mesh = sorted(p for p in out.iterdir() if (p / "cells").is_dir() and p.name != "cells")[0]
    res = {}
    for reg in sorted((mesh / "cells").iterdir()):
        f = reg / "costs.csv"
        if f.exists():
            rows = list(csv.DictReader(ln for ln in f.open() if not ln.startswith("#")))
            steps = sorted({int(r["update"]) for r in rows})
            n = max(int(r["index"]) for r in rows) + 1
            C = np.zeros((len(steps), n))
            for r in rows:
                C[int(r["update"]) - 1, int(r["index"])] = float(r["cost_s"])
            res[reg.name] = (C, "costs.csv")
            continue
        # a run made before the farm: the span of each run folder's files (deck written -> last output)
        cols = []
        for cell in sorted(reg.glob("rank*/g*")):
            c = []
            for rd in sorted((cell / "runs").iterdir()):
                if not rd.name.endswith(("_advance_probe", "_advance")):
                    continue
                files = [p for p in rd.iterdir() if p.is_file()]
                deck = rd / "in.lmp"
                c.append(max(p.stat().st_mtime for p in files) - deck.stat().st_mtime)
            cols.append(c)
        if cols:
            m = min(len(c) for c in cols)
            res[reg.name] = (np.array([c[:m] for c in cols]).T, "run folder time stamps")
    return res


def predict(costs: dict, slots: int) -> dict:
    """Predicted DEM wall time [s] on ``slots`` slots: farm (LPT on the previous step's costs; step 1:
    equal estimates), ideal (per step max(total/slots, longest)), owner (all on one rank of the slots'
    workers: the band on one partition)."""
    farm = ideal = 0.0
    for C in costs.values():
        est = np.ones(C.shape[1])
        for row in C:
            s = lpt(est, slots)
            farm += slot_loads(row, s, slots).max()
            ideal += max(row.sum() / slots, row.max())
            est = row
    return {"farm": farm, "ideal": ideal}


def scaling(costs, ranks, workers):
    out = []
    one_rank = {k: predict(costs, workers)["farm"] for k in ("owner",)}["owner"]
    for r in ranks:
        p = predict(costs, r * workers)
        out.append({"ranks": r, "slots": r * workers, "farm_s": p["farm"], "ideal_s": p["ideal"],
                    "owner_computes_s": one_rank})
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=300, help="grains of the pool/ranks cells")
    ap.add_argument("--cells", type=int, default=8)
    ap.add_argument("--workers", type=int, default=1, help="workers per rank in the prediction")
    ap.add_argument("--band", type=Path, default=None, help="output folder of a shear_band_dem run")
    ap.add_argument("--replicate", type=int, default=16)
    ap.add_argument("--fig", type=Path, default=Path("docs/figures/farm_scaling"))
    ap.add_argument("--repeat", type=int, default=1, help="pool measurements (1 and 2 workers alternating)")
    ap.add_argument("--skip-pool", action="store_true")
    ap.add_argument("--autogroup-nice", type=int, default=None,
                    help="pool: start 16 library workers first and set their scheduler autogroups' nice to this "
                         "(Linux with sched_autogroup: each worker leads its own session, so plain nice does not "
                         "reach it; a negative value needs root): on a machine shared with other jobs, so that "
                         "the 1 against 2 workers ratio measures the farm rather than the other jobs")
    ap.add_argument("--skip-ranks", action="store_true")
    ap.add_argument("--ranks-child", nargs=2, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.ranks_child:
        return ranks_child(Path(a.ranks_child[0]), a.ranks_child[1], a.cells)
    tmp = Path(tempfile.mkdtemp(prefix="bench_farm_"))
    measured = {}
    try:
        if not (a.skip_pool and a.skip_ranks):
            base = make_base(tmp, a.n)
        if not a.skip_pool:
            if a.autogroup_nice is not None:
                from multiscale.dem import engine
                engine.pool.start(16)
                for w in engine.pool.idle:
                    with open(f"/proc/{w.pid}/autogroup", "w") as f:
                        f.write(str(a.autogroup_nice))
                print(f"   16 workers started, their autogroups at nice {a.autogroup_nice}; load "
                      f"{os.getloadavg()[0]:.1f}", flush=True)
            ratios = []
            for rep in range(a.repeat):     # 1 and 2 workers alternate, so a change of load hits both
                t1, _, _ = pool(base, tmp / f"rep{rep}", a.cells, 1)
                t2, hist, cpu2 = pool(base, tmp / f"rep{rep}", a.cells, 2)
                imb = np.mean([s.imbalance for s in hist])
                ratios.append(t1 / t2)
                print(f"1. pool: {a.cells} equal cells of {a.n} grains x 3 updates, 1 worker {t1:.2f} s, 2 workers "
                      f"{t2:.2f} s: speed-up {t1 / t2:.2f} (target >= 1.9); mean imbalance on 2 workers {imb:.3f}; "
                      f"the parent's own CPU on 2 workers {cpu2:.2f} s ({100 * cpu2 / (2 * t2):.1f} % of 2 cores)",
                      flush=True)
            measured["pool"] = float(np.median(ratios))
            if a.repeat > 1:
                print(f"   pool speed-ups {', '.join(f'{r:.2f}' for r in ratios)}: median {np.median(ratios):.2f}")
        if not a.skip_ranks:
            ratios = []
            for rep in range(a.repeat):
                args = ["--cells", str(a.cells), "--ranks-child", str(base.workdir), str(tmp / f"rk{rep}")]
                w1, u1, _ = mpirun(1, args)
                w2, u2, i2 = mpirun(2, args)
                ratios.append(w1 / w2)
                print(f"2. ranks: {a.cells} cells owned by rank 0, 1 worker per rank x 3 updates: mpirun -n 1 {w1:.2f} s, "
                      f"-n 2 {w2:.2f} s (ranks that ran cells: {u2}; mean imbalance {i2:.3f}): speed-up {w1 / w2:.2f}"
                      " (owner-computes: 1.00)", flush=True)
            measured["ranks"] = float(np.median(ratios))
            if a.repeat > 1:
                print(f"   ranks speed-ups {', '.join(f'{r:.2f}' for r in ratios)}: median {np.median(ratios):.2f}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if a.band is None:
        return
    costs = band_costs(a.band)
    srcs = {k: v[1] for k, v in costs.items()}
    costs = {k: v[0] for k, v in costs.items()}
    tot = sum(C.sum() for C in costs.values())
    print(f"3. band costs from {a.band} ({srcs}): " + ", ".join(
        f"{k} {C.shape[1]} cells x {C.shape[0]} steps" for k, C in costs.items()) + f", {tot:.1f} cell-s in all")
    ranks = [1, 2, 8, 64]
    rows = []
    for label, cs in (("demo", costs), (f"band x{a.replicate}",
                                         {k: (np.tile(C, (1, a.replicate)) if k == "band" else C)
                                          for k, C in costs.items()})):
        for r in scaling(cs, ranks, a.workers):
            r["case"] = label
            r["cells"] = int(sum(C.shape[1] for C in cs.values()))
            rows.append(r)
            print(f"   {label:>10} ({r['cells']:3d} cells), {r['ranks']:2d} ranks x {a.workers} worker: "
                  f"farm {r['farm_s']:8.1f} s (speed-up {r['owner_computes_s'] / r['farm_s']:5.2f}), ideal "
                  f"{r['ideal_s']:8.1f} s, owner-computes {r['owner_computes_s']:8.1f} s")
    import json
    summ = a.band / "summary.json"
    if summ.exists():
        ws = json.loads(summ.read_text()).get("dem_wall_time_s")
        if ws:
            w = predict(costs, 2)["farm"]
            print(f"   check of the model: 1 rank x 2 workers (the demo's setting) predicted {w:.1f} s of cell runs; "
                  f"the run's measured DEM wall time {ws:.1f} s (includes the initial probe and the Python between runs)")
    if "ranks" in measured:
        print(f"   measured here, 1 against 2 ranks ({a.cells} equal cells on one rank's partition): {measured['ranks']:.2f}"
              + (" (median)" if a.repeat > 1 else ""))
    fig = a.fig
    fig.parent.mkdir(parents=True, exist_ok=True)
    from multiscale.output import pyplot, write_csv
    keys = ["case", "cells", "ranks", "slots", "farm_s", "ideal_s", "owner_computes_s"]
    cols = {k: [r[k] for r in rows] for k in keys}
    cols["case"] = [0 if c == "demo" else 1 for c in cols["case"]]
    write_csv(fig.with_suffix(".csv"), cols, [
        f"predicted DEM wall time [s] of the shear band DEM demo (case 0: its {rows[0]['cells']} cells; case 1: the "
        f"band {a.replicate} x finer, each band cell's cost history repeated) on ranks x {a.workers} worker(s): farm ="
        " LPT on the previous step's measured costs (benchmarks/bench_farm.py), ideal = per step max(total/slots,"
        " longest cell), owner_computes = every cell on its points' rank (band on one partition)",
        f"per-cell costs from {a.band} ({srcs})"])
    plt = pyplot()
    f, ax = plt.subplots(figsize=(8.5, 4.2))
    for case, mk in ((0, "o"), (1, "s")):
        sel = [i for i, c in enumerate(cols["case"]) if c == case]
        r = np.array(cols["ranks"])[sel]
        lab = "demo" if case == 0 else f"band x{a.replicate}"
        ax.loglog(r, np.array(cols["farm_s"])[sel], mk + "-", label=f"{lab}: farm (LPT)")
        ax.loglog(r, np.array(cols["ideal_s"])[sel], mk + ":", label=f"{lab}: ideal", alpha=0.6)
        ax.loglog(r, np.array(cols["owner_computes_s"])[sel], mk + "--", label=f"{lab}: owner computes", alpha=0.6)
    if "ranks" in measured:
        ax.plot([], [], " ", label=f"measured here, {a.cells} equal cells on one rank:\n1 -> 2 ranks x{measured['ranks']:.2f}"
                + (f" (median of {a.repeat})" if a.repeat > 1 else ""))
    ax.set_xlabel("MPI ranks (1 worker each)")
    ax.set_ylabel("DEM wall time of the run [s]")
    ax.set_xticks(ranks, [str(r) for r in ranks])
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    ax.set_title("shear band DEM demo: predicted DEM wall time")
    f.tight_layout()
    f.savefig(fig.with_suffix(".png"), dpi=120)
    print(f"   wrote {fig.with_suffix('.png')} and {fig.with_suffix('.csv')}")


if __name__ == "__main__":
    main()
