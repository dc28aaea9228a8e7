"""A DEM parameter law whose cells take the whole strain increment: YADE's periodic cell (issue 16 §1).

:class:`ShearedCellLaw` is :class:`multiscale.coupling.law.DEMCellLaw` with :class:`multiscale.yade.YadeCell`
cells; the contract is the same (precondition with the history, probe, upscale; a cell commits only
after its advance *and* its probe succeeded; one retry from the committed state; save/load). What differs:

* **The increment.** A principal-axis (LIGGGHTS) cell gets the principal values of the group's mean
  strain increment in its own axes. A sheared cell gets the whole symmetric increment ``deps`` (3x3,
  global axes) as the displacement gradient ``H = exp(deps) - I`` (:func:`stretch_gradient`): a pure
  stretch whose logarithmic strain is ``deps`` exactly, so the cell's frame stays the global one and
  its fabric sees every shear component. **No spin**: the parameter-law hook receives the converged
  *strains* only (``update(strain, stress, gamma_p, ...)``), not ``grad(du)``, so the rotation of the
  material is not passed on; in simple shear the cell is strained by the pure-shear part of the
  increment only (the rigid rotation of a simple shear increment, ``skew(H)``, is left out). This is
  the same information the continuum's small-strain, rate-independent plasticity uses (it has no
  objective rate that would need the spin).
* **The probe.** From the new committed state, the cell is probed by ``probe_scale`` times the same
  ``H``, every component strain-controlled except the *normal* components of ``stress_axes`` (global
  axes here), which hold their committed stress (``YadeCell.probe``). E.g. ``stress_axes = ["y"]``
  probes a simple shear in x-y at constant normal stress.
* **The upscaling** is frame-free: the probe's full stress (3x3) gives the friction through the
  invariants (``parameters_from_probe``), and the plastic dilatancy comes from the full strain and stress
  increments: ``deps^p = deps - (dsig_m/(3K) I + dev(dsig)/(2G))``, ``beta = tr deps^p / eps_s(deps^p)``
  with ``eps_s = sqrt(2/3)|dev|`` (:func:`tensor_estimate`, the error bar over the modulus
  uncertainty as :func:`multiscale.coupling.dilatancy_estimate.estimate`). The total beta
  (``dilatancy = "total"``) is ``tr deps / eps_s(deps)``. ``moduli = "unloading"`` (measured compliance
  of the normal components) is refused: it is defined in principal axes only.

The frame angle (:mod:`multiscale.coupling.frame`) is recorded for these cells as well, but never warned
about: a sheared cell takes the increment's principal frame whatever it is.

**The spin** (``spin=``, ``cell_spin = true`` in the fem kind's and the shear band's ``[dem]`` tables): the
FE driver evaluates ``skew(grad du)`` of each converged step at the quadrature points
(:meth:`multiscale.fem.quadrature.QuadratureMap.track_spin`) and the region law
(:class:`multiscale.coupling.region_law.DEMRegionLaw`) hands it on; a cell then gets
``H = deps + W``, its points' mean displacement-gradient increment, so its fabric turns with the material.

**Principal-only YADE cells** (``cell_kinematics = "principal"``, :class:`PrincipalShearedCellLaw`): the
same periodic cells driven as a LIGGGHTS cell is, by the principal values of the increment in the cell's
fixed axes x, y, z (:func:`multiscale.coupling.law.principal_frame`, quantized as for a LIGGGHTS cell),
``H = diag(expm1(values))``: no shear component, no turning of the frame. Everything else (probe,
upscaling in full tensors, records) is this law's, so the difference between the two kinematics on the
same packing is the frame error of a principal-axis cell alone. Such cells are principal-only: their
frame angle is warned about above ``frame_warning_deg``, as a LIGGGHTS cell's.

Units SI, tension positive, strains are logarithmic (a cell increment) / small (the continuum's).
"""
from __future__ import annotations

import numpy as np

from ..constitutive.tensors import from_mandel
from ..errors import ParameterError
from .dilatancy_estimate import Estimate, path_moduli  # noqa: F401  (path_moduli: the moduli the law scales)
from .law import DEMCellLaw, quantize

CELL_ENGINES = ("liggghts", "yade")
#: how a YADE cell is driven (``cell_kinematics``): the whole symmetric increment, or its principal values
#: in the cell's fixed axes as a LIGGGHTS cell (:class:`PrincipalShearedCellLaw`)
CELL_KINEMATICS = ("full", "principal")
SQ23 = np.sqrt(2.0 / 3.0)


