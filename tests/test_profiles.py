"""Peg profiles: the paper's five, user outlines, and the errors a bad outline must raise."""
from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray
from shapely.geometry import Polygon

from tightfit.geometry.profiles import (
    CIRCLE_SEGMENTS,
    PEG_PROFILES,
    Profile,
    ProfileError,
    circle,
    equilateral_triangle,
    get_profile,
    rectangle,
    round_corners,
)


def _regular_polygon(n: int, radius_m: float, centre=(0.0, 0.0), phase: float = 0.0) -> NDArray[np.float64]:
    t = phase + np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.stack([centre[0] + radius_m * np.cos(t), centre[1] + radius_m * np.sin(t)], axis=1)


def _assert_valid(p: Profile) -> None:
    """Convex, counter-clockwise, no collinear vertices, area centroid at the origin."""
    v = p.vertices
    a, c = np.roll(v, 1, axis=0), np.roll(v, -1, axis=0)
    cross = (v[:, 0] - a[:, 0]) * (c[:, 1] - v[:, 1]) - (v[:, 1] - a[:, 1]) * (c[:, 0] - v[:, 0])
    assert np.all(cross > 0), "every turn must be a strict left turn (convex, CCW, no collinear points)"
    poly = Polygon(v)
    assert poly.is_valid and poly.exterior.is_ccw
    np.testing.assert_allclose(poly.centroid.coords[0], (0.0, 0.0), atol=1e-12)


# --- the five pegs ----------------------------------------------------------------------------
def test_five_pegs_build_and_are_valid() -> None:
    assert set(PEG_PROFILES) == {"small_circle", "large_circle", "pear", "triangle", "rectangle"}
    for name, p in PEG_PROFILES.items():
        assert p.name == name
        _assert_valid(p)
        assert get_profile(name) is p
        # Sized for the hand: 20-60 mm across.
        assert 0.02 <= p.min_width_m <= p.max_width_m <= 0.06, name


def test_five_pegs_dimensions() -> None:
    n = CIRCLE_SEGMENTS
    for name, d in (("small_circle", 0.030), ("large_circle", 0.045)):
        p = PEG_PROFILES[name]
        assert len(p.vertices) == n
        # A regular 64-gon inscribed in the circle: corner-to-corner d, flat-to-flat d cos(pi/n).
        assert p.max_width_m == pytest.approx(d, abs=1e-9)
        assert p.min_width_m == pytest.approx(d * np.cos(np.pi / n), abs=1e-9)
        assert p.area_m2 == pytest.approx(n / 2 * (d / 2) ** 2 * np.sin(2 * np.pi / n), rel=1e-9)
    rect = PEG_PROFILES["rectangle"]
    assert len(rect.vertices) == 4
    assert rect.width([1.0, 0.0]) == pytest.approx(0.050)
    assert rect.width([0.0, 1.0]) == pytest.approx(0.030)
    assert rect.min_width_m == pytest.approx(0.030)
    assert rect.max_width_m == pytest.approx(np.hypot(0.05, 0.03))
    tri = PEG_PROFILES["triangle"]
    # 45 mm side with 1 mm corner fillets: flat-to-corner width = sharp height - 1 mm (the
    # fillet cuts r / sin(30 deg) - r = r off each corner), edges keep their 30-degree normals.
    sharp_height = 0.045 * np.sqrt(3) / 2
    assert tri.min_width_m == pytest.approx(sharp_height - 0.001, abs=1e-9)
    assert len(tri.vertices) == 15
    pear = PEG_PROFILES["pear"]
    assert pear.width([1.0, 0.0]) == pytest.approx(0.036 / 2 + 0.022 + 0.020 / 2, abs=2e-4)
    assert pear.width([0.0, 1.0]) == pytest.approx(0.036, abs=2e-4)


def test_unknown_peg_name() -> None:
    with pytest.raises(ProfileError, match="unknown peg"):
        get_profile("hexagon")


# --- user outlines ------------------------------------------------------------------------------
def test_hexagon_works() -> None:
    p = Profile.from_outline("hex", _regular_polygon(6, 0.02))
    _assert_valid(p)
    assert len(p.vertices) == 6
    assert p.min_width_m == pytest.approx(0.04 * np.cos(np.pi / 6))
    assert p.max_width_m == pytest.approx(0.04)


def test_clockwise_outline_is_reoriented() -> None:
    ccw = _regular_polygon(5, 0.02, phase=0.3)
    p_cw = Profile.from_outline("cw", ccw[::-1])
    p_ccw = Profile.from_outline("ccw", ccw)
    _assert_valid(p_cw)
    assert p_cw.area_m2 == pytest.approx(p_ccw.area_m2)
    # Same vertex set, both counter-clockwise.
    assert {tuple(np.round(x, 12)) for x in p_cw.vertices} == {tuple(np.round(x, 12)) for x in p_ccw.vertices}


