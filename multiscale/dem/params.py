"""Parameters of a DEM unit cell (grains, contact law, control), with scenario-file reading.

SI units throughout. Defaults and why they were chosen are in ``docs/dem.md``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from ..scenario import Table


class CellParams:
    """What the parameter sets of a DEM cell share (:class:`DEMParams` of LIGGGHTS,
    :class:`multiscale.yade.params.YadeParams`): the mean grain diameter [m] and the dict round trip
    (unknown keys of a stored dict are dropped)."""

    @property
    def d_mean(self) -> float:
        return 0.5 * (self.d_min + self.d_max)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict):
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


@dataclass
class DEMParams(CellParams):
    # grains: diameters uniformly distributed in [d_min, d_max]
    n_particles: int = 300
    d_min: float = 0.8e-3          # m
    d_max: float = 1.2e-3          # m
    density: float = 2650.0        # kg/m3 (quartz; no density scaling)
    # Hertz-Mindlin contact, tangential history; rolling resistance (rolling_friction) only if rolling > 0
    E: float = 1.0e8               # Pa, grain Young's modulus
    nu: float = 0.3
    restitution: float = 0.3
    mu: float = 0.5                # interparticle friction
    rolling: float = 0.0           # rolling friction coefficient (0 = none; see docs/dem.md)
    rolling_model: str = "epsd2"   # LIGGGHTS rolling_friction model: epsd2, epsd (damped), cdt
    rolling_damping: float = 0.3   # epsd viscous rolling damping coefficient eta_r
    # preparation
    confining: float = 1.0e5       # Pa, isotropic consolidation stress (compression magnitude)
    mu_prep: float = 0.1           # friction during compaction (lower = denser)
    target_solid_fraction: float = 0.0  # > 0: bisect mu_prep in [0, mu] until reached (0 = use mu_prep)
    solid_fraction_tol: float = 0.005   # absolute tolerance on the solid fraction
    max_trials: int = 6                 # preparations tried by the bisection
    # numerics and control
    dt_factor: float = 0.15        # dt = dt_factor * Rayleigh time of the smallest grain
    inertial_target: float = 2.5e-4  # strain rates are chosen for this inertial number (limit 1e-3)
    stress_tol: float = 0.005      # servo/wall stress tolerance (relative)
    ufr_tol: float = 0.01          # unbalanced-force ratio at equilibrium
    ke_tol: float = 1.0e-3         # kinetic / elastic energy at equilibrium
    kp: float = 10.0               # stress-controller gain on the relative force error
    chunk: int = 2000              # steps between convergence checks
    max_chunks: int = 100          # convergence checks before giving up (-> DEMError)
    relax_chunks: int = 25         # max chunks for relaxation after a probe/advance
    relax_fraction: float = 1.0    # relaxation chunk after a motion: this x its step count (>= 200), in [100, chunk]
    # after a motion, relax only if the equilibrium checks fail (a continuous path, like the DNS; see
    # docs/dem.md for the measured effect); False: always relax at least one chunk
    advance_skip_relax: bool = True
    probe_skip_relax: bool = True
    thermo_every: int = 200        # thermo rows during a motion
    timeout: float = 3600.0        # s, per LIGGGHTS run
    binary: str = "liggghts"
    # cell boundary: "walls" (six rigid plane walls) or "periodic" (periodic orthogonal box, fix deform)
    boundary: str = "walls"

    @classmethod
    def from_table(cls, t: Table | None) -> "DEMParams":
        """Read the keys of a ``[cell]`` table (all optional); unknown keys are rejected."""
        p = cls()
        if t is None:
            return p
        for f in fields(cls):
            if not t.has(f.name):
                continue
            if f.type in ("bool", bool):
                setattr(p, f.name, t.boolean(f.name))
            elif f.type in ("int", int):
                setattr(p, f.name, t.integer(f.name, lo=1))
            elif f.name == "boundary":
                setattr(p, f.name, t.string(f.name, choices=("walls", "periodic")))
            elif f.name == "rolling_model":
                setattr(p, f.name, t.string(f.name, choices=("epsd", "epsd2", "cdt")))
            elif f.type in ("str", str):
                setattr(p, f.name, t.string(f.name))
            elif f.name in ("nu",):
                setattr(p, f.name, t.number(f.name, lo=0.0, hi=0.49))
            elif f.name in ("mu", "mu_prep", "rolling", "rolling_damping", "target_solid_fraction"):
                setattr(p, f.name, t.number(f.name, nonnegative=True))
            elif f.name == "inertial_target":   # quasi-static limit I <= 1e-3 (DEMCell refuses faster motions)
                setattr(p, f.name, t.number(f.name, positive=True, check=lambda v: None if v <= 1.0e-3 else (
                    f"must be <= 1e-3 (above it the cell is not quasi-static and every motion is refused), "
                    f"got {v!r}; the default is 2.5e-4")))
            elif f.name == "restitution":
                setattr(p, f.name, t.number(f.name, lo=0.01, hi=1.0))
            else:
                setattr(p, f.name, t.number(f.name, positive=True))
        t.finish()
        if p.d_max < p.d_min:
            raise t.error("d_max", f"must be >= d_min ({p.d_min!r}), got {p.d_max!r}")
        return p
