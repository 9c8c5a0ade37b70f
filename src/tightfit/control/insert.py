"""Algorithm 1: vision-driven object insertion, tying grasp, servo loops and spiral together.

`insert(...)` runs the whole sequence on the robot interfaces and a tracker and returns an
InsertionOutcome (the controller's own view: did the tracker see the peg seated, what did it
take). Success for a benchmark is decided separately, from ground truth, by the evaluator.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from tightfit.control.cartesian import CartesianArm
from tightfit.control.hand_policy import HandPolicy, LearnedPolicy
from tightfit.control.planning import Box, JointPlanner, PlanningError, PlanningScene
from tightfit.control.servo import (
    EventLog,
    GraspSlipped,
    PegDropped,
    ServoContext,
    manipulation_point,
    rotation_servo,
    spiral_insertion,
    translation_servo,
)
from tightfit.control.tracking import PoseTracker, TrackerLost, poses_or_raise
from tightfit.geometry.insertion import (
    edge_target,
    fits_any_yaw,
    manipulation_frame,
    narrow_axis,
    rotational_symmetry_order,
    start_angle_rad,
    yaw_error_rad,
)
from tightfit.geometry.profiles import Profile
from tightfit.perception.se3 import rotation_angle_rad, so3_exp
from tightfit.robot import openhand
from tightfit.robot.interfaces import Arm, Clock, Hand
from tightfit.robot.wam import IKError, rot_z
from tightfit.tasks.insertion import InsertionConfig

HOLE_BLOCK_MARGIN_M = 0.02
REGRASP_LIFT_M = 0.02
GRASP_RETRIES = 2  # extra grasps after a miss
# The regrasp's height correction is +21 to +32 mm on every oracle grasp: more is a misreading.
REGRASP_MAX_RISE_M = 0.04
# The open hand centred over the peg before a close (config.grasp_centre_hand): at most this
# many corrective moves, each after a look at the hand standing still; none where the hand's fit
# agrees with the depth image less than HAND_MIN_AGREEMENT (it agreed 0.89-0.92 at a grasp), the
# hand is within HAND_CENTRED_M already, or the fit says it is further off than the arm's error
# can be (the paper's arm: up to 2.6 cm).
HAND_CENTRE_MOVES = 2
HAND_LOOK_S = 0.1
HAND_MIN_AGREEMENT = 0.7
HAND_CENTRED_M = 0.001
HAND_MAX_FIX_M = 0.03
REDETECT_RISE_M = 0.05  # open fingers this far above the grasp are clear of the peg's cluster
# A peg read after the check lift further than this both from where the lift would have taken it
# and from where it was is a misreading: the tracker has lost it (traced, learned rectangle seed 7:
# 22 mm off, confidence 0.66, while the peg tilted from 13 to 16 deg in the fingers).
LIFT_READING_TOL_M = 0.012
LOST_LIFT_GAP_M = 0.003  # a peg lost in the check lift is let go with its lowest corner this high
# A spiral that timed out is tried again from a fresh grasp only with this much of the task's time
# left: setting the peg down, grasping, tilting and reaching the rim again take ~45 s.
RETRY_MIN_S = 70.0
DEADLINE_MARGIN_S = 5.0  # the spiral stops this long before the task's timeout
# A peg let go deep in the hole (spiral_let_go_in_m): the fingers open over LET_GO_OPEN_S; it is
# seated once it reads within seated_sure of the floor, within LET_GO_INSIDE_M of the axis and
# LET_GO_UPRIGHT_DEG of upright, for LET_GO_HOLD_S, looked at every LET_GO_LOOK_S for LET_GO_WAIT_S
# (released 17.7 mm in, a rectangle was on the floor 1.5 s later: traced, learned seed 2)
LET_GO_OPEN_S = 0.5
LET_GO_WAIT_S = 2.5
LET_GO_LOOK_S = 0.1
LET_GO_HOLD_S = 0.5
LET_GO_INSIDE_M = 0.002
LET_GO_UPRIGHT_DEG = 2.0
# A peg the tracker loses deep in the hole (spiral_insertion's lost_inside) is let go too; once it has
# had LOST_DROP_S to fall, the tracker starts again from its last inside reading moved down to the
# hole's floor, and the let-go's usual reading decides (a tracker that does not find it there loses
# it again).
LOST_DROP_S = 1.0
# choice: an IK miss by more than this is distance, not a wrist limit (those miss by 1-6 mm and
# a large angle; fallen pegs beyond the arm missed by 56-250 mm)
OUT_OF_REACH_MM = 20.0
SET_DOWN_CLEARANCE_M = 0.01  # a peg set down to be grasped again is carried to its lowest corner this high
SET_DOWN_OPEN_S = 0.5  # and let go over this long (2 s did not keep oracle rectangle 1 standing)
SET_DOWN_GAP_M = 0.003  # and then, as the tracker sees it, lowered to this gap before the fingers open
# A peg slipped in the fingers is instead put on the table by its lowest corner, pressed this far,
# and stood up by turning the hand about that corner this much a step (each over this long), until
# it reads upright within this
SET_DOWN_PIVOT_PRESS_M = 0.001
SET_DOWN_PIVOT_STEP_RAD = float(np.radians(2.0))
SET_DOWN_PIVOT_STEP_S = 0.2
SET_DOWN_PIVOT_DONE_RAD = float(np.radians(2.0))
SET_DOWN_PIVOT_MAX_STEPS = 30
# then each finger opened to this much short of the grasp's command (which squeezes 0.4 past
# contact; a finger opened only 0.6 from the slip's hold dragged the peg 17 deg as the hand backed off)
SET_DOWN_PIVOT_LOOSEN_RAD = 0.5
SET_DOWN_PIVOT_RETREAT_M = 0.03  # and the hand backed off this far along its axis before it opens
RELIEF_STEP_M = 0.00025  # a jammed upright rotation eases its push into the hole by this per action
# choice: how fast the wrist turns a held peg to the hole's yaw. In 0.5 s for any turn (a pear's
# 200 deg turn) the tracked yaw was 47 deg off at the end of it; at 60 deg/s, within 1.2 deg
# (traced, pear seed 3).
ALIGN_YAW_RATE_RAD_S = np.radians(60.0)
RESCAN_STILL_S = 0.3  # the hand holds still this long before a tracker rescans a held peg's own turn
MAX_GRASPABLE_TILT_DEG = 30.0  # choice: a peg tilted more than this on the table lies on its side
# A peg the hand has just let go of is looked for only this near the hand (in the table plane): the
# estimator once fitted it to something 0.40 m away while the rising hand still hid it, and the
# re-grasp's correction asked the arm for that 40 cm (traced, learned rectangle seed 10: "unreachable").
LET_GO_NEAR_M = 0.10
STILL_M, STILL_S = 0.002, 0.5  # a peg not re-detected is taken where tracked if it moves less than this over this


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
class InsertionOutcome:
    seated_by_tracker: bool
    reason: str
    planning_s: float
    log: EventLog
    wall_s: float
    info: dict = field(default_factory=dict)


class InsertionAborted(RuntimeError):
    """The controller gives up (unreachable hole, peg too large for the hand...)."""


def _down_with_x(x_world: NDArray[np.float64]) -> NDArray[np.float64]:
    """Flange orientation pointing down with flange x along a horizontal direction."""
    x = np.array([x_world[0], x_world[1], 0.0])
    x /= np.linalg.norm(x)
    z = np.array([0.0, 0.0, -1.0])
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def _in_hole_mouth(T_world_peg: NDArray[np.float64], T_world_hole: NDArray[np.float64], peg: PegModel) -> bool:
    """The peg stands in the hole's mouth (a recovery let go of it there): within its own width
    of the hole's axis, its bottom below the rim."""
    T_hole_peg = np.linalg.inv(T_world_hole) @ T_world_peg
    return bool(np.hypot(*T_hole_peg[:2, 3]) < peg.profile.max_width_m and T_hole_peg[2, 3] < peg.hole_depth_m)


