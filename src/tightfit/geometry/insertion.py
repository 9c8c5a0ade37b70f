"""Insertion geometry of the paper (section IV-A and appendix): manipulation frame and angles.

Planar model: the peg is grasped by antipodal contacts d_o apart across its face, at height h
above its bottom face. Tilting it by beta0 = atan(d_o / 2h) puts the bottom edge point m (the
manipulation frame M) directly below the grasp frame X; lowering M to delta above the hole and
rotating about X back toward upright aligns the peg with a hole d_h wide, provided the final
angle stays within beta_f <= acos(d_o / d_h).

Frames (all right-handed, metres, radians):
- peg frame P: origin at the bottom-face centroid, z along the extrusion (tightfit.sim.objects);
- grasp frame X: origin on the peg axis at height h, x along the principal axis pi_1 of the face;
- manipulation frame M: origin at the face point m = argmax_f pi_1 . (f - F_c), on the bottom
  face, axes parallel to X.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tightfit.errors import TightfitError
from tightfit.geometry.profiles import Profile


class InsertionGeometryError(TightfitError, ValueError):
    """Inputs that make the insertion condition meaningless (non-positive sizes, d_h <= d_o)."""


def face_point_cloud(profile: Profile, spacing_m: float = 0.5e-3) -> NDArray[np.float64]:
    """Points spaced evenly along the outline: the peg face's outer geometry F (n x 2)."""
    v = profile.vertices
    pts = []
    for a, b in zip(v, np.roll(v, -1, axis=0)):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing_m)))
        t = np.arange(n)[:, None] / n
        pts.append(a + t * (b - a))
    return np.vstack(pts)


@dataclass(frozen=True)
class ManipulationFrame:
    """Result of the PCA on the face: principal axes, edge point m, antipodal width d_o."""

    pi_1: NDArray[np.float64]  # unit 2-vector in the peg frame's xy
    pi_2: NDArray[np.float64]
    centroid: NDArray[np.float64]  # F_c
    m: NDArray[np.float64]  # outermost face point along pi_1 (peg frame xy)
    d_o_m: float  # width of the face along pi_1: the antipodal grasp distance

    def T_peg_X(self, h_m: float) -> NDArray[np.float64]:
        """Grasp frame X in the peg frame: on the axis at height h, x along pi_1."""
        T = np.eye(4)
        T[:2, 0], T[:2, 1] = self.pi_1, self.pi_2
        T[:2, 3] = self.centroid
        T[2, 3] = h_m
        return T

    def T_peg_M(self) -> NDArray[np.float64]:
        """Manipulation frame M in the peg frame: at the edge point m on the bottom face."""
        T = np.eye(4)
        T[:2, 0], T[:2, 1] = self.pi_1, self.pi_2
        T[:2, 3] = self.m
        return T


def narrow_axis(profile: Profile) -> NDArray[np.float64]:
    """Unit direction across the outline's smallest width (normal of an edge)."""
    return min(profile.edge_normals, key=lambda u: profile.width(u))


def manipulation_frame(profile: Profile, axis: NDArray[np.float64] | None = None) -> ManipulationFrame:
    """PCA of the face point cloud and m = argmax_f pi_1 . (f - F_c) (paper, appendix eq. 9).

    `axis` replaces pi_1 by another direction (e.g. the narrow axis, for hands that hold an
    outline better across its small width). Axes are made deterministic: pi_1's larger component is positive (for a circle, whose
    covariance is isotropic, pi_1 is then the x axis), pi_2 = z x pi_1. Among points tied for
    the maximum (a flat edge), m is the one nearest the pi_1 line through F_c.
    """
    F = face_point_cloud(profile)
    Fc = F.mean(axis=0)
    cov = np.cov((F - Fc).T)
    w, V = np.linalg.eigh(cov)
    if axis is not None:  # a caller-chosen grasp axis instead of the principal one
        pi_1 = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    elif np.isclose(w[0], w[1], rtol=1e-3):
        pi_1 = np.array([1.0, 0.0])
    else:
        pi_1 = V[:, int(np.argmax(w))]
        if pi_1[np.argmax(np.abs(pi_1))] < 0:
            pi_1 = -pi_1
    pi_2 = np.array([-pi_1[1], pi_1[0]])
    along = (F - Fc) @ pi_1
    tied = np.flatnonzero(along >= along.max() - 1e-6)
    m = F[tied[np.argmin(np.abs((F[tied] - Fc) @ pi_2))]]
    return ManipulationFrame(pi_1=pi_1, pi_2=pi_2, centroid=Fc, m=m, d_o_m=profile.width(pi_1))


def start_angle_rad(d_o_m: float, h_m: float) -> float:
    """beta0 = atan(d_o / 2h): the tilt that puts the edge point M straight below X."""
    if d_o_m <= 0 or h_m <= 0:
        raise InsertionGeometryError(f"d_o and h must be > 0 (got d_o={d_o_m}, h={h_m})")
    return float(np.arctan(d_o_m / (2.0 * h_m)))