def _expm_sym(A) -> np.ndarray:
    """exp of a symmetric 3x3 (by its eigen-decomposition: exact to round-off)."""
    w, V = np.linalg.eigh(np.asarray(A, float))
    return (V * np.exp(w)) @ V.T


def stretch_gradient(deps6) -> np.ndarray:
    """The displacement gradient ``H = exp(deps) - I`` (3x3) of a Mandel log-strain increment (6,): the
    pure stretch (no rotation) whose logarithmic strain is ``deps``. ``expm1`` of the eigenvalues keeps
    the round-off relative to the increment, not to 1."""
    e = from_mandel(np.asarray(deps6, float))
    w, V = np.linalg.eigh(0.5 * (e + e.T))
    return (V * np.expm1(w)) @ V.T


def log_strain(H) -> np.ndarray:
    """The logarithmic strain (3x3) of the stretch of ``I + H``: ``ln(sqrt(F^T F))`` rotated by the
    rotation of F into the current frame, i.e. ``ln V`` of ``F = V R``; equals ``deps`` for ``H`` of
    :func:`stretch_gradient`."""
    F = np.eye(3) + np.asarray(H, float)
    w, U = np.linalg.eigh(F @ F.T)           # left Cauchy-Green b = V^2
    return (U * (0.5 * np.log(w))) @ U.T


def _vol_dev(e33) -> tuple[float, float]:
    e = np.asarray(e33, float)
    ev = float(np.trace(e))
    d = e - ev / 3.0 * np.eye(3)
    return ev, float(SQ23 * np.linalg.norm(d))


def elastic_strain(dsig33, K: float, G: float) -> np.ndarray:
    """Isotropic elastic strain (3x3) of a stress increment (3x3) [Pa]: ``dsig_m/(3K) I + dev(dsig)/(2G)``."""
    ds = np.asarray(dsig33, float)
    ds = 0.5 * (ds + ds.T)
    m = np.trace(ds) / 3.0
    return m / (3.0 * K) * np.eye(3) + (ds - m * np.eye(3)) / (2.0 * G)


def total_beta(deps33) -> float:
    """``tr deps / eps_s(deps)`` of a full strain increment (nan without shear), dilation positive."""
    ev, es = _vol_dev(deps33)
    return ev / es if es > 0 else float("nan")


def tensor_estimate(deps33, dsig33, K, G, delta: float, compliance=None) -> Estimate:
    """Plastic beta of a probe with full (3x3) strain and stress increments (module docstring), and its
    range over the box of K, G each off by up to ``1 + delta`` either way (a 3 x 3 grid, as
    :func:`multiscale.coupling.dilatancy_estimate.estimate`). ``compliance`` must be None."""
    if compliance is not None:
        raise ParameterError("a sheared cell's probe has no principal-axis compliance (moduli = 'unloading')")
    if delta < 0:
        raise ValueError(f"modulus uncertainty must be >= 0, got {delta}")
    de = np.asarray(deps33, float)
    de = 0.5 * (de + de.T)
    ee = elastic_strain(dsig33, K, G)
    ee_v = np.trace(ee) / 3.0 * np.eye(3)
    ee_d = ee - ee_v

    def split(fk=1.0, fg=1.0):
        return _vol_dev(de - (ee_v / fk + ee_d / fg))

    evp, esp = split()
    es = _vol_dev(de)[1]
    vals = []
    fs = (1.0 / (1.0 + delta), 1.0, 1.0 + delta)
    for fk in fs:
        for fg in fs:
            ev_i, es_i = split(fk, fg)
            vals.append(ev_i / es_i if es_i > 1e-12 * max(es, 1e-300) else np.nan)
    vals = np.array(vals)
    lo, hi = (-np.inf, np.inf) if np.any(~np.isfinite(vals)) else (float(vals.min()), float(vals.max()))
    ev_e, es_e = _vol_dev(ee)
    lin = float(delta * (abs(ev_e) + abs(evp / esp) * es_e) / esp) if esp > 0 else float("inf")
    return Estimate(beta=float(evp / esp) if esp > 0 else float("nan"), lo=lo, hi=hi,
                    plastic_fraction=float(esp / es) if es > 0 else 0.0, linear_half_width=lin, evp=evp, esp=esp)


def tensor_alignment(deps33, dsig33, stress33, K, G, compliance=None) -> float:
    """Cosine between the deviators (3x3, Frobenius) of the plastic strain increment and of the stress."""
    dp = np.asarray(deps33, float) - elastic_strain(dsig33, K, G)
    dp = 0.5 * (dp + dp.T)
    dp = dp - np.trace(dp) / 3.0 * np.eye(3)
    s = np.asarray(stress33, float)
    s = 0.5 * (s + s.T)
    s = s - np.trace(s) / 3.0 * np.eye(3)
    n = np.linalg.norm(dp) * np.linalg.norm(s)
    return float(np.sum(dp * s) / n) if n > 0 else 0.0


