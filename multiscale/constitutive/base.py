"""The interface every return map implements, and the checks shared by all models."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from .elasticity import Elasticity


@dataclass
class StressUpdate:
    """Result of one batched return map (n points).

    stress   (n, 6) updated Cauchy stress, Mandel, tension positive [Pa]
    tangent  (n, 6, 6) consistent (algorithmic) tangent d stress / d strain [Pa], or None
    deps_p   (n, 6) plastic strain increment of the step, Mandel
    dgamma   (n,) plastic multiplier; for both models the plastic deviatoric strain increment
             d eps_s^p = sqrt(2/3)|dev(deps_p)|
    plastic  (n,) True where the step was plastic
    apex     (n,) True where the state returned to the apex (sigma = 0, cohesionless)
    iterations  local Newton iterations used (0 for closed-form returns)
    """

    stress: np.ndarray
    tangent: np.ndarray | None
    deps_p: np.ndarray
    dgamma: np.ndarray
    plastic: np.ndarray
    apex: np.ndarray
    iterations: int = 0


class PlasticityModel:
    """Perfectly plastic (within a step) isotropic model with per-point friction and dilatancy."""

    #: human name of the friction and dilatancy parameters, for messages
    friction_name = "friction"
    dilatancy_name = "dilatancy"

    def __init__(self, E: float, nu: float, allow_dilatancy_above_friction: bool = False):
        self.elastic = Elasticity(float(E), float(nu))
        self.allow_dilatancy_above_friction = allow_dilatancy_above_friction

    def check_parameters(self, friction, dilatancy):
        """Validate per-point parameters; returns them as float arrays."""
        f = np.atleast_1d(np.asarray(friction, float))
        d = np.atleast_1d(np.asarray(dilatancy, float))
        if not np.all(np.isfinite(f)) or not np.all(np.isfinite(d)):
            raise ParameterError(f"{self.friction_name} and {self.dilatancy_name} must be finite")
        if np.any(f < 0):
            raise ParameterError(
                f"{self.friction_name} must be non-negative, got min {f.min():g}")
        if not self.allow_dilatancy_above_friction and np.any(d > f + 1e-12):
            i = int(np.argmax(d - f))
            raise ParameterError(
                f"{self.dilatancy_name} ({d[i]:g}) exceeds {self.friction_name} ({f[i]:g}) at point {i}; "
                "the paper requires friction >= dilatancy. Pass allow_dilatancy_above_friction=True "
                "(scenario key material.allow_dilatancy_above_friction) to permit it.")
        return f, d

    def _inputs(self, stress_n, deps, friction, dilatancy):
        """Float arrays of a batch: (stress_n, deps, n, friction (n,), dilatancy (n,)), parameters checked."""
        stress_n = np.asarray(stress_n, float)
        deps = np.asarray(deps, float)
        n = stress_n.shape[0]
        f, d = self.check_parameters(friction, dilatancy)
        return stress_n, deps, n, np.broadcast_to(f, (n,)), np.broadcast_to(d, (n,))

    def yield_function(self, stress, friction):
        raise NotImplementedError

    def integrate(self, stress_n, deps, friction, dilatancy, tangent=True) -> StressUpdate:
        raise NotImplementedError
