"""Peg cross-sections: convex 2-D outlines in metres, the paper's five and any a user defines.

A peg is a profile extruded along z. Holes are built around the same profile offset outward by
half the clearance, so every convex outline gives a peg and a hole that fit.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from shapely.geometry import LinearRing, MultiPoint, Polygon

from tightfit.errors import TightfitError

# Outlines larger than this are almost surely given in millimetres by mistake.
MAX_EXTENT_M = 0.3
MIN_EXTENT_M = 0.005
_COLLINEAR_TOL = 1e-12


class ProfileError(TightfitError, ValueError):
    """A peg outline that cannot be used (non-convex, self-intersecting, wrong units...)."""


@dataclass(frozen=True, eq=False)
class Profile:
    """A convex polygon, counter-clockwise, centred on its area centroid (metres)."""

    name: str
    vertices: NDArray[np.float64] = field(repr=False)

    def __post_init__(self) -> None:
        # A read-only float copy: profiles are shared (peg, hole, specs) and must not change.
        v = np.array(self.vertices, dtype=float)
        v.flags.writeable = False
        object.__setattr__(self, "vertices", v)

    # The generated dataclass __eq__/__hash__ would compare arrays element-wise and fail
    # (frozen specs holding a profile are compared and hashed), so compare by value here.
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Profile):
            return NotImplemented
        return self.name == other.name and np.array_equal(self.vertices, other.vertices)

    def __hash__(self) -> int:
        return hash((self.name, self.vertices.tobytes()))

    @staticmethod
    def from_outline(name: str, points: ArrayLike) -> "Profile":
        """Validate an outline (N x 2, metres, either orientation) and build a profile."""
        try:
            pts = np.asarray(points, dtype=float)
        except (TypeError, ValueError) as err:
            raise ProfileError(f"profile {name!r}: outline is not an (N, 2) array of numbers ({err})") from None
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ProfileError(f"profile {name!r}: expected an (N>=3, 2) array of points, got shape {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ProfileError(f"profile {name!r}: outline contains NaN or inf")
        pts = _drop_repeated(pts)  # also drops a closing point equal to the first
        if len(pts) < 3:
            raise ProfileError(f"profile {name!r}: needs at least 3 distinct points, got {len(pts)}")
        extent = float(np.max(pts.max(axis=0) - pts.min(axis=0)))
        if extent > MAX_EXTENT_M:
            raise ProfileError(
                f"profile {name!r} is {extent:.3g} units across: outlines are in metres; "
                f"this looks like millimetres (divide by 1000)"
            )
        if extent < MIN_EXTENT_M:
            raise ProfileError(f"profile {name!r} is only {extent * 1e3:.2f} mm across (minimum {MIN_EXTENT_M * 1e3:.0f} mm)")
        # All points on one line: say so (shapely would call the flat ring self-intersecting).
        centred = pts - pts.mean(axis=0)
        if np.linalg.svd(centred, compute_uv=False)[1] <= 1e-9 * extent:
            raise ProfileError(f"profile {name!r} encloses no area (all points lie on one line)")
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


def _drop_repeated(pts: NDArray[np.float64]) -> NDArray[np.float64]:
    """Drop points equal to their predecessor (cyclically), which would make zero-length edges.

    Without this, both copies of a doubled vertex look collinear and would be dropped together.
    """
    scale = max(float(np.max(np.abs(pts))), 1e-300)
    step = np.linalg.norm(pts - np.roll(pts, 1, axis=0), axis=1)
    keep = step > 1e-12 * scale
    if not np.any(keep):
        return pts[:1]
    return pts[keep]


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


def equilateral_triangle(name: str, side_m: float, corner_radius_m: float = 0.0,
                         corner_segments: int = 4) -> Profile:
    """Triangle of the given side; corner_radius_m > 0 rounds the corners (tangent arcs)."""
    r = side_m / np.sqrt(3)
    t = np.deg2rad([90.0, 210.0, 330.0])
    pts = np.stack([r * np.cos(t), r * np.sin(t)], axis=1)
    if corner_radius_m > 0:
        pts = round_corners(pts, corner_radius_m, corner_segments)
    return Profile.from_outline(name, pts)


def round_corners(vertices: ArrayLike, radius_m: float, segments: int = 4) -> NDArray[np.float64]:
    """Replace each corner of a convex CCW polygon by a tangent arc of radius_m (segments edges)."""
    v = np.asarray(vertices, dtype=float)
    out = []
    for i in range(len(v)):
        a, b, c = v[i - 1], v[i], v[(i + 1) % len(v)]
        u0 = (b - a) / np.linalg.norm(b - a)
        u1 = (c - b) / np.linalg.norm(c - b)
        n0 = np.array([u0[1], -u0[0]])  # outward normals of the two edges meeting at b
        n1 = np.array([u1[1], -u1[0]])
        # Arc centre: radius_m inside both edges.
        centre = np.linalg.solve(np.array([n0, n1]), np.array([n0 @ b - radius_m, n1 @ b - radius_m]))
        t0, t1 = np.arctan2(n0[1], n0[0]), np.arctan2(n1[1], n1[0])
        t1 = t1 + 2 * np.pi if t1 < t0 else t1
        for t in np.linspace(t0, t1, segments + 1):
            out.append(centre + radius_m * np.array([np.cos(t), np.sin(t)]))
    return np.asarray(out)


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
    # Corners rounded to 1 mm, as a printed part's are. With perfectly sharp 60-degree corners a
    # peg tipped by a side push wedges its bottom corner in the hole's V (friction there acts
    # like mu / sin 30 = 0.8) and stays jammed: pushed at 10 N against a face it held 53 N of
    # contact force and 0.052 mm penetration (0.1 mm with stiffer contacts); rounded: 24 N, 0.020 mm.
    "triangle": equilateral_triangle("triangle", 0.045, corner_radius_m=0.001),
    "rectangle": rectangle("rectangle", 0.050, 0.030),
}


def get_profile(name: str) -> Profile:
    try:
        return PEG_PROFILES[name]
    except KeyError:
        raise ProfileError(f"unknown peg {name!r}; known: {', '.join(PEG_PROFILES)}") from None