def insert(arm: Arm, hand: Hand, clock: Clock, tracker: PoseTracker, peg: PegModel,
           config: InsertionConfig, policy: HandPolicy | None = None,
           log: EventLog | None = None, hand_locator=None) -> InsertionOutcome:
    """Grasp the peg where the tracker sees it, tilt it, bring its edge into the hole, rotate it
    upright with the hand and spiral it down until the tracker sees it seated.

    log: where phases and hand actions are counted; pass one to keep them when a failure
    (lost track, unreachable hole...) ends the trial with an exception.
    hand_locator: a `tightfit.perception.hand.HandLocator` (the camera's view of the open hand),
    used where config.grasp_centre_hand asks for it (see centre_hand_over)."""
    t_wall = time.perf_counter()
    deadline = clock.now() + config.timeout_s
    policy = policy or LearnedPolicy()  # the paper's g; PatternPolicy is the hand-written baseline
    axis = narrow_axis(peg.profile) if config.grasp_axis == "narrow" else None
    frame = manipulation_frame(peg.profile, axis)
    symmetry = rotational_symmetry_order(peg.profile)
    d_o = frame.d_o_m
    lo, hi = openhand.GRASP_WIDTH_RANGE_M
    if not lo <= d_o <= hi:
        raise InsertionAborted(f"peg too large for the hand: {d_o * 1e3:.1f} mm across pi_1 "
                               f"(hand grasps {lo * 1e3:.0f}-{hi * 1e3:.0f} mm)")
    T_peg0, T_hole0 = poses_or_raise(tracker, peg.peg_name, peg.hole_name)
    hole_box = Box(T_world_box=T_hole0 @ _translate(0, 0, peg.hole_depth_m / 2 - 0.005),
                   half_size_m=np.array([peg.profile.max_width_m / 2 + HOLE_BLOCK_MARGIN_M] * 2
                                        + [peg.hole_depth_m / 2 + 0.005]))
    kin = arm.nominal_model()
    planner = JointPlanner(kin, PlanningScene(boxes=[hole_box]))
    log = log if log is not None else EventLog()
    cart = CartesianArm(arm, planner, log=log)
    ctx = ServoContext(arm=cart, hand=hand, clock=clock, tracker=tracker, policy=policy,
                       peg=peg.peg_name, hole=peg.hole_name, T_peg_M=frame.T_peg_M(),
                       hole_depth_m=peg.hole_depth_m, log=log, any_yaw=fits_any_yaw(symmetry))

    grasp_cmd = openhand.grasp_command(d_o, squeeze_rad=config.grasp_squeeze_rad)
    base_spheres = list(planner.scene.tool_spheres)
    T_flange_peg_held = None  # how the current attempt's peg hangs in the hand (flange frame)
    peg_corners = np.vstack([np.column_stack([peg.profile.vertices, np.full(len(peg.profile.vertices), z)])
                             for z in (0.0, peg.height_m)])
    recoveries = 0

    def peg_pose() -> NDArray[np.float64]:
        return poses_or_raise(tracker, peg.peg_name, peg.hole_name)[0]

    flange_seen = ctx.T_world_flange_seen  # the encoders through the nominal model

    def hang_seen() -> NDArray[np.float64]:
        # The tracked peg in the flange frame: how it hangs in the hand now.
        return np.linalg.inv(flange_seen()) @ peg_pose()

    def plan_around_held_peg(T_flange_peg: NDArray[np.float64]) -> None:
        # The planner keeps the peg, hanging in the hand as T_flange_peg, off the table and hole.
        planner.scene.tool_spheres = base_spheres + [
            ((T_flange_peg @ [0.0, 0.0, z, 1.0])[:3], peg.profile.max_width_m / 2 + 0.005)
            for z in np.linspace(0.0, peg.height_m, 4)]

    def attempt(T_peg_table: NDArray[np.float64]) -> InsertionOutcome:
        nonlocal T_flange_peg_held
        # --- grasp along pi_1 and lift -----------------------------------------------------
        log.phase("grasp", clock.now())
        planner.scene.tool_spheres = list(base_spheres)
        T_flange_peg_held = None
        below_flange = openhand.flange_height_above_contacts(d_o) - config.grasp_below_top_m + peg.height_m

        def approach_and_close(T_peg_table: NDArray[np.float64]) -> None:
            pi1_world = T_peg_table[:3, :2] @ frame.pi_1
            top = T_peg_table[:3, 3] + T_peg_table[:3, 2] * peg.height_m
            p_grasp = top + np.array([0.0, 0.0, below_flange - peg.height_m])
            hand.set_actuators(openhand.OPEN_COMMAND, 0.3)
            # The hand grasps along pi_1 either way round; the other way keeps the wrist off a
            # joint limit where the first does not (traced: a triangle at the workspace edge).
            for k, x in enumerate((pi1_world, -pi1_world)):
                R_grasp = _down_with_x(x)
                try:
                    cart.plan_to(_pose(R_grasp, p_grasp + [0.0, 0.0, 0.08]))
                    break
                except (IKError, PlanningError) as err:
                    if k == 0:
                        continue
                    if isinstance(err, IKError) and err.residual_mm > OUT_OF_REACH_MM:
                        # A peg that fell or rolled after a drop or a set-down can lie beyond the arm.
                        raise InsertionAborted(f"peg out of reach where the tracker sees it, at ({p_grasp[0]:.3f}, "
                                               f"{p_grasp[1]:.3f}) m: {err}") from err
                    raise
            cart.move_to(_pose(R_grasp, p_grasp), settle_s=0.5, speed_m_s=config.grasp_speed_m_s)
            centre_hand_over(T_peg_table)
            hand.set_actuators(grasp_cmd, 1.0)
            log.hand_actions += 1
            clock.sleep(0.3)

        def centre_hand_over(T_peg_now: NDArray[np.float64]) -> None:
            """Before the fingers close: where the camera sees the open hand, move it so that the
            palm's axis, at the fingertips' height, stands over the peg's top as the tracker sees
            it. The encoders and the nominal model put the hand millimetres to centimetres off
            (see tightfit.perception.hand); the fingers do not centre a peg as they close."""
            if hand_locator is None or not config.grasp_centre_hand:
                return
            reach = openhand.flange_height_above_contacts(d_o)
            top = T_peg_now[:3, 3] + T_peg_now[:3, 2] * peg.height_m
            for _ in range(HAND_CENTRE_MOVES):
                clock.sleep(HAND_LOOK_S)  # a frame of the hand standing still
                T_flange, agreement = hand_locator.locate(flange_seen(), {peg.peg_name: T_peg_now})
                off = top[:2] - (T_flange @ [0.0, 0.0, reach, 1.0])[:2]
                log.hand_fixes.append((round(clock.now(), 2), round(float(agreement), 3),
                                       [round(float(v) * 1e3, 1) for v in off]))
                if agreement < HAND_MIN_AGREEMENT or not HAND_CENTRED_M < np.linalg.norm(off) < HAND_MAX_FIX_M:
                    return  # not seen well enough, centred already, or a misfit
                cart.move_by([off[0], off[1], 0.0], settle_s=0.3, speed_m_s=config.grasp_speed_m_s)

        def release_and_look(rise_m: float) -> bool:
            """Open the hand, rise clear of the peg and detect it afresh on the table (the fingers
            around it are what a tracker loses it to). True if the tracker found it."""
            hand.set_actuators(openhand.OPEN_COMMAND, 0.5)
            log.hand_actions += 1
            cart.move_by([0.0, 0.0, rise_m], settle_s=0.3, speed_m_s=config.grasp_speed_m_s)
            near = {peg.peg_name: (flange_seen()[:3, 3], LET_GO_NEAR_M)}
            return _redetect(tracker, [peg.peg_name], near=near)[peg.peg_name]

        table_z = lowest_corner_z(T_peg_table)  # the table under the peg, as it stood there
        approach_and_close(T_peg_table)
        # The arm misses its target by centimetres, so the first grasp is off-centre. Lift a little,
        # see with the tracker where the peg sits relative to where the nominal model says the palm
        # is, put it back down and grasp again over where it comes to rest. (That re-aims at the peg:
        # the arm's own error stays in; ground truth, learned rectangle 7 closed 12.4 mm off three
        # times in a row. Only the camera sees it: tightfit.perception.hand.)
        closes_after_first = config.regrasps + GRASP_RETRIES
        for grasp_no in range(closes_after_first + 1):
            # The last pass only checks the last close: unchecked, a rectangle's fourth grasp held it
            # 2 deg off upright and the trial ended "grasp failed" (traced, learned seed 7).
            last = grasp_no == closes_after_first
            T_before = None
            try:
                T_before = peg_pose()
                if last and _tilt_deg(T_before) > MAX_GRASPABLE_TILT_DEG:
                    continue  # knocked over: lifted, it would be held on its side
                cart.move_by([0.0, 0.0, REGRASP_LIFT_M], settle_s=0.3)
                T_peg = peg_pose()
                moved = T_peg[:3, 3] - T_before[:3, 3]
                if min(np.linalg.norm(moved - [0.0, 0.0, REGRASP_LIFT_M]), np.linalg.norm(moved)) > LIFT_READING_TOL_M:
                    raise TrackerLost(f"{peg.peg_name!r} read {np.linalg.norm(moved) * 1e3:.0f} mm away after the "
                                      "check lift, neither lifted with the hand nor left standing")
            except TrackerLost:
                # Lost while the fingers closed over it, or in the check lift: put it down, look
                # again, grasp anew. Lost in the lift, it is first taken back down the lift and as
                # far as it was last seen up in the hand: let go from where the tracker lost it, a
                # rectangle held 16 deg off upright fell over (traced, learned seed 7).
                if last:
                    continue  # to the grasp's failure below (the loop's else)
                if T_before is not None:
                    carried_up = max(0.0, lowest_corner_z(T_before) - table_z - LOST_LIFT_GAP_M)
                    cart.move_by([0.0, 0.0, -(REGRASP_LIFT_M + carried_up)], settle_s=0.3)
                if not release_and_look(REDETECT_RISE_M):
                    raise
                approach_and_close(peg_pose())
                continue
            lifted = moved[2] > REGRASP_LIFT_M / 2
            if lifted and grasp_no >= config.regrasps:
                break
            if last:
                continue  # not lifted: to the grasp's failure below (the loop's else)
            expected = cart.T_cmd()[:3, 3] - np.array([0.0, 0.0, below_flange])
            # Held: the tracked offset is the arm's error plus the grasp's, its rise capped (a peg
            # slipping in the fingers read centimetres off in z: traced on rectangle 5, learned, the
            # corrected grasps closed 5-6 cm above it). Missed: only xy is known, and a miss above
            # the peg is the likely cause, so go 1 cm lower.
            if lifted:
                error = T_peg[:3, 3] - expected
                error[2] = min(error[2], REGRASP_MAX_RISE_M)
            else:
                error = np.array([*(T_peg[:2, 3] - expected[:2]), -0.01])
            # Down until the peg's lowest corner is 2 mm over the table (tracked), at least the
            # lift: the closing fingers carry a peg 21-32 mm up, and let go from there a triangle
            # held 10 deg off upright fell over (oracle seed 4) and the grasps after it closed on air.
            # Its corner, not its bottom face's centre: a rectangle hangs 13-15 deg tilted after
            # the grasp, and that centre put 2 mm up pressed a corner 4-5 mm into the table, which
            # turned the peg on in the fingers (traced, learned seeds 7 and 8: to 26 deg, and over).
            lift_back = REGRASP_LIFT_M - 0.002  # the check lift's own way down, 2 mm short
            if lifted or _in_hole_mouth(T_peg, poses_or_raise(tracker, peg.peg_name, peg.hole_name)[1], peg):
                down = max(REGRASP_LIFT_M, lowest_corner_z(T_peg) - table_z) - 0.002
                cart.move_by([0.0, 0.0, -down], settle_s=0.3)
            else:
                # Not lifted off the table: the fingers closed on air beside or over the peg. They
                # open where the check lift left them: taken back down and opened there, a finger
                # swept a small circle over (traced, learned seed 10). A peg in the hole's mouth
                # that did not rise is stuck there, the fingers slid up it: they go back down as
                # after a held grasp (opened higher up, learned rectangle 2's next grasps failed).
                down = 0.0
            p_held = peg_pose()[:3, 3]
            if release_and_look(REDETECT_RISE_M):
                # Where the peg came to rest, against where it was seen held: the shift on release,
                # and (both readings share it) any bias the tracker had while the fingers hid it.
                error[:2] += peg_pose()[:2, 3] - p_held[:2]
            cart.move_by([error[0], error[1], 0.0], settle_s=0.3, speed_m_s=config.grasp_speed_m_s)
            # (the correction is from where the hand was lifted, not from where it let go)
            cart.move_by([0.0, 0.0, -REDETECT_RISE_M + error[2] + down - lift_back], settle_s=0.5,
                         speed_m_s=config.grasp_speed_m_s)
            centre_hand_over(peg_pose())
            hand.set_actuators(grasp_cmd, 1.0)
            log.hand_actions += 1
            clock.sleep(0.3)
        else:
            try:
                tilt = _tilt_deg(peg_pose())
            except TrackerLost:  # the reason below stands (a lost tracker must not start a recovery here)
                tilt = 0.0
            if tilt > MAX_GRASPABLE_TILT_DEG:  # knocked over in the grasp: the grasps closed on air
                raise InsertionAborted(f"grasp failed: the peg fell over in the grasp (it lies tilted {tilt:.0f} deg "
                                       "as the tracker sees it), and the hand grasps only a standing peg")
            raise InsertionAborted("grasp failed: the tracker does not see the peg rise with the hand")
        # Held from here on: a tracker that can use it predicts the peg moving with the hand, as the
        # arm's encoders and its nominal model see the hand move (the controller's own knowledge).
        # Not in the check lift: a pose spoilt by the closing fingers (11-13 mm off), carried, stayed
        # off along the peg's hidden axis, and three grasps in a row read the lift wrong (traced,
        # learned rectangle seed 0 at abef4cb; carried there, seeds 0-8 inserted 5 of 8 as without).
        if hasattr(tracker, "carry"):
            tracker.carry(peg.peg_name, flange_seen)
        for fraction in (1.0, 0.6, 0.35):  # near the workspace edge the wrist may not reach a full lift
            try:
                cart.move_by([0.0, 0.0, fraction * config.lift_m], speed_m_s=config.grasp_speed_m_s)
                break
            except IKError:
                continue
        # From here on the peg hangs below the hand: the planner must keep it off the table and hole,
        # where the tracker sees it in the hand (closing fingers can lift a peg by 2-3 cm into the
        # palm; spheres at a fixed depth then reached below it and put a goal over the hole "in
        # collision").
        T_flange_peg = hang_seen()
        if not _plausible_hang(T_flange_peg, peg.height_m):
            T_flange_peg = _nominal_hang(peg.height_m)
        T_flange_peg_held = T_flange_peg
        plan_around_held_peg(T_flange_peg)
        _rescan_own_turn(tracker, peg.peg_name, clock)  # the closing fingers may have turned it
        _look_for_own_turn(ctx, tracker, peg.peg_name, config.own_turn_views_deg)
        # Match the hole's yaw now, high above everything, while the peg is upright: the hand
        # cannot turn it about the vertical, and a large wrist turn later would sweep it around.
        log.phase("align_yaw", clock.now())
        _align_yaw(ctx, symmetry)

        # --- tilt by beta0 in the hand (Alg. 2) -----------------------------------------------
        h = peg.height_m - config.grasp_below_top_m
        beta = config.beta0_rad if config.beta0_rad is not None else config.beta0_scale * start_angle_rad(d_o, h)
        log.phase("rotate_beta0", clock.now())

        def tilted(T_peg, T_hole):
            pi1 = T_peg[:3, :2] @ frame.pi_1
            pi1 = pi1 - (pi1 @ T_hole[:3, 2]) * T_hole[:3, 2]
            pi1 /= np.linalg.norm(pi1)
            return np.cos(beta) * T_hole[:3, 2] + np.sin(beta) * pi1

        rotation_servo(ctx, tilted, config.rotation_tol_rad, max_actions=config.max_rotation_actions)

        # --- move M above the hole (planned), then Alg. 3 down to delta_c ------------------------
        log.phase("move_above", clock.now())
        offset, height = edge_target(d_o, h, beta)
        T_peg, T_hole = ctx.poses()
        pi1_h = T_peg[:3, :2] @ frame.pi_1
        pi1_in_hole = np.linalg.inv(T_hole[:3, :3]) @ pi1_h
        pi1_in_hole[2] = 0.0
        pi1_in_hole /= np.linalg.norm(pi1_in_hole)
        target = np.array([0.0, 0.0, peg.hole_depth_m]) + offset * pi1_in_hole
        p_M = manipulation_point(ctx, T_peg)
        goal_M = (T_hole @ np.append(target, 1.0))[:3] + [0.0, 0.0, config.approach_above_m]
        # The hand cannot turn the peg about the vertical: the arm matches the hole's yaw (modulo
        # the outline's symmetry), turning about the vertical through M.
        Rz = rot_z(-yaw_error_rad(T_peg[:3, :3], T_hole[:3, :3], symmetry))[:3, :3]
        T_cmd = cart.T_cmd()
        goal = _pose(Rz @ T_cmd[:3, :3], goal_M + Rz @ (T_cmd[:3, 3] - p_M))
        _plan_above_hole(cart, goal, T_hole, symmetry)
        log.phase("translation_servo", clock.now())
        translation_servo(ctx, target, delta_c_m=height + config.delta_c_m, gamma_m=config.gamma_m,
                          sigma_m=config.sigma_m, max_lag_m=config.descent_max_lag_m)

        # --- rotate upright to beta_f (Alg. 2), then spiral until seated --------------------------
        log.phase("rotate_beta_f", clock.now())
        eased_m = 0.0

        def ease_push() -> None:
            # The peg's edge is pressed into the hole (delta_c): where it jams, rise a little so
            # the fingers can turn it (bounded, the edge must stay below the rim).
            nonlocal eased_m
            if eased_m < config.rotation_max_ease_m:
                try:
                    cart.move_by([0.0, 0.0, RELIEF_STEP_M], block=False)
                except IKError:  # at a wrist limit: the hold alone must do
                    eased_m = config.rotation_max_ease_m
                    return
                eased_m += RELIEF_STEP_M

        rotation_servo(ctx, lambda T_peg, T_hole: T_hole[:3, 2], config.beta_f_rad,
                       max_actions=config.max_rotation_actions, relieve=ease_push)
        _align_yaw(ctx, symmetry)
        if _rescan_own_turn(tracker, peg.peg_name, clock):  # and the turns in the hand since
            _align_yaw(ctx, symmetry)

        def let_go_in_hole(T_hole_floor: NDArray[np.float64] | None = None) -> bool:
            # At a spiral timeout: the fingers can hold a peg deep in the hole against a wall; let
            # go, it drops in. Seated so, the hand stays open (closed again, the fingers drew a
            # seated rectangle 12 mm back out: traced, learned seed 2); else they grip it again
            # for the recovery. T_hole_floor (world): where the tracker starts again once the peg
            # has had LOST_DROP_S to fall (a peg it lost in the hole).
            log.phase("let_go", clock.now())
            tracker.carry(peg.peg_name, None)
            hand.set_actuators(openhand.OPEN_COMMAND, LET_GO_OPEN_S)
            log.hand_actions += 1
            start_again = getattr(tracker, "initialize", None)  # a tracker without it stays lost
            if T_hole_floor is not None and start_again is not None:
                clock.sleep(LOST_DROP_S)
                start_again({peg.peg_name: T_hole_floor})
            t_end, seated_since = clock.now() + LET_GO_WAIT_S, None
            while clock.now() < t_end:
                clock.sleep(LET_GO_LOOK_S)
                T_peg, T_hole = poses_or_raise(tracker, peg.peg_name, peg.hole_name)
                T_hp = np.linalg.inv(T_hole) @ T_peg
                if (T_hp[2, 3] <= config.seated_sure_m and np.hypot(*T_hp[:2, 3]) < LET_GO_INSIDE_M
                        and _tilt_deg(T_hp) < LET_GO_UPRIGHT_DEG):
                    seated_since = clock.now() if seated_since is None else seated_since
                    if clock.now() - seated_since >= LET_GO_HOLD_S:
                        return True
                else:
                    seated_since = None
            hand.set_actuators(grasp_cmd, 1.0)
            log.hand_actions += 1
            tracker.carry(peg.peg_name, flange_seen)
            return False

        lost_in_hole = False  # the spiral ended on its lost_inside (for the outcome's reason)

        def let_go_lost_in_hole(T_hole_peg: NDArray[np.float64]) -> bool:
            # The spiral's lost_inside: the peg, last read (hole frame) deep in the hole, moved down to its floor.
            nonlocal lost_in_hole
            lost_in_hole = True
            T_hole = poses_or_raise(tracker, peg.hole_name)[0]
            T_floor = T_hole_peg.copy()
            T_floor[:3, 3] = 0.0
            return let_go_in_hole(T_hole @ T_floor)

        log.phase("spiral", clock.now())
        timeout = min(config.spiral_timeout_s, deadline - DEADLINE_MARGIN_S - clock.now())
        seated = spiral_insertion(ctx, config.seated_tol_m, timeout, config.spiral_amplitude_rad,
                                  config.spiral_period_s, config.spiral_descend_m_s,
                                  hover_xy_m=config.spiral_hover_xy_m,
                                  max_hover_s=config.spiral_max_hover_round_s if fits_any_yaw(symmetry)
                                  else config.spiral_max_hover_s,
                                  backout_tilt_rad=config.spiral_backout_tilt_rad, stall_s=config.spiral_stall_s,
                                  centring_gain=config.spiral_centring_gain,
                                  upright_gain_per_s=config.spiral_upright_gain_per_s,
                                  upright_inside_above_rad=config.spiral_upright_inside_above_rad,
                                  max_drag_m=config.spiral_max_drag_m,
                                  grip_command=grasp_cmd, max_grip_offset_rad=config.spiral_max_grip_offset_rad,
                                  resume_when_straight=config.spiral_resume_when_straight,
                                  hover_when_tilted=config.spiral_hover_when_tilted,
                                  hover_yaw_rad=config.spiral_hover_yaw_rad,
                                  max_yaw_turn_rad=config.spiral_max_yaw_turn_rad,
                                  yaw_search_rad=0.0 if fits_any_yaw(symmetry) else config.spiral_yaw_search_rad,
                                  yaw_error=(lambda T_peg, T_hole: yaw_error_rad(T_peg[:3, :3], T_hole[:3, :3], symmetry))
                                  if config.spiral_yaw_servo else None,
                                  rescan=lambda: _rescan_own_turn(tracker, peg.peg_name, clock),
                                  yaw_search_after_s=config.spiral_yaw_search_after_s,
                                  yaw_search_period_s=config.spiral_yaw_search_period_s,
                                  rescan_every_s=config.spiral_rescan_every_s,
                                  jam_wiggle_rad=0.0 if fits_any_yaw(symmetry) else config.spiral_jam_wiggle_rad,
                                  jam_wiggle_after_s=config.spiral_jam_wiggle_after_s,
                                  jam_wiggle_period_s=config.spiral_jam_wiggle_period_s,
                                  fade_inside_m=config.spiral_fade_inside_m,
                                  coarse_xy_m=config.spiral_coarse_hover_xy_m,
                                  max_coarse_hover_s=config.spiral_max_coarse_hover_s,
                                  seated_sure_m=config.seated_sure_m,
                                  grip_point_peg=np.array([0.0, 0.0, h]), left_hand_m=config.spiral_left_hand_m,
                                  left_hand_s=config.spiral_left_hand_s, let_go=let_go_in_hole,
                                  let_go_in_m=config.spiral_let_go_in_m,
                                  descend_inside_m_s=config.spiral_descend_inside_m_s,
                                  lost_inside=let_go_lost_in_hole)
        log.phase("done", clock.now())
        # A peg lost deep in the hole, let go and not seen seated there, ended the spiral early:
        # no timeout (it was labelled one until 2026-12-25).
        reason = "seated" if seated else "lost_in_hole" if lost_in_hole else "spiral_timeout"
        return InsertionOutcome(seated_by_tracker=seated, reason=reason,
                                planning_s=cart.planning_time_s, log=log, wall_s=time.perf_counter() - t_wall,
                                info={"beta0_deg": float(np.degrees(beta)), "h_m": h, "d_o_m": d_o,
                                      "recoveries": recoveries})

    def lowest_corner(T_world_peg: NDArray[np.float64]) -> NDArray[np.float64]:
        corners = peg_corners @ T_world_peg[:3, :3].T + T_world_peg[:3, 3]
        return corners[np.argmin(corners[:, 2])]

    def lowest_corner_z(T_world_peg: NDArray[np.float64]) -> float:
        return float(lowest_corner(T_world_peg)[2])

    def set_down(T_fp: NDArray[np.float64], T_peg_table: NDArray[np.float64]) -> None:
        """Carry the peg, hanging as T_fp, back to where it stood, upright and just above the table.

        Up first: a peg still in or on the hole jammed there when the hand moved off sideways,
        and was pulled from the fingers (traced, rectangle seed 0). A peg let go leaning, as it hangs after a slip, falls over (6 of 17 failed
        learned trials): the flange turns it upright, as far as the wrist reaches; a peg slipped
        far off the palm axis instead goes down as it hangs and is stood up about its corner on
        the table (stand_up_on_table). The arm misses its target by centimetres, so the last
        stretch down is measured on the tracked peg."""
        axis = cart.T_cmd()[:3, :3] @ T_fp[:3, 2]  # the peg's axis in the world
        # Out along the peg's own axis: a peg wedged leaning in the hole's mouth stayed there while
        # the hand rose straight up, and sprang out of the fingers (traced, rectangle seed 0).
        out = axis if axis[2] > 0.5 else np.array([0.0, 0.0, 1.0])
        for rise in (peg.hole_depth_m + 0.02, 0.01):
            try:
                cart.move_by(rise * out / out[2], duration_s=2.0, settle_s=0.3)
                break
            except IKError:
                continue
        slipped = np.arccos(np.clip(-T_fp[2, 2], -1.0, 1.0)) >= config.set_down_regrip_below_rad
        try:
            peg_pose()
            seen = True
        except TrackerLost:
            seen = False
        # The pivot stands the peg up as the tracker sees it; unseen, the wrist turns it upright in
        # the air as it last hung.
        pivot = config.set_down_pivot_on_table and slipped and seen
        if not slipped:
            # Back to the grasp's own command first: after the servos one finger may have let go
            # (traced, small circle seed 5: the thumb off, the two fingers pushing the standing
            # peg over as they opened). The new hang is measured, and the wrist stands it up.
            # Not for a peg that has slipped far in the fingers: closing the loose finger on it
            # turned a rectangle from 25 to 73 deg (seed 6).
            hand.set_actuators(grasp_cmd, 0.5)
            log.hand_actions += 1
            clock.sleep(0.3)
            try:
                T_fp = hang_seen()
            except TrackerLost:
                pass
            axis = cart.T_cmd()[:3, :3] @ T_fp[:3, 2]
        R_now = cart.T_cmd()[:3, :3]
        turn, tilt = _turn_to_upright(axis)
        table_z = lowest_corner_z(T_peg_table)
        # Plan around the peg as it hangs now: the spheres of the hang at the grasp reached below
        # a peg that had slipped up and over in the fingers and put every set-down pose "in the
        # table" (traced, learned triangle seed 4: the hand let go 7 cm above the table instead).
        plan_around_held_peg(T_fp)
        for f in (0.0, 0.5, 1.0) if pivot else (1.0, 0.5, 0.0):  # the pivot stands up what is left
            R = so3_exp(f * tilt * turn) @ R_now
            # Flange where the peg, hanging as T_fp, stands over its spot, lowest corner 1 cm up.
            p = T_peg_table[:3, 3] - R @ T_fp[:3, 3]
            p[2] = table_z + SET_DOWN_CLEARANCE_M - lowest_corner_z(_pose(R, np.zeros(3)) @ T_fp)
            try:
                cart.plan_to(_pose(R, p + [0.0, 0.0, 0.05]))
                cart.move_to(_pose(R, p), settle_s=0.3)
                break
            except (IKError, PlanningError):
                continue
        else:
            return  # cannot get there from here: let go where the hand is and look for it
        try:
            gap = lowest_corner_z(peg_pose()) - table_z
        except TrackerLost:
            return
        target_gap = -SET_DOWN_PIVOT_PRESS_M if pivot else SET_DOWN_GAP_M
        step = float(np.clip(target_gap - gap, -0.01, 0.02 + SET_DOWN_CLEARANCE_M))
        try:
            cart.move_by([0.0, 0.0, step], settle_s=0.3)
        except IKError:
            pass
        if pivot:
            stand_up_on_table(table_z)
            # The hand now leans as far as the peg had slipped: opened there, its fingers knocked a
            # rectangle stood up from 36 to 0 deg over again (traced, seed 6). Loosen the grip, back
            # the hand off along its own axis, and only then open it.
            loose = np.minimum(hand.commanded(), grasp_cmd - SET_DOWN_PIVOT_LOOSEN_RAD)
            hand.set_actuators(np.clip(loose, *hand.actuator_range), 0.5)
            log.hand_actions += 1
            clock.sleep(0.2)
            try:
                cart.move_by(-SET_DOWN_PIVOT_RETREAT_M * cart.T_cmd()[:3, 2], duration_s=1.0, settle_s=0.2)
            except IKError:
                pass

    def stand_up_on_table(table_z: float) -> None:
        """Turn the hand, in small steps, about the tracked peg's lowest corner (on the table) until
        the peg reads upright, keeping that corner pressed lightly on the table. The table holds
        the corner where the fingers alone would let the peg swing. Stops where the wrist cannot
        follow or the tracker loses the peg."""
        for _ in range(SET_DOWN_PIVOT_MAX_STEPS):
            try:
                T_peg = peg_pose()
            except TrackerLost:
                return
            turn, tilt = _turn_to_upright(T_peg[:3, 2])
            if tilt < SET_DOWN_PIVOT_DONE_RAD:
                return
            c = lowest_corner(T_peg)
            R = so3_exp(min(SET_DOWN_PIVOT_STEP_RAD, tilt) * turn)
            T = cart.T_cmd()
            p = c + R @ (T[:3, 3] - c)
            p[2] += float(np.clip(table_z - SET_DOWN_PIVOT_PRESS_M - c[2], -0.002, 0.002))
            try:
                cart.move_to(_pose(R @ T[:3, :3], p), duration_s=SET_DOWN_PIVOT_STEP_S, settle_s=0.1)
            except IKError:
                return

    def put_down_and_look(T_peg_table: NDArray[np.float64],
                          err: Exception | None) -> tuple[NDArray[np.float64], str, bool]:
        """The tracker lost the peg, sees it where only a drop could have put it, sees it turned in
        the fingers, or the spiral ran out of time (err None): set it down where it last stood on
        the table (a spot known to be free), let go, rise and detect it afresh. Returns its pose,
        how it was let go (for the reason a trial ends with) and whether it was detected on the
        table (else it is where the tracker sees it, standing still); raises (err, or
        TrackerLost) if it is not found."""
        log.phase("recover", clock.now())
        held = getattr(tracker, "is_carried", lambda _n: False)(peg.peg_name)
        T_fp, let_go = T_flange_peg_held, "unseen in the hand"
        if T_fp is None and held:
            # Lost in the lift, before its hang was seen: set it down as a grasp holds it. Opened
            # where it was, the hand dropped a triangle 5 cm onto its side (traced, learned seed 4).
            T_fp = _nominal_hang(peg.height_m)
        if held and isinstance(err, TrackerLost):
            # Lost in the hand: the tracker's last pose of it (carried with the hand since) is how
            # it hung then, and a slip may have turned it since the lift (traced, learned rectangle
            # seed 7: lost 0.6 s after slipping to 25 deg; set down as it hung at the lift, it was
            # let go 30 deg off upright and fell over).
            last = tracker.get_poses().get(peg.peg_name)
            T_last = None if last is None else np.linalg.inv(flange_seen()) @ last.T_world_obj
            if T_last is not None and _plausible_hang(T_last, peg.height_m):
                T_fp = T_last
                let_go = f"unseen in the hand, last seen {_tilt_deg(last.T_world_obj):.0f} deg from upright"
        if held and isinstance(err, (PegDropped, TrackerLost)):
            tracker.carry(peg.peg_name, None)  # not in the hand (or not seen there): free
            held = False
        if not isinstance(err, TrackerLost):
            try:  # still seen in the hand: set it down as it hangs now (it may have turned)
                T_fp = hang_seen()
                let_go = f"held {_tilt_deg(flange_seen() @ T_fp):.0f} deg from upright as the tracker saw it"
            except TrackerLost:
                pass
        if T_fp is not None and not isinstance(err, PegDropped):
            set_down(T_fp, T_peg_table)
        hand.set_actuators(openhand.OPEN_COMMAND, SET_DOWN_OPEN_S)
        log.hand_actions += 1
        if held:
            tracker.carry(peg.peg_name, None)  # let go: it no longer moves with the hand
        clock.sleep(0.5)
        planner.scene.tool_spheres = list(base_spheres)
        for rise in (0.08, 0.04, 0.0):  # clear of the peg, as far as the arm reaches from here
            try:
                cart.move_by([0.0, 0.0, rise], settle_s=0.3)
                break
            except IKError:
                continue
        names = [peg.peg_name]
        hole_state = tracker.get_poses().get(peg.hole_name)
        if hole_state is None or hole_state.lost:
            names.append(peg.hole_name)
        found = _redetect(tracker, names)
        if not found.get(peg.hole_name, True):
            raise TrackerLost(f"{peg.hole_name!r} not found after setting the peg down") from err
        if not found[peg.peg_name]:
            # Only what stands on the table is detected; a peg let go over the hole stays on its
            # top face (traced, learned rectangle 6 and triangle 9), where the tracker still sees it.
            T_seen = _standing_still(tracker, peg.peg_name, clock)
            if T_seen is None:
                after = f" (set down after: {err})" if err is not None else f" (set down after {spiral_end})"
                raise TrackerLost(f"{peg.peg_name!r} not found after setting it down{after}") from err
            return T_seen, let_go, False
        return peg_pose(), let_go, True

    T_table = T_spot = T_peg0  # where to grasp the peg; where it last stood on the table
    spiral_end = "a spiral timeout"  # how the last spiral ended unseated (put_down_and_look's messages)
    while True:
        err: Exception | None = None
        try:
            out = attempt(T_table)
            if out.seated_by_tracker or recoveries >= config.recoveries or deadline - clock.now() < RETRY_MIN_S:
                return out
            # The spiral ran out of time with time to spare: a fresh grasp often goes in.
            spiral_end = "a let-go in the hole" if out.reason == "lost_in_hole" else "a spiral timeout"
        except (TrackerLost, PegDropped, GraspSlipped) as e:
            if recoveries >= config.recoveries:
                raise
            err = e
        recoveries += 1
        T_table, let_go, on_table = put_down_and_look(T_spot, err)
        if on_table:
            T_spot = T_table
        tilt = _tilt_deg(T_table)
        if tilt > MAX_GRASPABLE_TILT_DEG:
            # Grasping from above along pi_1 needs the peg standing; trying anyway only spends the
            # task's time (traced: triangle seed 0 spent 30 s grasping at a peg on its side).
            raise InsertionAborted(f"the peg fell over when let go ({let_go}, after {type(err).__name__ if err else spiral_end}): "
                                   f"it lies tilted {tilt:.0f} deg, and the hand grasps only a standing peg") from err


