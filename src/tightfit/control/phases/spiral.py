"""The coordinated spiral until the tracker sees the peg seated (Algorithm 1, line 12), and the
let-go of a peg held deep in the hole."""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tightfit.control.phases.align import rescan_own_turn
from tightfit.control.phases.common import InsertionRun, tilt_deg
from tightfit.control.servo import spiral_insertion
from tightfit.control.tracking import poses_or_raise
from tightfit.errors import Outcome
from tightfit.geometry.insertion import fits_any_yaw, yaw_error_rad
from tightfit.robot import openhand


def let_go_in_hole(run: InsertionRun, T_hole_floor: NDArray[np.float64] | None = None) -> bool:
    """At a spiral timeout: the fingers can hold a peg deep in the hole against a wall; let go, it
    drops in. Seated so, the hand stays open (closed again, the fingers drew a seated rectangle
    12 mm back out: traced, learned seed 2); else they grip it again for the recovery (False).
    T_hole_floor (world): where the tracker starts again once the peg has had lost_drop_s to fall
    (a peg it lost in the hole)."""
    cfg, tracker, clock, peg = run.config.spiral, run.tracker, run.clock, run.peg
    run.log.phase("let_go", clock.now())
    tracker.carry(peg.peg_name, None)
    run.hand.set_actuators(openhand.OPEN_COMMAND, cfg.let_go_open_s)
    run.log.hand_actions += 1
    start_again = getattr(tracker, "initialize", None)  # a tracker without it stays lost
    if T_hole_floor is not None and start_again is not None:
        clock.sleep(cfg.lost_drop_s)
        start_again({peg.peg_name: T_hole_floor})
    t_end, seated_since = clock.now() + cfg.let_go_wait_s, None
    while clock.now() < t_end:
        clock.sleep(cfg.let_go_look_s)
        T_peg, T_hole = poses_or_raise(tracker, peg.peg_name, peg.hole_name)
        T_hp = np.linalg.inv(T_hole) @ T_peg
        if (T_hp[2, 3] <= cfg.seated_sure_m and np.hypot(*T_hp[:2, 3]) < cfg.let_go_inside_m
                and tilt_deg(T_hp) < cfg.let_go_upright_deg):
            seated_since = clock.now() if seated_since is None else seated_since
            if clock.now() - seated_since >= cfg.let_go_hold_s:
                return True
        else:
            seated_since = None
    run.hand.set_actuators(run.grasp_cmd, 1.0)
    run.log.hand_actions += 1
    tracker.carry(peg.peg_name, run.flange_seen)
    return False


def spiral(run: InsertionRun) -> Outcome:
    """Spiral the peg in: SEATED, SPIRAL_TIMEOUT, or LOST_IN_HOLE (the tracker lost it deep in
    the hole, and let go there it was not seen seated)."""
    cfg, tracker, clock, peg = run.config.spiral, run.tracker, run.clock, run.peg
    lost_in_hole = False

    def let_go_lost_in_hole(T_hole_peg: NDArray[np.float64]) -> bool:
        # The spiral's lost_inside: the peg, last read (hole frame) deep in the hole, moved down to its floor.
        nonlocal lost_in_hole
        lost_in_hole = True
        T_hole = poses_or_raise(tracker, peg.hole_name)[0]
        T_floor = T_hole_peg.copy()
        T_floor[:3, 3] = 0.0
        return let_go_in_hole(run, T_hole @ T_floor)

    run.log.phase("spiral", clock.now())
    any_yaw = fits_any_yaw(run.symmetry)
    timeout = min(cfg.timeout_s, run.deadline_s - cfg.deadline_margin_s - clock.now())
    seated = spiral_insertion(
        run.ctx, cfg, timeout,
        max_hover_s=cfg.max_hover_round_s if any_yaw else cfg.max_hover_s,
        yaw_search_rad=0.0 if any_yaw else cfg.yaw_search_rad,
        jam_wiggle_rad=0.0 if any_yaw else cfg.jam_wiggle_rad,
        yaw_error=(lambda T_peg, T_hole: yaw_error_rad(T_peg[:3, :3], T_hole[:3, :3], run.symmetry))
        if cfg.yaw_servo else None,
        grip_command=run.grasp_cmd, grip_point_peg=np.array([0.0, 0.0, run.grip_height_m]),
        rescan=lambda: rescan_own_turn(tracker, peg.peg_name, clock, run.config.align),
        let_go=lambda: let_go_in_hole(run), lost_inside=let_go_lost_in_hole)
    run.log.phase("done", clock.now())
    if seated:
        return Outcome.SEATED
    # A peg lost deep in the hole, let go and not seen seated there, ended the spiral early: no timeout.
    return Outcome.LOST_IN_HOLE if lost_in_hole else Outcome.SPIRAL_TIMEOUT
