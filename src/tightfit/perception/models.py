"""Object models as the tracker receives them: triangle meshes in metres, with their colours.

A model is what a CAD file gives (vertices, faces, optional texture coordinates and a checker
texture); the tracker needs nothing else about an object. Meshes in millimetres are caught by
their size and refused.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from tightfit.errors import TightfitError

MAX_MODEL_EXTENT_M = 0.5  # choice: larger than any object this workcell tracks -> mm by mistake
MIN_MODEL_EXTENT_M = 0.005


class PerceptionError(TightfitError, ValueError):
    """Bad input to the perception code (what was wrong and what was expected)."""


class MeshUnitsError(PerceptionError):
    """A mesh whose size says it is not in metres."""


@dataclass(frozen=True)
class CheckerTexture:
    """A two-colour checker texture like the workcell's pegs carry (part of the CAD model)."""

    rgb1: tuple[float, float, float]
    rgb2: tuple[float, float, float] = (0.95, 0.95, 0.95)
    repeat: tuple[float, float] = (4.0, 2.0)


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """A rigid object's mesh (metres, object frame) and appearance.

    symmetries: extra rotations (3x3, object frame) that map the shape onto itself, used only by
    the evaluation; axis_symmetric: a body of revolution about z (circles).
    """

    name: str
    vertices: NDArray[np.float64] = field(repr=False)
    faces: NDArray[np.int64] = field(repr=False)
    rgba: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)
    texcoords: NDArray[np.float64] | None = field(default=None, repr=False)
    texture: CheckerTexture | None = None
    symmetries: tuple = field(default=(), repr=False)
    axis_symmetric: bool = False

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, dtype=float)
        f = np.asarray(self.faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
            raise PerceptionError(f"model {self.name!r}: vertices must be (N>=4, 3), got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) < 4:
            raise PerceptionError(f"model {self.name!r}: faces must be (M>=4, 3), got {f.shape}")
        if not np.all(np.isfinite(v)):
            raise PerceptionError(f"model {self.name!r}: vertices contain NaN or inf")
        if f.min() < 0 or f.max() >= len(v):
            raise PerceptionError(f"model {self.name!r}: face indices out of range")
        extent = float(np.max(np.ptp(v, axis=0)))
        if extent > MAX_MODEL_EXTENT_M:
            raise MeshUnitsError(
                f"model {self.name!r} is {extent:.4g} units across: meshes are in metres; this "
                f"looks like millimetres (scale by 0.001)")
        if extent < MIN_MODEL_EXTENT_M:
            raise MeshUnitsError(f"model {self.name!r} is only {extent * 1e3:.2f} mm across: metres expected")
        if self.texcoords is not None and len(self.texcoords) != len(v):
            raise PerceptionError(f"model {self.name!r}: one texture coordinate per vertex expected")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)

    # Cached: the tracker asks for these several times an object a frame (~1 % of a learned
    # trial's wall time, computed afresh); the mesh of a frozen model does not change.
    @functools.cached_property
    def centre(self) -> NDArray[np.float64]:
        """Centre of the bounding box (object frame; read-only)."""
        c = (self.vertices.min(axis=0) + self.vertices.max(axis=0)) / 2.0
        c.flags.writeable = False
        return c

    @functools.cached_property
    def radius_m(self) -> float:
        """Radius of the bounding sphere about `centre`."""
        return float(np.max(np.linalg.norm(self.vertices - self.centre, axis=1)))

    @property
    def diameter_m(self) -> float:
        return 2.0 * self.radius_m

    @functools.cached_property
    def own_turn_observability(self) -> float:
        """How well the object's sides fix a turn about its own z axis, against how well they fix
        its best sideways slide (point-to-plane information over its whole side surface, the turn
        scaled by the outline's radius): ~0 for a circle, low for near-round outlines."""
        pts, normals = self.sample_surface(4000)
        side = np.abs(normals[:, 2]) < 0.5
        q, n = pts[side] - self.centre, normals[side]
        r = float(np.max(np.linalg.norm(q[:, :2], axis=1)))
        turn = np.sum((q[:, 0] * n[:, 1] - q[:, 1] * n[:, 0]) ** 2) / r ** 2
        return float(turn / np.linalg.eigvalsh(n[:, :2].T @ n[:, :2])[-1])

    def _outside(self, points: NDArray) -> NDArray[np.bool_]:
        """Whether each point lies outside the solid: the winding number summed over the mesh's
        connected parts, each only where the point is inside that part's bounding box (a closed
        part adds nothing outside itself)."""
        w = np.zeros(len(points))
        for tri, lo, hi in self._parts:
            near = np.all((points >= lo) & (points <= hi), axis=1)
            if near.any():
                w[near] += winding_numbers(points[near], tri)
        return np.abs(w) < 0.5

    @functools.cached_property
    def _parts(self) -> list[tuple[NDArray, NDArray, NDArray]]:
        """(triangles, box low, box high) of each connected part of the mesh."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        f = self.faces
        edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]]])
        graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(len(self.vertices),) * 2)
        _, label = connected_components(graph, directed=False)
        parts = []
        for k in np.unique(label[f[:, 0]]):
            tri = self.vertices[f[label[f[:, 0]] == k]]
            pts = tri.reshape(-1, 3)
            parts.append((tri, pts.min(axis=0) - 1e-9, pts.max(axis=0) + 1e-9))
        return parts

    def sample_surface(self, n: int, rng: np.random.Generator | None = None,
                       exposed_only: bool = True) -> tuple[NDArray, NDArray]:
        """n points (object frame) uniformly on the exposed surface, with their outward face normals.

        A mesh built of overlapping closed parts (a hole block's wall boxes and floor) also has
        faces inside the solid, which no camera sees: points there are left out (a step off them
        along the normal lands inside the solid) and drawn again, unless not exposed_only (every
        face). Fitted against observed points, those faces had pulled every round hole's initial
        estimate ~0.9 mm toward the camera."""
        rng = rng or np.random.default_rng(0)
        tri = self.vertices[self.faces]
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area = np.linalg.norm(cross, axis=1)
        keep = area > 0
        tri, cross, area = tri[keep], cross[keep], area[keep]
        pts, normals = np.empty((0, 3)), np.empty((0, 3))
        share = 1.0  # of the drawn points, the share found exposed so far
        for _ in range(10):  # each round draws enough for what is still missing
            missing = n - len(pts)
            m = int(np.ceil(missing / share * 1.1)) if share < 1.0 else missing
            idx = rng.choice(len(tri), size=m, p=area / area.sum())
            r1, r2 = rng.random(m), rng.random(m)
            s = np.sqrt(r1)
            a, b, c = 1 - s, s * (1 - r2), s * r2
            t = tri[idx]
            p = a[:, None] * t[:, 0] + b[:, None] * t[:, 1] + c[:, None] * t[:, 2]
            nrm = cross[idx] / area[idx, None]
            out = self._outside(p + EXPOSED_STEP_M * nrm) if exposed_only else np.ones(m, dtype=bool)
            share = max(float(out.mean()), 0.01)
            pts, normals = np.vstack([pts, p[out]])[:n], np.vstack([normals, nrm[out]])[:n]
            if len(pts) == n:
                return pts, normals
        raise PerceptionError(f"model {self.name!r}: too little of the surface is exposed to sample")


def box_mesh(half_size: NDArray, centre: NDArray, R: NDArray | None = None) -> tuple[NDArray, NDArray]:
    """Vertices and outward faces of a box (for hole blocks built from wall boxes)."""
    hx, hy, hz = half_size
    corners = np.array([[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    if R is not None:
        corners = corners @ np.asarray(R).T
    corners = corners + np.asarray(centre)
    # index = 4*ix + 2*iy + iz
    faces = np.array([
        [0, 1, 3], [0, 3, 2],  # -x
        [4, 6, 7], [4, 7, 5],  # +x
        [0, 4, 5], [0, 5, 1],  # -y
        [2, 3, 7], [2, 7, 6],  # +y
        [0, 2, 6], [0, 6, 4],  # -z
        [1, 5, 7], [1, 7, 3],  # +z
    ])
    return corners, faces


def merge_meshes(parts: list[tuple[NDArray, NDArray]]) -> tuple[NDArray, NDArray]:
    verts, faces, off = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(np.asarray(f) + off)
        off += len(v)
    return np.vstack(verts), np.vstack(faces)


EXPOSED_STEP_M = 2e-4  # off a face by this much: outside the solid if the face is exposed


def winding_numbers(points: NDArray, triangles: NDArray, chunk: int = 256) -> NDArray[np.float64]:
    """Generalised winding number of each point w.r.t. a triangle soup (F, 3, 3): ~0 outside a
    closed mesh, +-1 inside it, +-k inside k overlapping closed parts (solid angles summed,
    van Oosterom and Strackee's formula)."""
    out = np.empty(len(points))
    for i in range(0, len(points), chunk):
        d = triangles[None, :, :, :] - points[i:i + chunk, None, None, :]  # (m, F, 3, 3)
        a, b, c = d[:, :, 0], d[:, :, 1], d[:, :, 2]
        la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
        det = np.einsum("mfi,mfi->mf", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("mfi,mfi->mf", a, b) * lc + np.einsum("mfi,mfi->mf", b, c) * la
               + np.einsum("mfi,mfi->mf", c, a) * lb)
        out[i:i + chunk] = np.sum(2.0 * np.arctan2(det, den), axis=1) / (4 * np.pi)
    return out
