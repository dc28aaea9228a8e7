"""The frame angle of a principal-axis cell (multiscale.coupling.frame), its record in cells.csv and the
warning above ``frame_warning_deg``; the full-tensor dilatancy estimate of the sheared cell's law and
the simple-shear material point. Pure numpy (no DEM run).

References: closed forms. A frame turned by ``a`` about a unit axis ``n``: the angle between axis e_i
and its image is ``arccos(cos a + (1 - cos a) n_i^2)``; the principal-axis estimator
(multiscale.coupling.dilatancy_estimate.estimate) on a coaxial probe, rotated into a general frame;
an elastic Drucker-Prager point in simple shear (tau = G gamma, no volume change).
"""
from pathlib import Path

import numpy as np
import pytest

from multiscale.constitutive.tensors import to_mandel
from multiscale.coupling.frame import frame_angle

D = np.diag([-1.0e-3, 4.0e-4, 1.0e-4])   # distinct principal values


def rot(axis, a_deg):
    n = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.radians(a_deg)
    Kx = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    return np.eye(3) + np.sin(a) * Kx + (1 - np.cos(a)) * Kx @ Kx


@pytest.mark.parametrize("a", [0.0, 1.0, 10.0, 30.0, 44.0, 60.0, 80.0])
def test_frame_angle_of_an_increment_turned_about_z(a):
    R = rot([0, 0, 1], a)
    th = frame_angle(to_mandel(R @ D @ R.T))
    # closed form: the rotation angle, or its complement once the matching takes the nearer axis (> 45);
    # eigenvectors to ~eps/gap (1e-16 / 0.3) rad: 1e-9 degrees is far above round-off
    assert th == pytest.approx(min(a, 90.0 - a), abs=1e-9)


def test_frame_angle_about_a_general_axis():
    n = np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)
    a = 20.0
    R = rot(n, a)
    th = frame_angle(to_mandel(R @ D @ R.T))
    ca = np.cos(np.radians(a))
    want = np.degrees(np.arccos(ca + (1 - ca) * n ** 2)).max()   # the axis least aligned with n turns most
    assert th == pytest.approx(want, abs=1e-9)


def test_frame_angle_degenerate_and_simple_shear():
    # axisymmetric increment turned about its symmetry axis: still coaxial (any direction of the equal pair
    # is principal); a coaxial triaxial increment with round-off between the lateral values: 0
    Dax = np.diag([4e-4, 4e-4, -1e-3])
    assert frame_angle(to_mandel(rot([0, 0, 1], 30.0) @ Dax @ rot([0, 0, 1], 30.0).T)) == pytest.approx(0, abs=1e-9)
    assert frame_angle([4e-4, 4e-4 * (1 + 1e-15), -1e-3, 0, 0, 0]) == 0.0
    assert frame_angle(np.zeros(6)) == 0.0 and frame_angle([1e-3] * 3 + [0] * 3) == 0.0
    # simple shear increment eps_xy only: principal axes at 45 degrees in x-y
    assert frame_angle([0, 0, 0, 0, 0, np.sqrt(2) * 5e-4]) == pytest.approx(45.0, abs=1e-9)


# -- the record and the warning (DEMRegionLaw's cell log) ---------------------------------------------

class _Inner:
    """A law's place in the region: only its log is read by the cell log (CellLog is the real record)."""

    def __init__(self, angles):
        from multiscale.coupling.law import CellLog
        self.log = CellLog(n_cells=len(angles), n_advanced=len(angles), frame_angles=list(angles))


def _region(tmp_path, **keys):
    from mpi4py import MPI
    from multiscale.constitutive.drucker_prager import DruckerPrager
    from multiscale.coupling.farm import CellFarm
    from multiscale.coupling.region_law import DEMRegionLaw
    from multiscale.coupling.config import read_coupling
    from multiscale.scenario import Table
    law = DEMRegionLaw("band", "drucker_prager", DruckerPrager(5.6e6, 0.11),
                       read_coupling(Table(keys, "material.band.dem"), "fem", Path("."), regions=("band",)))
    law.bind(1, tmp_path, MPI.COMM_SELF)
    law.farm = CellFarm(None, 1, 1)
    return law


def test_frame_angle_recorded_and_warned_once_above_threshold(tmp_path, capsys):
    from multiscale.output import read_csv
    law = _region(tmp_path, frame_warning_deg=20.0)
    for angles in ([5.0, 15.0], [25.0, 3.0], [30.0]):
        law.inner = _Inner(angles)
        law._log_step()
    out = capsys.readouterr().out
    warn = [ln for ln in out.splitlines() if "WARNING" in ln]
    assert len(warn) == 1 and "update 2" in warn[0] and "25.0 degrees" in warn[0] and "frame_warning_deg = 20" in warn[0]
    c = read_csv(tmp_path / "cells" / "band" / "cells.csv")
    assert list(c["frame_angle_max_deg"]) == [15.0, 25.0, 30.0]
    assert list(c["frame_angle_mean_deg"]) == [10.0, 14.0, 30.0]


