"""Recovery: a peg lost, dropped, slipped in the fingers or not in after the spiral's time is set
down where it last stood on the table (a spot known to be free), let go and detected afresh, so
that Algorithm 1 can start over from a fresh grasp."""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tightfit.control.phases.common import (
    InsertionRun,
    nominal_hang,
    plausible_hang,
    pose,
    redetect,
    tilt_deg,
    turn_to_upright,
)
from tightfit.control.planning import PlanningError
from tightfit.control.servo import PegDropped
from tightfit.control.tracking import TrackerLost, poses_or_raise
from tightfit.perception.se3 import so3_exp
from tightfit.robot import openhand
from tightfit.robot.wam import IKError


def set_down(run: InsertionRun, T_fp: NDArray[np.float64], T_peg_table: NDArray[np.float64]) -> None:
    """Carry the peg, hanging as T_fp, back to where it stood, upright and just above the table.

    Up first: a peg still in or on the hole jammed there when the hand moved off sideways, and
    was pulled from the fingers (traced, rectangle seed 0). A peg let go leaning, as it hangs
    after a slip, falls over (6 of 17 failed learned trials): the flange turns it upright, as far
    as the wrist reaches; a peg slipped far off the palm axis instead goes down as it hangs and is
    stood up about its corner on the table (stand_up_on_table). The arm misses its target by
    centimetres, so the last stretch down is measured on the tracked peg."""
    cfg, cart, hand, clock, log, peg = run.config.recovery, run.cart, run.hand, run.clock, run.log, run.peg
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
    slipped = np.arccos(np.clip(-T_fp[2, 2], -1.0, 1.0)) >= cfg.regrip_below_rad
    try:
        run.peg_pose()
        seen = True
    except TrackerLost:
        seen = False
    # The pivot stands the peg up as the tracker sees it; unseen, the wrist turns it upright in
    # the air as it last hung.
    pivot = cfg.pivot_on_table and slipped and seen
    if not slipped:
        # Back to the grasp's own command first: after the servos one finger may have let go
        # (traced, small circle seed 5: the thumb off, the two fingers pushing the standing
        # peg over as they opened). The new hang is measured, and the wrist stands it up.
        # Not for a peg that has slipped far in the fingers: closing the loose finger on it
        # turned a rectangle from 25 to 73 deg (seed 6).
        hand.set_actuators(run.grasp_cmd, 0.5)
        log.hand_actions += 1
        clock.sleep(0.3)
        try:
            T_fp = run.hang_seen()
        except TrackerLost:
            pass
        axis = cart.T_cmd()[:3, :3] @ T_fp[:3, 2]
    R_now = cart.T_cmd()[:3, :3]
    turn, tilt = turn_to_upright(axis)
    table_z = run.lowest_corner_z(T_peg_table)
    # Plan around the peg as it hangs now: the spheres of the hang at the grasp reached below
    # a peg that had slipped up and over in the fingers and put every set-down pose "in the
    # table" (traced, learned triangle seed 4: the hand let go 7 cm above the table instead).
    run.plan_around_held_peg(T_fp)
    for f in (0.0, 0.5, 1.0) if pivot else (1.0, 0.5, 0.0):  # the pivot stands up what is left
        R = so3_exp(f * tilt * turn) @ R_now
        # Flange where the peg, hanging as T_fp, stands over its spot, lowest corner 1 cm up.
        p = T_peg_table[:3, 3] - R @ T_fp[:3, 3]
        p[2] = table_z + cfg.clearance_m - run.lowest_corner_z(pose(R, np.zeros(3)) @ T_fp)
        try:
            cart.plan_to(pose(R, p + [0.0, 0.0, 0.05]))
            cart.move_to(pose(R, p), settle_s=0.3)
            break
        except (IKError, PlanningError):
            continue
    else:
        return  # cannot get there from here: let go where the hand is and look for it
    try:
        gap = run.lowest_corner_z(run.peg_pose()) - table_z
    except TrackerLost:
        return
    target_gap = -cfg.pivot_press_m if pivot else cfg.gap_m
    step = float(np.clip(target_gap - gap, -0.01, 0.02 + cfg.clearance_m))
    try:
        cart.move_by([0.0, 0.0, step], settle_s=0.3)
    except IKError:
        pass
    if pivot:
        stand_up_on_table(run, table_z)
        # The hand now leans as far as the peg had slipped: opened there, its fingers knocked a
        # rectangle stood up from 36 to 0 deg over again (traced, seed 6). Loosen the grip, back
        # the hand off along its own axis, and only then open it.
        loose = np.minimum(hand.commanded(), run.grasp_cmd - cfg.pivot_loosen_rad)
        hand.set_actuators(np.clip(loose, *hand.actuator_range), 0.5)
        log.hand_actions += 1
        clock.sleep(0.2)
        try:
            cart.move_by(-cfg.pivot_retreat_m * cart.T_cmd()[:3, 2], duration_s=1.0, settle_s=0.2)
        except IKError:
            pass


