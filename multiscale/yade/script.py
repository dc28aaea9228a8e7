"""YADE script syntax: the only module of multiscale that knows it (as :mod:`multiscale.dem.deck` is the
only one that knows LIGGGHTS decks).

A run's script is a readable Python file for ``yade -n -x``: a header comment, the run's parameters as
one literal dict ``P``, then the body :data:`BODY` (functions shared by every operation: scene, servo,
recording, relaxation) and one operation call. It can be rerun by hand in its run folder
(``yade -n -x script.py``).

Mechanics (all SI): spheres of one ``FrictMat`` in a periodic cell (``O.periodic``); Hertz-Mindlin
contacts (``Ip2_FrictMat_FrictMat_MindlinPhys``, ``Law2_ScGeom_MindlinPhys_Mindlin``): the law of
LIGGGHTS' ``hertz tangential history``. Checked on two spheres (E = 1e8 Pa, nu = 0.3, r = 0.5 mm,
overlap 2 um): YADE's normal force, normal tangent stiffness and shear stiffness equal LIGGGHTS'
``4/3 E* sqrt(R*) d^1.5``, ``2 E* sqrt(R* d)`` and ``8 G* sqrt(R* d)`` to 1e-14. The viscous damping
is given as the damping ratios ``betan = betas`` of :func:`damping_ratio` (LIGGGHTS' restitution
damping of Tsuji's form, ``c = 2 sqrt(5/6) |ln e| / sqrt(ln^2 e + pi^2) sqrt(m* k)``): YADE's own
``en`` uses Thornton's formula instead (ratio 0.454 for e = 0.3 against LIGGGHTS' 0.327, measured).
No local (Cundall) damping, no gravity.

The cell is driven by its velocity gradient ``O.cell.velGrad`` (1/s; YADE integrates ``hSize <- (I + dt
velGrad) hSize`` every step). A stress-controlled normal component ``i`` has
``velGrad[i,i] = rmax clamp(kp (target_i - s_ii)/|target_i|, -1, 1)`` each step (``s`` the stress,
tension positive: a too compressive cell expands), the other components keep their imposed values.

Stresses: ``utils.getStress()`` is the Love-Weber sum ``(1/V) sum_c f_c (x) l_c``; in YADE it is
tension positive (measured: an isotropically compressed cell gives a negative trace), so it is written
as is. The script writes ``result.json`` (series and final values) last, after ``O.save`` of the end
state when the run may be committed.
"""
from __future__ import annotations

import pprint

import numpy as np

