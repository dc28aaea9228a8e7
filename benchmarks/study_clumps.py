"""Feasibility study (issue 17): are clumps (rigid overlapping-sphere grains, LIGGGHTS ``fix multisphere``)
weaker in drained triaxial extension relative to compression than spheres, in the same wall cell?

Hand-made decks, outside the package (``multiscale.dem.deck`` knows no clumps): the walls, servo, materials,
measures and rates are the package's own blocks (``deck.walls``, ``deck.materials``, ``deck.measures``,
``deck.moves``), and only the grains differ:

- the grains are inserted by ``fix insert/pack`` (``particles_in_region N``, random orientation) from five
  templates whose volume-equivalent diameters are 0.8, 0.9, 1.0, 1.1, 1.2 mm, equal numbers of each (the
  package's spheres: uniform in [0.8, 1.2] mm), into the same initial wall box as ``DEMCell.prepare``
  (half side 1.6^(-1) of the box of ``make_packing``, i.e. the same initial solid fraction);
- ``shape = sphere``: ``fix particletemplate/sphere`` + ``fix nve/sphere`` (the control on the same path);
  ``clump2``: two equal spheres at centre distance ``s`` (aspect ratio (2 + s/r)/2); ``clump3``: three in a
  line; ``ms1``: a one-sphere ``particletemplate/multisphere`` (the cost of the multisphere machinery alone);
- a clump is integrated by ``fix multisphere`` (not ``nve/sphere``); its kinetic energies come from
  ``compute ke/multisphere`` and ``erotate/multisphere``; the equilibrium flag drops the unbalanced-force
  ratio (per-sphere forces of a clump are not balanced: the rigid constraint carries the rest) and keeps the
  kinetic-energy ratio and the wall-stress tolerance; the sphere decks use the same flag, so the two are
  consolidated alike.

Consolidation as ``DEMCell.prepare``: isotropic servo to ``--confining`` with ``mu_prep`` (stage A), then
``mu`` (stage B), ``write_restart``; then drained TC and TE from that restart (x, y walls servo at the
confining stress, z walls shortened or stretched at the package's rate ``I / (d sqrt(rho / p))`` to
``--axial``), one LIGGGHTS process each. Wall stresses are exact (mesh forces over the current areas); the
deck's Love-Weber stress of a clump assembly is the *sphere-level* virial (contacts' branch vectors to the
sphere centres, the clumps' internal constraint forces missing), so it is printed but it is not the clumps'
stress. Outputs in ``--out``: per run folder the deck, log and ``history.csv``; ``summary.csv``.

    python benchmarks/study_clumps.py --shape clump2 --aspect 1.4 --n 500 --out /tmp/clumps/c2
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from multiscale.dem import deck
from multiscale.dem import measures as M
from multiscale.dem.params import DEMParams
from multiscale.dem.stl import write_plates

SEEDS = [15485863, 32452843, 49979687, 67867967, 86028121, 104395301, 122949823, 141650939]
SIZES = (0.8e-3, 0.9e-3, 1.0e-3, 1.1e-3, 1.2e-3)      # volume-equivalent diameters of the templates [m]


# -- clump geometry (closed forms checked against LIGGGHTS' Monte Carlo in the log) -----------------------

def line_clump(n: int, aspect: float) -> np.ndarray:
    """``n`` equal unit spheres (r = 1) centred on the x axis, overall length ``2 aspect``: rows (x, y, z, r)."""
    if n == 1:
        return np.array([[0.0, 0.0, 0.0, 1.0]])
    s = 2.0 * (aspect - 1.0) / (n - 1)        # centre spacing (length 2 + (n-1) s = 2 aspect)
    if not 0 < s < 2:
        raise ValueError(f"aspect {aspect} with {n} spheres: spacing {s} not in (0, 2)")
    x = (np.arange(n) - 0.5 * (n - 1)) * s
    return np.stack([x, 0 * x, 0 * x, np.ones(n)], -1)


def line_clump_volume_inertia(c: np.ndarray, npts: int = 200001) -> tuple[float, float, float]:
    """Volume, and the principal moments of inertia per unit density (I_axis, I_transverse) of a union of
    spheres centred on the x axis: slices x -> disc of radius max_k sqrt(r_k^2 - (x - x_k)^2)."""
    x = np.linspace((c[:, 0] - c[:, 3]).min(), (c[:, 0] + c[:, 3]).max(), npts)
    a2 = np.max(np.maximum(c[None, :, 3] ** 2 - (x[:, None] - c[None, :, 0]) ** 2, 0.0), axis=1)
    area = np.pi * a2
    V = np.trapz(area, x)
    xc = np.trapz(area * x, x) / V
    Iax = np.trapz(0.5 * np.pi * a2 ** 2, x)                          # disc: (1/2) m a^2
    Itr = np.trapz(0.25 * np.pi * a2 ** 2 + area * (x - xc) ** 2, x)   # disc about a diameter + shift
    return float(V), float(Iax), float(Itr)


def two_sphere_volume(r: float, s: float) -> float:
    """Closed form: two spheres of radius r at centre distance s < 2r (lens subtracted)."""
    return 2 * 4.0 / 3.0 * math.pi * r ** 3 - math.pi * (4 * r + s) * (2 * r - s) ** 2 / 12.0


def templates(shape: str, aspect: float) -> tuple[list[np.ndarray], float]:
    """Per size of :data:`SIZES` the template spheres (x, y, z, r) [m], and the unit clump's volume-equivalent
    diameter over its sphere diameter (to scale the time step)."""
    n = {"sphere": 1, "ms1": 1, "clump2": 2, "clump3": 3}[shape]
    unit = line_clump(n, aspect if n > 1 else 1.0)
    V, _, _ = line_clump_volume_inertia(unit)
    d_eq_unit = (6.0 * V / math.pi) ** (1.0 / 3.0)          # for r = 1
    out = []
    for d in SIZES:
        k = d / d_eq_unit                                    # scale: r = k
        out.append(unit * k)
    return out, d_eq_unit / 2.0


def _is_prime(k: int) -> bool:
    return k > 1 and all(k % d for d in range(2, int(k ** 0.5) + 1))


def seeds(seed: int) -> list[int]:
    """The eight LIGGGHTS seeds (primes > 10000) of packing ``seed`` (0: :data:`SEEDS`)."""
    if seed == 0:
        return list(SEEDS)
    out, k = [], 10007 + 7919 * seed
    while len(out) < len(SEEDS):
        k += 1
        if _is_prime(k):
            out.append(k)
            k += 1000
    return out


def grain_block(shape: str, aspect: float, density: float, n: int, half: float, seed: int = 0,
                orientation: str = "random") -> tuple[str, float]:
    """Templates, distribution and the insertion (deck text), and the smallest sphere radius [m].

    ``orientation``: ``random`` (insert/pack's random rotations: an isotropic fabric), or ``horizontal``
    (clumps only: each size's template in four copies with its long axis in the x-y plane at azimuths 0, 45,
    90, 135 degrees, inserted unrotated, ``orientation template``: long axes perpendicular to z, the
    "bedding" of a pluviated sand; no rotation about z is preferred)."""
    SEEDS = seeds(seed)
    tpl, _ = templates(shape, aspect)
    w = np.array(SIZES) ** 3
    w = w / w.sum()                                          # mass fractions of equal numbers
    if orientation == "horizontal":
        if shape in ("sphere", "ms1"):
            raise SystemExit("--orientation horizontal needs a clump shape")
        rot = []
        for t, wk in zip(tpl, w):
            for phi in np.radians([0.0, 45.0, 90.0, 135.0]):
                c, sn = math.cos(phi), math.sin(phi)
                t2 = t.copy()
                t2[:, 0], t2[:, 1] = c * t[:, 0] - sn * t[:, 1], sn * t[:, 0] + c * t[:, 1]
                rot.append((t2, wk / 4))
        tpl, w = [r[0] for r in rot], np.array([r[1] for r in rot])
        orient = "template"
    elif orientation == "random":
        orient = "random"
    else:
        raise SystemExit(f"--orientation: random or horizontal, got {orientation!r}")
    extra = seeds(seed + 1000)
    tseed = lambda k: SEEDS[k] if k < 5 else extra[(k - 5) % len(extra)] + 2 * ((k - 5) // len(extra))
    tseeds = []
    for k in range(len(tpl)):       # distinct primes for the templates past the fifth
        q = tseed(k)
        while not _is_prime(q) or q in tseeds:
            q += 1
        tseeds.append(q)
    lines = []
    for k, t in enumerate(tpl):
        if shape == "sphere":
            lines.append(f"fix pts{k + 1} all particletemplate/sphere {tseeds[k]} atom_type 1 density constant "
                         f"{deck.g(density)} radius constant {deck.g(t[0, 3])}")
        else:
            sph = " ".join(" ".join(deck.g(v) for v in row) for row in t)
            lines.append(f"fix pts{k + 1} all particletemplate/multisphere {tseeds[k]} atom_type 1 density constant "
                         f"{deck.g(density)} nspheres {len(t)} ntry 1000000 spheres {sph} type {k + 1}")
    dist = " ".join(f"pts{k + 1} {w[k]:.10f}" for k in range(len(tpl)))
    lines.append(f"fix pdd all particledistribution/discrete {SEEDS[6]} {len(tpl)} {dist}")
    h = deck.g(half * (1 - 1e-6))
    lines.append(f"region ins block -{h} {h} -{h} {h} -{h} {h} units box")
    lines.append(f"fix ins all insert/pack seed {SEEDS[7]} distributiontemplate pdd insert_every once "
                 f"overlapcheck yes all_in yes orientation {orient} maxattempt 2000 particles_in_region {n} region ins")
    return "\n".join(lines), float(min(t[:, 3].min() for t in tpl))


def header(start: str, skin: float, p: DEMParams, mu: float, dt: float) -> str:
    return "\n".join([
        "atom_style      sphere", "atom_modify     map array", "boundary        f f f", "newton          off",
        "communicate     single vel yes", "units           si", start,
        f"neighbor        {deck.g(skin)} bin", "neigh_modify    delay 0", "hard_particles  yes",
        deck.materials(p.E, p.nu, p.restitution, mu, p.rolling, p.rolling_model, p.rolling_damping,
                       p.rolling_stiffness),
        f"pair_style      gran model {deck.contact_model(p.rolling, p.rolling_model, p.rolling_torsion)}",
        "pair_coeff      * *", f"timestep        {deck.g(dt)}"])


def measures_block(plan, shape: str, box_volume: float, r_mean: float, p: DEMParams, every: int) -> str:
    m = deck.measures(plan, box_volume=box_volume, r_mean=r_mean, E_star=M.hertz_estar(p.E, p.nu),
                      stress_tol=p.stress_tol, ufr_tol=p.ufr_tol, ke_tol=p.ke_tol, thermo_every=every)
    if shape != "sphere":
        m = m.replace("compute erot all erotate/sphere", "compute erot all erotate/multisphere")
        m = m.replace("compute ket all ke\n", "compute ket all ke/multisphere\n")
    # the same equilibrium flag for every shape: no unbalanced-force ratio (meaningless per sphere of a clump)
    m = m.replace(f"variable conv equal (v_ufr<{deck.g(p.ufr_tol)})*", "variable conv equal ")
    return m


def integrator(shape: str) -> str:
    return "fix             integr all nve/sphere" if shape == "sphere" else "fix             ms all multisphere"


def run_liggghts(rundir: Path, text: str, timeout: float = 3 * 3600) -> tuple[str, float, int]:
    (rundir / "in.lmp").write_text(text)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    t0 = time.perf_counter()
    r = subprocess.run(["nice", "-n", "19", "liggghts", "-in", "in.lmp", "-screen", "screen.txt", "-log", "log.lammps"], cwd=rundir,
                       env=env, timeout=timeout)
    wall = time.perf_counter() - t0
    log = (rundir / "log.lammps").read_text() if (rundir / "log.lammps").exists() else ""
    return log, wall, r.returncode


def last_walls(th: dict) -> tuple[np.ndarray, np.ndarray]:
    lo = np.array([th[k][-1] for k in ("xlo", "ylo", "zlo")])
    hi = np.array([th[k][-1] for k in ("xhi", "yhi", "zhi")])
    return lo, hi


def hold(argv: list[str]) -> None:
    """``study_clumps.py hold RUN_FOLDER OUT STEPS DT_MULTIPLIER KP [MU]``: hold a prepared state of this study
    (RUN_FOLDER/prepare) for STEPS steps, all six walls servo at 200 kPa, no motion, at DT_MULTIPLIER x the
    preparation's time step, and print the kinetic energies [J] (the time-step check of docs/clumps.md)."""
    if len(argv) not in (5, 6):
        raise SystemExit("usage: study_clumps.py hold RUN_FOLDER OUT STEPS DT_MULTIPLIER KP [MU]")
    src, out, steps, dtf, kp = Path(argv[0]), Path(argv[1]), int(argv[2]), float(argv[3]), float(argv[4])
    mu = float(argv[5]) if len(argv) > 5 else 0.5
    meta = json.loads((src / "meta.json").read_text())
    p = DEMParams(n_particles=meta["n_grains"], confining=2e5, mu=mu, kp=kp)
    lo, hi = last_walls(deck.parse_thermo((src / "prepare" / "log.lammps").read_text()))
    dt = meta["dt"] * dtf
    out.mkdir(parents=True, exist_ok=True)
    plan = deck.WallPlan(lo=lo, hi=hi, servo=[2e5, 2e5, 2e5], kp=kp,
                         vel_max=min(5.0 * float(hi[0] - lo[0]), 0.4 * meta["skin"] / (2 * dt)))
    write_plates(out, lo, hi)
    r_mean = float(np.mean([np.array(t)[:, 3].mean() for t in meta["templates"]]))
    text = "\n".join([
        header(f"read_restart {(src / 'prepare' / 'out.restart').resolve()}", meta["skin"], p, mu, dt),
        deck.walls(plan),
        "fix             walls all wall/gran model hertz tangential history mesh n_meshes 6 meshes xlo xhi ylo yhi "
        "zlo zhi store_force yes",
        integrator(meta["shape"]), measures_block(plan, meta["shape"], (2 * meta["box"]) ** 3, r_mean, p, 1000),
        f"run {steps}", ""])
    log, wall, rc = run_liggghts(out, text)
    t = deck.parse_thermo(log)
    for i in range(1, len(t["step"]), max(1, len(t["step"]) // 12)):
        print(int(t["step"][i]), "ke %.3g erot %.3g ker %.3g" % (t["ke"][i], t["erot"][i], t["ke_ratio"][i]),
              "xhi %.7g" % t["xhi"][i])
    print("rc", rc, "wall", round(wall, 1))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--shape", choices=("sphere", "ms1", "clump2", "clump3"), required=True)
    ap.add_argument("--aspect", type=float, default=1.4, help="clump length over width")
    ap.add_argument("--n", type=int, default=500, help="grains (clumps)")
    ap.add_argument("--confining", type=float, default=2e5)
    ap.add_argument("--axial", type=float, default=0.1)
    ap.add_argument("--mu", type=float, default=0.5)
    ap.add_argument("--rolling", type=float, default=0.0)
    ap.add_argument("--rolling-torsion", action="store_true")
    ap.add_argument("--kp", type=float, default=10.0)
    ap.add_argument("--paths", default="TC,TE")
    ap.add_argument("--seed", type=int, default=0, help="packing seed (insertion and template seeds)")
    ap.add_argument("--dt-factor", type=float, default=0.15, help="dt over the Rayleigh time of the smallest sphere "
                    "(0.15: the package's; clumps need 0.075, see docs/clumps.md)")
    ap.add_argument("--orientation", default="random", help="random, or horizontal (clumps' long axes in x-y)")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    p = DEMParams(n_particles=a.n, confining=a.confining, mu=a.mu, rolling=a.rolling, kp=a.kp,
                  rolling_torsion=a.rolling_torsion, dt_factor=a.dt_factor)
    p.check()
    a.out.mkdir(parents=True, exist_ok=True)
    tpl, _ = templates(a.shape, a.aspect)
    # the package's box: make_packing's lattice for n spheres of d_max spacing 1.1 d_max -> half side
    from multiscale.dem.cell import make_packing
    _, _, lo0, hi0 = make_packing(a.n, p.d_min, p.d_max, 0)
    half = float(hi0[0])
    box = 1.6 * half
    r_min = min(float(t[:, 3].min()) for t in tpl)
    r_mean_sph = float(np.mean([t[:, 3].mean() for t in tpl]))
    dt = p.dt_factor * M.rayleigh_time(r_min, p.density, p.E, p.nu)
    skin = 0.3 * p.d_min
    n_sph_per = len(tpl[0])
    meta = {"shape": a.shape, "aspect": a.aspect if n_sph_per > 1 else 1.0, "n_grains": a.n,
            "n_spheres": a.n * n_sph_per, "dt": dt, "skin": skin, "half": half, "box": box, "r_min": r_min,
            "seed": a.seed, "orientation": a.orientation, "dt_factor": a.dt_factor, "mu": a.mu, "rolling": a.rolling, "rolling_torsion": a.rolling_torsion, "kp": a.kp,
            "templates": [t.tolist() for t in tpl]}
    V_grains = a.n / len(SIZES) * sum(line_clump_volume_inertia(t)[0] for t in tpl)
    meta["grain_volume"] = V_grains
    (a.out / "meta.json").write_text(json.dumps(meta, indent=1))
    rows = []
    # ---------------- prepare ----------------
    prep = a.out / "prepare"
    prep.mkdir(exist_ok=True)
    if not (prep / "out.restart").exists():
        lo, hi = -half * np.ones(3), half * np.ones(3)
        c = a.confining
        plan = deck.WallPlan(lo=lo, hi=hi, servo=[c, c, c], kp=p.kp,
                             vel_max=min(5.0 * float(hi[0] - lo[0]), 0.4 * skin / (2 * dt)))
        write_plates(prep, lo, hi)
        grains, _ = grain_block(a.shape, a.aspect, p.density, a.n, half, a.seed, a.orientation)
        b = deck.g(box)
        text = "\n".join([
            f"# study_clumps prepare: {a.shape} aspect {meta['aspect']} n {a.n}",
            header(f"region domain block -{b} {b} -{b} {b} -{b} {b} units box\ncreate_box 2 domain", skin, p,
                   p.mu_prep, dt),
            deck.walls(plan),
            "fix             walls all wall/gran model hertz tangential history mesh n_meshes 6 meshes xlo xhi "
            "ylo yhi zlo zhi store_force yes",
            integrator(a.shape), grains,
            measures_block(plan, a.shape, (2 * box) ** 3, r_mean_sph, p, 2000),
            "run 1", "unfix ins",
            deck.converge("A", p.chunk, p.max_chunks), deck.friction(p.mu), deck.converge("B", p.chunk, p.max_chunks),
            "write_restart out.restart", ""])
        log, wall, rc = run_liggghts(prep, text)
        (prep / "wall.json").write_text(json.dumps({"wall_s": wall, "rc": rc}))
        if rc != 0 or not (prep / "out.restart").exists():
            raise SystemExit(f"prepare failed (rc {rc}); see {prep}/log.lammps and screen.txt")
    log = (prep / "log.lammps").read_text()
    th = deck.parse_thermo(log)
    flags = deck.converged_flags(log)
    lo, hi = last_walls(th)
    L = hi - lo
    phi = V_grains / float(np.prod(L))
    wall_prep = json.loads((prep / "wall.json").read_text())["wall_s"]
    print(f"[clumps] {a.shape}: prepared, converged {flags}, steps {int(th['step'][-1])}, solid fraction "
          f"{phi:.4f}, L {L}, spheres {int(th['atoms'][-1])}, {wall_prep:.0f} s", flush=True)
    # ---------------- triaxial ----------------
    rate = p.inertial_target / (p.d_mean * math.sqrt(p.density / a.confining))
    n = int(math.ceil(a.axial / rate / dt))
    every = max(n // 200, 1)
    vmax = min(max(10.0 * rate * float(np.max(L)), 1e-4), 0.4 * skin / (2 * dt))
    kp = M.servo_gain(p.kp, p.inertial_target)
    summ = {}
    for path in a.paths.split(","):
        ext = path == "TE"
        d = a.out / path
        d.mkdir(exist_ok=True)
        if not (d / "wall.json").exists():
            c = a.confining
            plan = deck.WallPlan(lo=lo, hi=hi, servo=[c, c, None], rate=[0.0, 0.0, rate if ext else -rate],
                                 vel_max=vmax, kp=kp)
            write_plates(d, lo, hi)
            start, _ = deck.moves(plan)
            text = "\n".join([
                f"# study_clumps {path}: {a.shape} aspect {meta['aspect']} n {a.n}",
                header(f"read_restart {(prep / 'out.restart').resolve()}", skin, p, p.mu, dt),
                deck.walls(plan),
                "fix             walls all wall/gran model hertz tangential history mesh n_meshes 6 meshes xlo "
                "xhi ylo yhi zlo zhi store_force yes",
                integrator(a.shape),
                measures_block(plan, a.shape, (2 * box) ** 3, r_mean_sph, p, every),
                f"dump dg all custom {max(n // 20, 1)} grains.dump id x y z fx fy fz radius",
                "dump_modify dg sort id",
                start, f"run {n}", ""])
            log_t, wall, rc = run_liggghts(d, text)
            (d / "wall.json").write_text(json.dumps({"wall_s": wall, "rc": rc, "steps": n}))
            if rc != 0:
                raise SystemExit(f"{path} failed (rc {rc}); see {d}/log.lammps and screen.txt")
        w = json.loads((d / "wall.json").read_text())
        t = deck.parse_thermo((d / "log.lammps").read_text())
        # the first row after read_restart has zero mesh forces: drop it
        t = {k: v[1:] for k, v in t.items()}
        Lt = M.lengths(t)
        eps = M.log_strain(Lt, L)
        ws = M.wall_stresses(t)["mean"]                       # tension positive
        lw = M.love_weber(t)
        s_w = -ws
        s_lw = -np.stack([lw[:, 0, 0], lw[:, 1, 1], lw[:, 2, 2]], -1)
        def ratio(s):
            lat = 0.5 * (s[:, 0] + s[:, 1])
            return np.maximum(lat / s[:, 2] if ext else s[:, 2] / lat, 1.0)
        sr_w, sr_lw = ratio(s_w), ratio(s_lw)
        ev = eps.sum(-1)
        ax = np.abs(eps[:, 2])
        k = int(np.argmax(sr_w))
        cpu = float(t["cpu"][-1])
        hist = {"step": t["step"], "eps_xx": eps[:, 0], "eps_yy": eps[:, 1], "eps_zz": eps[:, 2], "eps_v": ev,
                "wall_xx": ws[:, 0], "wall_yy": ws[:, 1], "wall_zz": ws[:, 2], "sr_wall": sr_w,
                "sr_love_weber_spheres": sr_lw, "ke_ratio": t["ke_ratio"],
                "contacts_per_grain": t["ncontact2"] / a.n}
        np.savetxt(d / "history.csv", np.stack(list(hist.values()), -1), delimiter=",",
                   header=",".join(hist), comments="")
        s = {"shape": a.shape, "aspect": meta["aspect"], "seed": a.seed, "orientation": a.orientation, "dt_factor": a.dt_factor, "path": path, "n_grains": a.n,
             "n_spheres": int(t["atoms"][-1]), "mu": a.mu, "rolling": a.rolling, "solid_fraction_prep": phi,
             "peak_sr_wall": float(sr_w[k]), "axial_at_peak": float(ax[k]), "eps_v_at_peak": float(ev[k]),
             "end_sr_wall": float(sr_w[-1]), "eps_v_end": float(ev[-1]), "axial_end": float(ax[-1]),
             "peak_sr_lw_spheres": float(sr_lw.max()), "ke_ratio_max": float(np.max(t["ke_ratio"])),
             "contacts_per_grain_end": float(t["ncontact2"][-1] / a.n),
             "steps": int(w["steps"]), "dt": dt, "rate": rate, "wall_s": float(w["wall_s"]), "cpu_s": cpu,
             "us_per_step": 1e6 * cpu / w["steps"], "prep_steps": int(th["step"][-1]), "prep_wall_s": wall_prep}
        summ[path] = s
        print(f"[clumps] {a.shape} {path}: peak sr (walls) {s['peak_sr_wall']:.3f} at {100 * s['axial_at_peak']:.2f} %, "
              f"end {s['end_sr_wall']:.3f}, eps_v end {100 * s['eps_v_end']:.2f} %, sphere-level LW peak "
              f"{s['peak_sr_lw_spheres']:.3f}, {n} steps, {cpu:.0f} s cpu ({s['us_per_step']:.0f} us/step)", flush=True)
        rows.append(s)
    if "TC" in summ and "TE" in summ:
        r = summ["TE"]["peak_sr_wall"] / summ["TC"]["peak_sr_wall"]
        for s in rows:
            s["te_over_tc_wall"] = r
        print(f"[clumps] {a.shape}: TE/TC peak sr (walls) {r:.3f}", flush=True)
    keys = list(rows[0])
    with open(a.out / "summary.csv", "w") as f:
        f.write(",".join(keys) + "\n")
        for s in rows:
            f.write(",".join(str(s.get(k, "")) for k in keys) + "\n")


if __name__ == "__main__":
    if sys.argv[1:2] == ["hold"]:
        hold(sys.argv[2:])
    else:
        main()
