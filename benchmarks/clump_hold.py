"""Hold a prepared study_clumps.py state: all six walls servo at the confining stress, no motion; print the
kinetic energies (the time-step check of docs/clumps.md).

    python benchmarks/clump_hold.py RUN_FOLDER OUT STEPS DT_MULTIPLIER KP [MU]
"""
import json, sys, math
from pathlib import Path
import numpy as np
sys.path.insert(0, str(Path(__file__).resolve().parent))
import study_clumps as S
from multiscale.dem import deck, measures as M
from multiscale.dem.params import DEMParams
from multiscale.dem.stl import write_plates
src, out, steps, dtf, kp = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5])
mu = float(sys.argv[6]) if len(sys.argv) > 6 else 0.5
meta = json.loads((src / "meta.json").read_text())
p = DEMParams(n_particles=meta["n_grains"], confining=2e5, mu=mu, kp=kp)
th = deck.parse_thermo((src / "prepare" / "log.lammps").read_text())
lo, hi = S.last_walls(th)
dt = meta["dt"] * dtf
out.mkdir(parents=True, exist_ok=True)
plan = deck.WallPlan(lo=lo, hi=hi, servo=[2e5, 2e5, 2e5], kp=kp, vel_max=min(5.0 * float(hi[0] - lo[0]), 0.4 * meta["skin"] / (2 * dt)))
write_plates(out, lo, hi)
r_mean = float(np.mean([np.array(t)[:, 3].mean() for t in meta["templates"]]))
text = "\n".join([S.header(f"read_restart {(src / 'prepare' / 'out.restart').resolve()}", meta["skin"], p, mu, dt),
    deck.walls(plan), "fix             walls all wall/gran model hertz tangential history mesh n_meshes 6 meshes xlo xhi ylo yhi zlo zhi store_force yes",
    S.integrator(meta["shape"]), S.measures_block(plan, meta["shape"], (2 * meta["box"]) ** 3, r_mean, p, 1000), f"run {steps}", ""])
log, wall, rc = S.run_liggghts(out, text)
t = deck.parse_thermo(log)
for i in range(1, len(t["step"]), max(1, len(t["step"]) // 12)):
    print(int(t["step"][i]), "ke %.3g erot %.3g ker %.3g" % (t["ke"][i], t["erot"][i], t["ke_ratio"][i]), "xhi %.7g" % t["xhi"][i])
print("rc", rc, "wall", round(wall, 1))
