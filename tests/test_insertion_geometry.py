"""Insertion geometry against values worked out by hand."""
from __future__ import annotations

import numpy as np
import pytest

from tightfit.geometry.insertion import (
    InsertionGeometryError,
    insertion_condition,
    insertion_height_m,
    manipulation_frame,
    max_final_angle_rad,
    start_angle_rad,
    tilt_about,
)
from tightfit.geometry.profiles import PEG_PROFILES, Profile, rectangle


def test_start_angle_by_hand() -> None:
    # d_o = 2h: the edge point is as far out as it is down -> 45 deg.
    assert start_angle_rad(0.04, 0.02) == pytest.approx(np.pi / 4)
    # Large circle grasped 48 mm above its base: atan(22.5 / 48) = 25.115 deg.
    assert np.degrees(start_angle_rad(0.045, 0.048)) == pytest.approx(25.115, abs=1e-3)


def test_final_angle_by_hand() -> None:
    # d_h = 2 d_o: acos(1/2) = 60 deg; a 45 mm peg in a 45.25 mm hole: acos(45/45.25) = 6.025 deg.
    assert np.degrees(max_final_angle_rad(0.02, 0.04)) == pytest.approx(60.0)
    assert np.degrees(max_final_angle_rad(0.045, 0.04525)) == pytest.approx(6.025, abs=1e-3)


def test_insertion_height_by_hand() -> None:
    # beta0 = beta_f = 0: delta = 2h. beta0 = beta_f = 90 deg: delta = d_o.
    assert insertion_height_m(0.03, 0.05, 0.0, 0.0) == pytest.approx(0.10)
    assert insertion_height_m(0.03, 0.05, np.pi / 2, np.pi / 2) == pytest.approx(0.03)
    # 45 mm peg, h = 48 mm, beta0 = 25.115 deg, beta_f = 6.025 deg:
    # 48 (0.90546 + 0.99448) + 22.5 (0.42443 + 0.10496) = 91.197 + 11.911 = 103.108 mm.
    d = insertion_height_m(0.045, 0.048, np.radians(25.115), np.radians(6.025))
    assert d * 1e3 == pytest.approx(103.108, abs=0.01)


def test_rectangle_frame_by_hand() -> None:
    f = manipulation_frame(rectangle("r", 0.050, 0.030))
    np.testing.assert_allclose(np.abs(f.pi_1), [1.0, 0.0], atol=1e-9)  # the long side
    np.testing.assert_allclose(f.m, [0.025 * np.sign(f.pi_1[0]), 0.0], atol=1e-6)  # mid short edge
    assert f.d_o_m == pytest.approx(0.050)
    np.testing.assert_allclose(f.centroid, 0.0, atol=1e-9)


def test_rotated_rectangle_frame_follows_the_shape() -> None:
    c, s = np.cos(0.6), np.sin(0.6)
    pts = np.array([[-0.025, -0.015], [0.025, -0.015], [0.025, 0.015], [-0.025, 0.015]]) @ np.array([[c, s], [-s, c]])
    f = manipulation_frame(Profile.from_outline("rot", pts))
    assert abs(f.pi_1 @ [c, s]) == pytest.approx(1.0, abs=1e-6)
    assert np.linalg.norm(f.m) == pytest.approx(0.025, abs=1e-4)


@pytest.mark.parametrize("name", list(PEG_PROFILES))
def test_every_peg_has_a_frame_on_its_outline(name: str) -> None:
    prof = PEG_PROFILES[name]
    f = manipulation_frame(prof)
    assert f.pi_1 @ f.pi_2 == pytest.approx(0.0, abs=1e-12)
    # m is the outermost point along pi_1 and lies on the outline.
    assert f.m @ f.pi_1 == pytest.approx(prof.support(f.pi_1), abs=1e-6)
    cond = insertion_condition(prof, 0.048, 0.25e-3)
    assert 0 < cond.beta_f_max_rad < np.radians(10) < cond.beta0_rad < np.radians(35)
    T_M = f.T_peg_M()
    assert T_M[2, 3] == 0.0 and np.allclose(T_M[:2, 3], f.m)


def test_tilt_by_beta0_puts_m_below_x() -> None:
    f = manipulation_frame(PEG_PROFILES["large_circle"])
    h = 0.048
    beta0 = start_angle_rad(f.d_o_m, h)
    m_from_x = np.array([*(f.m - f.centroid), -h])
    # Tilting about pi_2 by +beta0 swings the +pi_1 edge point under the grasp point.
    R = tilt_about(f.pi_2, beta0)
    p = R @ m_from_x
    assert np.hypot(p[0], p[1]) == pytest.approx(0.0, abs=1e-4)
    assert p[2] < 0


def test_bad_sizes_refused() -> None:
    with pytest.raises(InsertionGeometryError):
        start_angle_rad(0.0, 0.05)
    with pytest.raises(InsertionGeometryError, match="exceed"):
        max_final_angle_rad(0.045, 0.045)


def test_edge_target_by_hand() -> None:
    from tightfit.geometry.insertion import edge_target

    # Upright: M is the rim-level edge point d_o/2 out from the centre.
    assert edge_target(0.045, 0.05, 0.0) == pytest.approx((0.0225, 0.0))
    # At beta0 M is centred and h - sqrt(h^2 + d_o^2/4) = 50 - sqrt(3006.25) = 50 - 54.829 = -4.829 mm.
    beta0 = start_angle_rad(0.045, 0.05)
    off, height = edge_target(0.045, 0.05, beta0)
    assert off == pytest.approx(0.0, abs=1e-12)
    assert height * 1e3 == pytest.approx(-4.829, abs=0.001)


def test_symmetry_orders_and_yaw_error() -> None:
    from tightfit.geometry.insertion import rotational_symmetry_order, yaw_error_rad

    orders = {n: rotational_symmetry_order(p) for n, p in PEG_PROFILES.items()}
    assert orders == {"small_circle": 12, "large_circle": 12, "pear": 1, "triangle": 3, "rectangle": 2}
    R = tilt_about([0, 0.0001], 0.0)  # identity

    def yaw(a):
        c, s = np.cos(a), np.sin(a)
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])

    assert yaw_error_rad(yaw(np.radians(100)), R, 2) == pytest.approx(np.radians(-80))
    assert yaw_error_rad(yaw(np.radians(100)), R, 3) == pytest.approx(np.radians(-20))
    assert yaw_error_rad(yaw(np.radians(100)), R, 1) == pytest.approx(np.radians(100))
    assert yaw_error_rad(yaw(np.radians(100)), R, 12) == 0.0