def test_no_warning_at_or_below_threshold_nor_for_sheared_cells(tmp_path, capsys):
    law = _region(tmp_path / "a")          # default 10 degrees
    for angles in ([10.0], [0.0, 9.9]):
        law.inner = _Inner(angles)
        law._log_step()
    assert "WARNING" not in capsys.readouterr().out
    law = _region(tmp_path / "b", cell_engine="yade", frame_warning_deg=1.0)   # sheared cells take the frame
    law.inner = _Inner([45.0])
    law._log_step()
    assert "WARNING" not in capsys.readouterr().out


def test_principal_only_yade_cells_warn_and_name_the_kinematics(tmp_path, capsys):
    """cell_kinematics = "principal": YADE cells driven as LIGGGHTS cells do not see the rotation either, so
    they warn above the threshold (once), advising the full kinematics; the log header says so."""
    law = _region(tmp_path, cell_engine="yade", cell_kinematics="principal", frame_warning_deg=10.0)
    for angles in ([5.0], [12.0], [20.0]):
        law.inner = _Inner(angles)
        law._log_step()
    warn = [ln for ln in capsys.readouterr().out.splitlines() if "WARNING" in ln]
    assert len(warn) == 1 and "update 2" in warn[0] and "12.0 degrees" in warn[0]
    assert "principal-axis (yade, principal-only) cells" in warn[0] and 'cell_kinematics = "full"' in warn[0]
    assert "cells: yade, principal-only" in (tmp_path / "cells" / "band" / "cells.csv").read_text()


@pytest.mark.parametrize("keys, match", [
    ({"cell_kinematics": "principal"}, r"\[material\.band\.dem\] cell_kinematics: only used with cell_engine"),
    ({"frame_warning_deg": -1.0}, r"\[material\.band\.dem\] frame_warning_deg"),
    ({"frame_warning_deg": 91.0}, r"\[material\.band\.dem\] frame_warning_deg"),
    ({"frame_warning_deg": "ten"}, r"frame_warning_deg"),
    ({"cell_engine": "lammps"}, r"\[material\.band\.dem\] cell_engine"),
    ({"cell_engine": "yade", "grains": {"cells": ["band:0"]}}, r"grains.*LIGGGHTS cells only"),
    ({"cell_spin": True}, r"\[material\.band\.dem\] cell_spin: only used with cell_engine = \"yade\""),
    ({"cell_engine": "liggghts", "cell_spin": False}, r"\[material\.band\.dem\] cell_spin: only used with cell_engine"),
    ({"cell_engine": "yade", "cell_kinematics": "principal", "cell_spin": True},
     r"\[material\.band\.dem\] cell_spin: only used with cell_kinematics = \"full\""),
    ({"cell_engine": "yade", "cell_spin": "yes"}, r"\[material\.band\.dem\] cell_spin"),
])
def test_bad_keys_are_refused_with_their_name(tmp_path, keys, match):
    from multiscale.errors import ScenarioError
    with pytest.raises(ScenarioError, match=match):
        _region(tmp_path, **keys)


def test_sheared_law_refuses_unloading_moduli():
    from multiscale.coupling.law import CellLawConfig
    from multiscale.coupling.sheared_law import ShearedCellLaw
    from multiscale.errors import ParameterError
    cfg = CellLawConfig(model="drucker_prager", elastic=(1e7, 5e6), moduli="unloading")
    with pytest.raises(ParameterError, match="unloading"):
        ShearedCellLaw(cfg, [], [], 0)


# -- the sheared law's kernels ------------------------------------------------------------------------

def test_stretch_gradient_has_the_increment_as_log_strain():
    from multiscale.constitutive.tensors import from_mandel
    from multiscale.coupling.sheared_law import log_strain, stretch_gradient
    d6 = to_mandel(np.array([[-1e-3, 4e-4, -2e-4], [4e-4, 5e-4, 3e-4], [-2e-4, 3e-4, 2e-4]]))
    H = stretch_gradient(d6)
    assert np.abs(H - H.T).max() < 1e-19                              # a pure stretch: no rotation
    # log_strain goes through F F^T (entries ~1): round-off a few eps of 1, measured 9.6e-17
    assert np.abs(log_strain(H) - from_mandel(d6)).max() < 1e-15
    # first order: H = deps + deps^2 / 2 + ...
    e = from_mandel(d6)
    assert np.abs(H - e - 0.5 * e @ e).max() < 1e-9