class ShearedCellLaw(DEMCellLaw):
    """:class:`DEMCellLaw` on :class:`multiscale.yade.YadeCell` cells given the whole increment (module
    docstring). Same constructor; ``cfg.stress_axes`` are global axes."""

    principal_only = False

    def __init__(self, cfg, cells, groups, n_points: int, *, spin=None, **kw):
        if cfg.plastic() and cfg.moduli == "unloading":
            raise ParameterError("moduli = \"unloading\" measures a principal-axis compliance: not available "
                                 "with cell_engine = \"yade\" (use \"fixed\" or \"hertz\")")
        super().__init__(cfg, cells, groups, n_points, **kw)
        self.spin = spin

    def update(self, strain, stress, gamma_p, friction, dilatancy):
        # the points' spin increments of this step, if a driver knows them (else: none, module docstring)
        self._spin_now = None if self.spin is None else np.asarray(self.spin(), float).reshape(-1, 3, 3)
        return super().update(strain, stress, gamma_p, friction, dilatancy)

    def _cell_increment(self, d6, points):
        """The whole increment as a displacement gradient, quantized at 1e-12 of its largest entry (as the
        principal values of a LIGGGHTS cell, for the same reason): the stretch :func:`stretch_gradient`,
        or, when the law was given ``spin`` (a callable returning the points' spin increments
        ``skew(grad du)`` (n, 3, 3) of the step), ``H = deps + W`` with the group's mean spin ``W``: the
        small-strain displacement gradient, e.g. exactly ``[[0, dgamma], [0, deps_yy]]`` in simple shear."""
        W = getattr(self, "_spin_now", None)
        if W is None:
            return quantize(stretch_gradient(d6))
        e = from_mandel(np.asarray(d6, float))
        return quantize(0.5 * (e + e.T) + W[np.asarray(points)].mean(axis=0))

    _estimate = staticmethod(tensor_estimate)
    _alignment = staticmethod(tensor_alignment)

    def initial_from_probe(self, deps_principal, stress_axes=None):
        """Initial parameters from a probe of every cell: ``deps_principal`` (3,) log strains along x, y, z
        (a 3x3 displacement gradient is taken as is)."""
        d = np.asarray(deps_principal, float)
        H = np.diag(np.expm1(d)) if d.shape == (3,) else d.reshape(3, 3)
        return super().initial_from_probe(H, stress_axes)

    def _upscale(self, i, rec):
        # the YADE record's strain increment is sym(H) (3x3); its total beta in full tensors
        rec["deps"] = np.asarray(rec["eps"], float)
        rec["beta"] = total_beta(rec["deps"])
        out = super()._upscale(i, rec)
        # the cell's last probe (without its series): imposed and measured H, held components, stresses
        self.last_probes[i] = {k: v for k, v in rec.items() if k != "series"}
        return out

    @property
    def last_probes(self) -> dict:
        """``{cell index: record of its last probe}`` (``YadeCell.probe``'s record, no series)."""
        if not hasattr(self, "_last_probes"):
            self._last_probes = {}
        return self._last_probes


class PrincipalShearedCellLaw(ShearedCellLaw):
    """:class:`ShearedCellLaw` whose YADE cells take only the principal values of their points' mean
    increment, in the cell's fixed axes, exactly as a LIGGGHTS cell (``cell_kinematics = "principal"``,
    module docstring): ``H = diag(expm1(v))``, ``v`` the values :meth:`DEMCellLaw._cell_increment` gives a
    LIGGGHTS cell (:func:`multiscale.coupling.law.principal_frame`, quantized), so ``log1p(diag H) = v``.
    The probe is ``probe_scale`` times that ``H`` with the normals of ``stress_axes`` held (cell axes, which
    here are the global ones); the shear components of the cell stay at zero strain."""

    principal_only = True

    def _cell_increment(self, d6, points):
        return np.diag(np.expm1(DEMCellLaw._cell_increment(self, d6, points)))


