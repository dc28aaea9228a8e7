"""The coupled triaxial test of the paper's section 5.2 (drained triaxial compression, and extension): its library.

:func:`run_mode` runs one coupling mode (``independent`` or ``stress_dilatancy``) of one DEM cell against
a continuum element (an 8-node brick or the material point), :func:`run_coupled` any stepper and law
with the contract history rows (:func:`history_row`); :func:`elastic_probe` gives the cell's K, G,
:func:`critical_friction_from` the critical-state friction of a DNS history and :func:`compare` the errors
of a run against the DNS. The scenario kind ``dem_multiscale_triaxial`` that reads the TOML, runs the DNS
and the modes and writes the comparison is :mod:`multiscale.scenarios.dem_multiscale_triaxial`.

The continuum's elastic constants come from an elastic probe of the prepared cell (an all-strain-controlled
axial increment of 1e-5: ``K = (ds_zz + 2 ds_xx)/(3 de)``, ``G = (ds_zz - ds_xx)/(2 de)``), and the
critical-state friction of the stress-dilatancy mode from the DNS (the mean of ``eta - beta``, eq. 2.9,
over the last third of the test; for Matsuoka-Nakai the same in ``tan phi - tan psi``).

Two paths (:data:`PATHS`), both drained with the radial stress (x, y) held at ``-confining`` and the
axial strain eps_zz driven monotonically: ``"compression"`` shortens z (eps_zz falls to ``-axial``;
sigma1 axial), ``"extension"`` stretches it (eps_zz rises to ``+axial``; the axial compression falls below
the radial one, sigma1 radial), as the lab's TE tests are run (axial stress reduced, radial held).
``axial`` is a magnitude in both; :func:`axial_sign` gives the sign of eps_zz.

SI units, tension positive; the axial axis is z.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from .. import interrupt
from ..clock import Clock
from ..constitutive import invariants as inv
from ..constitutive.elasticity import Elasticity
from ..material_point import MaterialPoint
from ..materials import MODELS, dp_equivalent
from ..output import HISTORY_HEADER
from .law import CellLawConfig, DEMCellLaw
from .run import run_steps

ERROR_LIMIT = 0.10  # errors are measured up to 10 % axial strain
PATHS = ("compression", "extension")


def axial_sign(path: str) -> float:
    """Sign of eps_zz along ``path`` (one of :data:`PATHS`): -1 in compression, +1 in extension;
    ValueError naming the choices otherwise."""
    if path not in PATHS:
        raise ValueError(f"triaxial path must be one of {', '.join(PATHS)}, got {path!r}")
    return 1.0 if path == "extension" else -1.0


def elastic_probe(cell, de: float = 1e-5):
    """Bulk and shear moduli [Pa] of the cell from an uncommitted all-strain-controlled axial probe
    (:func:`multiscale.dem.elastic.elastic_moduli` along z)."""
    from ..dem.elastic import elastic_moduli
    m = elastic_moduli(cell, "z", de)
    return m["K"], m["G"]


def critical_friction_from(h: dict, model: str, start_fraction=2.0 / 3.0, axis: str = "z",
                           path: str = "compression"):
    """Critical-state friction implied by a triaxial history through stress-dilatancy (see module doc),
    over the records whose shortening along ``axis`` (x, y or z: column ``eps_<axis><axis>``; its
    stretching for ``path = "extension"``) is at least ``start_fraction`` of its largest."""
    ea = axial_sign(path) * h[f"eps_{axis}{axis}"]
    late = ea >= start_fraction * ea.max()
    beta = h["beta"][late]
    if model == "drucker_prager":
        return float(np.mean(h["mu"][late] - beta))
    sig = np.stack([h["sig_xx"], h["sig_yy"], h["sig_zz"], 0 * h["sig_xx"], 0 * h["sig_xx"], 0 * h["sig_xx"]], 1)
    from ..constitutive.matsuoka_nakai import psi_from_ratio
    phi = inv.mn_friction_angle(sig[late])
    psi = psi_from_ratio(sig[late], beta)
    return float(np.arctan(np.mean(np.tan(phi) - np.tan(psi))))


def history_row(k, mp, fr, di, model_name) -> dict:
    """The history.csv row of committed step ``k`` of a stepper ``mp`` (its ``eps``, ``sig``; a
    material point or an FE specimen's averages) with parameters ``fr``, ``di`` (their means;
    DP-equivalent mu, beta)."""
    mu, beta = dp_equivalent(model_name, fr, di)
    cols = inv.state_columns([k], mp.eps, mp.sig, [np.mean(mu)], [np.mean(beta)])
    return {key: float(v[0]) for key, v in cols.items()}


def triaxial_stepper(model_name: str, K: float, G: float, confining: float, axial: float, steps: int,
                     element: str = "point", path: str = "compression"):
    """(model, stepper) of the section 5.2 continuum: ``model_name`` with K, G [Pa] (dilatancy above
    friction allowed: the cells give it) along triaxial ``path`` (:data:`PATHS`) at ``confining`` [Pa,
    magnitude, the held radial stress] to the axial strain magnitude ``axial`` in ``steps`` (eps_zz ends
    at ``axial_sign(path) * axial``); ``element`` "brick" (one 8-node FE brick) or "point"."""
    sign = axial_sign(path)
    el = Elasticity.from_bulk_shear(K, G)
    model = MODELS[model_name](el.E, el.nu, allow_dilatancy_above_friction=True)
    if element == "brick":
        from .steppers import triaxial_brick
        return model, triaxial_brick(model, confining, sign * axial, steps, path=f"triaxial_{path}")
    return model, MaterialPoint(model, f"triaxial_{path}", confining, sign * axial, steps)


def run_coupled(stepper, law, steps: int, out: Path, model_name: str, *, label: str = "run", resume=False,
                clock=None, on_commit=None, progress=True, comments=None):
    """Run ``stepper`` with ``law`` for ``steps`` load steps in ``out`` (:func:`multiscale.coupling.run.run_steps`,
    checkpointed, resumable) with the contract history rows (:func:`history_row`); returns the history
    columns (also ``out/history.csv``)."""
    if comments is None:
        comments = HISTORY_HEADER + [f"multiscale triaxial, {label}, model {model_name}"]
    return run_steps(stepper, law, steps, out, lambda k, st, fr, di: history_row(k, st, fr, di, model_name),
                     label=label, resume=resume, clock=clock, on_commit=on_commit, progress=progress,
                     comments=comments)


def run_mode(mode, base_cell, out: Path, model_name, K, G, confining, axial, steps, crit, coupling,
             element="point", resume=False, on_commit=None, grains=None, path="compression"):
    """One coupled run in ``out``; returns (history columns, cost clock totals, :mod:`multiscale.clock`).

    ``path``: "compression" or "extension" (:data:`PATHS`; ``axial`` [-] is the magnitude of the final
    eps_zz in both), the continuum's path and the sign of the initial probe's axial increment; the cell
    then follows the continuum's converged increments with x and y held at their stress in the probes.

    ``coupling``: the scenario's :class:`multiscale.coupling.config.DEMCoupling` (probe scale, stress
    axes, dilatancy estimator); ``crit``: the critical-state friction of the stress-dilatancy mode.
    ``resume``: a run that committed all its steps is read back from its checkpoint (nothing is run);
    one with committed steps continues from the last; one that committed nothing (not started, or
    interrupted in its first step) starts afresh from a new clone of ``base_cell``. ``grains``: the
    scenario's ``[grains]`` choice (:mod:`multiscale.dem.vtk`), VTK files in ``out/grains``."""
    from ..dem.cell import DEMCell
    from .run import committed_step, finished
    if resume:
        done = finished(out, steps)
        if done is not None:
            return done
    clock = Clock()
    interrupt.phase(mode, steps)
    cell_dir = out / "cell"
    cont = resume and committed_step(out) is not None
    if cont:
        cell = DEMCell.load(cell_dir)   # replaced by the checkpoint's snapshot in run_steps
    else:
        shutil.rmtree(cell_dir, ignore_errors=True)   # a clone that may have advanced in an uncommitted step
        cell = base_cell.clone(cell_dir)
    if grains is not None:   # [grains] cells = ["MODE:0"]: VTK files in out/grains (multiscale.dem.vtk)
        grains.attach(cell, mode, 0, out)
    model, stepper = triaxial_stepper(model_name, K, G, confining, axial, steps, element, path)
    cfg = CellLawConfig(model=model_name, mode=mode, critical_friction=crit, elastic=(K, G),
                        **coupling.cell_law_options())
    law = DEMCellLaw(cfg, [cell], [np.arange(stepper.n_points)], stepper.n_points)
    if not cont:
        law.initial_from_probe([0.0, 0.0, axial_sign(path) * axial / steps])
    what = "" if path == "compression" else ", triaxial extension (eps_zz > 0, radial stress held)"
    h = run_coupled(stepper, law, steps, out, model_name, label=mode, resume=cont, clock=clock,
                    on_commit=on_commit,
                    comments=HISTORY_HEADER + [f"multiscale triaxial, mode {mode}, model {model_name}{what}"])
    return h, clock.totals()


def compare(h, dns, limit=ERROR_LIMIT, path="compression"):
    """Largest |stress-ratio| difference and relative eps_v difference (over the DNS's largest |eps_v|)
    up to ``limit`` axial strain (a magnitude: shortening in compression, stretching in extension):
    the records of ``h`` against the DNS interpolated there (:func:`multiscale.curves.max_difference`)."""
    from ..curves import max_difference
    sign = axial_sign(path)
    ea_d, ea = sign * dns["eps_zz"], sign * h["eps_zz"]
    m = ea <= limit + 1e-12
    dm = ea_d <= limit + 1e-12
    return (max_difference(ea_d, dns["stress_ratio"], ea[m], h["stress_ratio"][m]),
            max_difference(ea_d, dns["eps_v"], ea[m], h["eps_v"][m], scale=np.max(np.abs(dns["eps_v"][dm]))))
