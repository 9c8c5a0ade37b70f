"""What a real cell's camera calibration leaves (issue 54): extrinsics off by a few millimetres and
a few tenths of a degree, focal length and principal point off by typical residuals.

The controller gets the calibrated camera (`SimCamera.T_world_cam`, `SimCamera.intrinsics`); the
image is rendered with the true one, which stays on the simulator's side (`true_T_world_cam`,
`true_intrinsics`). Sizes: shared/FACTS.md for the extrinsics ("a few mm and a few tenths of a
degree"); the intrinsic residuals are choices of the size a checkerboard calibration leaves.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from tightfit.robot.interfaces import CameraIntrinsics

TRANSLATION_SD_M = 0.002  # per axis
TRANSLATION_MAX_M = 0.005
ROTATION_SD_RAD = math.radians(0.2)  # per axis
ROTATION_MAX_RAD = math.radians(0.5)
FOCAL_SD = 0.002  # choice: relative error of fx and fy (about 1 px of 500)
FOCAL_MAX = 0.005
PRINCIPAL_POINT_SD_PX = 1.5  # choice
PRINCIPAL_POINT_MAX_PX = 4.0


@dataclass(frozen=True)
class CalibrationError:
    """T_true_calibrated: the calibrated camera frame in the true one (OpenCV axes);
    focal_scale: calibrated fx, fy over the true; principal_offset_px: calibrated (cx, cy) minus the true."""

    T_true_calibrated: tuple[tuple[float, ...], ...] = tuple(map(tuple, np.eye(4)))
    focal_scale: tuple[float, float] = (1.0, 1.0)
    principal_offset_px: tuple[float, float] = (0.0, 0.0)

    @classmethod
    def draw(cls, seed: int) -> "CalibrationError":
        """The calibration error of the camera of workcell seed `seed`."""
        rng = np.random.default_rng([seed % 2**63, 5403])
        t = np.clip(rng.normal(0.0, TRANSLATION_SD_M, 3), -TRANSLATION_MAX_M, TRANSLATION_MAX_M)
        w = np.clip(rng.normal(0.0, ROTATION_SD_RAD, 3), -ROTATION_MAX_RAD, ROTATION_MAX_RAD)
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(w).as_matrix()
        T[:3, 3] = t
        f = 1.0 + np.clip(rng.normal(0.0, FOCAL_SD, 2), -FOCAL_MAX, FOCAL_MAX)
        c = np.clip(rng.normal(0.0, PRINCIPAL_POINT_SD_PX, 2), -PRINCIPAL_POINT_MAX_PX, PRINCIPAL_POINT_MAX_PX)
        return cls(tuple(map(tuple, T)), (float(f[0]), float(f[1])), (float(c[0]), float(c[1])))

    @property
    def translation_m(self) -> float:
        return float(np.linalg.norm(np.asarray(self.T_true_calibrated)[:3, 3]))

    @property
    def rotation_rad(self) -> float:
        return float(np.linalg.norm(Rotation.from_matrix(np.asarray(self.T_true_calibrated)[:3, :3]).as_rotvec()))

    def extrinsics(self, T_world_cam_true: NDArray) -> NDArray[np.float64]:
        """The calibrated camera pose in the world."""
        return np.asarray(T_world_cam_true, dtype=float) @ np.asarray(self.T_true_calibrated)

    def intrinsics(self, K_true: CameraIntrinsics) -> CameraIntrinsics:
        """The calibrated intrinsics."""
        return replace(K_true, fx=K_true.fx * self.focal_scale[0], fy=K_true.fy * self.focal_scale[1],
                       cx=K_true.cx + self.principal_offset_px[0], cy=K_true.cy + self.principal_offset_px[1])