def elastic_moduli(cell, de: float = 1e-5) -> tuple[float, float]:
    """Bulk and shear moduli [Pa] of a YADE cell from two uncommitted all-strain-controlled probes: an
    isotropic compression ``-de`` (K = dp / d eps_v) and a pure shear ``eps_xy = de`` (G = dsig_xy / (2 de))."""
    r_iso = cell.probe(np.diag(np.expm1([-de] * 3)))
    r_sh = cell.probe(stretch_gradient([0, 0, 0, 0, 0, np.sqrt(2.0) * de]))
    K = float(np.trace(r_iso["dsigma"]) / 3.0 / np.trace(r_iso["eps"]))
    G = float(r_sh["dsigma"][0, 1] / (2.0 * r_sh["eps"][0, 1]))
    return K, G


class CellEngine:
    """Which cells a DEM region runs (``cell_engine`` of ``[material.REGION.dem]``): ``"liggghts"`` (the
    default, principal-axis :class:`multiscale.dem.cell.DEMCell`, exact for coaxial loading) or ``"yade"``
    (:class:`multiscale.yade.YadeCell` with :class:`ShearedCellLaw`). ``params`` are DEMParams; a YADE
    cell gets every shared field (:meth:`multiscale.yade.YadeParams.from_dem`), then ``yade_cell``, the
    fields of its own that the ``[cell]`` table set."""

    def __init__(self, name: str = "liggghts", kinematics: str | None = None, yade_cell: dict | None = None,
                 spin: bool = False):
        """``kinematics`` (``cell_kinematics``): None for the engine's own (LIGGGHTS: principal values,
        YADE: ``"full"``); ``"principal"`` drives YADE cells principal-only (:class:`PrincipalShearedCellLaw`).
        A LIGGGHTS cell takes principal values only: any other value is refused. ``yade_cell``: the
        YadeParams fields of YADE cells' own that the ``[cell]`` table set. ``spin`` (``cell_spin``): full YADE
        cells also get their points' spin (``ShearedCellLaw(spin=...)``); refused with LIGGGHTS and
        principal-only cells, which cannot turn."""
        if name not in CELL_ENGINES:
            raise ParameterError(f"cell_engine must be one of {CELL_ENGINES}, got {name!r}")
        if kinematics is not None and kinematics not in CELL_KINEMATICS:
            raise ParameterError(f"cell_kinematics must be one of {CELL_KINEMATICS}, got {kinematics!r}")
        if name == "liggghts" and kinematics is not None:
            raise ParameterError("cell_kinematics is for YADE cells (cell_engine = \"yade\"): a LIGGGHTS cell "
                                 "always takes the principal values of its increment")
        if spin and (name != "yade" or kinematics == "principal"):
            raise ParameterError("cell_spin is for YADE cells with cell_kinematics = \"full\": LIGGGHTS and "
                                 "principal-only cells take principal values in fixed axes and cannot turn")
        self.name = name
        self.spin = bool(spin)
        self.yade_cell = dict(yade_cell or {})    # YADE cells: YadeParams fields of their own ([cell] keys)
        self.kinematics = kinematics if kinematics is not None else ("full" if name == "yade" else "principal")

    @property
    def label(self) -> str:
        """The engine's name, with ``principal-only`` or ``with spin`` for YADE cells driven so (for the logs'
        headers)."""
        if self.name == "yade" and self.kinematics == "principal":
            return "yade, principal-only"
        return "yade, with spin" if self.spin else self.name

    @property
    def law(self):
        if self.name == "yade":
            return PrincipalShearedCellLaw if self.kinematics == "principal" else ShearedCellLaw
        return DEMCellLaw

    def load(self, workdir):
        if self.name == "yade":
            from ..yade import YadeCell
            return YadeCell.load(workdir)
        from ..dem.cell import DEMCell
        return DEMCell.load(workdir)

    def open(self, workdir, params, seed: int, clone_of=None):
        """The cell of ``workdir``: loaded if it is there, else a clone of ``clone_of`` (a folder of this
        engine's cell) if given, else prepared with ``params`` (DEMParams) and ``seed``."""
        if self.name == "yade":
            from ..yade import YadeCell, YadeParams
            return YadeCell.open(workdir, YadeParams.from_dem(params, **self.yade_cell), seed=seed, clone_of=clone_of)
        from ..dem.cell import DEMCell
        return DEMCell.open(workdir, params, seed=seed, clone_of=clone_of)

    def principal(self, cell):
        """``cell`` with the principal-axis interface of a LIGGGHTS cell (advance and probe by principal
        log strains, ``wall_stress``) for the committed stress paths written for it: the cell itself
        for ``"liggghts"``, a :class:`multiscale.yade.principal.PrincipalView` for ``"yade"``."""
        if self.name == "yade":
            from ..yade.principal import PrincipalView
            return PrincipalView(cell)
        return cell
