"""Joint-space motion planning with OMPL RRTConnect on the controller's own picture of the scene.

The picture is what the controller believes: the nominal arm (its kinematic model), the table
plane, and obstacle boxes where the tracker sees them (the hole block). The arm and the hand
with its held peg are approximated by spheres along the links; a state is valid when every
sphere clears the table by a margin and lies outside every (inflated) box.
"""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from tightfit.errors import Outcome, TrialFailure
from tightfit.robot.wam import DOF, IKError, WamKinematics

ou.setLogLevel(ou.LOG_WARN)
# OMPL's random generator is process-wide and can be seeded once, before its first use: fix it
# here so a process's plans are reproducible. Straight-line moves, the common case near the
# task, skip the sampler altogether.
ou.RNG.setSeed(1)

LINK_SPHERE_RADIUS_M = 0.06
HAND_SPHERE_RADIUS_M = 0.09  # palm and fingers around the flange axis
HAND_REACH_M = 0.14  # flange to fingertips along the flange z axis
TABLE_MARGIN_M = 0.01
DEFAULT_PLAN_TIME_S = 0.5
SIMPLIFY_STEPS = 40  # shortcut attempts: more buys little and costs Python collision checks
INTERPOLATED_STATES = 40
SEGMENT_CHECK_STEP_RAD = 0.02  # collision checks along a straight move: at most this far apart (rad)
SEARCH_CHECK_STEP_RAD = 0.005  # ... and along the sampling planner's edges (joint-space distance)
# Up, across and down, tried before the search: the flange rises this far over the higher end.
LIFT_OVER_HEIGHTS_M = (0.05, 0.10, 0.20)


class PlanningError(TrialFailure):
    """No collision-free path was found (or start/goal are themselves in collision)."""
    outcome = Outcome.UNREACHABLE


@dataclass
class Box:
    """An obstacle box in the world: pose and half-sizes (metres)."""

    T_world_box: NDArray[np.float64]
    half_size_m: NDArray[np.float64]


@dataclass
class PlanningScene:
    """The controller's picture of the world for collision checking."""

    table_z_m: float = 0.0
    boxes: list[Box] = field(default_factory=list)
    # Spheres attached to the flange frame (hand, held peg): (centre in flange frame, radius).
    tool_spheres: list[tuple[NDArray[np.float64], float]] = field(default_factory=lambda: [
        (np.array([0.0, 0.0, 0.05]), HAND_SPHERE_RADIUS_M),
    ])
    ignore_table_below_flange_m: float = 0.0  # allow the tool near the table (grasping)


@functools.lru_cache(maxsize=None)
def _sphere_steps(n: int) -> NDArray[np.float64]:
    """The n + 1 places 0..1 along a link where its spheres sit (read only)."""
    return np.linspace(0.0, 1.0, n + 1)


def _link_spheres(frames: list[NDArray[np.float64]]) -> tuple[NDArray, NDArray]:
    """Spheres along the upper arm, forearm and wrist: centres (N x 3) and radii. Vectorised per
    link (the planner's collision check, called thousands of times a query, spent half its time
    building these one by one)."""
    origins = np.array([f[:3, 3] for f in frames])
    a, b = origins[2:-1], origins[3:]
    centres = []
    for a_i, d_i in zip(a, b - a):
        n = max(1, int(np.ceil(np.linalg.norm(d_i) / LINK_SPHERE_RADIUS_M)))
        centres.append(a_i + _sphere_steps(n)[:, None] * d_i)
    centres = np.concatenate(centres)
    return centres, np.full(len(centres), LINK_SPHERE_RADIUS_M)