def max_final_angle_rad(d_o_m: float, d_h_m: float) -> float:
    """Largest |beta_f| = acos(d_o / d_h) at which the rotated peg still enters the hole."""
    if d_o_m <= 0:
        raise InsertionGeometryError(f"d_o must be > 0 (got {d_o_m})")
    if d_h_m <= d_o_m:
        raise InsertionGeometryError(f"hole width d_h={d_h_m} m must exceed the peg width d_o={d_o_m} m")
    return float(np.arccos(d_o_m / d_h_m))


def insertion_height_m(d_o_m: float, h_m: float, beta0_rad: float, beta_f_rad: float) -> float:
    """delta = h (cos beta0 + cos beta_f) + d_o/2 (sin beta0 + sin beta_f) (paper, eq. 7)."""
    return float(h_m * (np.cos(beta0_rad) + np.cos(beta_f_rad))
                 + d_o_m / 2.0 * (np.sin(beta0_rad) + np.sin(beta_f_rad)))


@dataclass(frozen=True)
class InsertionCondition:
    """All of the insertion geometry for one peg, grasp and hole."""

    frame: ManipulationFrame
    h_m: float
    d_h_m: float
    beta0_rad: float
    beta_f_max_rad: float
    delta_m: float


def insertion_condition(profile: Profile, h_m: float, clearance_m: float) -> InsertionCondition:
    """The paper's condition for a peg grasped at height h, for a hole `clearance_m` wider."""
    frame = manipulation_frame(profile)
    d_h = frame.d_o_m + clearance_m
    beta0 = start_angle_rad(frame.d_o_m, h_m)
    beta_f = max_final_angle_rad(frame.d_o_m, d_h)
    return InsertionCondition(frame=frame, h_m=h_m, d_h_m=d_h, beta0_rad=beta0, beta_f_max_rad=beta_f,
                              delta_m=insertion_height_m(frame.d_o_m, h_m, beta0, beta_f))


def tilt_about(axis_xy: ArrayLike, angle_rad: float) -> NDArray[np.float64]:
    """3x3 rotation by angle about a horizontal axis (used to express beta tilts in a frame)."""
    a = np.array([*np.asarray(axis_xy, dtype=float), 0.0])
    a /= np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * K + (1 - np.cos(angle_rad)) * K @ K


def edge_target(d_o_m: float, h_m: float, beta_rad: float) -> tuple[float, float]:
    """Where M must be, relative to the hole's top-surface centre, before rotating upright.

    Pure rotation about X from tilt beta to upright leaves X fixed, so the upright peg is
    centred and its bottom level with the rim when X is h above the rim centre. At tilt beta,
    M sits (d_o/2 cos beta - h sin beta) along pi_1 and (h cos beta + d_o/2 sin beta) below X.
    Returns (offset of M along pi_1, height of M above the rim); at beta0 the offset is 0 and
    the height is h - sqrt(h^2 + d_o^2/4) (M just inside the hole).
    """
    offset = d_o_m / 2 * np.cos(beta_rad) - h_m * np.sin(beta_rad)
    height = h_m - (h_m * np.cos(beta_rad) + d_o_m / 2 * np.sin(beta_rad))
    return float(offset), float(height)


# A symmetry order this high means "fits at any yaw" (a polygonised circle returns its vertex
# count, capped here): the one threshold every yaw decision shares.
ANY_YAW_ORDER = 12


def fits_any_yaw(order: int) -> bool:
    """Whether an outline of this rotational symmetry order fits its hole at any yaw."""
    return order >= ANY_YAW_ORDER


def rotational_symmetry_order(profile: Profile, tol_m: float = 0.2e-3, max_order: int = ANY_YAW_ORDER) -> int:
    """Largest k <= max_order such that turning the outline by 2 pi / k maps it onto itself.

    A polygonised circle returns its vertex count (capped at max_order): see fits_any_yaw.
    """
    # Compare support functions (extent in every direction), not vertices: a 64-gon circle is
    # symmetric to within 0.03 mm under any turn even though its vertices do not line up.
    t = np.linspace(0.0, 2 * np.pi, 720, endpoint=False)
    dirs = np.stack([np.cos(t), np.sin(t)], axis=1)
    support = np.max(profile.vertices @ dirs.T, axis=0)
    for k in range(max_order, 1, -1):
        shift = 720 // k if 720 % k == 0 else None
        if shift is None:
            continue
        if np.max(np.abs(np.roll(support, shift) - support)) < tol_m:
            return k
    return 1


def yaw_error_rad(R_world_peg: NDArray[np.float64], R_world_hole: NDArray[np.float64], order: int) -> float:
    """Smallest yaw (about the hole's z) that turns the peg's outline onto the hole's, modulo
    the outline's symmetry; 0 for outlines that fit at any yaw (fits_any_yaw)."""
    if fits_any_yaw(order):
        return 0.0
    x = R_world_hole.T @ R_world_peg[:, 0]
    yaw = np.arctan2(x[1], x[0])
    period = 2 * np.pi / order
    return float((yaw + period / 2) % period - period / 2)
