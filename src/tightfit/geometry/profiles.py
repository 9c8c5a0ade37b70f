"""Peg cross-sections: convex 2-D outlines in metres, the paper's five and any a user defines.

A peg is a profile extruded along z. Holes are built around the same profile offset outward by
half the clearance, so every convex outline gives a peg and a hole that fit.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from shapely.geometry import LinearRing, MultiPoint, Polygon

# Outlines larger than this are almost surely given in millimetres by mistake.
MAX_EXTENT_M = 0.3
MIN_EXTENT_M = 0.005
_COLLINEAR_TOL = 1e-12


class ProfileError(ValueError):
    """A peg outline that cannot be used (non-convex, self-intersecting, wrong units...)."""


@dataclass(frozen=True)
class Profile:
    """A convex polygon, counter-clockwise, centred on its area centroid (metres)."""

    name: str
    vertices: NDArray[np.float64] = field(repr=False)

    @staticmethod
    def from_outline(name: str, points: ArrayLike) -> "Profile":
        """Validate an outline (N x 2, metres, either orientation) and build a profile."""
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
            raise ProfileError(f"profile {name!r}: expected an (N>=3, 2) array of points, got shape {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ProfileError(f"profile {name!r}: outline contains NaN or inf")
        if np.allclose(pts[0], pts[-1]):
            pts = pts[:-1]
        extent = float(np.max(pts.max(axis=0) - pts.min(axis=0)))
        if extent > MAX_EXTENT_M:
            raise ProfileError(
                f"profile {name!r} is {extent:.3g} units across: outlines are in metres; "
                f"this looks like millimetres (divide by 1000)"
            )
        if extent < MIN_EXTENT_M:
            raise ProfileError(f"profile {name!r} is only {extent * 1e3:.2f} mm across (minimum {MIN_EXTENT_M * 1e3:.0f} mm)")
        ring = LinearRing(pts)
        if not ring.is_simple:
            raise ProfileError(f"profile {name!r} is self-intersecting")
        poly = Polygon(ring)
        if poly.area <= 0:
            raise ProfileError(f"profile {name!r} encloses no area")
        if not ring.is_ccw:
            pts = pts[::-1]
        pts = _drop_collinear(pts)
        cross = _turn_cross(pts)
        if np.any(cross < -1e-9 * extent**2):
            raise ProfileError(f"profile {name!r} is not convex: hole walls need a convex outline")
        centroid = np.array(poly.centroid.coords[0])
        return Profile(name=name, vertices=pts - centroid)

    # --- derived quantities -------------------------------------------------------------
    @property
    def edge_normals(self) -> NDArray[np.float64]:
        """Outward unit normal of each edge i (from vertex i to vertex i+1)."""
        d = np.roll(self.vertices, -1, axis=0) - self.vertices
        n = np.stack([d[:, 1], -d[:, 0]], axis=1)
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    @property
    def edge_lengths(self) -> NDArray[np.float64]:
        return np.linalg.norm(np.roll(self.vertices, -1, axis=0) - self.vertices, axis=1)

    @property
    def area_m2(self) -> float:
        return float(Polygon(self.vertices).area)

    def support(self, direction: ArrayLike) -> float:
        """Largest extent of the profile along a unit direction (its support function)."""
        return float(np.max(self.vertices @ np.asarray(direction, dtype=float)))

    def width(self, direction: ArrayLike) -> float:
        """Width of the profile measured along a unit direction."""
        u = np.asarray(direction, dtype=float)
        proj = self.vertices @ u
        return float(proj.max() - proj.min())

    @property
    def min_width_m(self) -> float:
        """Smallest caliper width (attained perpendicular to one of the edges)."""
        return min(self.width(n) for n in self.edge_normals)

    @property
    def max_width_m(self) -> float:
        v = self.vertices
        return float(np.max(np.linalg.norm(v[:, None, :] - v[None, :, :], axis=-1)))

    def offset(self, distance_m: float) -> NDArray[np.float64]:
        """Vertices of the outline with every edge moved outward by distance_m (sharp corners)."""
        n = self.edge_normals
        v = self.vertices
        offs = np.empty_like(v)
        # Vertex i joins edge i-1 and edge i: intersect the two shifted lines.
        for i in range(len(v)):
            n0, n1 = n[i - 1], n[i]
            c0 = n0 @ v[i] + distance_m
            c1 = n1 @ v[i] + distance_m
            offs[i] = np.linalg.solve(np.array([n0, n1]), np.array([c0, c1]))
        return offs


def _turn_cross(pts: NDArray[np.float64]) -> NDArray[np.float64]:
    a = np.roll(pts, 1, axis=0)
    c = np.roll(pts, -1, axis=0)
    return (pts[:, 0] - a[:, 0]) * (c[:, 1] - pts[:, 1]) - (pts[:, 1] - a[:, 1]) * (c[:, 0] - pts[:, 0])


def _drop_collinear(pts: NDArray[np.float64]) -> NDArray[np.float64]:
    scale = float(np.max(np.ptp(pts, axis=0))) ** 2
    keep = np.abs(_turn_cross(pts)) > _COLLINEAR_TOL * scale
    return pts[keep]


# --- the paper's five pegs (dimensions are our choice, sized for the hand) -----------------
CIRCLE_SEGMENTS = 64  # a 64-gon deviates 0.03 mm from a 45 mm circle: below the clearance


def circle(name: str, diameter_m: float, segments: int = CIRCLE_SEGMENTS) -> Profile:
    t = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    r = diameter_m / 2
    return Profile.from_outline(name, np.stack([r * np.cos(t), r * np.sin(t)], axis=1))


def rectangle(name: str, width_m: float, depth_m: float) -> Profile:
    w, d = width_m / 2, depth_m / 2
    return Profile.from_outline(name, [[-w, -d], [w, -d], [w, d], [-w, d]])


def equilateral_triangle(name: str, side_m: float) -> Profile:
    r = side_m / np.sqrt(3)
    t = np.deg2rad([90.0, 210.0, 330.0])
    return Profile.from_outline(name, np.stack([r * np.cos(t), r * np.sin(t)], axis=1))


def pear(name: str, big_diameter_m: float, small_diameter_m: float, centre_distance_m: float,
         segments: int = CIRCLE_SEGMENTS) -> Profile:
    """Convex hull of two circles: a rounded, egg-like outline with one narrow end."""
    t = np.linspace(0.0, 2 * np.pi, 4 * segments, endpoint=False)
    ring = np.stack([np.cos(t), np.sin(t)], axis=1)
    pts = np.vstack([ring * big_diameter_m / 2, ring * small_diameter_m / 2 + [centre_distance_m, 0.0]])
    hull = np.array(MultiPoint([tuple(p) for p in pts]).convex_hull.exterior.coords)[:-1]
    # Keep the hull to roughly `segments` vertices: dense enough for the clearance, cheap to collide.
    hull = _decimate(hull, segments)
    return Profile.from_outline(name, hull)


def _decimate(pts: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    if len(pts) <= n:
        return pts
    idx = np.round(np.linspace(0, len(pts), n, endpoint=False)).astype(int)
    return pts[idx]


PEG_PROFILES: dict[str, Profile] = {
    "small_circle": circle("small_circle", 0.030),
    "large_circle": circle("large_circle", 0.045),
    "pear": pear("pear", 0.036, 0.020, 0.022),
    "triangle": equilateral_triangle("triangle", 0.045),
    "rectangle": rectangle("rectangle", 0.050, 0.030),
}


def get_profile(name: str) -> Profile:
    try:
        return PEG_PROFILES[name]
    except KeyError:
        raise ProfileError(f"unknown peg {name!r}; known: {', '.join(PEG_PROFILES)}") from None
