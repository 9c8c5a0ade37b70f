"""Rendering helpers shared by the simulated camera and the tracker's own prior renderer.

Pure numpy, no simulator state: perception may use it without seeing the workcell.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def metric_depth(zbuf: NDArray[np.float32], znear_m: float, zfar_m: float) -> NDArray[np.float32]:
    """Metric depth along the optical axis from MuJoCo's reversed-Z depth buffer (0 = no surface).

    Near/far in float32, as glFrustum sees them (the same coefficients as mujoco.Renderer).
    float32 suffices: with reversed Z the buffer value is ~znear/depth, far above
    c ~ znear/zfar, so the relative error stays ~1e-7 (0.1 um at 1 m). A cleared pixel reads 0.
    """
    zn, zf = np.float32(znear_m), np.float32(zfar_m)
    c = -(zf + zn) / (zf - zn)
    d = -(np.float32(2) * zf * zn) / (zf - zn)
    c = np.float32(-0.5) * c - np.float32(0.5)
    d = np.float32(-0.5) * d
    depth = np.zeros(zbuf.shape, dtype=np.float32)
    np.divide(d, zbuf + c, out=depth, where=zbuf > 0)
    return depth
