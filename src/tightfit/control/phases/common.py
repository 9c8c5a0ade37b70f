"""What the phases of one insertion share: the robot, the tracker, the peg's model, the planner,
the log, and the few facts one phase leaves for the next (how the peg hangs in the hand)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from tightfit.control.cartesian import CartesianArm
from tightfit.control.config import InsertionConfig
from tightfit.control.planning import JointPlanner
from tightfit.control.servo import EventLog, ServoContext
from tightfit.control.tracking import PoseTracker, TrackerLost, poses_or_raise
from tightfit.errors import Outcome, TrialFailure
from tightfit.geometry.insertion import ManipulationFrame
from tightfit.geometry.profiles import Profile
from tightfit.robot.interfaces import Clock, Hand


class InsertionAborted(TrialFailure):
    """The controller gives up (unreachable hole, peg too large for the hand...)."""
    outcome = Outcome.ABORTED


@dataclass(frozen=True)
class PegModel:
    """What the controller knows of the task objects: their CAD geometry, nothing else."""

    profile: Profile
    height_m: float
    hole_depth_m: float
    hole_clearance_m: float
    peg_name: str
    hole_name: str


@dataclass
class InsertionRun:
    """One insertion in progress: what every phase reads, and what one leaves for the next."""

    cart: CartesianArm
    hand: Hand
    clock: Clock
    tracker: PoseTracker
    peg: PegModel
    config: InsertionConfig
    log: EventLog
    ctx: ServoContext
    planner: JointPlanner
    frame: ManipulationFrame  # M, pi_1 and d_o of the grasp
    symmetry: int  # the outline's rotational symmetry order (0: any yaw)
    grasp_cmd: NDArray[np.float64]  # the hand's closing command for this peg
    deadline_s: float  # the clock's time at the task's timeout
    base_spheres: list = field(default_factory=list)  # the planner's tool spheres without a peg in the hand
    T_flange_peg_held: NDArray[np.float64] | None = None  # how this attempt's peg hangs in the hand
    recoveries: int = 0
    spiral_end: str = "a spiral timeout"  # how the last spiral ended unseated (the recovery's messages)

    @property
    def d_o(self) -> float:
        return self.frame.d_o_m

    @property
    def grip_height_m(self) -> float:
        """h: the grasp's height above the peg's bottom face."""
        return self.peg.height_m - self.config.grasp.below_top_m

    def peg_pose(self) -> NDArray[np.float64]:
        return poses_or_raise(self.tracker, self.peg.peg_name, self.peg.hole_name)[0]

    def flange_seen(self) -> NDArray[np.float64]:
        return self.ctx.T_world_flange_seen()  # the encoders through the nominal model

    def hang_seen(self) -> NDArray[np.float64]:
        """The tracked peg in the flange frame: how it hangs in the hand now."""
        return np.linalg.inv(self.flange_seen()) @ self.peg_pose()

    def plan_around_held_peg(self, T_flange_peg: NDArray[np.float64]) -> None:
        """The planner keeps the peg, hanging in the hand as T_flange_peg, off the table and hole."""
        self.planner.scene.tool_spheres = self.base_spheres + [
            ((T_flange_peg @ [0.0, 0.0, z, 1.0])[:3], self.peg.profile.max_width_m / 2 + 0.005)
            for z in np.linspace(0.0, self.peg.height_m, 4)]

    def lowest_corner(self, T_world_peg: NDArray[np.float64]) -> NDArray[np.float64]:
        vertices = self.peg.profile.vertices
        corners = np.vstack([np.column_stack([vertices, np.full(len(vertices), z)]) for z in (0.0, self.peg.height_m)])
        corners = corners @ T_world_peg[:3, :3].T + T_world_peg[:3, 3]
        return corners[np.argmin(corners[:, 2])]

    def lowest_corner_z(self, T_world_peg: NDArray[np.float64]) -> float:
        return float(self.lowest_corner(T_world_peg)[2])


NOMINAL_HANG_M = 0.12  # flange to the top of a peg held as grasped (the fixed fallback)


def nominal_hang(height_m: float) -> NDArray[np.float64]:
    """The flange-frame pose of a peg hanging upright as grasped (the fixed fallback)."""
    return translate(0.0, 0.0, NOMINAL_HANG_M + height_m) @ np.diag([1.0, -1.0, -1.0, 1.0])


def plausible_hang(T_flange_peg: NDArray[np.float64], height_m: float) -> bool:
    """A tracked peg pose in the flange frame that a grasp can give (upright within 30 deg, its
    top 5-20 cm below the flange, its axis within 3 cm of the flange's)."""
    top = (T_flange_peg @ [0.0, 0.0, height_m, 1.0])[:3]
    upright = -T_flange_peg[2, 2] > np.cos(np.radians(30.0))  # flange z points down
    return bool(upright and 0.05 < top[2] < 0.20 and np.hypot(top[0], top[1]) < 0.03)


def in_hole_mouth(T_world_peg: NDArray[np.float64], T_world_hole: NDArray[np.float64], peg: PegModel) -> bool:
    """The peg stands in the hole's mouth (a recovery let go of it there): within its own width
    of the hole's axis, its bottom below the rim."""
    T_hole_peg = np.linalg.inv(T_world_hole) @ T_world_peg
    return bool(np.hypot(*T_hole_peg[:2, 3]) < peg.profile.max_width_m and T_hole_peg[2, 3] < peg.hole_depth_m)


def redetect(tracker: PoseTracker, names: list[str], near: dict | None = None) -> dict[str, bool]:
    """Detect the named objects afresh where they stand (a tracker without re-detection keeps
    its state), each within near's radius of its point if given: whether each was found."""
    reinitialize = getattr(tracker, "reinitialize", None)
    if reinitialize is None:
        return {n: True for n in names}
    found = reinitialize(names, near=near)
    return {n: bool(found.get(n, False)) for n in names}


def tilt_deg(T_world_peg: NDArray[np.float64]) -> float:
    """How far the peg's axis leans from the vertical, in degrees."""
    return float(np.degrees(np.arccos(np.clip(T_world_peg[2, 2], -1.0, 1.0))))


def turn_to_upright(axis: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """The unit world axis and the angle (rad) of the turn that takes axis to the vertical."""
    turn = np.cross(axis, [0.0, 0.0, 1.0])
    angle = float(np.arctan2(np.linalg.norm(turn), axis[2]))
    return turn / max(float(np.linalg.norm(turn)), 1e-12), angle


def down_with_x(x_world: NDArray[np.float64]) -> NDArray[np.float64]:
    """Flange orientation pointing down with flange x along a horizontal direction."""
    x = np.array([x_world[0], x_world[1], 0.0])
    x /= np.linalg.norm(x)
    z = np.array([0.0, 0.0, -1.0])
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def translate(x: float, y: float, z: float) -> NDArray[np.float64]:
    T = np.eye(4)
    T[:3, 3] = [x, y, z]
    return T


def pose(R: NDArray[np.float64], p) -> NDArray[np.float64]:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.asarray(p, dtype=float)
    return T


__all__ = ["InsertionAborted", "InsertionRun", "PegModel", "TrackerLost", "down_with_x", "in_hole_mouth",
           "nominal_hang", "plausible_hang", "pose", "redetect", "tilt_deg", "translate", "turn_to_upright"]