def stand_up_on_table(run: InsertionRun, table_z: float) -> None:
    """Turn the hand, in small steps, about the tracked peg's lowest corner (on the table) until
    the peg reads upright, keeping that corner pressed lightly on the table. The table holds the
    corner where the fingers alone would let the peg swing. Stops where the wrist cannot follow
    or the tracker loses the peg."""
    cfg, cart = run.config.recovery, run.cart
    for _ in range(cfg.pivot_max_steps):
        try:
            T_peg = run.peg_pose()
        except TrackerLost:
            return
        turn, tilt = turn_to_upright(T_peg[:3, 2])
        if tilt < cfg.pivot_done_rad:
            return
        c = run.lowest_corner(T_peg)
        R = so3_exp(min(cfg.pivot_step_rad, tilt) * turn)
        T = cart.T_cmd()
        p = c + R @ (T[:3, 3] - c)
        p[2] += float(np.clip(table_z - cfg.pivot_press_m - c[2], -0.002, 0.002))
        try:
            cart.move_to(pose(R @ T[:3, :3], p), duration_s=cfg.pivot_step_s, settle_s=0.1)
        except IKError:
            return


def standing_still(run: InsertionRun) -> NDArray[np.float64] | None:
    """The tracked pose of the free peg if it reads standing (within grasp.max_tilt_deg) and
    still (within recovery.still_m over recovery.still_s), or None (lost, lying, or moving)."""
    cfg, name = run.config.recovery, run.peg.peg_name
    try:
        T0 = poses_or_raise(run.tracker, name)[0]
        run.clock.sleep(cfg.still_s)
        T1 = poses_or_raise(run.tracker, name)[0]
    except TrackerLost:
        return None
    if np.linalg.norm(T1[:3, 3] - T0[:3, 3]) > cfg.still_m or tilt_deg(T1) > run.config.grasp.max_tilt_deg:
        return None
    return T1


def put_down_and_look(run: InsertionRun, T_peg_table: NDArray[np.float64],
                      err: Exception | None) -> tuple[NDArray[np.float64], str, bool]:
    """The tracker lost the peg, sees it where only a drop could have put it, sees it turned in
    the fingers, or the spiral ran out of time (err None): set it down where it last stood on the
    table (a spot known to be free), let go, rise and detect it afresh. Returns its pose, how it
    was let go (for the reason a trial ends with) and whether it was detected on the table (else
    it is where the tracker sees it, standing still); raises (err, or TrackerLost) if it is not found."""
    cfg, cart, hand, clock, log, peg, tracker = (run.config.recovery, run.cart, run.hand, run.clock, run.log,
                                                 run.peg, run.tracker)
    log.phase("recover", clock.now())
    held = getattr(tracker, "is_carried", lambda _n: False)(peg.peg_name)
    T_fp, let_go = run.T_flange_peg_held, "unseen in the hand"
    if T_fp is None and held:
        # Lost in the lift, before its hang was seen: set it down as a grasp holds it. Opened
        # where it was, the hand dropped a triangle 5 cm onto its side (traced, learned seed 4).
        T_fp = nominal_hang(peg.height_m)
    if held and isinstance(err, TrackerLost):
        # Lost in the hand: the tracker's last pose of it (carried with the hand since) is how it
        # hung then, and a slip may have turned it since the lift (traced, learned rectangle seed
        # 7: lost 0.6 s after slipping to 25 deg; set down as it hung at the lift, it was let go
        # 30 deg off upright and fell over).
        last = tracker.get_poses().get(peg.peg_name)
        T_last = None if last is None else np.linalg.inv(run.flange_seen()) @ last.T_world_obj
        if T_last is not None and plausible_hang(T_last, peg.height_m):
            T_fp = T_last
            let_go = f"unseen in the hand, last seen {tilt_deg(last.T_world_obj):.0f} deg from upright"
    if held and isinstance(err, (PegDropped, TrackerLost)):
        tracker.carry(peg.peg_name, None)  # not in the hand (or not seen there): free
        held = False
    if not isinstance(err, TrackerLost):
        try:  # still seen in the hand: set it down as it hangs now (it may have turned)
            T_fp = run.hang_seen()
            let_go = f"held {tilt_deg(run.flange_seen() @ T_fp):.0f} deg from upright as the tracker saw it"
        except TrackerLost:
            pass
    if T_fp is not None and not isinstance(err, PegDropped):
        set_down(run, T_fp, T_peg_table)
    hand.set_actuators(openhand.OPEN_COMMAND, cfg.open_s)
    log.hand_actions += 1
    if held:
        tracker.carry(peg.peg_name, None)  # let go: it no longer moves with the hand
    clock.sleep(0.5)
    run.planner.scene.tool_spheres = list(run.base_spheres)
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
    found = redetect(tracker, names)
    if not found.get(peg.hole_name, True):
        raise TrackerLost(f"{peg.hole_name!r} not found after setting the peg down") from err
    if not found[peg.peg_name]:
        # Only what stands on the table is detected; a peg let go over the hole stays on its top
        # face (traced, learned rectangle 6 and triangle 9), where the tracker still sees it.
        T_seen = standing_still(run)
        if T_seen is None:
            after = f" (set down after: {err})" if err is not None else f" (set down after {run.spiral_end})"
            raise TrackerLost(f"{peg.peg_name!r} not found after setting it down{after}") from err
        return T_seen, let_go, False
    return run.peg_pose(), let_go, True
