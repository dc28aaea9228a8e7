"""Parameters of a YADE periodic cell. SI units.

The grains and the contact law are those of the LIGGGHTS cell (:class:`multiscale.dem.params.DEMParams`):
:meth:`YadeParams.from_dem` copies every shared field, so both engines run the same material.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

from ..dem.params import CellParams, DEMParams

_D = DEMParams()


@dataclass
class YadeParams(CellParams):
    # grains: diameters uniformly distributed in [d_min, d_max] (as DEMParams)
    n_particles: int = _D.n_particles
    d_min: float = _D.d_min            # m
    d_max: float = _D.d_max            # m
    density: float = _D.density        # kg/m3
    # Hertz-Mindlin contacts (YADE MindlinPhys), no rolling resistance
    E: float = _D.E                    # Pa, grain Young's modulus
    nu: float = _D.nu
    restitution: float = _D.restitution
    # Ig2_Sphere_Sphere_ScGeom.avoidGranularRatcheting (YADE's default True: the rolling part of the
    # relative velocity uses the radii); False uses the contact point's distances, as LIGGGHTS does
    # (r - overlap/2)
    avoid_ratcheting: bool = True
    mu: float = _D.mu                  # interparticle friction
    # preparation
    confining: float = _D.confining    # Pa, isotropic consolidation stress (compression magnitude)
    mu_prep: float = _D.mu_prep        # friction during compaction (lower = denser)
    prep_rate_factor: float = 10.0     # compaction: servo strain rate at most this x the quasi-static rate
    # preparation: also servo the shear stresses to 0 (within stress_tol x p) by a pure-shear velocity
    # gradient; False: fixed cell shape, as the LIGGGHTS periodic cell (a residual shear stress remains)
    prep_shear_servo: bool = False
    # numerics and control
    dt_factor: float = _D.dt_factor    # dt = dt_factor * Rayleigh time of the smallest grain
    inertial_target: float = _D.inertial_target   # strain rates give this inertial number (limit 1e-3)
    stress_tol: float = _D.stress_tol  # servo stress tolerance (relative)
    ufr_tol: float = _D.ufr_tol        # unbalanced-force ratio at equilibrium (YADE utils.unbalancedForce)
    # stress servo: velGrad_ii = rmax clamp(kp (target - s_ii)/|target|, -1, 1), rmax = servo_rate_factor x
    # the motion's strain rate; updated every servo_every steps. kp = 1 gives a response time of a few
    # hundred steps, several times the time an elastic wave needs to cross the cell (an estimate). With
    # kp = 10, the wall cell's value, and an update every step, the cell oscillated: unbalanced-force
    # ratio 0.4-0.8 at mu = 0.5, measured (docs/dem.md)
    kp: float = 1.0
    servo_rate_factor: float = 10.0
    servo_every: int = 10
    chunk: int = _D.chunk              # steps between equilibrium checks
    max_chunks: int = _D.max_chunks    # checks per preparation stage before DEMError
    relax_chunks: int = _D.relax_chunks
    relax_fraction: float = _D.relax_fraction
    skip_relax: bool = True            # after a motion, relax only if not in equilibrium (DEMParams.*_skip_relax)
    n_records: int = 20                # rows of a motion's series
    timeout: float = _D.timeout        # s, per YADE run
    binary: str = "yade"

    @classmethod
    def from_dem(cls, p: DEMParams, **overrides) -> "YadeParams":
        """The YADE cell of the LIGGGHTS cell ``p`` (every shared field copied), then ``overrides``."""
        d = {k: v for k, v in p.to_dict().items() if k in {f.name for f in fields(cls)} and k != "binary"}
        d.update(skip_relax=bool(p.advance_skip_relax))
        bad = sorted(set(overrides) - {f.name for f in fields(cls)})
        if bad:
            from ..errors import DEMError
            raise DEMError(f"unknown YADE cell parameter(s) {bad}; the fields of YadeParams are "
                           f"{sorted(f.name for f in fields(cls))}")
        d.update(overrides)
        return cls.from_dict(d)
