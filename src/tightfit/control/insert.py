"""Algorithm 1: vision-driven object insertion, as a loop over the phases of control.phases.

`insert(...)` runs the whole sequence on the robot interfaces and a tracker and returns an
InsertionOutcome (the controller's own view: did the tracker see the peg seated, what did it
take). Success for a benchmark is decided separately, from ground truth, by the evaluator.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from tightfit.control.cartesian import CartesianArm
from tightfit.control.config import InsertionConfig
from tightfit.control.hand_policy import HandPolicy, LearnedPolicy
from tightfit.control.phases import align, approach, grasp, recovery, spiral
from tightfit.control.phases.common import InsertionAborted, InsertionRun, PegModel, tilt_deg, translate
from tightfit.control.planning import Box, JointPlanner, PlanningScene
from tightfit.control.servo import EventLog, GraspSlipped, PegDropped, ServoContext
from tightfit.control.tracking import PoseTracker, TrackerLost, poses_or_raise
from tightfit.errors import Outcome
from tightfit.geometry.insertion import fits_any_yaw, manipulation_frame, narrow_axis, rotational_symmetry_order
from tightfit.robot import openhand
from tightfit.robot.interfaces import Arm, Clock, Hand

__all__ = ["InsertionAborted", "InsertionOutcome", "PegModel", "insert"]


@dataclass
class InsertionOutcome:
    seated_by_tracker: bool
    outcome: Outcome  # SEATED, SPIRAL_TIMEOUT or LOST_IN_HOLE (failures raise a TrialFailure)
    planning_s: float
    log: EventLog
    wall_s: float
    info: dict = field(default_factory=dict)


def insert(arm: Arm, hand: Hand, clock: Clock, tracker: PoseTracker, peg: PegModel,
           config: InsertionConfig, policy: HandPolicy | None = None,
           log: EventLog | None = None) -> InsertionOutcome:
    """Grasp the peg where the tracker sees it, tilt it, bring its edge into the hole, rotate it
    upright with the hand and spiral it down until the tracker sees it seated; where the peg is
    lost, dropped, slipped or not in when the spiral's time is up, set it down, find it and
    start over (at most config.recovery.max_recoveries times).

    log: where phases and hand actions are counted; pass one to keep them when a failure
    (lost track, unreachable hole...) ends the trial with an exception."""
    t_wall = time.perf_counter()
    run, T_peg0 = start(arm, hand, clock, tracker, peg, config, policy, log)
    T_table = T_spot = T_peg0  # where to grasp the peg; where it last stood on the table
    while True:
        err: Exception | None = None
        try:
            out = attempt(run, T_table)
            out.wall_s = time.perf_counter() - t_wall
            if (out.seated_by_tracker or run.recoveries >= config.recovery.max_recoveries
                    or run.deadline_s - clock.now() < config.recovery.retry_min_s):
                return out
            # The spiral ran out of time with time to spare: a fresh grasp often goes in.
            run.spiral_end = "a let-go in the hole" if out.outcome is Outcome.LOST_IN_HOLE else "a spiral timeout"
        except (TrackerLost, PegDropped, GraspSlipped) as e:
            if run.recoveries >= config.recovery.max_recoveries:
                raise
            err = e
        run.recoveries += 1
        T_table, let_go, on_table = recovery.put_down_and_look(run, T_spot, err)
        if on_table:
            T_spot = T_table
        tilt = tilt_deg(T_table)
        if tilt > config.grasp.max_tilt_deg:
            # Grasping from above along pi_1 needs the peg standing; trying anyway only spends the
            # task's time (traced: triangle seed 0 spent 30 s grasping at a peg on its side).
            raise InsertionAborted(
                f"the peg fell over when let go ({let_go}, after {type(err).__name__ if err else run.spiral_end}): "
                f"it lies tilted {tilt:.0f} deg, and the hand grasps only a standing peg") from err


def attempt(run: InsertionRun, T_peg_table) -> InsertionOutcome:
    """One pass of Algorithm 1 from a peg standing on the table as T_peg_table."""
    grasp.grasp_and_lift(run, T_peg_table)  # line 5
    align.settle_in_hand(run)
    beta = align.tilt_to_beta0(run)  # line 6
    target, height = approach.move_above(run, beta)  # lines 7-8
    approach.descend(run, target, height)  # line 9
    align.rotate_upright(run)  # line 10
    outcome = spiral.spiral(run)  # line 11
    return InsertionOutcome(seated_by_tracker=outcome is Outcome.SEATED, outcome=outcome,
                            planning_s=run.cart.planning_time_s, log=run.log, wall_s=0.0,
                            info={"beta0_deg": float(np.degrees(beta)), "h_m": run.grip_height_m, "d_o_m": run.d_o,
                                  "recoveries": run.recoveries})


def start(arm: Arm, hand: Hand, clock: Clock, tracker: PoseTracker, peg: PegModel, config: InsertionConfig,
          policy: HandPolicy | None = None, log: EventLog | None = None) -> tuple[InsertionRun, np.ndarray]:
    """Everything the phases share, from the first look at the peg and the hole (Algorithm 1,
    lines 1-4: the manipulation frame by PCA, the tracker's poses), and the peg's first pose."""
    deadline = clock.now() + config.timeout_s
    policy = policy or LearnedPolicy()  # the paper's g; PatternPolicy is the hand-written baseline
    axis = narrow_axis(peg.profile) if config.grasp.axis == "narrow" else None
    frame = manipulation_frame(peg.profile, axis)
    symmetry = rotational_symmetry_order(peg.profile)
    d_o = frame.d_o_m
    lo, hi = openhand.GRASP_WIDTH_RANGE_M
    if not lo <= d_o <= hi:
        raise InsertionAborted(f"peg too large for the hand: {d_o * 1e3:.1f} mm across pi_1 "
                               f"(hand grasps {lo * 1e3:.0f}-{hi * 1e3:.0f} mm)")
    T_peg0, T_hole0 = poses_or_raise(tracker, peg.peg_name, peg.hole_name)
    margin = config.approach.hole_block_margin_m
    hole_box = Box(T_world_box=T_hole0 @ translate(0, 0, peg.hole_depth_m / 2 - 0.005),
                   half_size_m=np.array([peg.profile.max_width_m / 2 + margin] * 2 + [peg.hole_depth_m / 2 + 0.005]))
    planner = JointPlanner(arm.nominal_model(), PlanningScene(boxes=[hole_box]))
    log = log if log is not None else EventLog()
    cart = CartesianArm(arm, planner, log=log)
    ctx = ServoContext(arm=cart, hand=hand, clock=clock, tracker=tracker, policy=policy,
                       peg=peg.peg_name, hole=peg.hole_name, T_peg_M=frame.T_peg_M(),
                       hole_depth_m=peg.hole_depth_m, log=log, any_yaw=fits_any_yaw(symmetry))
    run = InsertionRun(cart=cart, hand=hand, clock=clock, tracker=tracker, peg=peg, config=config, log=log,
                       ctx=ctx, planner=planner, frame=frame, symmetry=symmetry,
                       grasp_cmd=openhand.grasp_command(d_o, squeeze_rad=config.grasp.squeeze_rad),
                       deadline_s=deadline, base_spheres=list(planner.scene.tool_spheres))
    return run, T_peg0
