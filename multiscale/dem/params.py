"""Parameters of a DEM unit cell (grains, contact law, control), with scenario-file reading.

SI units throughout. Defaults and why they were chosen are in ``docs/dem.md``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from ..errors import ParameterError
from ..scenario import Table

#: the time-step factor the normal (Hertz) spring is validated at (docs/dem.md: 0.1-0.2 dt_R)
DT_FACTOR_NORMAL = 0.15
#: rolling models refused with rolling > 0, and why (measured, docs/dem.md "Rolling resistance")
UNSTABLE_ROLLING = {
    "epsd2": "without rolling_torsion its rotational kinetic energy grows in a sheared cell (200 grains, "
             "15 % axial strain: E_rot/E_trans 0.3 -> 17; with rolling_torsion it stays below 0.3)",
    "cdt": "it did not reach consolidation equilibrium (the torque switches with the sign of the "
           "rolling velocity and never lets the grains come to rest)",
}

#: how a cell is consolidated from its loose lattice (``DEMParams.preparation``)
PREPARATIONS = ("isotropic", "k0")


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
    rolling_model: str = "epsd2"   # LIGGGHTS rolling_friction model: epsd2, epsd3 / epsd (damped), cdt
    rolling_damping: float = 0.3   # epsd/epsd3 viscous rolling damping ratio eta_r
    rolling_stiffness: float = 2.25  # epsd3: k_r = rolling_stiffness k_n mu_r^2 r_eff^2 (>= 1, LIGGGHTS)
    rolling_torsion: bool = False  # epsd*: torsionTorque on (the spring also resists the spin about the normal)
    # preparation
    confining: float = 1.0e5       # Pa, isotropic consolidation stress (compression magnitude)
    mu_prep: float = 0.1           # friction during compaction (lower = denser)
    target_solid_fraction: float = 0.0  # > 0: bisect mu_prep in [0, mu] until reached (0 = use mu_prep)
    solid_fraction_tol: float = 0.005   # absolute tolerance on the solid fraction
    max_trials: int = 6                 # preparations tried by the bisection
    # "isotropic" (all three axes servoed from the loose lattice) or "k0" (walls only: a tall lattice
    # compacted along z with the lateral walls held, then all three axes servoed; an anisotropic fabric)
    preparation: str = "isotropic"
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

    def rolling_kappa(self) -> float:
        """Rolling stiffness over ``k_n r_eff^2`` of the rolling model: epsd3
        ``rolling_stiffness mu_r^2``, epsd ``2.25 mu_r^2``, epsd2 ``k_t/k_n = 2(1-nu)/(2-nu)`` (Hertz-Mindlin);
        0 for cdt (no spring) and without rolling resistance."""
        if not self.rolling > 0:
            return 0.0
        return {"epsd3": self.rolling_stiffness * self.rolling ** 2, "epsd": 2.25 * self.rolling ** 2,
                "epsd2": 2.0 * (1.0 - self.nu) / (2.0 - self.nu)}.get(self.rolling_model, 0.0)

    def rolling_dt_factor_max(self) -> float:
        """The largest ``dt_factor`` the rolling spring allows: the relative rotation of two equal spheres
        (``I = 0.4 m r^2``, ``r_eff = r/2``) oscillates at ``w_r^2 = 1.25 kappa k_n / m`` against the
        normal spring's ``w_n^2 = 2 k_n / m`` (reduced mass), so ``w_r / w_n = sqrt(0.625 kappa)``
        whatever the overlap. The step must resolve the faster of the two as well as
        ``DT_FACTOR_NORMAL`` resolves the normal spring: ``dt_factor <= 0.15 / max(1, w_r/w_n)``."""
        ratio = (0.625 * self.rolling_kappa()) ** 0.5
        return DT_FACTOR_NORMAL / max(1.0, ratio)

    def check(self) -> "DEMParams":
        """ParameterError for a contact law known to be unstable or not resolved by the time step
        (docs/dem.md, "Rolling resistance"); returns self."""
        if self.rolling > 0:
            if self.rolling_model in UNSTABLE_ROLLING and not (self.rolling_model == "epsd2" and self.rolling_torsion):
                raise ParameterError(
                    f"rolling_model = {self.rolling_model!r} with rolling = {self.rolling:g} is refused: "
                    f"{UNSTABLE_ROLLING[self.rolling_model]}. Use rolling_torsion = true with epsd2, or "
                    f"rolling_model = 'epsd3' (both measured stable), or rolling = 0")
            if self.rolling_model == "epsd3" and self.rolling_stiffness < 1.0:
                raise ParameterError(f"rolling_stiffness must be >= 1 (LIGGGHTS' rule in SI units), got "
                                     f"{self.rolling_stiffness!r}; the usual value is 2.25 (Ai et al. 2011)")
            if self.rolling_model == "cdt" and self.rolling_torsion:
                raise ParameterError("rolling_torsion (torsionTorque) exists for the epsd models only")
            lim = self.rolling_dt_factor_max()
            if self.dt_factor > lim * (1 + 1e-12):
                raise ParameterError(
                    f"dt_factor = {self.dt_factor:g} is above the rolling time-step criterion {lim:.4g} of "
                    f"rolling_model = {self.rolling_model!r}, rolling = {self.rolling:g}"
                    + (f", rolling_stiffness = {self.rolling_stiffness:g}" if self.rolling_model == "epsd3" else "")
                    + f": the rolling spring (w_r/w_n = {(0.625 * self.rolling_kappa()) ** 0.5:.3g}) would not "
                    f"be resolved. Set dt_factor <= {lim:.4g}, or lower the rolling stiffness")
        if self.preparation not in PREPARATIONS:
            raise ParameterError(f"preparation must be one of {PREPARATIONS}, got {self.preparation!r}")
        if self.preparation == "k0" and self.boundary != "walls":
            raise ParameterError("preparation = 'k0' (one-dimensional compaction between held lateral walls) "
                                 f"needs boundary = 'walls', got boundary = {self.boundary!r}; use "
                                 "preparation = 'isotropic' for a periodic cell")
        if not 0.0 <= self.rolling_damping <= 1.0:
            raise ParameterError(f"rolling_damping must lie in [0, 1] (a damping ratio), got {self.rolling_damping!r}")
        return self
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
            elif f.name == "preparation":
                setattr(p, f.name, t.string(f.name, choices=PREPARATIONS))
            elif f.name == "rolling_model":
                setattr(p, f.name, t.string(f.name, choices=("epsd", "epsd2", "epsd3", "cdt")))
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
        try:
            p.check()
        except ParameterError as e:
            raise t.error("preparation" if "preparation" in str(e) else "rolling_model", str(e)) from None
        return p
