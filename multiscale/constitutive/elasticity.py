"""Linear isotropic elasticity on Mandel vectors (tension positive, Pa)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .tensors import I_DEV, ONE_ONE


from ..errors import ParameterError


@dataclass(frozen=True)
class Elasticity:
    """Isotropic linear elasticity. ``E`` Young's modulus [Pa], ``nu`` Poisson's ratio [-]."""

    E: float
    nu: float

    def __post_init__(self):
        if not np.isfinite(self.E) or self.E <= 0:
            raise ParameterError(f"E must be a positive Young's modulus in Pa, got {self.E!r}")
        if not (-1.0 < self.nu < 0.5):
            raise ParameterError(f"nu must lie in (-1, 0.5), got {self.nu!r}")

    @classmethod
    def from_bulk_shear(cls, K: float, G: float) -> "Elasticity":
        """From bulk and shear moduli [Pa]: E = 9KG/(3K + G), nu = (3K - 2G)/(2(3K + G))."""
        return cls(9.0 * K * G / (3.0 * K + G), (3.0 * K - 2.0 * G) / (2.0 * (3.0 * K + G)))

    @property
    def K(self) -> float:
        """Bulk modulus [Pa]."""
        return self.E / (3.0 * (1.0 - 2.0 * self.nu))

    @property
    def G(self) -> float:
        """Shear modulus [Pa]."""
        return self.E / (2.0 * (1.0 + self.nu))

    @property
    def lame(self) -> float:
        return self.K - 2.0 * self.G / 3.0

    @property
    def C(self) -> np.ndarray:
        """6x6 Mandel stiffness: 2G I_dev + K 1(x)1."""
        return 2.0 * self.G * I_DEV + self.K * ONE_ONE

    @property
    def S(self) -> np.ndarray:
        """6x6 Mandel compliance."""
        return I_DEV / (2.0 * self.G) + ONE_ONE / (9.0 * self.K)

    def stress(self, eps: np.ndarray) -> np.ndarray:
        return np.asarray(eps, float) @ self.C.T

    def strain(self, sig: np.ndarray) -> np.ndarray:
        return np.asarray(sig, float) @ self.S.T
