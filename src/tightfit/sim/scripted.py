"""Scripted, ground-truth-assisted arm and hand motions for demos, benchmarks and tests.

Not the controller: these read the peg's pose and the true flange position from ground truth
(what a tracker and a hand-eye correction would provide). The arm's imprecision stays real:
motions are planned on the nominal model and the error is corrected from measurement.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from tightfit.robot import openhand
from tightfit.sim.objects import PEG_HEIGHT_M
from tightfit.sim.workcell import Workcell, flange_down

GRASP_BELOW_TOP_M = 0.022  # fingertip contacts this far below the peg's top face


class ScriptedMover:
    """Cartesian moves planned on the arm's nominal model (with an optional learned offset)."""

    def __init__(self, wc: Workcell):
        self.wc = wc
        self.kin = wc.arm.nominal_model()
        self.offset = np.zeros(3)  # world-frame correction of the nominal model near the task
        self.corrections_mm: list[float] = []  # size of each measured error, for reports

    def move_to(self, p_world: NDArray, R_world: NDArray, duration_s: float, n: int = 8) -> None:
        q = self.wc.arm.joint_positions()
        T0 = self.kin.fk(q)
        start = T0[:3, 3]
        goal = np.asarray(p_world) - self.offset
        # Interpolate the orientation too, so each IK solve starts next to its answer.
        slerp = Slerp([0.0, 1.0], Rotation.from_matrix([T0[:3, :3], R_world]))
        way = []
        for s in np.linspace(0.0, 1.0, n + 1)[1:]:
            T = np.eye(4)
            T[:3, :3] = slerp(s).as_matrix()
            T[:3, 3] = (1 - s) * start + s * goal
            q = self.kin.ik(T, q_init=q)
            way.append(q)
        self.wc.arm.execute(np.array(way), duration_s=duration_s, settle_s=0.4)

    def correct(self, p_world: NDArray, R_world: NDArray) -> float:
        """Measure the true flange error at a pose (ground truth, see module doc) and absorb it."""
        err = self.wc.ground_truth().T_world_flange()[:3, 3] - np.asarray(p_world)
        self.offset = self.offset + err
        self.corrections_mm.append(float(np.linalg.norm(err)) * 1e3)
        self.move_to(p_world, R_world, duration_s=1.0, n=2)
        return float(np.linalg.norm(err))


def narrow_axis_yaw(wc: Workcell, T_peg: NDArray) -> float:
    prof = wc.config.peg_profile
    n = min(prof.edge_normals, key=lambda u: prof.width(u))
    n_world = T_peg[:2, :2] @ n
    return float(np.arctan2(n_world[1], n_world[0]))


def grasp_pose(wc: Workcell) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Flange position and orientation for a fingertip grasp of the peg where it stands now,
    thumb-to-fingers (palm x) across the peg's narrowest width."""
    T_peg = wc.ground_truth().T_world_peg()
    width = wc.config.peg_profile.min_width_m
    # The grasp is symmetric under a half turn of the hand: take the yaw nearer the current one
    # so the wrist does not run into its joint limits.
    R_now = wc.arm.nominal_model().fk(wc.arm.joint_positions())[:3, :3]
    yaw_now = np.arctan2(R_now[1, 0], R_now[0, 0])
    yaw = narrow_axis_yaw(wc, T_peg)
    yaw = min((yaw, yaw + np.pi), key=lambda y: abs(np.angle(np.exp(1j * (y - yaw_now)))))
    R = flange_down(yaw)
    top_z = T_peg[2, 3] + PEG_HEIGHT_M
    z = top_z - GRASP_BELOW_TOP_M + openhand.flange_height_above_contacts(width)
    return np.array([T_peg[0, 3], T_peg[1, 3], z]), R


def scripted_grasp(wc: Workcell, approach_m: float = 0.10) -> tuple[ScriptedMover, NDArray, NDArray]:
    """Open the hand, come down on the peg from above, correct the arm error, close the hand.

    Returns the mover (with its learned offset), the grasp position and orientation.
    """
    at, R = grasp_pose(wc)
    mover = ScriptedMover(wc)
    wc.hand.set_actuators(openhand.OPEN_COMMAND, 0.3)
    mover.move_to(at + [0.0, 0.0, approach_m], R, duration_s=3.0)
    mover.correct(at + [0.0, 0.0, approach_m], R)
    mover.move_to(at, R, duration_s=2.0)
    mover.correct(at, R)
    wc.hand.set_actuators(openhand.grasp_command(wc.config.peg_profile.min_width_m), 1.0)
    wc.clock.sleep(0.5)
    return mover, at, R