BODY = r'''
import json, math, sys, time

class MultiscaleFailure(Exception):
    """an expected failure (equilibrium not reached): the runner reports its message"""

def fail(msg):
    print("MultiscaleFailure: " + msg, flush=True)
    raise MultiscaleFailure(msg)

def stress():
    """Love-Weber stress (3x3 list, Pa, tension positive)"""
    s = utils.getStress()
    return [[float(s[i, j]) for j in range(3)] for i in range(3)]

def hsize():
    h = O.cell.hSize
    return [[float(h[i, j]) for j in range(3)] for i in range(3)]

def set_velgrad(L):
    O.cell.velGrad = Matrix3(*[float(L[i][j]) for i in range(3) for j in range(3)])

def set_friction(mu):
    """friction of the material (new contacts) and of every existing contact"""
    O.materials[0].frictionAngle = math.atan(mu)
    for i in O.interactions:
        if i.isReal:
            i.phys.tangensOfFrictionAngle = mu

def coordination():
    n = sum(1 for b in O.bodies if b is not None)
    return 2.0 * sum(1 for i in O.interactions if i.isReal) / max(n, 1)

def solid_fraction():
    return sum(4.0 / 3.0 * math.pi * b.shape.radius ** 3 for b in O.bodies) / O.cell.volume

SERIES = {k: [] for k in ("step", "h", "stress", "ufr", "ke", "coordination", "solid_fraction")}

def record():
    SERIES["step"].append(int(O.iter))
    SERIES["h"].append(hsize())
    SERIES["stress"].append(stress())
    SERIES["ufr"].append(float(utils.unbalancedForce()) if len(O.interactions) else 1.0)
    SERIES["ke"].append(float(utils.kineticEnergy()))
    SERIES["coordination"].append(coordination())
    SERIES["solid_fraction"].append(solid_fraction())

# the drive of the current phase: imposed velocity gradient and stress-controlled normal components
DRIVE = {"L": [[0.0] * 3 for _ in range(3)], "servo": {}, "shear": {}, "rmax": 0.0, "kp": 0.0}

def clamp(e):
    return max(-1.0, min(1.0, e))

def servo():
    """velGrad = imposed part + the normal components of the stress servo"""
    L = [row[:] for row in DRIVE["L"]]
    if DRIVE["servo"] or DRIVE["shear"]:
        s = utils.getStress()
        for i, target in DRIVE["servo"].items():
            e = DRIVE["kp"] * (target - float(s[i, i])) / abs(target)
            L[i][i] = DRIVE["rmax"] * clamp(e)
        if DRIVE["shear"]:
            # shear components held by a pure-shear (spin-free) rate: too much s_ij -> negative d_ij
            pref = max(-(float(s[0, 0]) + float(s[1, 1]) + float(s[2, 2])) / 3.0, 1.0)
            for (i, j), target in DRIVE["shear"].items():
                sij = 0.5 * (float(s[i, j]) + float(s[j, i]))
                L[i][j] = L[j][i] = -0.5 * DRIVE["rmax"] * clamp(DRIVE["kp"] * (sij - target) / pref)
    set_velgrad(L)

def servo_errors():
    s = utils.getStress()
    out = {str(i): abs(float(s[i, i]) / t - 1.0) for i, t in DRIVE["servo"].items()}
    if DRIVE["shear"]:
        pref = max(-(float(s[0, 0]) + float(s[1, 1]) + float(s[2, 2])) / 3.0, 1.0)
        for (i, j), t in DRIVE["shear"].items():
            out[f"{i}{j}"] = abs(0.5 * (float(s[i, j]) + float(s[j, i])) - t) / pref
    return out

def drive(L, servo_targets, rmax, kp, shear=None):
    DRIVE["L"] = [[float(x) for x in row] for row in L]
    DRIVE["servo"] = {int(i): float(t) for i, t in servo_targets.items()}
    if shear is not None:
        DRIVE["shear"] = {(int(i), int(j)): float(t) for i, j, t in shear}
    DRIVE["rmax"], DRIVE["kp"] = float(rmax), float(kp)
    O.engines[-2].dead = not (DRIVE["servo"] or DRIVE["shear"])     # the servo runner
    set_velgrad(DRIVE["L"])

def scene(mu):
    """engines of every run (the bodies come from the packing or the saved state)"""
    O.engines = [
        ForceResetter(),
        InsertionSortCollider([Bo1_Sphere_Aabb()], allowBiggerThanPeriod=False),
        InteractionLoop([Ig2_Sphere_Sphere_ScGeom(avoidGranularRatcheting=P["avoid_ratcheting"])],
                        [Ip2_FrictMat_FrictMat_MindlinPhys(betan=P["beta_damping"], betas=P["beta_damping"])],
                        [Law2_ScGeom_MindlinPhys_Mindlin()]),
        NewtonIntegrator(damping=0.0, gravity=(0, 0, 0)),
        PyRunner(command="servo()", iterPeriod=P["servo_every"], dead=True),
        PyRunner(command="record()", iterPeriod=P["every"]),
    ]
    O.dt = P["dt"]

def equilibrium(tol_stress, tol_ufr):
    errs = servo_errors()
    ufr = float(utils.unbalancedForce()) if len(O.interactions) else 1.0
    return (all(e <= tol_stress for e in errs.values()) and ufr <= tol_ufr), errs, ufr

def relax(tag, chunk, max_chunks, check_first):
    """run chunks (velGrad: servo only) until equilibrium; returns the chunk count (-1: not reached)"""
    drive([[0.0] * 3 for _ in range(3)], DRIVE["servo"], DRIVE["rmax"], DRIVE["kp"])
    if check_first and equilibrium(P["stress_tol"], P["ufr_tol"])[0]:
        return 0
    for k in range(1, max_chunks + 1):
        O.run(int(chunk), True)
        ok, errs, ufr = equilibrium(P["stress_tol"], P["ufr_tol"])
        print(f"MULTISCALE relax {tag} chunk {k} step {O.iter} ufr {ufr:.3g} servo {errs}", flush=True)
        if ok:
            return k
    return -1

def settle_velgrad():
    """One step with velGrad = 0. YADE applies an assigned velGrad from the step AFTER the assignment
    (the value is deferred to Cell.nextVelGrad, measured: after `velGrad = L; O.run(3)` the cell has
    moved by 2 steps of L, and the third comes in the next step): this step applies the last value
    assigned before it and leaves a zero velocity gradient in effect."""
    set_velgrad([[0.0] * 3 for _ in range(3)])
    O.run(1, True)

def motion(L, servo_targets, n):
    """exactly n applications of the imposed velocity gradient L (servo on servo_targets): n steps
    with L assigned, then one with 0 (settle_velgrad), starting from a zero velocity gradient in effect"""
    drive(L, servo_targets, P["rmax"], P["kp"])
    if n > 0:
        O.run(int(n), True)
        O.engines[-2].dead = True
        settle_velgrad()
    record()

def finish(result, save):
    O.engines[-2].dead = True
    settle_velgrad()     # the saved state has a zero velocity gradient in effect
    if save:
        O.save("out.yade.gz")
    result.update(series=SERIES, h=hsize(), stress=stress(), step=int(O.iter),
                  n_particles=sum(1 for b in O.bodies if b is not None),
                  coordination=coordination(), solid_fraction=solid_fraction(), yade_version=version)
    with open("result.json.tmp", "w") as f:
        json.dump(result, f)
    import os
    os.replace("result.json.tmp", "result.json")

# -- operations ----------------------------------------------------------------------------------

def op_prepare():
    """loose packing -> isotropic servo to P['confining'] with mu_prep (A), then with mu (B)"""
    O.periodic = True
    O.cell.hSize = Matrix3(*[x for row in P["h0"] for x in row])
    mat = O.materials.append(FrictMat(young=P["E"], poisson=P["nu"], density=P["density"],
                                      frictionAngle=math.atan(P["mu_prep"])))
    for (x, y, z), r in zip(P["positions"], P["radii"]):
        O.bodies.append(utils.sphere((x, y, z), r, material=mat))
    scene(P["mu_prep"])
    target = {i: -P["confining"] for i in range(3)}
    drive([[0.0] * 3 for _ in range(3)], target, P["rmax"], P["kp"], shear=P.get("shear_servo", []))
    record()
    out = {"converged": {}}
    for tag, mu in (("A", P["mu_prep"]), ("B", P["mu"])):
        set_friction(mu)
        k = relax(tag, P["chunk"], P["max_chunks"], False)
        out["converged"][tag] = k
        if k < 0:
            fail(f"preparation stage {tag} (friction {mu}) did not reach equilibrium in {P['max_chunks']} x "
                 f"{P['chunk']} steps: stress within {P['stress_tol']} of {P['confining']} Pa and unbalanced "
                 f"force ratio < {P['ufr_tol']}; raise max_chunks or loosen the tolerances")
    finish(out, True)

def op_increment():
    """from the saved state: n steps of the imposed velocity gradient (stress-controlled normal
    components held by the servo), then relaxation (skipped if in equilibrium already and allowed)"""
    O.load(P["state"])
    scene(P["mu"])
    set_friction(P["mu"])
    record()
    motion(P["L"], P["servo"], P["n"])
    out = {"h_after_motion": hsize(), "stress_after_motion": stress()}
    k = relax("R", P["relax_chunk"], P["relax_chunks"], P["skip_relax"] and P["n"] > 0)
    out["converged"] = {"R": k}
    if k < 0:
        fail(f"relaxation after the increment did not reach equilibrium in {P['relax_chunks']} x "
             f"{P['relax_chunk']} steps (stress within {P['stress_tol']}, unbalanced force ratio < "
             f"{P['ufr_tol']}); raise relax_chunks or loosen the tolerances")
    finish(out, P["save"])

def op_dns():
    """from the saved state: one long motion (triaxial, simple shear), not relaxed, not committed"""
    O.load(P["state"])
    scene(P["mu"])
    set_friction(P["mu"])
    record()
    motion(P["L"], P["servo"], P["n"])
    finish({"converged": {}}, False)

t0 = time.process_time()
globals()["op_" + P["op"]]()
'''


