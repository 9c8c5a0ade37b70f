"""Depth images to point clouds (camera frame, OpenCV axes) and Open3D conversions."""
from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray

from tightfit.robot.interfaces import CameraIntrinsics


def backproject(depth_m: NDArray, K: CameraIntrinsics, stride: int = 1,
                window: tuple[int, int, int, int] | None = None) -> NDArray[np.float64]:
    """Points (N, 3) of the valid pixels; window = (u0, v0, u1, v1) limits the pixels used."""
    h, w = depth_m.shape
    u0, v0, u1, v1 = window if window is not None else (0, 0, w, h)
    u0, v0 = max(0, int(u0)), max(0, int(v0))
    u1, v1 = min(w, int(u1)), min(h, int(v1))
    if u1 <= u0 or v1 <= v0:
        return np.zeros((0, 3))
    d = np.asarray(depth_m[v0:v1:stride, u0:u1:stride], dtype=np.float64)
    vv, uu = np.mgrid[v0:v1:stride, u0:u1:stride]
    m = d > 0
    z = d[m]
    x = (uu[m] - K.cx) / K.fx * z
    y = (vv[m] - K.cy) / K.fy * z
    return np.column_stack([x, y, z])


@functools.cache
def open3d():
    """Open3D, made deterministic and quiet on first use.

    Open3D 0.20 runs its ICP, RANSAC and normal estimation on TBB threads (OMP_NUM_THREADS does
    not reach them), which sum in a different order from run to run; a trial amplifies those
    last-bit differences into a different outcome for the same seed. One thread makes the same
    input give the same pose (measured: 30 identical ICP calls gave 28 distinct results on 2
    threads, 1 on one).
    """
    import open3d as o3d

    o3d.utility.set_max_threads(1)
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    return o3d


def to_o3d(points: NDArray, normals: NDArray | None = None):
    o3d = open3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.asarray(normals, dtype=np.float64))
    return pc


def transform(T: NDArray, pts: NDArray) -> NDArray[np.float64]:
    return pts @ T[:3, :3].T + T[:3, 3]