class JointPlanner:
    """RRTConnect in the 7-D joint space of the nominal arm, within its joint limits."""

    def __init__(self, kinematics: WamKinematics, scene: PlanningScene | None = None):
        self.kin = kinematics
        self.scene = scene or PlanningScene()
        self.space = ob.RealVectorStateSpace(DOF)
        bounds = ob.RealVectorBounds(DOF)
        for i in range(DOF):
            bounds.setLow(i, float(kinematics.lower[i]))
            bounds.setHigh(i, float(kinematics.upper[i]))
        self.space.setBounds(bounds)
        # Edge checks of the sampling planner: 0.004 of the extent (0.05 rad) still let the wall test's
        # shortcut path cut 0.02 rad through the wall's corner (OMPL's default is 0.01, 0.13 rad).
        self.space.setLongestValidSegmentFraction(SEARCH_CHECK_STEP_RAD / self.space.getMaximumExtent())
        self.last_planning_time_s = 0.0

    def spheres(self, q: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
        """Collision spheres of the arm and the tool at q: centres (N x 3, world) and radii."""
        frames = self.kin.frames(q)
        T = frames[-1]  # the flange
        link_c, link_r = _link_spheres(frames)
        tool_c = np.array([T[:3, :3] @ c + T[:3, 3] for c, _ in self.scene.tool_spheres]).reshape(-1, 3)
        tool_r = np.array([r for _, r in self.scene.tool_spheres], dtype=float)
        return np.concatenate([link_c, tool_c]), np.concatenate([link_r, tool_r])

    def is_valid(self, q: NDArray[np.float64]) -> bool:
        q = np.asarray(q, dtype=float)
        if np.any(q < self.kin.lower) or np.any(q > self.kin.upper):
            return False
        centres, radii = self.spheres(q)
        if np.any(centres[:, 2] - radii < self.scene.table_z_m + TABLE_MARGIN_M):
            return False
        for box in self.scene.boxes:
            T_inv = np.linalg.inv(box.T_world_box)  # boxes are few; the inverse is cheap
            local = centres @ T_inv[:3, :3].T + T_inv[:3, 3]
            outside = np.maximum(np.abs(local) - box.half_size_m, 0.0)
            if np.any(np.linalg.norm(outside, axis=1) < radii):
                return False
        return True

    def plan(self, q_start: NDArray[np.float64], q_goal: NDArray[np.float64],
             time_limit_s: float = DEFAULT_PLAN_TIME_S) -> NDArray[np.float64]:
        """A collision-free joint path (N x 7, start to goal); raises PlanningError. The time it
        took, a failed call's too, is in last_planning_time_s."""
        t0 = time.perf_counter()
        try:
            return self._plan(np.asarray(q_start, float), np.asarray(q_goal, float), time_limit_s)
        finally:
            self.last_planning_time_s = time.perf_counter() - t0

    def _plan(self, q_start: NDArray[np.float64], q_goal: NDArray[np.float64], time_limit_s: float) -> NDArray[np.float64]:
        for name, q in (("start", q_start), ("goal", q_goal)):
            if not self.is_valid(q):
                raise PlanningError(f"{name} configuration is in collision or outside the joint limits")
        if self._segment_valid(q_start, q_goal):  # the common case near the task: no search needed
            return np.linspace(q_start, q_goal, INTERPOLATED_STATES)
        lifted = self._lift_over(q_start, q_goal)
        if lifted is not None:
            return lifted
        ss = og.SimpleSetup(self.space)
        ss.setStateValidityChecker(lambda s: bool(self.is_valid(np.array([s[i] for i in range(DOF)]))))
        start, goal = self.space.allocState(), self.space.allocState()
        for i in range(DOF):
            start[i], goal[i] = float(q_start[i]), float(q_goal[i])
        ss.setStartAndGoalStates(start, goal)
        ss.setPlanner(og.RRTConnect(ss.getSpaceInformation()))
        solved = ss.solve(time_limit_s)
        if not solved or not ss.haveExactSolutionPath():
            raise PlanningError(f"RRTConnect found no path in {time_limit_s:.2f} s")
        # Shortcut by a fixed number of attempts, not a time budget: a time-bounded simplifier
        # returns a different path under load, and the trial would no longer repeat its seed.
        path = ss.getSolutionPath()
        simplifier = ss.getPathSimplifier()
        simplifier.reduceVertices(path, SIMPLIFY_STEPS)
        # Then pulled taut (deterministic): shortcuts between random vertices alone left a set-down
        # path 3.79 rad long between ends 0.50 rad apart, and the arm swung the held peg through the
        # air to 0.9 m up and off the far side of the workcell (traced, learned rectangle seed 9).
        simplifier.ropeShortcutPath(path)
        path.interpolate(INTERPOLATED_STATES)
        return np.array([[path.getState(k)[i] for i in range(DOF)] for k in range(path.getStateCount())])

    def _lift_over(self, q_start: NDArray[np.float64], q_goal: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """Straight up from the start, across, straight down to the goal (each leg a straight joint
        segment), or None where no height in LIFT_OVER_HEIGHTS_M clears the scene. A held peg
        hanging beside the hole's block after a recovery's rise grazed the block on the straight
        move, and RRTConnect then spent 0.47 s finding a way round; with this first, the whole trial
        planned in 0.04 s (traced, learned pear seed 9's set-down)."""
        ends = [(q, self.kin.fk(q)) for q in (q_start, q_goal)]
        top = max(T[2, 3] for _, T in ends)
        for rise in LIFT_OVER_HEIGHTS_M:
            vias = []
            for q, T in ends:
                T_up = T.copy()
                T_up[2, 3] = top + rise
                try:
                    vias.append(self.kin.ik(T_up, q_init=q))
                except IKError:
                    break
            else:
                legs = list(zip([q_start, *vias], [*vias, q_goal]))
                if all(self._segment_valid(a, b) for a, b in legs):
                    n = max(2, INTERPOLATED_STATES // len(legs))
                    return np.concatenate([np.linspace(a, b, n)[k > 0:] for k, (a, b) in enumerate(legs)])
        return None

    def _segment_valid(self, a: NDArray, b: NDArray) -> bool:
        n = max(2, int(np.ceil(np.max(np.abs(b - a)) / SEGMENT_CHECK_STEP_RAD)))
        return all(self.is_valid(a + t * (b - a)) for t in np.linspace(0.0, 1.0, n))

    def plan_to_pose(self, q_start: NDArray[np.float64], T_world_flange: NDArray[np.float64],
                     time_limit_s: float = DEFAULT_PLAN_TIME_S) -> NDArray[np.float64]:
        """IK on the nominal model, then a path to it; raises IKError or PlanningError."""
        q_goal = self.kin.ik(T_world_flange, q_init=q_start)
        return self.plan(q_start, q_goal, time_limit_s)


__all__ = ["Box", "IKError", "JointPlanner", "PlanningError", "PlanningScene"]
