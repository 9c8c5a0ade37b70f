"""Contact geometry of a fingertip grasp: contact points, the contact triangle, the object frame X.

Conventions (palm frame of `tightfit.robot.openhand`, metres):

* Fingers are ordered thumb (0), finger at +y (1), finger at -y (2).
* Contact points. The fingertips are spheres of radius FINGERTIP_RADIUS_M. The contact normal of
  finger i is taken in the plane of the three sphere centres c_i, pointing from c_i toward their
  centroid, so p_i = c_i + r * unit(centroid - c_i). (For a convex object held at three pads the
  normals point inward; this choice needs no object model.)
* Contact triangle (paper eq. 1): T = (|p0 - p1|, |p1 - p2|, |p2 - p0|).
* Object frame X (Gram-Schmidt, closed form): origin o = centroid of p0, p1, p2;
  x = unit(mid(p1, p2) - p0) (from the thumb toward the finger pair: palm +x at a centred grasp);
  y = unit of (p1 - p2) minus its x component (from the -y finger toward the +y finger: palm +y);
  z = x cross y (away from the palm for a palm-down grasp: palm +z). X = [x y z o] as 4x4.
  At a symmetric grasp X's axes coincide with the palm's, so rotations "about X_x / X_y" are the
  rotations the openhand ROTATION_PATTERNS produce about palm x / y.
* Object velocity Xdot from X_t to X_t+1 over dt: the body twist (v, w) of X_t^-1 X_t+1, both in
  X_t's axes, divided by dt (first-order: v = X_t^T (o_t+1 - o_t) / dt, w = log(R_t^T R_t+1) / dt).
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tightfit.errors import TightfitError
from tightfit.robot import openhand as oh


class ContactTriangleError(TightfitError, ValueError):
    """A contact triangle that is not a triangle, or that the hand cannot reach."""


def contact_points(centres: ArrayLike, radius_m: float = oh.FINGERTIP_RADIUS_M) -> NDArray[np.float64]:
    """Contact points (..., 3, 3) from fingertip sphere centres (..., 3, 3): see module docs."""
    c = np.asarray(centres, dtype=float)
    g = c.mean(axis=-2, keepdims=True)
    d = g - c
    return c + radius_m * d / np.linalg.norm(d, axis=-1, keepdims=True)


def contact_triangle(points: ArrayLike) -> NDArray[np.float64]:
    """T = (|p0-p1|, |p1-p2|, |p2-p0|) (m) for points of shape (..., 3, 3)."""
    p = np.asarray(points, dtype=float)
    return np.stack([np.linalg.norm(p[..., 0, :] - p[..., 1, :], axis=-1),
                     np.linalg.norm(p[..., 1, :] - p[..., 2, :], axis=-1),
                     np.linalg.norm(p[..., 2, :] - p[..., 0, :], axis=-1)], axis=-1)


def object_frame(points: ArrayLike) -> NDArray[np.float64]:
    """The object frame X (4x4, palm frame) from three contact points by Gram-Schmidt."""
    p = np.asarray(points, dtype=float).reshape(3, 3)
    x = 0.5 * (p[1] + p[2]) - p[0]
    nx = np.linalg.norm(x)
    y = p[1] - p[2]
    y = y - (y @ x) / (nx * nx) * x
    ny = np.linalg.norm(y)
    if nx < 1e-9 or ny < 1e-9:
        raise ContactTriangleError(f"degenerate contact points {p.tolist()}: no object frame")
    x, y = x / nx, y / ny
    X = np.eye(4)
    X[:3, 0], X[:3, 1], X[:3, 2], X[:3, 3] = x, y, np.cross(x, y), p.mean(axis=0)
    return X


def rotation_log(R: ArrayLike) -> NDArray[np.float64]:
    """Rotation vector (axis * angle, rad) of a rotation matrix."""
    R = np.asarray(R, dtype=float)
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-7:
        return 0.5 * w
    if np.pi - angle < 1e-4:  # near pi: from the symmetric part
        k = int(np.argmax(np.diag(R)))
        v = R[:, k] + np.eye(3)[k]
        return angle * v / np.linalg.norm(v)
    return angle / (2.0 * np.sin(angle)) * w


def object_velocity(X_t: ArrayLike, X_t1: ArrayLike, dt_s: float) -> NDArray[np.float64]:
    """Body twist (vx, vy, vz, wx, wy, wz) of X from X_t to X_t1 over dt_s, in X_t's axes."""
    X_t, X_t1 = np.asarray(X_t, dtype=float), np.asarray(X_t1, dtype=float)
    R = X_t[:3, :3]
    v = R.T @ (X_t1[:3, 3] - X_t[:3, 3])
    w = rotation_log(R.T @ X_t1[:3, :3])
    return np.concatenate([v, w]) / dt_s


def check_triangle(T: ArrayLike) -> NDArray[np.float64]:
    """Validate a contact triangle (three positive side lengths, triangle inequality): returns it."""
    t = np.asarray(T, dtype=float).reshape(-1)
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise ContactTriangleError(f"a contact triangle is three finite side lengths (m), got {T!r}")
    if np.any(t <= 0.0) or np.any(t > 0.5):
        raise ContactTriangleError(f"contact triangle sides {t.tolist()} must lie in (0, 0.5] m (metres expected)")
    if 2.0 * t.max() >= t.sum() - 1e-9:
        raise ContactTriangleError(f"contact triangle sides {t.tolist()} break the triangle inequality")
    return t


def _planar_triangle(T: NDArray[np.float64]) -> NDArray[np.float64]:
    """Three points in the z = 0 plane with side lengths T = (|01|, |12|, |20|)."""
    a, b, c = T  # |01|, |12|, |20|
    x2 = (a * a + c * c - b * b) / (2 * a)
    y2 = np.sqrt(max(c * c - x2 * x2, 0.0))
    return np.array([[0.0, 0.0, 0.0], [a, 0.0, 0.0], [x2, y2, 0.0]])


def centre_triangle(T_contact: ArrayLike, radius_m: float = oh.FINGERTIP_RADIUS_M) -> NDArray[np.float64]:
    """Side lengths of the sphere-centre triangle whose contact triangle (module docs) is T_contact.

    Newton iteration on the planar map centres -> contact points (a few steps; it is close to the
    identity plus a shrink of about 2 r * cos(30 deg) per side).
    """
    T = check_triangle(T_contact)
    Tc = T + radius_m * np.sqrt(3.0)
    for _ in range(30):
        f = contact_triangle(contact_points(_planar_triangle(Tc), radius_m)) - T
        if np.max(np.abs(f)) < 1e-12:
            break
        J = np.empty((3, 3))
        h = 1e-7
        for k in range(3):
            d = Tc.copy()
            d[k] += h
            J[:, k] = (contact_triangle(contact_points(_planar_triangle(d), radius_m)) - T - f) / h
        Tc = Tc - np.linalg.solve(J, f)
    return check_triangle(Tc)