def test_tensor_estimate_is_the_principal_estimate_in_any_frame():
    from multiscale.coupling.dilatancy_estimate import estimate
    from multiscale.coupling.sheared_law import tensor_alignment, tensor_estimate, total_beta
    from multiscale.coupling.dilatancy_estimate import alignment
    from multiscale.dem.measures import dilatancy
    de = np.array([-1.0e-3, 4.5e-4, 3.0e-4])
    ds = np.diag([-2.0e3, 150.0, 80.0])
    st = np.diag([-1.3e5, -1.0e5, -0.98e5])
    K, G = 4.0e7, 3.0e7
    ref = estimate(de, ds, K, G, 0.1)
    R = rot([1.0, -2.0, 0.5], 37.0)
    got = tensor_estimate(R @ np.diag(de) @ R.T, R @ ds @ R.T, K, G, 0.1)
    for k in ("beta", "lo", "hi", "plastic_fraction", "linear_half_width", "evp", "esp"):
        assert getattr(got, k) == pytest.approx(getattr(ref, k), rel=1e-10, abs=1e-16), k
    assert tensor_alignment(R @ np.diag(de) @ R.T, R @ ds @ R.T, R @ st @ R.T, K, G) == pytest.approx(
        alignment(de, ds, st, K, G), rel=1e-12)
    assert total_beta(R @ np.diag(de) @ R.T) == pytest.approx(dilatancy(de), rel=1e-12)


def test_simple_shear_point_elastic_closed_form():
    # an elastic DP point (friction far above the stress ratio reached): tau = G gamma, sigma_n held,
    # sigma_xx = sigma_zz unchanged, no volume change; Newton to 1e-12 of the stresses
    from multiscale.constitutive.drucker_prager import DruckerPrager
    from multiscale.coupling.simple_shear import SimpleShearPoint, shear_columns
    m = DruckerPrager(5.6e6, 0.25)
    pt = SimpleShearPoint(m, 1e5, 0.002, 4)
    for k in range(1, 5):
        pt.step(k, np.array([5.0]), np.array([0.0]))
        pt.commit()
    c = shear_columns(pt.eps, pt.sig)
    G = m.elastic.G
    assert c["gamma"][0] == pytest.approx(0.002, rel=1e-14)
    assert c["tau"][0] == pytest.approx(G * 0.002, rel=1e-10)
    assert c["sigma_n"][0] == pytest.approx(1e5, rel=1e-12)
    assert abs(c["eps_v"][0]) < 1e-15 and np.allclose(pt.sig[0, [0, 2]], -1e5, rtol=1e-12)


def test_cell_spin_is_read_and_labelled(tmp_path):
    """``cell_spin`` (default false): YADE full cells ask the FE problem for the spin (``wants_spin``); the
    cells.csv header says "cells: yade, with spin"; the engine refuses the spin for cells that cannot turn."""
    from multiscale.coupling.sheared_law import CellEngine
    from multiscale.errors import ParameterError
    assert not _region(tmp_path / "a").wants_spin and not _region(tmp_path / "b", cell_engine="yade").wants_spin
    law = _region(tmp_path / "c", cell_engine="yade", cell_spin=True)
    assert law.wants_spin and law.cells.label == "yade, with spin"
    law.inner = _Inner([3.0])
    law._log_step()
    assert "cells: yade, with spin" in (tmp_path / "c" / "cells" / "band" / "cells.csv").read_text()
    for name, kin in (("liggghts", None), ("yade", "principal")):
        with pytest.raises(ParameterError, match="cell_spin is for YADE cells"):
            CellEngine(name, kin, spin=True)


def test_cell_spin_without_a_bound_spin_source_is_refused(tmp_path):
    """A driver whose FE problem did not bind the spin (no ``bind_spin``): a clear error naming the key."""
    from multiscale.errors import ScenarioError
    law = _region(tmp_path, cell_engine="yade", cell_spin=True)
    with pytest.raises(ScenarioError, match="cell_spin = true but the driver gives no spin"):
        law.update(np.zeros((1, 6)), np.zeros((1, 6)), np.zeros(1), np.ones(1), np.zeros(1))


def test_the_region_hands_its_points_spins_to_the_cell_law(tmp_path):
    """Serial element mapping: the inner law's ``spin()`` returns the bound source's spins of this update."""
    law = _region(tmp_path, cell_engine="yade", cell_spin=True)
    W = np.zeros((2, 3, 3))
    W[:, 0, 1], W[:, 1, 0] = [1e-3, 2e-3], [-1e-3, -2e-3]
    law.bind_spin(lambda: W)
    law._take_spin(2)
    assert np.array_equal(law._spin_kw()["spin"](), W)