def _plan_above_hole(cart: CartesianArm, goal: NDArray[np.float64], T_hole: NDArray[np.float64],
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
        T = _pose(R @ goal[:3, :3], axis + R @ (goal[:3, 3] - axis))
        for extra in (0.0, 0.015, 0.03):
            try:
                cart.plan_to(_pose(T[:3, :3], T[:3, 3] + [0.0, 0.0, extra]))
                return
            except (IKError, PlanningError) as err:
                first_error = first_error or err
                if isinstance(err, IKError):
                    break  # a higher goal does not bring a joint limit nearer
    raise first_error


NOMINAL_HANG_M = 0.12  # flange to the top of a peg held as grasped (the fixed fallback)


def _nominal_hang(height_m: float) -> NDArray[np.float64]:
    """The flange-frame pose of a peg hanging upright as grasped (the fixed fallback)."""
    return _translate(0.0, 0.0, NOMINAL_HANG_M + height_m) @ np.diag([1.0, -1.0, -1.0, 1.0])


def _plausible_hang(T_flange_peg: NDArray[np.float64], height_m: float) -> bool:
    """A tracked peg pose in the flange frame that a grasp can give (upright within 30 deg, its
    top 5-20 cm below the flange, its axis within 3 cm of the flange's)."""
    top = (T_flange_peg @ [0.0, 0.0, height_m, 1.0])[:3]
    upright = -T_flange_peg[2, 2] > np.cos(np.radians(30.0))  # flange z points down
    return bool(upright and 0.05 < top[2] < 0.20 and np.hypot(top[0], top[1]) < 0.03)


def _rescan_own_turn(tracker: PoseTracker, name: str, clock: Clock) -> float:
    """Let a tracker that can (own_turn_scan_applies: a held peg's poorly seen own turn, the pear's
    yaw, or a held prism that agrees poorly with the depth) look for that turn afresh, with the
    hand still for RESCAN_STILL_S first: the turn it found (rad), 0 if none."""
    applies = getattr(tracker, "own_turn_scan_applies", None)
    if applies is None or not applies(name):
        return 0.0
    clock.sleep(RESCAN_STILL_S)
    return tracker.rescan_own_turn(name)


def _look_for_own_turn(ctx: ServoContext, tracker: PoseTracker, name: str, views_deg: tuple[float, ...]) -> None:
    """Where the held peg's own-turn scan (just made, with the hand where it is) did not pin the
    turn down (last_own_turn_sure), turn the wrist to each of views_deg in turn (deg about the
    vertical, from where it is) and scan again there, until one does; then turn back. The view
    decides how well the depth fixes a near-round outline's yaw: traced, learned pear seeds 9 and
    10 held 4.5 and 4.2 deg off, with flat scan curves where they hung, and sharp ones 60 deg of
    wrist away either way (the scans there took -2 and -4 deg: 0.8 and 0.6 deg off after)."""
    applies = getattr(tracker, "own_turn_scan_applies", None)
    if not views_deg or applies is None or not applies(name) or getattr(tracker, "last_own_turn_sure", True):
        return  # nothing to look for, or no way to tell
    T0 = ctx.arm.T_cmd()
    for view in views_deg:
        T = T0.copy()
        T[:3, :3] = rot_z(np.radians(view))[:3, :3] @ T0[:3, :3]
        try:
            ctx.arm.move_to(T, duration_s=max(0.5, np.radians(abs(view)) / ALIGN_YAW_RATE_RAD_S), settle_s=0.3)
        except IKError:
            continue  # the wrist cannot turn that far: the next view
        ctx.log.arm_steps += 1
        _rescan_own_turn(tracker, name, ctx.clock)
        if getattr(tracker, "last_own_turn_sure", True):
            break
    turned = rotation_angle_rad(T0[:3, :3], ctx.arm.T_cmd()[:3, :3])
    ctx.arm.move_to(T0, duration_s=max(0.5, turned / ALIGN_YAW_RATE_RAD_S), settle_s=0.3)


def _redetect(tracker: PoseTracker, names: list[str], near: dict | None = None) -> dict[str, bool]:
    """Detect the named objects afresh where they stand (a tracker without re-detection keeps
    its state), each within near's radius of its point if given: whether each was found."""
    reinitialize = getattr(tracker, "reinitialize", None)
    if reinitialize is None:
        return {n: True for n in names}
    found = reinitialize(names, near=near)
    return {n: bool(found.get(n, False)) for n in names}


def _standing_still(tracker: PoseTracker, name: str, clock: Clock) -> NDArray[np.float64] | None:
    """The tracked pose of a free object that reads standing (within MAX_GRASPABLE_TILT_DEG) and
    still (within STILL_M over STILL_S), or None (lost, lying, or still moving)."""
    try:
        T0 = poses_or_raise(tracker, name)[0]
        clock.sleep(STILL_S)
        T1 = poses_or_raise(tracker, name)[0]
    except TrackerLost:
        return None
    if np.linalg.norm(T1[:3, 3] - T0[:3, 3]) > STILL_M or _tilt_deg(T1) > MAX_GRASPABLE_TILT_DEG:
        return None
    return T1


def _turn_to_upright(axis: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """The unit world axis and the angle (rad) of the turn that takes axis to the vertical."""
    turn = np.cross(axis, [0.0, 0.0, 1.0])
    angle = float(np.arctan2(np.linalg.norm(turn), axis[2]))
    return turn / max(float(np.linalg.norm(turn)), 1e-12), angle


def _tilt_deg(T_world_peg: NDArray[np.float64]) -> float:
    """How far the peg's axis leans from the vertical, in degrees."""
    return float(np.degrees(np.arccos(np.clip(T_world_peg[2, 2], -1.0, 1.0))))


def _align_yaw(ctx: ServoContext, symmetry: int, tol_rad: float = np.radians(0.3)) -> None:
    """Turn the flange about the vertical until the tracked peg yaw matches the hole's."""
    for _ in range(4):
        T_peg, T_hole = ctx.poses()
        e = yaw_error_rad(T_peg[:3, :3], T_hole[:3, :3], symmetry)
        if abs(e) < tol_rad:
            return
        T = ctx.arm.T_cmd()
        T[:3, :3] = rot_z(-e)[:3, :3] @ T[:3, :3]
        try:
            ctx.arm.move_to(T, duration_s=max(0.5, abs(e) / ALIGN_YAW_RATE_RAD_S), settle_s=0.3)
        except IKError:
            return  # the wrist cannot turn further: the spiral's yaw servo takes what is left
        ctx.log.arm_steps += 1


def _translate(x: float, y: float, z: float) -> NDArray[np.float64]:
    T = np.eye(4)
    T[:3, 3] = [x, y, z]
    return T


def _pose(R: NDArray[np.float64], p) -> NDArray[np.float64]:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.asarray(p, dtype=float)
    return T