def damping_ratio(restitution: float) -> float:
    """The viscous damping ratio of LIGGGHTS' Hertz restitution damping (Tsuji et al. 1992):
    ``sqrt(5/6) |ln e| / sqrt(ln^2 e + pi^2)`` with ``c = 2 ratio sqrt(m* k)`` (0.327 for e = 0.3)."""
    import math
    le = math.log(restitution)
    return math.sqrt(5.0 / 6.0) * abs(le) / math.sqrt(le * le + math.pi ** 2)


def _literal(x):
    """JSON-able plain Python values of numpy arrays and scalars (for the ``P`` dict)."""
    if isinstance(x, dict):
        return {k: _literal(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_literal(v) for v in x]
    if isinstance(x, np.ndarray):
        return _literal(x.tolist())
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


def render(op: str, title: str, params: dict) -> str:
    """The whole script of one run of operation ``op`` ("prepare", "increment", "dns")."""
    if op not in ("prepare", "increment", "dns"):
        raise ValueError(f"unknown YADE operation {op!r}")
    P = _literal(dict(params, op=op))
    P["beta_damping"] = damping_ratio(P["restitution"])
    servo = P.get("servo")
    if isinstance(servo, dict):   # JSON keys are strings; the body wants component indices
        P["servo"] = {str(k): v for k, v in servo.items()}
    head = (f"# multiscale YADE cell: {title}\n"
            "# written by multiscale.yade.script; run by hand with: yade -n -x script.py\n"
            "# SI units (m, kg, s, Pa); stresses and strains tension positive; velGrad in 1/s.\n"
            "P = " + pprint.pformat(P, width=110, compact=True, sort_dicts=True) + "\n"
            "P['servo'] = {int(k): v for k, v in P.get('servo', {}).items()}\n")
    return head + BODY


TWO_SPHERES = r'''
import json, math
m = O.materials.append(FrictMat(young=P["E"], poisson=P["nu"], density=2650.0, frictionAngle=math.atan(10.0)))
r, d1 = P["r"], P["overlap1"]
O.bodies.append(utils.sphere((0, 0, 0), r, material=m, fixed=True))
O.bodies.append(utils.sphere((2 * r - d1, 0, 0), r, material=m, fixed=True))
O.engines = [ForceResetter(), InsertionSortCollider([Bo1_Sphere_Aabb()]),
             InteractionLoop([Ig2_Sphere_Sphere_ScGeom()], [Ip2_FrictMat_FrictMat_MindlinPhys()],
                             [Law2_ScGeom_MindlinPhys_Mindlin()]),
             NewtonIntegrator(damping=0.0, gravity=(0, 0, 0))]
O.dt = 1e-7
O.run(1, True)
i = O.interactions[0, 1]
out = {"Fn1": i.phys.normalForce.norm(), "kn1": i.phys.kn, "ks1": i.phys.ks}
def move(v, n=100):
    # a fixed body moves with its prescribed velocity; one step at rest applies the last motion
    O.bodies[1].state.vel = tuple(x / (n * O.dt) for x in v)
    O.run(n, True)
    O.bodies[1].state.vel = (0, 0, 0)
    O.run(1, True)
move((0, P["shear"], 0))
out["Fs_sheared"] = i.phys.shearForce.norm()
move((-(P["overlap2"] - d1), 0, 0))
out.update(Fs_closed=i.phys.shearForce.norm(), ks2=i.phys.ks, Fn2=i.phys.normalForce.norm())
with open("result.json", "w") as f:
    json.dump(out, f)
'''


def render_two_spheres(E: float, nu: float, r: float, overlap1: float, shear: float, overlap2: float) -> str:
    """The script of the contact-law check: two fixed spheres of radius ``r`` [m] at overlap ``overlap1``;
    the second is moved tangentially by ``shear`` [m] and then towards the first to ``overlap2``. Writes
    normal force, stiffnesses and shear forces [N, N/m] to ``result.json``."""
    P = {"E": E, "nu": nu, "r": r, "overlap1": overlap1, "shear": shear, "overlap2": overlap2}
    return ("# multiscale YADE contact-law check: two Hertz-Mindlin spheres (SI units)\n"
            "P = " + pprint.pformat(P) + "\n" + TWO_SPHERES)


STATE_DUMP = r'''
import json
def v(x, n):
    return [float(x[i]) for i in range(n)]
def m3(M):
    return [[float(M[i, j]) for j in range(3)] for i in range(3)]
out = {}
for path in P["states"]:
    O.load(path)
    c = O.cell
    d = {"iter": int(O.iter), "time": float(O.time), "dt": float(O.dt), "periodic": bool(O.periodic),
         "hSize": m3(c.hSize), "trsf": m3(c.trsf), "velGrad": m3(c.velGrad), "refHSize": m3(c.refHSize),
         "materials": [[type(mt).__name__, float(mt.young), float(mt.poisson), float(mt.density),
                        float(mt.frictionAngle)] for mt in O.materials],
         "engines": [[type(e).__name__, bool(e.dead)] + ([e.command, int(e.iterPeriod), int(e.iterLast)]
                     if type(e).__name__ == "PyRunner" else []) for e in O.engines],
         "bodies": [[b.id, float(b.shape.radius), float(b.state.mass), v(b.state.inertia, 3), v(b.state.pos, 3),
                     v(b.state.ori, 4),
                     v(b.state.vel, 3), v(b.state.angVel, 3), v(b.state.refPos, 3)] for b in O.bodies],
         "interactions": [[i.id1, i.id2, [int(k) for k in i.cellDist], bool(i.isReal)]
                          + ([float(i.geom.penetrationDepth), v(i.geom.normal, 3), v(i.geom.contactPoint, 3),
                              v(i.phys.normalForce, 3), v(i.phys.shearForce, 3), float(i.phys.kn),
                              float(i.phys.ks), float(i.phys.tangensOfFrictionAngle)] if i.isReal else [])
                          for i in O.interactions]}
    out[path] = d
with open("result.json", "w") as f:
    json.dump(out, f)
'''


def render_state_dump(states) -> str:
    """A script that loads each saved state (``O.save``'d ``.yade.gz`` paths) and writes to
    ``result.json`` ``{path: {...}}``: the scene's iteration, time, step, cell matrices and velocity
    gradient, materials, engines (PyRunner command, period, last iteration), every body's radius, mass,
    inertia, position, orientation, velocities and reference position, and every interaction's cell
    shift, overlap, normal, contact point, forces and stiffnesses (SI), the floats as JSON's exact
    round-trip decimals. What two engines' committed states are compared by (the saved files also hold
    wall-clock fields: creation time and pid tags, iterations per second, engines' timings)."""
    P = {"states": [str(s) for s in states]}
    return ("# multiscale YADE saved-state dump (SI units, tension positive)\n"
            "P = " + pprint.pformat(P, width=110) + "\n" + STATE_DUMP)
