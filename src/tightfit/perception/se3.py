"""SE(3) helpers for 4x4 poses: exp/log of rotations, pose errors, the tracker's update rule."""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation


def so3_exp(w: NDArray) -> NDArray[np.float64]:
    """Rotation matrix of an axis-angle vector (rad)."""
    return Rotation.from_rotvec(np.asarray(w, dtype=float)).as_matrix()


def so3_log(R: NDArray) -> NDArray[np.float64]:
    """Axis-angle vector (rad) of a rotation matrix."""
    return Rotation.from_matrix(np.asarray(R, dtype=float)).as_rotvec()


def cross(a: NDArray, b: NDArray) -> NDArray[np.float64]:
    """np.cross of (..., 3) arrays, the same arithmetic in the same order (so the same bits)
    without its axis shuffling, which made it 4-5x slower on the tracker's (n, 3) point sets."""
    a, b = np.asarray(a), np.asarray(b)
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype=np.result_type(a, b))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    np.multiply(a1, b2, out=out[..., 0])
    out[..., 0] -= a2 * b1
    np.multiply(a2, b0, out=out[..., 1])
    out[..., 1] -= a0 * b2
    np.multiply(a0, b1, out=out[..., 2])
    out[..., 2] -= a1 * b0
    return out


def make_T(R: NDArray, t: NDArray) -> NDArray[np.float64]:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def inv(T: NDArray) -> NDArray[np.float64]:
    """Inverse of a rigid transform."""
    R, t = T[:3, :3], T[:3, 3]
    return make_T(R.T, -R.T @ t)


def apply_delta(T_cam_obj: NDArray, dt_cam: NDArray, dw_cam: NDArray,
                centre: NDArray | None = None) -> NDArray[np.float64]:
    """The tracker's update T(t) = exp(delta-xi) T(t-1) in se(3)-TrackNet's decoupled form.

    The rotation dw (axis-angle, camera axes) turns the object about its own point `centre`
    (object frame; default its origin) and the translation dt (camera axes) moves that point.
    Rotating about the model's centre keeps the two outputs apart: about a far origin (a peg's
    base) a small turn also moves the visible object, which the network would have to untangle.
    """
    T = np.asarray(T_cam_obj, dtype=float)
    c = np.zeros(3) if centre is None else np.asarray(centre, dtype=float)
    R = so3_exp(dw_cam) @ T[:3, :3]
    p = T[:3, :3] @ c + T[:3, 3] + np.asarray(dt_cam, dtype=float)
    return make_T(R, p - R @ c)


def delta_between(T_cam_prior: NDArray, T_cam_obj: NDArray,
                  centre: NDArray | None = None) -> tuple[NDArray, NDArray]:
    """(dt, dw) such that apply_delta(T_cam_prior, dt, dw, centre) == T_cam_obj."""
    c = np.zeros(3) if centre is None else np.asarray(centre, dtype=float)
    dt = (T_cam_obj[:3, :3] @ c + T_cam_obj[:3, 3]) - (T_cam_prior[:3, :3] @ c + T_cam_prior[:3, 3])
    dw = so3_log(T_cam_obj[:3, :3] @ T_cam_prior[:3, :3].T)
    return dt, dw


def rotation_angle_rad(R_a: NDArray, R_b: NDArray) -> float:
    c = (np.trace(np.asarray(R_a).T @ np.asarray(R_b)) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def pose_error(T_est: NDArray, T_true: NDArray, symmetries: list[NDArray] | None = None,
               axis_symmetric: bool = False) -> tuple[float, float]:
    """(translation m, rotation rad) error, the rotation taken modulo the object's symmetries.

    symmetries: rotations S (object frame) with model(S x) == model(x); axis_symmetric: the
    object is a body of revolution about its z axis, so only the tilt of z counts.
    """
    t_err = float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    if axis_symmetric:
        c = float(np.clip(T_est[:3, 2] @ T_true[:3, 2], -1.0, 1.0))
        return t_err, float(np.arccos(c))
    best = rotation_angle_rad(T_est[:3, :3], T_true[:3, :3])
    for S in symmetries or []:
        best = min(best, rotation_angle_rad(T_est[:3, :3], T_true[:3, :3] @ S))
    return t_err, best


def yaw_error_rad(T_est: NDArray, T_true: NDArray, symmetries: list[NDArray] | None = None) -> float:
    """The turn about the object's own z axis in the estimate's error (its twist), modulo the
    shape's symmetries: the part of a held prism's rotation that the hand cannot change and
    that only its outline, seen from the side, fixes."""
    best = np.pi
    for S in [np.eye(3), *(symmetries or [])]:
        _, _, z, w = Rotation.from_matrix((T_true[:3, :3] @ S).T @ T_est[:3, :3]).as_quat()
        twist = 2.0 * np.arctan2(z, w)  # about z, in (-2 pi, 2 pi]: wrap to (-pi, pi]
        best = min(best, abs(float(np.arctan2(np.sin(twist), np.cos(twist)))))
    return best


def random_rotation_small(rng: np.random.Generator, sigma_rad: float) -> NDArray[np.float64]:
    return so3_exp(rng.normal(0.0, sigma_rad, 3))
