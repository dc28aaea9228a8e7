"""The boundary of a DEM cell as a strategy: six rigid walls, or a periodic orthogonal box.

:class:`multiscale.dem.cell.DEMCell` plans its runs (servo targets, strain rates, step counts) the same
way whatever bounds the grains; what differs is behind the small interface of :class:`Boundary`:

- ``prepare``: the data file and plan of the consolidation of a fresh packing;
- ``deck``: the whole deck of one run (and its input files, the wall meshes) from the run's blocks;
- ``moves`` / ``converge``: the deck blocks of a motion and of a relaxation;
- ``stresses``: the stress measures of a thermo table;
- ``branch``: contact branch vectors (nearest periodic image in a box).

Conventions: SI units, tension-positive stresses (3x3 in the cell axes); servo targets are
compression magnitudes (> 0). Deck syntax stays in :mod:`multiscale.dem.deck`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import deck, measures as M
from .params import DEMParams
from .stl import write_plates

BOUNDARIES = ("walls", "periodic")


class Boundary:
    """What bounds the grains of a cell. ``name`` is ``DEMParams.boundary``."""
    name = ""
    periodic = False

    def prepare(self, workdir: Path, params: DEMParams, x, r, lo, hi, meta: dict):
        """Write ``workdir/data.txt`` of the seeded packing ``(x, r, lo, hi)`` (:func:`make_packing`), set
        the boundary's keys of ``meta``; returns ``(plan, converge, label)`` of the consolidation
        (``converge(tag)``: the deck block of stage ``tag``)."""
        raise NotImplementedError

    def deck(self, rundir: Path, *, title: str, start: str, params: DEMParams, meta: dict, mu: float,
             plan: deck.WallPlan, run_block: str, thermo_every: int) -> str:
        """The deck of one run in ``rundir`` (input files other than the deck are written there)."""
        raise NotImplementedError

    def moves(self, plan: deck.WallPlan) -> tuple[str, str]:
        """(start, stop) deck commands of a motion."""
        raise NotImplementedError

    def converge(self, tag: str, chunk, max_chunks: int, servo, check_first: bool = False) -> str:
        """Relaxation in chunks until equilibrium (prints ``MULTISCALE converged<tag>``)."""
        raise NotImplementedError

    def stresses(self, th: dict):
        """``(sig, sig_int, ws, f0)`` of a thermo table: Love-Weber stress (rows, 3x3, Pa), its
        grain-grain part, the wall (or box) normal stresses ``{"mean", "hi", "lo"}`` (rows, 3) and the
        first row's wall forces (all zero in a run started from a restart)."""
        raise NotImplementedError

    def branch(self, l: np.ndarray, L: np.ndarray) -> np.ndarray:
        """Contact branch vectors ``l`` (n, 3) [m] in a cell of lengths ``L``."""
        return l

    def history_note(self) -> str:
        """The header line of a triaxial history naming the stress measures."""
        raise NotImplementedError

    @staticmethod
    def _materials(params: DEMParams, mu: float) -> str:
        p = params
        return deck.materials(p.E, p.nu, p.restitution, mu, p.rolling, p.rolling_model, p.rolling_damping,
                              p.rolling_stiffness)

    @staticmethod
    def _vel_max(lo, hi, meta) -> float:
        return min(5.0 * float(hi[0] - lo[0]), 0.4 * meta["skin"] / (2 * meta["dt"]))


