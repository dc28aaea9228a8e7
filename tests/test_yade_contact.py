"""YADE's Hertz-Mindlin contact against the closed forms of LIGGGHTS' `hertz tangential history`.

Reference: Hertz (normal force 4/3 E* sqrt(R*) d^1.5, tangent stiffness 2 E* sqrt(R* d)) and Mindlin
(8 G* sqrt(R* d)), E* = E / (2 (1 - nu^2)), G* = G / (2 (2 - nu)), R* = r / 2 for equal spheres, as
LIGGGHTS computes them. Measured agreement 1e-14; asserted 1e-12. The shear part documents a
difference: YADE's tangential force is incremental (it keeps ks(d1) u when the overlap grows), while
LIGGGHTS' tangential history is total (kt(d) times the accumulated shear displacement, so it would
double here). One YADE run, about 1.3 CPU s.
"""
import math

import pytest

from multiscale.yade.contact import two_spheres

pytestmark = pytest.mark.dem


def test_hertz_mindlin_stiffness_and_incremental_shear(tmp_path):
    E, nu, r, d1, u, d2 = 1.0e8, 0.3, 5.0e-4, 1.0e-6, 1.0e-8, 4.0e-6
    out = two_spheres(tmp_path, E=E, nu=nu, r=r, overlap1=d1, shear=u, overlap2=d2)
    Es, R, G = E / (2 * (1 - nu ** 2)), r / 2, E / (2 * (1 + nu))
    Gs = G / (2 * (2 - nu))
    assert out["Fn1"] == pytest.approx(4 / 3 * Es * math.sqrt(R) * d1 ** 1.5, rel=1e-12)
    assert out["kn1"] == pytest.approx(2 * Es * math.sqrt(R * d1), rel=1e-12)
    assert out["ks1"] == pytest.approx(8 * Gs * math.sqrt(R * d1), rel=1e-12)
    # the overlap after the motion is d2 up to the integration of the motion (measured 6e-9 relative)
    assert out["ks2"] == pytest.approx(8 * Gs * math.sqrt(R * d2), rel=1e-7)
    # the sheared spring: ks1 u (the motion is discretised in 100 steps: measured 0.1 % above)
    assert out["Fs_sheared"] == pytest.approx(out["ks1"] * u, rel=0.02)
    # incremental: closing the contact leaves the tangential force (measured +0.5 %), a total law would
    # give ks2 u = 2 ks1 u
    assert out["Fs_closed"] == pytest.approx(out["Fs_sheared"], rel=0.02)
    assert out["Fs_closed"] < 0.6 * out["ks2"] * u
