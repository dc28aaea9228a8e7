"""Elastic constants of a DEM cell from one small uncommitted probe: the one elastic probe -> K, G.

An all-strain-controlled probe of ``-de`` (log strain, shortening) along one cell axis, the other two held at
zero strain, gives the constrained modulus ``M = d sig_aa / d eps_aa`` and the lateral coefficient
``lam = d sig_lat / d eps_aa`` (mean of the two other axes), so for an isotropic elastic solid
``K = (M + 2 lam)/3`` and ``G = (M - lam)/2``. The committed state is untouched. SI units [Pa], tension
positive (both increments negative in compression, their ratio positive).
"""
from __future__ import annotations

import numpy as np


def elastic_moduli(cell, axis: str = "z", de: float = 1e-5) -> dict:
    """``{"K", "G", "M", "lam", "probe"}`` of ``cell`` [Pa] from the probe of ``-de`` along ``axis`` (module
    docstring); ``probe`` is the commanded axial increment. Written as ``K = (dsig_aa + 2 dsig_lat)/(3 d)``,
    ``G = (dsig_aa - dsig_lat)/(2 d)`` with ``d`` the measured increment."""
    a = "xyz".index(axis)
    lat = [i for i in range(3) if i != a]
    deps = [0.0, 0.0, 0.0]
    deps[a] = -float(de)
    rec = cell.probe(deps, (False, False, False))
    ds = np.asarray(rec["dsigma"], float)
    d = float(rec["deps"][a])
    s_lat = 0.5 * (ds[lat[0], lat[0]] + ds[lat[1], lat[1]])
    return {"K": (ds[a, a] + 2 * s_lat) / (3 * d), "G": (ds[a, a] - s_lat) / (2 * d), "M": ds[a, a] / d,
            "lam": s_lat / d, "probe": -float(de)}