class WallBoundary(Boundary):
    """Six rigid plane walls (STL meshes, :func:`deck.walls`); a stress-controlled axis moves its hi
    wall with an in-deck servo. The stress includes the wall-contact (boundary) term."""
    name = "walls"
    periodic = False

    def prepare(self, workdir, params, x, r, lo, hi, meta):
        """Isotropic: all three hi walls servoed to ``confining``. ``params.preparation = "k0"``: stage A
        begins with stage K, the lateral walls held and z alone servoed to ``confining`` (its wall's velocity
        cap follows the height, ``5 L_z`` per second, the cube's strain rate), then the lateral walls are
        servoed to it too (:func:`deck.k0_release`) and stage A converges on all three axes."""
        meta["box"] = box = 1.6 * float(np.max(hi))
        deck.write_data(workdir / "data.txt", x, r, params.density, -box * np.ones(3), box * np.ones(3))
        c = params.confining
        conv = lambda tag: deck.converge(tag, params.chunk, params.max_chunks)   # noqa: E731
        vmax = self._vel_max(lo, hi, meta)
        if params.preparation != "k0":
            plan = deck.WallPlan(lo=lo, hi=hi, servo=[c, c, c], kp=params.kp, vel_max=vmax)
            return plan, conv, "consolidation"
        vz = min(5.0 * float(hi[2] - lo[2]), 0.4 * meta["skin"] / (2 * meta["dt"]))
        plan = deck.WallPlan(lo=lo, hi=hi, servo=[None, None, c], kp=params.kp, vel_max=deck.K0_VEL_MAX)
        release = deck.k0_release(c, params.kp, vmax, stress_tol=params.stress_tol, ufr_tol=params.ufr_tol,
                                  ke_tol=params.ke_tol)

        def k0_conv(tag):
            if tag != "A":
                return conv(tag)
            return "\n".join([deck.k0_start(vz), conv("K"), release, conv("A")])
        return plan, k0_conv, "K0 consolidation"

    def deck(self, rundir, *, title, start, params, meta, mu, plan, run_block, thermo_every):
        p = params
        write_plates(rundir, plan.lo, plan.hi)
        return deck.cell_deck(
            title=title, start=start, skin=meta["skin"], materials_block=self._materials(p, mu), dt=meta["dt"],
            model=deck.contact_model(p.rolling, p.rolling_model, p.rolling_torsion),
            walls_block=deck.walls(plan),
            measures_block=deck.measures(plan, box_volume=(2 * meta['box']) ** 3, r_mean=meta["r_mean"],
                                         E_star=M.hertz_estar(p.E, p.nu),
                                         stress_tol=p.stress_tol, ufr_tol=p.ufr_tol, ke_tol=p.ke_tol,
                                         thermo_every=thermo_every),
            run_block=run_block)

    def moves(self, plan):
        return deck.moves(plan)

    def converge(self, tag, chunk, max_chunks, servo, check_first=False):
        return deck.converge(tag, chunk, max_chunks, check_first=check_first)

    def stresses(self, th):
        f0 = [th[k][0] for k in ("f_xlo", "f_xhi", "f_ylo", "f_yhi", "f_zlo", "f_zhi")]
        return M.love_weber(th), M.love_weber(th, boundary=False), M.wall_stresses(th), f0

    def history_note(self):
        return "DEM triaxial DNS: sig_* = Love-Weber contact stress incl. wall contacts; wall_* = wall stresses"


class PeriodicBoundary(Boundary):
    """A periodic orthogonal box: the box is the cell, its three lengths driven by one ``fix deform``
    (trate on strain-controlled axes, an in-deck servo on the pair pressure component of the
    stress-controlled axes); stress = Love-Weber from the pair virial over the box volume, no wall term;
    the record's "wall" stresses are the box's normal stresses."""
    name = "periodic"
    periodic = True

    def prepare(self, workdir, params, x, r, lo, hi, meta):
        """The loose lattice of :func:`make_packing` is the periodic cell; all three lengths are servoed
        to ``confining`` (stage A with ``mu_prep``, stage B with ``mu``), each stage until every pressure
        component is within ``stress_tol`` and the ufr / KE criteria hold."""
        meta.update(box=None, boundary="periodic")
        deck.write_data(workdir / "data.txt", x, r, params.density, lo, hi)   # the lattice cell is the box
        c = params.confining
        servo = [c, c, c]
        plan = deck.WallPlan(lo=lo, hi=hi, servo=servo, kp=params.kp, remap="x",   # homogeneous compaction
                             vel_max=self._vel_max(lo, hi, meta))
        return (plan, lambda tag: deck.periodic_converge(tag, params.chunk, params.max_chunks, servo),
                "periodic consolidation")

    def deck(self, rundir, *, title, start, params, meta, mu, plan, run_block, thermo_every):
        p = params
        return deck.periodic_deck(
            title=title, start=start, skin=meta["skin"], materials_block=self._materials(p, mu), dt=meta["dt"],
            model=deck.contact_model(p.rolling, p.rolling_model, p.rolling_torsion), box_block=deck.periodic_box(plan),
            measures_block=deck.periodic_measures(plan, r_mean=meta["r_mean"], E_star=M.hertz_estar(p.E, p.nu),
                                                  stress_tol=p.stress_tol, ufr_tol=p.ufr_tol, ke_tol=p.ke_tol,
                                                  thermo_every=thermo_every),
            run_block=run_block)

    def moves(self, plan):
        return deck.periodic_moves(plan)

    def converge(self, tag, chunk, max_chunks, servo, check_first=False):
        """The servo's start lengths are frozen before every chunk (:func:`deck.periodic_converge`)."""
        return deck.periodic_converge(tag, chunk, max_chunks, servo, check_first=check_first)

    def stresses(self, th):
        sig = M.love_weber(th, boundary=False)      # no walls: "wall" stresses are the box's, -P_ii
        d = np.diagonal(sig, axis1=1, axis2=2).copy()
        return sig, sig, {"mean": d, "hi": d, "lo": d}, [1.0]

    def branch(self, l, L):
        """Positions are the owners' (wrapped): the branch vector is the nearest image."""
        return l - L * np.round(l / L)

    def history_note(self):
        return ("DEM triaxial DNS, periodic box: sig_* = Love-Weber contact stress (-pair pressure); wall_* = "
                "the box's normal stresses (the same)")


def boundary_of(params: DEMParams) -> Boundary:
    """The boundary strategy of ``params.boundary``; DEMError naming the choices otherwise."""
    from ..errors import DEMError
    if params.boundary == "walls":
        return WallBoundary()
    if params.boundary == "periodic":
        return PeriodicBoundary()
    raise DEMError(f"DEMParams.boundary must be one of {BOUNDARIES}, got {params.boundary!r}")
