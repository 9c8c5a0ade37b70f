"""Cartesian moves of the flange through the arm's nominal model (IK) and the Arm interface.

The controller commands where its model says the flange should go; the real arm ends up
elsewhere (it is compliant and its model is wrong). Visual servoing closes that gap, so moves
are expressed as deltas of the *commanded* pose, never of a measured one.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from tightfit.control.planning import JointPlanner
from tightfit.robot.interfaces import Arm
from tightfit.robot.wam import IKError

# choice: free-space speeds. 0.1 m/s and 1.0 rad/s (with spiral_stall_s 3) took the oracle from
# 58 to 59/60 and 3885 to 3398 s of task time, but the learned rectangle fell from 6/8 to 1/7 on
# seeds 0-7 (d13a9ba, stopped after 39 learned trials), so they stay as they were.
CARTESIAN_SPEED_M_S = 0.05
JOINT_SPEED_RAD_S = 0.6
IK_RESTARTS = 6
# The arm misses by centimetres anyway; sub-millimetre IK residuals are irrelevant.
IK_POSITION_TOL_M = 5e-4
IK_ORIENTATION_TOL_RAD = 2e-2  # ~1 deg: the hand servos the peg tilt from the tracker anyway


ESCAPE_STEPS = 4
ESCAPE_STEP_M = 0.03


class CartesianArm:
    """Keeps the commanded joint configuration and moves the commanded flange pose."""

    def __init__(self, arm: Arm, planner: JointPlanner | None = None, log=None):
        """log: an EventLog whose planning_s sums this arm's planning time too (it outlives an
        insertion that ends in an exception)."""
        self.arm = arm
        self.log = log
        self.kin = arm.nominal_model()
        self.planner = planner or JointPlanner(self.kin)
        self.q_cmd = np.asarray(arm.joint_positions(), dtype=float)
        self.planning_time_s = 0.0  # summed over plan_to calls, failed ones too

    def T_cmd(self) -> NDArray[np.float64]:
        """The commanded flange pose (in the nominal model's world)."""
        return self.kin.fk(self.q_cmd)

    def _ik_path(self, T_goal: NDArray[np.float64], n: int) -> NDArray[np.float64]:
        T0 = self.T_cmd()
        slerp = Slerp([0.0, 1.0], Rotation.from_matrix([T0[:3, :3], T_goal[:3, :3]]))
        q = self.q_cmd
        way = []
        for s in np.linspace(0.0, 1.0, n + 1)[1:]:
            T = np.eye(4)
            T[:3, :3] = slerp(s).as_matrix()
            T[:3, 3] = (1 - s) * T0[:3, 3] + s * T_goal[:3, 3]
            q = self._ik_robust(T, q)
            way.append(q)
        return np.array(way)

    def _ik_robust(self, T: NDArray[np.float64], q_init: NDArray[np.float64]) -> NDArray[np.float64]:
        """IK from q_init, then from a few seeded perturbations of it (the solve is local)."""
        tol = dict(position_tol_m=IK_POSITION_TOL_M, orientation_tol_rad=IK_ORIENTATION_TOL_RAD)
        try:
            return self.kin.ik(T, q_init=q_init, **tol)
        except IKError as first:
            rng = np.random.default_rng(0)
            for _ in range(IK_RESTARTS):
                try:
                    return self.kin.ik(T, q_init=q_init + rng.normal(0.0, 0.15, len(q_init)), **tol)
                except IKError:
                    pass
            raise first

    def _valid_goal(self, T: NDArray[np.float64]) -> NDArray[np.float64]:
        """An IK solution the planner accepts: the one nearest the current configuration, else
        another from seeded restarts (the 7-DoF arm has many; the nearest may touch a limit
        or the scene)."""
        q = self._ik_robust(T, self.q_cmd)
        if self.planner.is_valid(q):
            return q
        rng = np.random.default_rng(1)
        tol = dict(position_tol_m=IK_POSITION_TOL_M, orientation_tol_rad=IK_ORIENTATION_TOL_RAD)
        for _ in range(2 * IK_RESTARTS):
            try:
                q_alt = self.kin.ik(T, q_init=self.q_cmd + rng.normal(0.0, 0.5, len(q)), **tol)
            except IKError:
                continue
            if self.planner.is_valid(q_alt):
                return q_alt
        return q  # the planner says why it cannot use it

    def move_to(self, T_goal: NDArray[np.float64], duration_s: float | None = None, settle_s: float = 0.2,
                block: bool = True, speed_m_s: float = CARTESIAN_SPEED_M_S) -> None:
        """Straight-line (Cartesian) move of the commanded flange at speed_m_s (or over duration_s);
        raises IKError if unreachable."""
        dist = float(np.linalg.norm(T_goal[:3, 3] - self.T_cmd()[:3, 3]))
        n = max(1, int(np.ceil(dist / 0.01)))
        way = self._ik_path(T_goal, n)
        duration_s = duration_s if duration_s is not None else max(0.1, dist / speed_m_s)
        self.q_cmd = way[-1]
        if block:
            self.arm.execute(way, duration_s=duration_s, settle_s=settle_s)
        else:
            self.arm.command_joint_positions(way[-1])

    def move_by(self, dp_world, duration_s: float | None = None, settle_s: float = 0.1, block: bool = True,
                speed_m_s: float = CARTESIAN_SPEED_M_S) -> None:
        T = self.T_cmd()
        T[:3, 3] += np.asarray(dp_world, dtype=float)
        self.move_to(T, duration_s, settle_s, block, speed_m_s)

    def plan_to(self, T_goal: NDArray[np.float64], time_limit_s: float = 0.5) -> float:
        """Collision-free joint-space move planned with RRTConnect; returns the planning time.

        Where the arm stands "in collision" in the controller's picture (a held peg's spheres in
        the hole's block after a loss inside it, or below a tilted hang), it first rises straight
        up, a few centimetres at a time, until the planner accepts the start."""
        for _ in range(ESCAPE_STEPS):
            if self.planner.is_valid(self.q_cmd):
                break
            self.move_by([0.0, 0.0, ESCAPE_STEP_M], settle_s=0.1)
        q_goal = self._valid_goal(T_goal)
        try:
            path = self.planner.plan(self.q_cmd, q_goal, time_limit_s)
        finally:  # a failed plan took its time too
            self.planning_time_s += self.planner.last_planning_time_s
            if self.log is not None:
                self.log.planning_s += self.planner.last_planning_time_s
        # Timed by the path's own length (the largest joint's travel, step by step), not by its ends:
        # a detour that came back near its start was run in 0.5 s and flung the held peg out of the
        # workcell at 3-6 m/s (traced, learned rectangle seed 9's set-down). A straight path, as
        # every plan in the oracle trials traced, is timed as before.
        length = float(np.sum(np.max(np.abs(np.diff(np.asarray(path), axis=0)), axis=1))) if len(path) > 1 else 0.0
        self.arm.execute(path, duration_s=max(0.5, length / JOINT_SPEED_RAD_S), settle_s=0.3)
        self.q_cmd = path[-1]
        return self.planner.last_planning_time_s
