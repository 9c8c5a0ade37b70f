"""Grasp the peg along pi_1 where the tracker sees it, check the grasp with a short lift, grasp
again over where it really stands, and lift it (Algorithm 1, line 5: system.grasp)."""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tightfit.control.phases.common import (
    InsertionAborted,
    InsertionRun,
    down_with_x,
    in_hole_mouth,
    nominal_hang,
    plausible_hang,
    pose,
    redetect,
    tilt_deg,
)
from tightfit.control.planning import PlanningError
from tightfit.control.tracking import TrackerLost, poses_or_raise
from tightfit.robot import openhand
from tightfit.robot.wam import IKError


def below_flange_m(run: InsertionRun) -> float:
    """How far below the flange the peg's top is when the fingertips close at the grasp height."""
    return openhand.flange_height_above_contacts(run.d_o) - run.config.grasp.below_top_m + run.peg.height_m


def approach_and_close(run: InsertionRun, T_peg_table: NDArray[np.float64]) -> None:
    """Open the hand, plan above the peg (the grasp along pi_1 either way round), go down, close."""
    cfg, cart, peg = run.config.grasp, run.cart, run.peg
    pi1_world = T_peg_table[:3, :2] @ run.frame.pi_1
    top = T_peg_table[:3, 3] + T_peg_table[:3, 2] * peg.height_m
    p_grasp = top + np.array([0.0, 0.0, below_flange_m(run) - peg.height_m])
    run.hand.set_actuators(openhand.OPEN_COMMAND, 0.3)
    # The other way round keeps the wrist off a joint limit where the first does not (traced: a
    # triangle at the workspace edge).
    for k, x in enumerate((pi1_world, -pi1_world)):
        R_grasp = down_with_x(x)
        try:
            cart.plan_to(pose(R_grasp, p_grasp + [0.0, 0.0, 0.08]))
            break
        except (IKError, PlanningError) as err:
            if k == 0:
                continue
            if isinstance(err, IKError) and err.residual_mm > cfg.out_of_reach_m * 1e3:
                # A peg that fell or rolled after a drop or a set-down can lie beyond the arm.
                raise InsertionAborted(f"peg out of reach where the tracker sees it, at ({p_grasp[0]:.3f}, "
                                       f"{p_grasp[1]:.3f}) m: {err}") from err
            raise
    cart.move_to(pose(R_grasp, p_grasp), settle_s=0.5, speed_m_s=cfg.speed_m_s)
    close(run)


def close(run: InsertionRun) -> None:
    run.hand.set_actuators(run.grasp_cmd, 1.0)
    run.log.hand_actions += 1
    run.clock.sleep(0.3)


def release_and_look(run: InsertionRun, rise_m: float) -> bool:
    """Open the hand, rise clear of the peg and detect it afresh on the table (the fingers around
    it are what a tracker loses it to). True if the tracker found it."""
    run.hand.set_actuators(openhand.OPEN_COMMAND, 0.5)
    run.log.hand_actions += 1
    run.cart.move_by([0.0, 0.0, rise_m], settle_s=0.3, speed_m_s=run.config.grasp.speed_m_s)
    near = {run.peg.peg_name: (run.flange_seen()[:3, 3], run.config.grasp.let_go_near_m)}
    return redetect(run.tracker, [run.peg.peg_name], near=near)[run.peg.peg_name]


