"""Finite-element solver on dolfinx (0.5.2 and 0.9): quadrature-point state, batched return maps,
Newton with load stepping, scenario kind ``fem``. See ``docs/fem.md``.

Importing this package does not import dolfinx; the submodules do.
"""
