"""LIGGGHTS deck syntax: the only module of multiscale that knows it.

Decks are rendered from the skeletons in ``liggghts_templates/`` (placeholders ``{{name}}``); this
module fills them with blocks (materials, walls, measurements, run control), writes the ``read_data``
file of a fresh packing, and parses the thermo table back from a log.

Conventions: SI units. Atom type 1 = grains, type 2 = walls (frictionless, no rolling resistance).
Wall faces are ``xlo, xhi, ylo, yhi, zlo, zhi``; a stress-controlled axis moves its ``hi`` face with a
proportional controller on the force, whose target ``sigma * area`` is re-evaluated each step from the
current wall positions (see :func:`walls`). The thermo columns are
:data:`THERMO`; pressures printed by LIGGGHTS are compression positive (minus the stress).

A periodic cell (``periodic_*`` functions, ``liggghts_templates/periodic_*.in``) has no walls: one
``fix deform`` drives the three box lengths, with an in-deck stress servo on the pair pressure
tensor for the stress-controlled axes; its thermo columns are :data:`PERIODIC_THERMO`.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

TEMPLATES = Path(__file__).resolve().parents[2] / "liggghts_templates"
FACES = ("xlo", "xhi", "ylo", "yhi", "zlo", "zhi")

#: (column name, thermo expression), in print order.
THERMO = [
    ("step", "step"), ("atoms", "atoms"), ("ke", "c_ket"), ("erot", "c_erot"),
    ("xlo", "f_xlo[7]"), ("xhi", "f_xhi[7]"), ("ylo", "f_ylo[8]"), ("yhi", "f_yhi[8]"),
    ("zlo", "f_zlo[9]"), ("zhi", "f_zhi[9]"),
    ("f_xlo", "f_xlo[1]"), ("f_xhi", "f_xhi[1]"), ("f_ylo", "f_ylo[2]"), ("f_yhi", "f_yhi[2]"),
    ("f_zlo", "f_zlo[3]"), ("f_zhi", "f_zhi[3]"),
    ("pxx", "c_pp[1]"), ("pyy", "c_pp[2]"), ("pzz", "c_pp[3]"),
    ("pxy", "c_pp[4]"), ("pxz", "c_pp[5]"), ("pyz", "c_pp[6]"),
    ("wbx", "c_wb[1]"), ("wby", "c_wb[2]"), ("wbz", "c_wb[3]"),
    ("ncontact2", "c_ncs"), ("fnet_mean", "c_fnm"), ("vol_box", "v_vbox"),
    ("ufr", "v_ufr"), ("ke_ratio", "v_ker"), ("conv", "v_conv"), ("cpu", "cpu"),
]


def template(name: str) -> str:
    return (TEMPLATES / name).read_text()


def render(text: str, **values) -> str:
    """Replace every ``{{key}}``; an unfilled placeholder is a bug and raises KeyError."""
    def sub(m):
        k = m.group(1)
        if k not in values:
            raise KeyError(f"deck placeholder {{{{{k}}}}} not filled")
        return str(values[k])
    return re.sub(r"\{\{(\w+)\}\}", sub, text)


def g(x: float) -> str:
    """A float literal for a deck (full precision)."""
    return repr(float(x))


# -- data file -------------------------------------------------------------------------------------

def write_data(path: Path, positions, radii, density: float, box_lo, box_hi) -> Path:
    """``read_data`` file (atom_style sphere: id type diameter density x y z)."""
    positions, radii = np.asarray(positions, float), np.asarray(radii, float)
    lines = ["multiscale DEM packing", "", f"{len(radii)} atoms", "2 atom types", ""]
    for k, ax in enumerate("xyz"):
        lines.append(f"{g(box_lo[k])} {g(box_hi[k])} {ax}lo {ax}hi")
    lines += ["", "Atoms", ""]
    for i, (x, r) in enumerate(zip(positions, radii)):
        lines.append(f"{i + 1} 1 {g(2 * r)} {g(density)} {g(x[0])} {g(x[1])} {g(x[2])}")
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)


# -- blocks ----------------------------------------------------------------------------------------

ROLLING_MODELS = ("epsd", "epsd2", "epsd3", "cdt")
#: rolling models with a viscous rolling damping (``coefficientRollingViscousDamping``)
DAMPED_ROLLING = ("epsd", "epsd3")
#: the pair-style setting of ``rolling_torsion`` (appended to the model chain)
TORSION = " torsionTorque on"


def contact_model(rolling: float, rolling_model: str = "epsd2", torsion: bool = False) -> str:
    """The contact model string of the pair style and the walls (``gran model ...``).

    ``hertz tangential history`` when there is no rolling resistance (``rolling == 0``): that chain is
    in LIGGGHTS' compiled whitelist, so its optimised kernel runs (1.28x faster loop measured on a
    1000-grain advance, docs/dem.md). With ``rolling > 0``: ``... rolling_friction <rolling_model>``,
    which LIGGGHTS runs unoptimised (it warns that the model "is not located in any whitelist").
    ``torsion`` (epsd, epsd2, epsd3 only): ``torsionTorque on``, the rolling spring also resists the
    relative rotation about the contact normal (LIGGGHTS' default ``off`` removes it; see docs/dem.md,
    "Rolling resistance", for why that default lets the spin grow)."""
    if rolling_model not in ROLLING_MODELS:
        raise ValueError(f"rolling_model must be one of {ROLLING_MODELS}, got {rolling_model!r}")
    base = "hertz tangential history"
    if not rolling > 0:
        return base
    if torsion and rolling_model == "cdt":
        raise ValueError("torsionTorque exists for the epsd models only, not for cdt")
    return f"{base} rolling_friction {rolling_model}" + (TORSION if torsion else "")


def legacy_contact_model(rolling_model: str = "epsd2") -> str:
    """The model string every deck carried before :func:`contact_model` (``rolling_friction`` even with a
    rolling coefficient of 0): what a cell folder without a stored model string was prepared with."""
    return f"hertz tangential history rolling_friction {rolling_model}"


def materials(E: float, nu: float, restitution: float, mu: float, rolling: float,
              rolling_model: str = "epsd", rolling_damping: float = 0.3, rolling_stiffness: float = 2.25) -> str:
    """Every ``fix property/global`` (fixed IDs, so re-issuing one replaces it, e.g. the friction).
    Without rolling resistance (``rolling == 0``, the model of :func:`contact_model` has no
    ``rolling_friction``) the rolling coefficients are left out. ``rolling_damping``: the viscous
    rolling damping ratio of epsd and epsd3; ``rolling_stiffness``: epsd3's prefactor of the rolling
    stiffness ``k_r = rolling_stiffness k_n mu_r^2 r_eff^2`` (LIGGGHTS scalar ``rollingStiffness``)."""
    e = g(restitution)
    extra = []
    if rolling > 0 and rolling_model in DAMPED_ROLLING:
        extra.append(f"fix m_rvd all property/global coefficientRollingViscousDamping peratomtypepair 2 "
                     f"{g(rolling_damping)} 0.0 0.0 0.0")
    if rolling > 0 and rolling_model == "epsd3":
        extra.append(f"fix m_rks all property/global rollingStiffness scalar {g(rolling_stiffness)}")
    return "\n".join(extra + [
        f"fix m_E all property/global youngsModulus peratomtype {g(E)} {g(E)}",
        f"fix m_nu all property/global poissonsRatio peratomtype {g(nu)} {g(nu)}",
        f"fix m_e all property/global coefficientRestitution peratomtypepair 2 {e} {e} {e} {e}",
        friction(mu)] + ([
        f"fix m_rmu all property/global coefficientRollingFriction peratomtypepair 2 {g(rolling)} 0.0 0.0 0.0",
    ] if rolling > 0 else []))


def friction(mu: float) -> str:
    return f"fix m_mu all property/global coefficientFriction peratomtypepair 2 {g(mu)} 0.0 0.0 0.0"


#: fix deform remap mode of a periodic cell's mechanical runs (see the periodic section below)
PERIODIC_REMAP = "v"


@dataclass
class WallPlan:
    """How each axis is driven in one run.

    ``lo``, ``hi``: current wall coordinates (3,). For axis i, ``servo[i]`` set means stress control with
    target compressive stress ``servo[i]`` [Pa] (hi wall moved by the controller, lo wall fixed);
    otherwise both walls move with true strain rate ``rate[i]`` [1/s] (tension positive), symmetric
    about the centre. ``vel_max`` [m/s] and ``kp`` (on the relative force error) tune the controller.
    """
    lo: np.ndarray
    hi: np.ndarray
    servo: list = field(default_factory=lambda: [None, None, None])
    rate: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    vel_max: float = 0.05
    kp: float = 10.0
    remap: str = PERIODIC_REMAP   # periodic cell only: fix deform remap mode, "v" or "x"


def walls(plan: WallPlan) -> str:
    """Mesh fixes for the six faces, the length/area variables and the stress controllers.

    A stress-controlled axis moves its hi face with ``fix move/mesh ... linear/variable`` at
    ``v = vel_max * clamp(kp * (F - F_target) / F_target, -1, 1)`` where ``F`` is the mean normal force
    of the two faces of that axis and ``F_target = sigma * A`` with the current area. This replaces
    LIGGGHTS' ``mesh/surface/stress/servo``, whose reported force was seen to jump by about 10 % (one
    contact) while the controller kept using another value (docs/dem.md). The controller is off for the
    first step of every run (``elapsed > 1``): that step sees a double-counted mesh force.
    """
    out = ["variable zero equal 0.0",
           "variable Lx equal f_xhi[7]-f_xlo[7]",
           "variable Ly equal f_yhi[8]-f_ylo[8]",
           "variable Lz equal f_zhi[9]-f_zlo[9]",
           "variable Ax equal v_Ly*v_Lz",
           "variable Ay equal v_Lx*v_Lz",
           "variable Az equal v_Lx*v_Ly"]
    c = 0.5 * (np.asarray(plan.lo) + np.asarray(plan.hi))
    for i, ax in enumerate("xyz"):
        for side, pos in (("lo", plan.lo[i]), ("hi", plan.hi[i])):
            face = ax + side
            ref = c.copy()
            ref[i] = pos
            refs = " ".join(g(v) for v in ref)
            out.append(f"fix {face} all mesh/surface/stress file {face}.stl type 2 reference_point {refs}")
    ctrl = servo_controllers(plan.servo, plan.kp, plan.vel_max)
    return "\n".join(out + ([ctrl] if ctrl else []))


#: the servo velocity cap of a K0 preparation (``DEMParams.preparation = "k0"``): a deck variable, set by
#: :func:`k0_start` for the one-dimensional stage and lowered by :func:`k0_release` for the isotropic one
K0_VEL_MAX = "v_k0vmax"


def k0_start(vel_max: float) -> str:
    """The first lines of a K0 preparation's run block: the z servo's velocity cap [m/s]."""
    return f"variable k0vmax equal {g(vel_max)}"


def k0_release(confining: float, kp: float, vel_max: float, *, stress_tol: float, ufr_tol: float,
               ke_tol: float) -> str:
    """After the one-dimensional stage of a K0 preparation (x and y walls held, z servoed to
    ``confining`` [Pa, compression magnitude]): the x and y hi walls servoed to ``confining`` too, every
    servo's velocity cap set to ``vel_max`` [m/s], and the equilibrium flag ``v_conv`` of
    :func:`measures` checking all three axes."""
    c = [confining] * 3
    return "\n".join([k0_start(vel_max), servo_controllers([confining, confining, None], kp, K0_VEL_MAX),
                      conv_cmd(c, stress_tol=stress_tol, ufr_tol=ufr_tol, ke_tol=ke_tol)])


def _num(x) -> str:
    """A deck number: a float literal, or a string taken as a deck expression (e.g. ``v_name``)."""
    return x if isinstance(x, str) else g(x)


def servo_controllers(servo, kp, vel_max) -> str:
    """The stress controllers of :func:`walls` (``servo[i]`` and ``vel_max`` are numbers or deck
    expressions such as ``v_name``); empty when no axis is stress controlled."""
    ctrl = []
    for i, ax in enumerate("xyz"):
        if servo[i] is not None:
            k = i + 1
            comp = ["v_zero", "v_zero", "v_zero"]
            comp[i] = f"v_c{ax}"
            ctrl += [f"variable F{ax} equal {_num(servo[i])}*v_A{ax}",
                     f"variable e{ax} equal {g(kp)}*(0.5*(f_{ax}hi[{k}]-f_{ax}lo[{k}])-v_F{ax})/v_F{ax}",
                     f"variable c{ax} equal (elapsed>1)*{_num(vel_max)}*((v_e{ax}>1)-(v_e{ax}<-1)"
                     f"+(abs(v_e{ax})<=1)*v_e{ax})",
                     f"fix sv_{ax}hi all move/mesh mesh {ax}hi linear/variable {' '.join(comp)}"]
    return "\n".join(ctrl)


def moves(plan: WallPlan) -> tuple[str, str]:
    """(commands starting the wall motions, commands stopping them) for the strain-controlled axes."""
    start, stop = [], []
    for i, ax in enumerate("xyz"):
        if plan.servo[i] is not None or (not isinstance(plan.rate[i], str) and plan.rate[i] == 0.0):
            continue
        for side, sgn in (("lo", -0.5), ("hi", 0.5)):
            face = ax + side
            comp = ["v_zero", "v_zero", "v_zero"]
            comp[i] = f"v_v{face}"
            v = f"{g(sgn)}*{plan.rate[i]}" if isinstance(plan.rate[i], str) else g(sgn * plan.rate[i])
            start.append(f"variable v{face} equal {v}*v_L{ax}")
            start.append(f"fix mv_{face} all move/mesh mesh {face} linear/variable {' '.join(comp)}")
            stop.append(f"unfix mv_{face}")
    return "\n".join(start), "\n".join(stop)


def measures(plan: WallPlan, *, box_volume: float, r_mean: float, E_star: float, stress_tol: float, ufr_tol: float,
             ke_tol: float, thermo_every: int) -> str:
    """Computes and variables behind :data:`THERMO`, and the convergence flag ``v_conv``.

    ``conv`` is 1 when every servo face (and the fixed face opposite) is within ``stress_tol`` of its
    target, the unbalanced-force ratio is below ``ufr_tol`` and the kinetic/elastic energy ratio below
    ``ke_tol``. The mean contact force is estimated from the contact virial, ``tr(W) / (2 N_c r_mean)``,
    and the elastic energy as ``N_c (2/5) F delta(F)`` with the Hertz overlap of that mean force.
    """
    out = [
        "compute pp all pressure thermo_temp pair",
        "compute erot all erotate/sphere",
        "compute ket all ke",
        f"variable vbox equal {g(box_volume)}",
        "compute cn all contact/atom",
        "compute ncs all reduce sum c_cn",
        "variable fnet atom sqrt(fx*fx+fy*fy+fz*fz)",
        "compute fnm all reduce ave v_fnet",
        "compute rad all property/atom radius",
        "variable wbx atom abs(f_force_walls[1])*c_rad",
        "variable wby atom abs(f_force_walls[2])*c_rad",
        "variable wbz atom abs(f_force_walls[3])*c_rad",
        "compute wb all reduce sum v_wbx v_wby v_wbz",
        f"variable fc equal (c_pp[1]+c_pp[2]+c_pp[3])*v_vbox/(c_ncs*{g(r_mean)}+1e-300)",
        "variable ufr equal c_fnm/(v_fc+1e-300)",
        f"variable eel equal 0.2*c_ncs*v_fc*(3*v_fc/(4*{g(E_star)}*sqrt(0.5*{g(r_mean)})))^(2.0/3.0)",
        "variable ker equal (c_ket+c_erot)/(v_eel+1e-300)",
    ]
    out.append(conv_cmd(plan.servo, stress_tol=stress_tol, ufr_tol=ufr_tol, ke_tol=ke_tol))
    out.append("thermo_style custom " + " ".join(e for _, e in THERMO))
    out.append("thermo_modify lost error norm no format float %.15g")
    out.append(f"thermo {int(thermo_every)}")
    return "\n".join(out)


def conv_cmd(servo, *, stress_tol: float, ufr_tol: float, ke_tol: float) -> str:
    """``variable conv``: equilibrium flag of :func:`measures` (servo targets numbers or expressions).
    Re-issuing it between runs replaces it (equal-style variables may be redefined)."""
    terms = [f"(v_ufr<{g(ufr_tol)})", f"(v_ker<{g(ke_tol)})"]
    for i, ax in enumerate("xyz"):
        if servo[i] is not None:
            s = _num(servo[i])
            terms.append(f"(abs(f_{ax}hi[{i + 1}]/v_A{ax}/{s}-1)<{g(stress_tol)})")
            terms.append(f"(abs(-f_{ax}lo[{i + 1}]/v_A{ax}/{s}-1)<{g(stress_tol)})")
    return "variable conv equal " + "*".join(terms)


def _skip_if_converged(tag: str) -> str:
    """Deck lines jumping past a relaxation (to its ``done<tag>`` label) when ``v_conv`` already holds."""
    return (f"# already in equilibrium after the motion: no relaxation\n"
            f'if              "${{conv}} == 1" then "jump SELF done{tag}"\n')


def converge(tag: str, chunk, max_chunks: int, check_first: bool = False) -> str:
    """Run in chunks until ``v_conv`` is 1; prints ``MULTISCALE converged<tag> = 0|1``.
    ``chunk`` is a step count or a deck reference such as ``${name}``. With ``check_first`` the flag
    is tested before the first chunk too (only after a ``run``: computes are current only then), so an
    increment that already ends in equilibrium is not relaxed further."""
    text = render(template("converge.in"), tag=tag, chunk=chunk if isinstance(chunk, str) else int(chunk),
                  max_chunks=int(max_chunks))
    if check_first:
        text = _skip_if_converged(tag) + text
    return text


# -- a probe continuing in the same process (DEMCell.advance_and_probe) --------------------------

#: printed between the advance part and the probe part of a fused deck; splits the log
FUSED_MARKER = "MULTISCALE fused probe starts"


def _dmax(a: str, b: str) -> str:
    return f"((({a})>=({b}))*({a})+(({a})<({b}))*({b}))"


def _dmin(a: str, b: str) -> str:
    return f"((({a})<=({b}))*({a})+(({a})>({b}))*({b}))"


def _freeze(name: str, expr: str) -> list[str]:
    """``v_name`` = the value of ``expr`` now (text substitution, 15 significant digits)."""
    return [f"variable {name}_ equal {expr}", f"variable {name} equal ${{{name}_}}"]


def _fused_frozen(deps, sc, rate, inertial_target, d_mean, density, dt, skin, thermo_every, chunk, periodic,
                  relax_fraction, pressure_floor=1.0):
    """The frozen parameters of :func:`fused_probe` (deck lines): servo targets, rate, step count,
    ``vel_max``, thermo interval, relaxation chunk. Returns (lines, servo targets per axis, largest
    strain-controlled |increment|)."""
    out = []
    servo = [None, None, None]
    for i, ax in enumerate("xyz"):
        if sc[i]:
            # -(mean wall stress) = -(f_lo/A - f_hi/A)/2, as measures.wall_stresses
            if periodic:   # -(Love-Weber stress) of a periodic cell = the pair pressure component
                out += _freeze(f"pT{ax}", f"c_pp[{i + 1}]")
            else:
                out += _freeze(f"pT{ax}", f"-0.5*(f_{ax}lo[{i + 1}]/v_A{ax}-f_{ax}hi[{i + 1}]/v_A{ax})")
            servo[i] = f"v_pT{ax}"
    if rate is None:
        # p = -tr(Love-Weber)/3 = (tr(P) V_box + sum wb) / (3 V), floored at pressure_floor
        # (DEMCell.rate_pressure)
        if periodic:
            out += _freeze("pP", "(c_pp[1]+c_pp[2]+c_pp[3])/3")
        else:
            out += _freeze("pP", "((c_pp[1]+c_pp[2]+c_pp[3])*v_vbox+c_wb[1]+c_wb[2]+c_wb[3])/(3*v_Lx*v_Ly*v_Lz)")
        out += _freeze("prate", f"{g(inertial_target)}/({g(d_mean)}*sqrt({g(density)}/{_dmax('v_pP', g(pressure_floor))}))")
    else:
        out += _freeze("prate", g(rate))
    emax = max([abs(deps[i]) for i in range(3) if not sc[i]] + [0.0])
    if emax > 0:
        out += _freeze("pn", _dmax(f"ceil({g(emax)}/v_prate/{g(dt)})", "1"))
    else:
        out += _freeze("pn", "0")
    # vel_max = min(max(10 rate max(L), 1e-4), 0.4 skin / (2 dt))
    Lx, Ly, Lz = ("lx", "ly", "lz") if periodic else ("v_Lx", "v_Ly", "v_Lz")
    out += _freeze("pLm", _dmax(Lx, Ly))
    out += _freeze("pLmax", _dmax("v_pLm", Lz))
    out += _freeze("pv1", _dmax("10.0*v_prate*v_pLmax", "0.0001"))
    out += _freeze("pvmax", _dmin("v_pv1", g(0.4 * skin / (2 * dt))))
    # thermo every max(min(thermo_every, n // 10 if n >= 10 else 1), 1)
    out += _freeze("pe1", _dmin(str(int(thermo_every)), "(v_pn>=10)*floor(v_pn/10)+(v_pn<10)"))
    out += _freeze("pev", _dmax("v_pe1", "1"))
    # relaxation chunk max(min(chunk, floor(relax_fraction * max(n, 200))), 100)
    out += _freeze("pc1", _dmax("v_pn", "200"))
    out += _freeze("pc1f", f"floor({g(relax_fraction)}*v_pc1)")
    out += _freeze("pc2", _dmin(str(int(chunk)), "v_pc1f"))
    out += _freeze("pch", _dmax("v_pc2", "100"))
    return out, servo, emax


def fused_probe(*, deps, stress_controlled, rate, inertial_target: float, d_mean: float, density: float,
                dt: float, skin: float, kp: float, thermo_every: int, chunk: int, relax_chunks: int,
                stress_tol: float, ufr_tol: float, ke_tol: float, tag: str = "P",
                skip_if_converged: bool = False, periodic: bool = False,
                relax_fraction: float = 1.0, pressure_floor: float = 1.0) -> tuple[str, str]:
    """The probe part of a fused advance+probe deck, run after the advance in the same process:
    ``(parameters, run)``. ``parameters`` must come right after the advance's last run and before its
    ``write_restart`` (which re-initialises LIGGGHTS and leaves every compute "not current" between
    runs); ``run`` after it.

    Everything :meth:`DEMCell._increment_setup` computes in Python from the committed state (servo
    targets from the wall stresses, the strain rate from the Love-Weber pressure when ``rate`` is
    None, the step count, wall rates, ``vel_max``, thermo interval, relaxation chunk) is computed here
    with the same formulas from the in-memory end state of the advance, and frozen (``_freeze``)
    before the motion starts. The values are printed (``MULTISCALE probe_params``) so the driver can
    check them against its own. The meshes, measures and integrator of the advance stay; the servo
    fixes and the ``conv`` flag are (re)defined here.

    ``pressure_floor`` [Pa]: the least pressure that sets the rate (:meth:`DEMCell.rate_pressure`).

    ``periodic``: the same for a periodic cell (targets and pressure from the pair pressure tensor,
    lengths from the box, the servo and motion through ``fix box``, see :func:`periodic_moves`)."""
    deps = [float(v) for v in deps]
    sc = [bool(b) for b in stress_controlled]
    out, servo, emax = _fused_frozen(deps, sc, rate, inertial_target, d_mean, density, dt, skin, thermo_every,
                                     chunk, periodic, relax_fraction, pressure_floor)
    out.append('print "MULTISCALE probe_params n = ${pn} rate = ${prate} vel_max = ${pvmax} every = ${pev} '
               'chunk = ${pch}' + "".join(f" target_{ax} = ${{pT{ax}}}" for i, ax in enumerate("xyz") if sc[i])
               + '"')
    params, out = "\n".join(out), [f'print "{FUSED_MARKER}"']
    if periodic:
        ctrl = "\n".join(c for c in (periodic_servo(servo, kp, "v_pvmax"), _deform(servo)) if c)
        conv = periodic_conv_cmd(servo, stress_tol=stress_tol, ufr_tol=ufr_tol, ke_tol=ke_tol)
    else:
        ctrl = servo_controllers(servo, kp, "v_pvmax")
        conv = conv_cmd(servo, stress_tol=stress_tol, ufr_tol=ufr_tol, ke_tol=ke_tol)
    if ctrl:
        out.append(ctrl)
    out.append(conv)
    out.append("thermo ${pev}")
    if emax > 0:
        rates = [0.0 if sc[i] or deps[i] == 0.0 else f"({g(deps[i])}/(v_pn*{g(dt)}))" for i in range(3)]
        start, stop = (periodic_moves if periodic else moves)(
            WallPlan(lo=np.zeros(3), hi=np.zeros(3), servo=servo, rate=rates))
        out += [start, "run ${pn}", stop]
    check = skip_if_converged and emax > 0
    out.append(periodic_converge(tag, "${pch}", relax_chunks, servo, check_first=check) if periodic
               else converge(tag, "${pch}", relax_chunks, check_first=check))
    return params, "\n".join(out)


def fused_params(log_text: str) -> dict[str, float]:
    """The ``MULTISCALE probe_params`` values printed by a fused deck."""
    m = re.search(r"^MULTISCALE probe_params (.*)$", log_text, re.M)
    if not m:
        return {}
    return {k: float(v) for k, v in re.findall(r"(\w+) = ([0-9.eE+-]+)", m.group(1))}


def split_fused_log(log_text: str) -> tuple[str, str]:
    """(advance part, probe part) of a fused log; the probe part is empty if it never started."""
    k = log_text.find(FUSED_MARKER)
    if k < 0:
        return log_text, ""
    k = log_text.rfind("\n", 0, k) + 1
    return log_text[:k], log_text[k:]


def _deck(name: str, *, title: str, start: str, skin: float, materials_block: str, dt: float,
          measures_block: str, run_block: str, model: str, **boundary) -> str:
    """A whole deck from template ``name``; ``model`` the contact model string (:func:`contact_model`)
    of the pair style and the walls; ``boundary`` is the template's boundary block (``walls=`` or ``box=``).
    The walls' model has no ``torsionTorque`` setting (``fix wall/gran`` refuses it before ``mesh``; walls
    have no rolling resistance, so it would change nothing there)."""
    return render(template(name), title=title, start=start, skin=g(skin), materials=materials_block,
                  dt=g(dt), measures=measures_block, run=run_block, model=model,
                  wall_model=model.replace(TORSION, ""), **boundary)


def cell_deck(*, title: str, start: str, skin: float, materials_block: str, dt: float,
              walls_block: str, measures_block: str, run_block: str,
              model: str = "hertz tangential history") -> str:
    return _deck("cell.in", title=title, start=start, skin=skin, materials_block=materials_block, dt=dt,
                 measures_block=measures_block, run_block=run_block, model=model, walls=walls_block)


def read_data_cmd(path: str) -> str:
    return f"read_data {path}"


def read_restart_cmd(path: str) -> str:
    return f"read_restart {path}"


def run_cmd(n: int) -> str:
    return f"run {int(n)}"


def write_restart_cmd(path: str) -> str:
    return f"write_restart {path}"


# -- periodic orthogonal cell (DEMParams.boundary = "periodic") ---------------------------------
#
# No walls: the box itself is the cell. Every box length is driven by ONE ``fix deform`` (LIGGGHTS
# allows only one): strain-controlled axes by ``trate`` (constant true = log strain rate, so
# L = L0 exp(rate n dt) exactly), stress-controlled axes by ``variable``: the box length changes at
# ``v = vel_max clamp(kp (P_ii - sigma) / sigma, -1, 1)`` with P_ii the pair pressure component
# (= minus the Love-Weber stress of a periodic cell) and sigma the compressive target. ``fix deform``
# takes the change of length since the start of the current run, so each run is preceded by
# :func:`periodic_prerun`, which freezes the start lengths ``v_Lx0`` ...; the change is then
# ``lx - Lx0 + v dt``. A pressure compute used every step needs the virial every step: ``fix pvir``
# (ave/time every step) requests it.
#
# Remapping (``WallPlan.remap``): mechanical runs use ``remap v`` (:data:`PERIODIC_REMAP`): grains
# are not moved by the box, they follow their images through the contacts, and a ghost across the
# boundary carries its owner's velocity plus the box-length rate, so every contact's relative
# velocity (hence the tangential spring increment, ``tangential history``) contains the imposed
# deformation. ``remap x`` (affine remapping of positions, velocities untouched) leaves the affine part
# of the relative motion out of the tangential springs: measured on 300 grains, q/p at 2 % axial
# strain 0.72 instead of 0.90, the same at half the rate (docs/dem.md). The preparation (a packing
# protocol, starting from a gas) uses ``remap x`` for a homogeneous compaction.

#: (column name, thermo expression) of a periodic cell; names as in :data:`THERMO` where the
#: quantity exists (box bounds in place of wall positions; no wall forces, no boundary term).
PERIODIC_THERMO = [
    ("step", "step"), ("atoms", "atoms"), ("ke", "c_ket"), ("erot", "c_erot"),
    ("xlo", "xlo"), ("xhi", "xhi"), ("ylo", "ylo"), ("yhi", "yhi"), ("zlo", "zlo"), ("zhi", "zhi"),
    ("pxx", "c_pp[1]"), ("pyy", "c_pp[2]"), ("pzz", "c_pp[3]"),
    ("pxy", "c_pp[4]"), ("pxz", "c_pp[5]"), ("pyz", "c_pp[6]"),
    ("ncontact2", "c_ncs"), ("fnet_mean", "c_fnm"), ("vol_box", "vol"),
    ("ufr", "v_ufr"), ("ke_ratio", "v_ker"), ("conv", "v_conv"), ("cpu", "cpu"),
]
#: the thermo header LIGGGHTS prints for ``xlo`` (how :func:`parse_thermo` tells the two tables apart)
_PERIODIC_HEADER_KEY = "Xlo"


def periodic_servo(servo, kp, vel_max) -> str:
    """Variables of the in-deck stress servo of a periodic cell (``servo[i]``, ``vel_max``: numbers
    or deck expressions); empty when no axis is stress controlled. Defines ``v_c<ax>`` (box-length
    rate, m/s; positive = expand when over-compressed) and ``v_d<ax>`` (change of length since the
    run start, for ``fix deform ... variable``), plus ``fix pvir`` (virial every step)."""
    out = []
    for i, ax in enumerate("xyz"):
        if servo[i] is not None:
            k = i + 1
            s = _num(servo[i])
            out += [f"variable e{ax} equal {g(kp)}*(c_pp[{k}]-{s})/{s}",
                    f"variable c{ax} equal {_num(vel_max)}*((v_e{ax}>1)-(v_e{ax}<-1)+(abs(v_e{ax})<=1)*v_e{ax})",
                    f"variable d{ax} equal l{ax}-v_L{ax}0+v_c{ax}*dt"]
    if out:
        out.append("fix pvir all ave/time 1 1 1 c_pp[1] c_pp[2] c_pp[3]")
    return "\n".join(out)


def periodic_prerun(servo) -> str:
    """Freeze the box lengths of the servo axes at the start of the next run (``v_L<ax>0``); must
    precede every ``run`` while a ``fix deform ... variable`` is active. Empty without servo axes."""
    out = []
    for i, ax in enumerate("xyz"):
        if servo[i] is not None:
            out += _freeze(f"L{ax}0", f"l{ax}")
    return "\n".join(out)


def _deform(servo, rates=(0.0, 0.0, 0.0), remap: str = PERIODIC_REMAP) -> str:
    """``fix box all deform``: trate on the strain axes with a non-zero rate, variable on the servo
    axes, ``remap`` x or v; empty if no axis moves."""
    args = []
    for i, ax in enumerate("xyz"):
        if servo[i] is not None:
            args.append(f"{ax} variable v_d{ax} v_c{ax}")
        elif isinstance(rates[i], str) or rates[i] != 0.0:
            args.append(f"{ax} trate {rates[i] if isinstance(rates[i], str) else g(rates[i])}")
    if remap not in ("x", "v"):
        raise ValueError(f"periodic remap must be 'x' or 'v', got {remap!r}")
    return f"fix box all deform 1 {' '.join(args)} remap {remap}" if args else ""


def periodic_box(plan: "WallPlan") -> str:
    """The box-control block of a periodic deck: the servo of the stress-controlled axes, active
    (``fix box``) for the whole deck except during the motions of :func:`periodic_moves`."""
    out = [periodic_servo(plan.servo, plan.kp, plan.vel_max), _deform(plan.servo, remap=plan.remap)]
    return "\n".join(o for o in out if o)


def periodic_moves(plan: "WallPlan") -> tuple[str, str]:
    """(start, stop) of a motion of a periodic cell: ``fix box`` redefined with the strain rates of
    ``plan.rate`` (numbers, or deck expressions, substituted once as ``${...}`` when the fix is
    defined, since ``trate`` takes a constant) plus the servo axes; ``stop`` returns to the servo
    alone. The start lengths are frozen in ``start``, so exactly one ``run`` may follow it."""
    rates, pre = [], []
    for i, ax in enumerate("xyz"):
        r = plan.rate[i]
        if plan.servo[i] is None and isinstance(r, str):
            pre.append(f"variable r{ax}_ equal {r}")
            r = f"${{r{ax}_}}"
        rates.append(r)
    moving = _deform(plan.servo, rates, plan.remap)
    if not moving:
        return "", ""
    relax = _deform(plan.servo, remap=plan.remap)
    start = (["unfix box"] if relax else []) + pre + [periodic_prerun(plan.servo), moving]
    stop = ["unfix box"] + ([relax] if relax else [])
    return "\n".join(s for s in start if s), "\n".join(stop)


def periodic_conv_cmd(servo, *, stress_tol: float, ufr_tol: float, ke_tol: float) -> str:
    """``variable conv`` of a periodic cell: ufr, KE ratio and every servo axis's pressure component
    within ``stress_tol`` of its target."""
    terms = [f"(v_ufr<{g(ufr_tol)})", f"(v_ker<{g(ke_tol)})"]
    for i, ax in enumerate("xyz"):
        if servo[i] is not None:
            terms.append(f"(abs(c_pp[{i + 1}]/{_num(servo[i])}-1)<{g(stress_tol)})")
    return "variable conv equal " + "*".join(terms)


def periodic_measures(plan: "WallPlan", *, r_mean: float, E_star: float, stress_tol: float, ufr_tol: float,
                      ke_tol: float, thermo_every: int) -> str:
    """Computes and variables behind :data:`PERIODIC_THERMO` (as :func:`measures`, with the box volume
    ``vol`` and no wall terms) and the convergence flag."""
    out = [
        "compute pp all pressure thermo_temp pair",
        "compute erot all erotate/sphere",
        "compute ket all ke",
        "compute cn all contact/atom",
        "compute ncs all reduce sum c_cn",
        "variable fnet atom sqrt(fx*fx+fy*fy+fz*fz)",
        "compute fnm all reduce ave v_fnet",
        f"variable fc equal (c_pp[1]+c_pp[2]+c_pp[3])*vol/(c_ncs*{g(r_mean)}+1e-300)",
        "variable ufr equal c_fnm/(v_fc+1e-300)",
        f"variable eel equal 0.2*c_ncs*v_fc*(3*v_fc/(4*{g(E_star)}*sqrt(0.5*{g(r_mean)})))^(2.0/3.0)",
        "variable ker equal (c_ket+c_erot)/(v_eel+1e-300)",
        periodic_conv_cmd(plan.servo, stress_tol=stress_tol, ufr_tol=ufr_tol, ke_tol=ke_tol),
        "thermo_style custom " + " ".join(e for _, e in PERIODIC_THERMO),
        "thermo_modify lost error norm no format float %.15g",
        f"thermo {int(thermo_every)}",
    ]
    return "\n".join(out)


def periodic_converge(tag: str, chunk, max_chunks: int, servo, check_first: bool = False) -> str:
    """:func:`converge` for a periodic cell: the start lengths of the servo axes are frozen before
    every chunk (``liggghts_templates/periodic_converge.in``)."""
    pre = periodic_prerun(servo)
    if not pre:
        return converge(tag, chunk, max_chunks, check_first)
    text = render(template("periodic_converge.in"), tag=tag, prerun=pre,
                  chunk=chunk if isinstance(chunk, str) else int(chunk), max_chunks=int(max_chunks))
    if check_first:
        text = _skip_if_converged(tag) + text
    return text


def periodic_deck(*, title: str, start: str, skin: float, materials_block: str, dt: float,
                  box_block: str, measures_block: str, run_block: str,
                  model: str = "hertz tangential history") -> str:
    """A periodic-cell deck from ``liggghts_templates/periodic_cell.in``."""
    return _deck("periodic_cell.in", title=title, start=start, skin=skin, materials_block=materials_block,
                 dt=dt, measures_block=measures_block, run_block=run_block, model=model, box=box_block)


def contact_dump(path: str) -> str:
    """Dump every grain-grain contact of the current state to ``path`` (``run 0``): columns
    ``x1 y1 z1 x2 y2 z2 id1 id2 periodic fx fy fz`` (force on grain 1 from grain 2, N), full precision."""
    fmt = " ".join(["%.17g"] * 12)
    return "\n".join([
        "compute cgl all pair/gran/local pos id force",
        f"dump cgd all local 1 {path} c_cgl[1] c_cgl[2] c_cgl[3] c_cgl[4] c_cgl[5] c_cgl[6] c_cgl[7] "
        "c_cgl[8] c_cgl[9] c_cgl[10] c_cgl[11] c_cgl[12]",
        f'dump_modify cgd format "{fmt}"',
        "run 0",
        "undump cgd",
    ])


def parse_contacts(path) -> np.ndarray:
    """The (n, 12) rows of a :func:`contact_dump` file (last snapshot)."""
    lines = Path(path).read_text().splitlines()
    k = max(i for i, ln in enumerate(lines) if ln.startswith("ITEM: ENTRIES"))
    rows = [[float(v) for v in ln.split()] for ln in lines[k + 1:] if ln.strip()]
    return np.array(rows, float).reshape(-1, 12)


#: per-grain columns of :func:`grain_dump` (SI: m, m/s, rad/s, N), in file order
GRAIN_COLUMNS = ("id", "type", "x", "y", "z", "radius", "vx", "vy", "vz", "omegax", "omegay", "omegaz",
                 "fx", "fy", "fz")


def write_grains_cmd(grains: str) -> str:
    """``write_dump`` of every grain of the current state to ``grains`` (:data:`GRAIN_COLUMNS`, full
    precision, sorted by id); valid after a ``run``. Costs < 0.3 ms on 400 grains (docs/dem.md)."""
    fmt = " ".join(["%d", "%d"] + ["%.17g"] * (len(GRAIN_COLUMNS) - 2))
    return f"write_dump all custom {grains} {' '.join(GRAIN_COLUMNS)} modify sort id format \"{fmt}\""


def grain_dump(grains: str, contacts: str | None = None) -> str:
    """From a freshly read state: one ``run 0`` (forces current; positions and velocities unchanged),
    then :func:`write_grains_cmd` to ``grains`` and, if ``contacts`` is given, every grain-grain
    contact to that file as :func:`contact_dump` writes it."""
    out = []
    if contacts is not None:
        out += contact_dump(contacts).splitlines()[:-2]          # compute + dump local, without run/undump
    out += ["run 0"] + (["undump cgd"] if contacts is not None else [])
    out.append(write_grains_cmd(grains))
    return "\n".join(out)


def parse_grains(path) -> dict[str, np.ndarray]:
    """The columns of a :func:`grain_dump` file (last snapshot) by :data:`GRAIN_COLUMNS` name, plus
    ``box`` ((3, 2) lo/hi bounds of the simulation box, m) and ``step``."""
    lines = Path(path).read_text().splitlines()
    k = max(i for i, ln in enumerate(lines) if ln.startswith("ITEM: ATOMS"))
    names = lines[k].split()[2:]
    b = max(i for i, ln in enumerate(lines[:k]) if ln.startswith("ITEM: BOX BOUNDS"))
    t = max(i for i, ln in enumerate(lines[:k]) if ln.startswith("ITEM: TIMESTEP"))
    rows = np.array([[float(v) for v in ln.split()] for ln in lines[k + 1:] if ln.strip()], float)
    rows = rows.reshape(-1, len(names))
    out = {n: rows[:, i] for i, n in enumerate(names)}
    out["box"] = np.array([[float(v) for v in lines[b + 1 + i].split()[:2]] for i in range(3)])
    out["step"] = int(lines[t + 1])
    return out


# -- parsing ---------------------------------------------------------------------------------------

def parse_thermo(log_text: str) -> dict[str, np.ndarray]:
    """All thermo rows of a log (every ``run``), duplicate step rows dropped, as float columns
    (:data:`THERMO`, or :data:`PERIODIC_THERMO` for a periodic cell's table, told by its header).
    ``WARNING`` lines inside a table are skipped; a table ends at ``Loop time`` or any other line."""
    names = [n for n, _ in THERMO]
    rows, seen = [], set()
    in_table = False
    for line in log_text.splitlines():
        s = line.split()
        if s[:1] == ["Step"]:
            in_table = True
            if _PERIODIC_HEADER_KEY in s:   # a periodic cell's table (PERIODIC_THERMO)
                names = [n for n, _ in PERIODIC_THERMO]
            continue
        if in_table:
            if line.startswith("WARNING"):
                # printed mid-run (e.g. "Building an occasional neighobr list when atoms may have moved
                # too far"): the table goes on after it; ending it here kept a stale last row
                continue
            if line.startswith("Loop time") or len(s) != len(names):
                in_table = False
                continue
            try:
                vals = [float(v) for v in s]
            except ValueError:
                in_table = False
                continue
            if vals[0] in seen:   # a new run repeats the last row of the previous one
                continue
            seen.add(vals[0])
            rows.append(vals)
    arr = np.array(rows, float).reshape(-1, len(names))
    return {n: arr[:, k] for k, n in enumerate(names)}


def converged_flags(log_text: str) -> dict[str, int]:
    """``{tag: 0|1}`` from the ``MULTISCALE converged<tag> = x`` lines of a log."""
    out = {}
    for m in re.finditer(r"^MULTISCALE converged(\w*) = ([0-9.eE+-]+)", log_text, re.M):
        out[m.group(1)] = int(round(float(m.group(2))))
    return out


# -- a wall cell continued in memory (the library engine's resident cells, multiscale.dem.engine) ----
#
# After a committed advance the LIGGGHTS instance that ran it holds exactly the committed state, with
# the deck's set-up still defined (materials, pair style, the six meshes, wall/gran, integration,
# computes). The next deck of the same cell would rebuild all of that from the committed restart;
# :func:`resident_plan` cuts a wall-cell deck (``cell.in``) into what must be re-issued when the
# instance already holds its start state (the continuation) and what may be kept (the signature).
# Measured (tests/test_dem_resident.py): the continued run gives the restart path's thermo rows, the
# same committed restarts' grain states and the same next records, to the last bit (the mesh forces
# of the first thermo row excepted: zero after a restart, the last forces in memory; see
# :data:`RESIDENT_FIRST_ROW_ZERO`).

#: marks the start of the run block in the templates (``liggghts_templates/cell.in``)
RUN_SECTION = "# --- the run ---"
#: thermo columns a run started from a restart prints as 0 in its first row (the mesh forces have not
#: been evaluated yet) and a continued run prints as the last forces: set to 0 in a continued run's
#: first row, so that both paths give the same record (DEMCell._record replaces them by the state's)
RESIDENT_FIRST_ROW_ZERO = ("f_xlo", "f_xhi", "f_ylo", "f_yhi", "f_zlo", "f_zhi")


def first_row_as_from_restart(thermo: dict) -> dict:
    """Set the :data:`RESIDENT_FIRST_ROW_ZERO` columns of a continued run's first thermo row (parsed by
    :func:`parse_thermo`) to 0, as a run started from a restart prints them; in place, returned."""
    for k in RESIDENT_FIRST_ROW_ZERO:
        if k in thermo and len(thermo[k]):
            thermo[k][0] = 0.0
    return thermo


@dataclass
class ResidentPlan:
    """A wall-cell deck cut for a continuation in memory (:func:`resident_plan`).

    ``start``: the restart the deck reads; ``signature``: the set-up kept in the instance (every
    set-up command but comments, ``read_restart``, ``variable``, ``thermo N`` and the re-created
    fixes, and the mesh fixes without their ``reference_point``, which the restart overrides);
    ``carry``: the set-up commands re-issued, in deck order: the variables, ``thermo N``, and the
    servo fixes ``sv_*`` with every fix after the meshes (``walls``, ``integr``), re-created so that
    the instance lists its fixes in the restart path's order, the order in which LIGGGHTS calls them
    within a step (measured: servo fixes re-created after ``integr`` changed the wall positions by
    ~2e-9 relative over one relaxed stress-path advance). The re-created wall fix starts without
    wall-contact history, which the frictionless walls (grain-wall friction 0, :func:`materials`) make
    irrelevant: measured equal; decks with rolling resistance are not continued. ``refixed``: the IDs of those fixes, removed
    (last first) before the next continuation; ``run``: the run block."""
    start: str
    signature: str
    carry: list
    refixed: list
    run: str

    def continuation(self, held: "ResidentPlan") -> str:
        """The commands that turn an instance holding ``held``'s committed end state into this deck's
        state before its run block, then the run block."""
        lines = ["# multiscale: continued in memory (library engine, resident cell); the whole deck is in.lmp",
                 *[f"unfix {f}" for f in reversed(held.refixed)], *self.carry, self.run]
        return "\n".join(lines) + "\n"


def resident_plan(text: str) -> ResidentPlan | None:
    """:class:`ResidentPlan` of a wall-cell deck that starts from a restart; None for any other deck
    (``read_data``, periodic cells, contact models with ``rolling_friction``, decks without
    :data:`RUN_SECTION`)."""
    head, sep, run = text.partition(RUN_SECTION)
    if not sep or "fix             walls all wall/gran" not in head:
        return None
    if "rolling_friction" in head:
        # the re-created wall fix starts without contact history: exact for the frictionless walls
        # without rolling resistance measured here; rolling models (with their own histories) reload
        return None
    start, sig, carry, servo = None, [], [], []
    servo_seen = meshes_done = False
    for line in head.splitlines():
        w = line.split()
        if not w or w[0].startswith("#"):
            continue
        if meshes_done and w[0] == "fix" and "reference_point" not in w:
            servo_seen = True          # the first fix after the meshes: from here on, re-created
        if w[0] == "read_restart" and len(w) == 2:
            start = w[1]
        elif w[0] == "read_data":
            return None
        elif w[0] == "variable" or (w[0] == "thermo" and len(w) == 2):
            carry.append(line)
        elif w[0] == "fix" and len(w) > 1 and (w[1].startswith("sv_") or servo_seen):
            # the servo fixes and every fix after them are re-created, in deck order: a continued
            # instance then lists its fixes in the restart path's order (which sets the order in
            # which LIGGGHTS calls them within a step)
            servo_seen = True
            carry.append(line)
            servo.append(w[1])
        elif w[0] == "fix" and "reference_point" in w:
            sig.append(" ".join(w[:w.index("reference_point")]))
            meshes_done = True
        else:
            sig.append(" ".join(w))
    if start is None:
        return None
    return ResidentPlan(start=start, signature="\n".join(sig), carry=carry, refixed=servo, run=run)


def restore_deck(text: str, restart: str) -> str:
    """The set-up of the wall-cell deck ``text`` (everything before :data:`RUN_SECTION`) reading
    ``restart`` instead of its own start, and no run: run after a probe or a fused advance+probe in the
    library engine's worker (off the critical path), it brings the instance back to the committed state
    ``restart`` holds, with the set-up a restart-path deck would issue, so that the cell's next deck
    runs only its continuation (:meth:`ResidentPlan.continuation`, as after a committed advance).
    For decks that can be continued (:func:`resident_plan` not None); the restored instance's plan is
    that deck's plan with another start (same signature and re-created fixes)."""
    head = text.partition(RUN_SECTION)[0]
    lines = []
    for line in head.splitlines():
        w = line.split()
        lines.append(read_restart_cmd(restart) if len(w) == 2 and w[0] == "read_restart" else line)
    return "\n".join(["# multiscale: the committed state restored in memory (library engine, resident cell):",
                      "# the set-up of in.lmp from the committed restart, no run", *lines,
                      RUN_SECTION + " (none)"]) + "\n"

