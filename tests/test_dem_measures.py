"""Pure-numpy checks of multiscale.dem.measures (no LIGGGHTS needed)."""
import numpy as np
import pytest

from multiscale.dem import measures as M
from multiscale.dem.deck import THERMO, parse_thermo


def _thermo(**over):
    th = {n: np.zeros(1) for n, _ in THERMO}
    th.update(xlo=np.array([-1.0]), xhi=np.array([1.0]), ylo=np.array([-1.0]), yhi=np.array([1.0]),
              zlo=np.array([-1.0]), zhi=np.array([1.0]), vol_box=np.array([64.0]), atoms=np.array([10.0]))
    for k, v in over.items():
        th[k] = np.atleast_1d(np.asarray(v, float))
    return th


def test_love_weber_sign_and_boundary_term():
    # cell 2x2x2 (V = 8) in a box of volume 64; compressive virial P = 1 -> sigma = -P*64/8 = -8;
    # wall term sum |f| r = 4 on x -> extra -4/8 = -0.5 on sigma_xx (compression)
    th = _thermo(pxx=1.0, pyy=1.0, pzz=1.0, wbx=4.0)
    s = M.love_weber(th)[0]
    assert s[0, 0] == pytest.approx(-8.5, rel=1e-14)
    assert s[1, 1] == pytest.approx(-8.0, rel=1e-14)
    assert M.love_weber(th, boundary=False)[0][0, 0] == pytest.approx(-8.0, rel=1e-14)


def test_wall_stress_tension_positive():
    # particles push the hi wall outward (+x force on the mesh), the lo wall in -x: compression
    th = _thermo(f_xhi=4.0, f_xlo=-4.0)
    ws = M.wall_stresses(th)
    assert ws["mean"][0, 0] == pytest.approx(-1.0, rel=1e-14)   # 4 N / (2 m x 2 m)


def test_log_strain_and_dilatancy():
    L0 = np.array([1.0, 1.0, 1.0])
    L = L0 * np.exp([0.001, 0.001, -0.002])      # isochoric: beta = 0
    e = M.log_strain(L, L0)
    assert e == pytest.approx([0.001, 0.001, -0.002], abs=1e-15)
    assert M.dilatancy(e) == pytest.approx(0.0, abs=1e-12)
    # axisymmetric compression with lateral expansion 0.3 x axial: eps_v = -0.4 a, eps_s = (2/3)(1.3) a
    de = np.array([0.3, 0.3, -1.0]) * 1e-3
    assert M.dilatancy(de) == pytest.approx(-0.4 / (2.0 / 3.0 * 1.3), rel=1e-12)
    # elastic correction: an isotropic compression increment that is purely elastic
    K, G = 1e6, 5e5
    ds = np.diag([-3e3, -3e3, -3e3])               # dsigma_v = -3e3 -> deps_v = -3e3/K = -3e-3
    de = np.array([-1e-3, -1e-3, -1e-3]) + np.array([1e-4, 1e-4, -2e-4])
    assert M.dilatancy(de, ds, K, G) == pytest.approx(0.0, abs=1e-9)


def test_friction_measures_triaxial_compression():
    # sigma3 = 100 kPa, sigma1 = 300 kPa compression: q = 200, p = 166.67, eta = 1.2, MN phi = 30 deg
    s = np.diag([-100e3, -100e3, -300e3])
    f = M.friction(s)
    assert f["eta"][0] == pytest.approx(1.2, rel=1e-12)
    assert np.degrees(f["mn_phi"][0]) == pytest.approx(30.0, rel=1e-9)


def test_rayleigh_time_formula():
    # dt_R = pi r sqrt(rho/G)/(0.1631 nu + 0.8766), G = E/(2(1+nu))
    dt = M.rayleigh_time(0.4e-3, 2650.0, 1e8, 0.3)
    G = 1e8 / 2.6
    assert dt == pytest.approx(np.pi * 0.4e-3 * np.sqrt(2650 / G) / (0.1631 * 0.3 + 0.8766), rel=1e-14)


def test_parse_thermo_drops_repeated_rows():
    n = len(THERMO)
    hdr = "Step " + " ".join(f"c{i}" for i in range(n - 1))
    rows = lambda s: " ".join([str(s)] + ["1.5"] * (n - 1))
    text = "\n".join([hdr, rows(0), rows(10), "Loop time of 1", hdr, rows(10), rows(20), "Loop time"])
    th = parse_thermo(text)
    assert list(th["step"]) == [0.0, 10.0, 20.0]


def test_parse_thermo_reads_through_a_warning_inside_a_table():
    """LIGGGHTS prints warnings between thermo rows of a run (seen: "Building an occasional neighobr list
    when atoms may have moved too far" in a periodic cell strained 29 % in one advance); the rows after
    it belong to the same run and the last one is the state the record must hold."""
    n = len(THERMO)
    hdr = "Step " + " ".join(f"c{i}" for i in range(n - 1))
    rows = lambda s: " ".join([str(s)] + ["1.5"] * (n - 1))
    warn = "WARNING: Building an occasional neighobr list when atoms may have moved too far (./src/neighbor.cpp:1615)"
    text = "\n".join([hdr, rows(0), rows(10), warn, rows(20), rows(30), "Loop time of 1", "WARNING: after", rows(40)])
    th = parse_thermo(text)
    assert list(th["step"]) == [0.0, 10.0, 20.0, 30.0]