def grasp(run: InsertionRun, T_peg_table: NDArray[np.float64]) -> None:
    """Close on the peg, and close again over where a check lift shows it: the arm misses its
    target by centimetres, so the first grasp is off-centre. Lift a little, see with the tracker
    where the peg sits relative to where the nominal model says the palm is, put it back down and
    grasp again over where it comes to rest (that re-aims at the peg: the arm's own error stays
    in). Raises InsertionAborted where no grasp lifts it."""
    cfg, cart, peg, tracker = run.config.grasp, run.cart, run.peg, run.tracker
    below_flange = below_flange_m(run)
    table_z = run.lowest_corner_z(T_peg_table)  # the table under the peg, as it stood there
    approach_and_close(run, T_peg_table)
    closes_after_first = cfg.regrasps + cfg.retries
    for grasp_no in range(closes_after_first + 1):
        # The last pass only checks the last close: unchecked, a rectangle's fourth grasp held it
        # 2 deg off upright and the trial ended "grasp failed" (traced, learned seed 7).
        last = grasp_no == closes_after_first
        T_before = None
        try:
            T_before = run.peg_pose()
            if last and tilt_deg(T_before) > cfg.max_tilt_deg:
                continue  # knocked over: lifted, it would be held on its side
            cart.move_by([0.0, 0.0, cfg.check_lift_m], settle_s=0.3)
            T_peg = run.peg_pose()
            moved = T_peg[:3, 3] - T_before[:3, 3]
            if min(np.linalg.norm(moved - [0.0, 0.0, cfg.check_lift_m]), np.linalg.norm(moved)) > cfg.lift_reading_tol_m:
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
                carried_up = max(0.0, run.lowest_corner_z(T_before) - table_z - cfg.lost_lift_gap_m)
                cart.move_by([0.0, 0.0, -(cfg.check_lift_m + carried_up)], settle_s=0.3)
            if not release_and_look(run, cfg.redetect_rise_m):
                raise
            approach_and_close(run, run.peg_pose())
            continue
        lifted = moved[2] > cfg.check_lift_m / 2
        if lifted and grasp_no >= cfg.regrasps:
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
            error[2] = min(error[2], cfg.max_rise_m)
        else:
            error = np.array([*(T_peg[:2, 3] - expected[:2]), -0.01])
        # Down until the peg's lowest corner is 2 mm over the table (tracked), at least the
        # lift: the closing fingers carry a peg 21-32 mm up, and let go from there a triangle
        # held 10 deg off upright fell over (oracle seed 4) and the grasps after it closed on air.
        # Its corner, not its bottom face's centre: a rectangle hangs 13-15 deg tilted after
        # the grasp, and that centre put 2 mm up pressed a corner 4-5 mm into the table, which
        # turned the peg on in the fingers (traced, learned seeds 7 and 8: to 26 deg, and over).
        lift_back = cfg.check_lift_m - 0.002  # the check lift's own way down, 2 mm short
        if lifted or in_hole_mouth(T_peg, poses_or_raise(tracker, peg.peg_name, peg.hole_name)[1], peg):
            down = max(cfg.check_lift_m, run.lowest_corner_z(T_peg) - table_z) - 0.002
            cart.move_by([0.0, 0.0, -down], settle_s=0.3)
        else:
            # Not lifted off the table: the fingers closed on air beside or over the peg. They
            # open where the check lift left them: taken back down and opened there, a finger
            # swept a small circle over (traced, learned seed 10). A peg in the hole's mouth
            # that did not rise is stuck there, the fingers slid up it: they go back down as
            # after a held grasp (opened higher up, learned rectangle 2's next grasps failed).
            down = 0.0
        p_held = run.peg_pose()[:3, 3]
        if release_and_look(run, cfg.redetect_rise_m):
            # Where the peg came to rest, against where it was seen held: the shift on release,
            # and (both readings share it) any bias the tracker had while the fingers hid it.
            error[:2] += run.peg_pose()[:2, 3] - p_held[:2]
        cart.move_by([error[0], error[1], 0.0], settle_s=0.3, speed_m_s=cfg.speed_m_s)
        # (the correction is from where the hand was lifted, not from where it let go)
        cart.move_by([0.0, 0.0, -cfg.redetect_rise_m + error[2] + down - lift_back], settle_s=0.5,
                     speed_m_s=cfg.speed_m_s)
        run.peg_pose()  # still seen before the fingers close on it (else TrackerLost: a recovery)
        close(run)
    else:
        try:
            tilt = tilt_deg(run.peg_pose())
        except TrackerLost:  # the reason below stands (a lost tracker must not start a recovery here)
            tilt = 0.0
        if tilt > cfg.max_tilt_deg:  # knocked over in the grasp: the grasps closed on air
            raise InsertionAborted(f"grasp failed: the peg fell over in the grasp (it lies tilted {tilt:.0f} deg "
                                   "as the tracker sees it), and the hand grasps only a standing peg")
        raise InsertionAborted("grasp failed: the tracker does not see the peg rise with the hand")


def lift(run: InsertionRun) -> None:
    """Lift the held peg, and from then on plan around it where the tracker sees it hang."""
    cfg, cart, tracker = run.config.grasp, run.cart, run.tracker
    # Held from here on: a tracker that can use it predicts the peg moving with the hand, as the
    # arm's encoders and its nominal model see the hand move (the controller's own knowledge).
    # Not in the check lift: a pose spoilt by the closing fingers (11-13 mm off), carried, stayed
    # off along the peg's hidden axis, and three grasps in a row read the lift wrong (traced,
    # learned rectangle seed 0 at abef4cb; carried there, seeds 0-8 inserted 5 of 8 as without).
    if hasattr(tracker, "carry"):
        tracker.carry(run.peg.peg_name, run.flange_seen)
    for fraction in (1.0, 0.6, 0.35):  # near the workspace edge the wrist may not reach a full lift
        try:
            cart.move_by([0.0, 0.0, fraction * cfg.lift_m], speed_m_s=cfg.speed_m_s)
            break
        except IKError:
            continue
    # From here on the peg hangs below the hand: the planner must keep it off the table and hole,
    # where the tracker sees it in the hand (closing fingers can lift a peg by 2-3 cm into the
    # palm; spheres at a fixed depth then reached below it and put a goal over the hole "in
    # collision").
    T_flange_peg = run.hang_seen()
    if not plausible_hang(T_flange_peg, run.peg.height_m):
        T_flange_peg = nominal_hang(run.peg.height_m)
    run.T_flange_peg_held = T_flange_peg
    run.plan_around_held_peg(T_flange_peg)


def grasp_and_lift(run: InsertionRun, T_peg_table: NDArray[np.float64]) -> None:
    run.log.phase("grasp", run.clock.now())
    run.planner.scene.tool_spheres = list(run.base_spheres)
    run.T_flange_peg_held = None
    grasp(run, T_peg_table)
    lift(run)
