"""multiscale: semi-concurrent FEM-DEM plasticity for granular media (Andrade & Tu 2009).

Conventions everywhere inside the package: SI units (Pa, m, s), tension-positive stresses and strains,
symmetric tensors as Mandel 6-vectors (see :mod:`multiscale.constitutive.tensors`).
"""
__version__ = "0.1.0"
