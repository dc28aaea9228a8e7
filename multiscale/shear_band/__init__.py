"""Plane-strain shear band of paper section 5.3 (prescribed band with tables; imperfection variant): the
specimen's geometry (``mesh``), loading and records (``run``), parameter tables (``tables``), DEM cells as its
material (``dem_source``) and its outputs (``outputs``). A library on :mod:`multiscale.fem`, which alone
touches dolfinx; the kind's runners are :mod:`multiscale.scenarios.shear_band` and ``shear_band_dem``."""
