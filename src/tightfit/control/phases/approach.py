"""The planned move that puts M above the hole with the peg tilted toward its edge (Algorithm 1,
line 9: arm.move_above), and the translation servo down to delta_c (Algorithm 3)."""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tightfit.control.cartesian import CartesianArm
from tightfit.control.phases.common import InsertionRun, pose
from tightfit.control.planning import PlanningError
from tightfit.control.servo import manipulation_point, translation_servo
from tightfit.geometry.insertion import edge_target, fits_any_yaw, yaw_error_rad
from tightfit.robot.wam import IKError, rot_z


def move_above(run: InsertionRun, beta_rad: float) -> tuple[NDArray[np.float64], float]:
    """Plan and move M above the edge target in the hole. Returns the target (hole frame) and
    the edge target's height above it, for the translation servo."""
    cfg, cart, ctx = run.config.approach, run.cart, run.ctx
    run.log.phase("move_above", run.clock.now())
    offset, height = edge_target(run.d_o, run.grip_height_m, beta_rad)
    T_peg, T_hole = ctx.poses()
    pi1_h = T_peg[:3, :2] @ run.frame.pi_1
    pi1_in_hole = np.linalg.inv(T_hole[:3, :3]) @ pi1_h
    pi1_in_hole[2] = 0.0
    pi1_in_hole /= np.linalg.norm(pi1_in_hole)
    target = np.array([0.0, 0.0, run.peg.hole_depth_m]) + offset * pi1_in_hole
    p_M = manipulation_point(ctx, T_peg)
    goal_M = (T_hole @ np.append(target, 1.0))[:3] + [0.0, 0.0, cfg.above_m]
    # The hand cannot turn the peg about the vertical: the arm matches the hole's yaw (modulo
    # the outline's symmetry), turning about the vertical through M.
    Rz = rot_z(-yaw_error_rad(T_peg[:3, :3], T_hole[:3, :3], run.symmetry))[:3, :3]
    T_cmd = cart.T_cmd()
    goal = pose(Rz @ T_cmd[:3, :3], goal_M + Rz @ (T_cmd[:3, 3] - p_M))
    plan_above_hole(cart, goal, T_hole, run.symmetry)
    return target, height


def descend(run: InsertionRun, target: NDArray[np.float64], height_m: float) -> None:
    """Algorithm 3: step M over the target and down until it is delta_c below the edge target."""
    cfg = run.config.approach
    run.log.phase("translation_servo", run.clock.now())
    translation_servo(run.ctx, target, delta_c_m=height_m + cfg.delta_c_m, gamma_m=cfg.gamma_m,
                      sigma_m=cfg.sigma_m, max_lag_m=cfg.max_lag_m)


def plan_above_hole(cart: CartesianArm, goal: NDArray[np.float64], T_hole: NDArray[np.float64],
                    symmetry: int) -> None:
    """Planned move of the flange to goal, above the hole with the peg tilted toward its edge.

    The peg's collision spheres are a few millimetres over the hole's block at the goal; where
    the tracked hang puts them lower, a goal a little higher still gets there. Where the wrist
    cannot reach the goal (a joint limit: traced on a large and a small circle), the same
    approach turned about the hole's axis by a symmetry of the outline (any angle for a circle)
    is the same task for the peg and the hole, and often in reach."""
    if fits_any_yaw(symmetry):
        turns = [0.0, *(sgn * a for a in np.radians([45.0, 90.0, 135.0]) for sgn in (1.0, -1.0)), np.pi]
    else:
        turns = sorted(((2.0 * np.pi * k / symmetry + np.pi) % (2.0 * np.pi) - np.pi for k in range(symmetry)),
                       key=abs)
    axis = T_hole[:3, 3]
    first_error = None
    for turn in turns:
        R = rot_z(turn)[:3, :3]
        T = pose(R @ goal[:3, :3], axis + R @ (goal[:3, 3] - axis))
        for extra in (0.0, 0.015, 0.03):
            try:
                cart.plan_to(pose(T[:3, :3], T[:3, 3] + [0.0, 0.0, extra]))
                return
            except (IKError, PlanningError) as err:
                first_error = first_error or err
                if isinstance(err, IKError):
                    break  # a higher goal does not bring a joint limit nearer
    raise first_error