def test_closed_outline_and_repeated_vertex() -> None:
    sq = np.array([[0, 0], [0.03, 0], [0.03, 0.02], [0, 0.02]], dtype=float)
    closed = Profile.from_outline("closed", np.vstack([sq, sq[:1]]))
    assert len(closed.vertices) == 4
    # A doubled corner must stay a corner (both copies look collinear to a naive filter).
    doubled = Profile.from_outline("doubled", np.vstack([sq[:2], sq[1:2], sq[2:]]))
    assert len(doubled.vertices) == 4
    assert doubled.area_m2 == pytest.approx(0.03 * 0.02)


def test_collinear_points_dropped() -> None:
    # A 30 x 20 mm rectangle given with extra points along its edges.
    pts = [[0, 0], [0.01, 0], [0.02, 0], [0.03, 0], [0.03, 0.01], [0.03, 0.02], [0.015, 0.02], [0, 0.02]]
    p = Profile.from_outline("rect", pts)
    _assert_valid(p)
    assert len(p.vertices) == 4
    assert p.width([1, 0]) == pytest.approx(0.03) and p.width([0, 1]) == pytest.approx(0.02)


def test_centroid_moved_to_origin() -> None:
    # An off-centre right triangle: its area centroid (not the vertex mean) goes to the origin.
    pts = np.array([[0.10, 0.20], [0.14, 0.20], [0.10, 0.23]])
    p = Profile.from_outline("tri", pts)
    _assert_valid(p)
    np.testing.assert_allclose(p.vertices[0], pts[0] - pts.mean(axis=0), atol=1e-12)  # centroid of a triangle


def test_widths_support_and_offset() -> None:
    p = rectangle("r", 0.04, 0.02)
    assert p.support([1, 0]) == pytest.approx(0.02)
    assert p.support([0, -1]) == pytest.approx(0.01)
    d = np.array([1.0, 1.0]) / np.sqrt(2)
    assert p.width(d) == pytest.approx((0.04 + 0.02) / np.sqrt(2))
    grown = Profile("g", p.offset(0.001))
    assert grown.width([1, 0]) == pytest.approx(0.042)
    assert grown.width([0, 1]) == pytest.approx(0.022)
    c = circle("c", 0.03)
    assert c.max_width_m == pytest.approx(0.03)


def test_profile_is_immutable_comparable_and_hashable() -> None:
    a = PEG_PROFILES["rectangle"]
    b = rectangle("rectangle", 0.050, 0.030)
    assert a == b and hash(a) == hash(b)
    assert a != PEG_PROFILES["triangle"]
    with pytest.raises(ValueError):
        a.vertices[0, 0] = 1.0
    assert len({a, b}) == 1


def test_round_corners() -> None:
    sharp = equilateral_triangle("sharp", 0.045)
    assert len(sharp.vertices) == 3
    rounded = np.asarray(round_corners(sharp.vertices, 0.002, segments=6))
    assert len(rounded) == 3 * 7
    p = Profile.from_outline("rounded", rounded)
    _assert_valid(p)
    # Inside the sharp triangle, touching each of its edges.
    for n, v in zip(sharp.edge_normals, sharp.vertices):
        assert np.max(rounded @ n) == pytest.approx(v @ n, abs=1e-12)


# --- errors -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("points", "match"),
    [
        # An arrowhead (one reflex vertex).
        ([[0, 0], [0.04, 0], [0.02, 0.01], [0.04, 0.03], [0, 0.03]], "not convex"),
        # An L shape.
        ([[0, 0], [0.04, 0], [0.04, 0.01], [0.01, 0.01], [0.01, 0.04], [0, 0.04]], "not convex"),
        # A bow tie.
        ([[0, 0], [0.03, 0.03], [0.03, 0], [0, 0.03]], "self-intersecting"),
        ([[0, 0], [0.03, 0]], "at least 3"),
        ([[0, 0], [0.03, 0], [0, 0]], "at least 3"),
        ([[0, 0], [0.03, 0], [0.06, 0]], "no area"),
        ([[0, 0], [0.03, np.nan], [0, 0.03]], "NaN"),
        ([[0, 0], [0.03, np.inf], [0, 0.03]], "NaN or inf"),
        ([[0, 0, 0], [0.03, 0, 0], [0, 0.03, 0]], "shape"),
        ([0.0, 0.03, 0.05], "shape"),
        ([[0, 0], [0.003, 0], [0, 0.003]], "only 3.00 mm"),
    ],
)
def test_bad_outlines_raise(points, match: str) -> None:
    with pytest.raises(ProfileError, match=match):
        Profile.from_outline("bad", points)


def test_outline_in_millimetres_is_caught() -> None:
    mm = _regular_polygon(64, 45.0 / 2)  # a 45 mm circle given as 45 units
    with pytest.raises(ProfileError, match="millimetres"):
        Profile.from_outline("mm_circle", mm)
    Profile.from_outline("m_circle", mm / 1000.0)  # the same in metres is fine


def test_profile_error_is_a_value_error() -> None:
    assert issubclass(ProfileError, ValueError)  # the CLI catches ValueError to print a message
