"""Ground truth for the evaluator, the tests and the oracle tracker only.

The controller never imports this: it sees the workcell through tightfit.robot interfaces.
"""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray


def body_pose(model: mujoco.MjModel, data: mujoco.MjData, body_name: str) -> NDArray[np.float64]:
    """4x4 world pose of a body."""
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body_name)
    if bid < 0:
        raise KeyError(f"no body {body_name!r} in the workcell")
    T = np.eye(4)
    T[:3, :3] = data.xmat[bid].reshape(3, 3)
    T[:3, 3] = data.xpos[bid]
    return T


def tilt_rad(T_world_a: NDArray[np.float64], T_world_b: NDArray[np.float64]) -> float:
    """Angle between the z axes of two frames."""
    c = float(np.clip(T_world_a[:3, 2] @ T_world_b[:3, 2], -1.0, 1.0))
    return float(np.arccos(c))


@dataclass
class GroundTruth:
    """Read-only view of the true state of a workcell's objects."""

    model: mujoco.MjModel
    data: mujoco.MjData
    peg_name: str
    hole_name: str

    def T_world_peg(self) -> NDArray[np.float64]:
        return body_pose(self.model, self.data, self.peg_name)

    def T_world_hole(self) -> NDArray[np.float64]:
        return body_pose(self.model, self.data, self.hole_name)

    def T_world_flange(self) -> NDArray[np.float64]:
        """Where the arm's flange really is (its nominal model says otherwise)."""
        return body_pose(self.model, self.data, "arm/flange")

    def T_hole_peg(self) -> NDArray[np.float64]:
        return np.linalg.inv(self.T_world_hole()) @ self.T_world_peg()

    def insertion_depth_m(self) -> float:
        """How far the peg's bottom is below the hole's rim (hole depth when fully seated)."""
        return float(self.hole_depth_m - self.T_hole_peg()[2, 3])

    @property
    def hole_depth_m(self) -> float:
        gid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"{self.hole_name}_wall0")
        return float(2 * self.model.geom_size[gid][2])

    def peg_tilt_rad(self) -> float:
        return tilt_rad(self.T_world_peg(), self.T_world_hole())

    def contacts_of(self, body_name: str) -> list[tuple[str, str, float]]:
        """(geom, other geom, penetration m) for every contact touching a body."""
        bid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, body_name)
        out = []
        for c in self.data.contact[: self.data.ncon]:
            b1, b2 = self.model.geom_bodyid[c.geom1], self.model.geom_bodyid[c.geom2]
            if bid in (b1, b2):
                g_self, g_other = (c.geom1, c.geom2) if b1 == bid else (c.geom2, c.geom1)
                out.append((self.model.geom(g_self).name, self.model.geom(g_other).name, float(-c.dist)))
        return out
