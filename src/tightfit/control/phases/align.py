"""In-hand alignment: the wrist matches the hole's yaw, the hand tilts the peg by beta0 for the
edge insertion and later turns it upright to within beta_f (Algorithm 2), and a tracker that
can looks afresh for a held peg's poorly seen own turn."""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tightfit.control.config import AlignConfig
from tightfit.control.phases.common import InsertionRun
from tightfit.control.servo import ServoContext, rotation_servo
from tightfit.control.tracking import PoseTracker
from tightfit.geometry.insertion import start_angle_rad, yaw_error_rad
from tightfit.perception.se3 import rotation_angle_rad
from tightfit.robot.interfaces import Clock
from tightfit.robot.wam import IKError, rot_z


def align_yaw(ctx: ServoContext, symmetry: int, cfg: AlignConfig) -> None:
    """Turn the flange about the vertical until the tracked peg yaw matches the hole's."""
    for _ in range(4):
        T_peg, T_hole = ctx.poses()
        e = yaw_error_rad(T_peg[:3, :3], T_hole[:3, :3], symmetry)
        if abs(e) < cfg.yaw_tol_rad:
            return
        T = ctx.arm.T_cmd()
        T[:3, :3] = rot_z(-e)[:3, :3] @ T[:3, :3]
        try:
            ctx.arm.move_to(T, duration_s=max(0.5, abs(e) / cfg.yaw_rate_rad_s), settle_s=0.3)
        except IKError:
            return  # the wrist cannot turn further: the spiral's yaw servo takes what is left
        ctx.log.arm_steps += 1


def rescan_own_turn(tracker: PoseTracker, name: str, clock: Clock, cfg: AlignConfig) -> float:
    """Let a tracker that can (own_turn_scan_applies: a held peg's poorly seen own turn, the pear's
    yaw, or a held prism that agrees poorly with the depth) look for that turn afresh, with the
    hand still for cfg.rescan_still_s first: the turn it found (rad), 0 if none."""
    applies = getattr(tracker, "own_turn_scan_applies", None)
    if applies is None or not applies(name):
        return 0.0
    clock.sleep(cfg.rescan_still_s)
    return tracker.rescan_own_turn(name)


def look_for_own_turn(ctx: ServoContext, tracker: PoseTracker, name: str, cfg: AlignConfig) -> None:
    """Where the held peg's own-turn scan (just made, with the hand where it is) did not pin the
    turn down (last_own_turn_sure), turn the wrist to each of cfg.own_turn_views_deg in turn (deg
    about the vertical, from where it is) and scan again there, until one does; then turn back.
    The view decides how well the depth fixes a near-round outline's yaw: traced, learned pear
    seeds 9 and 10 held 4.5 and 4.2 deg off, with flat scan curves where they hung, and sharp ones
    60 deg of wrist away either way (the scans there took -2 and -4 deg: 0.8 and 0.6 deg off after)."""
    views_deg = cfg.own_turn_views_deg
    applies = getattr(tracker, "own_turn_scan_applies", None)
    if not views_deg or applies is None or not applies(name) or getattr(tracker, "last_own_turn_sure", True):
        return  # nothing to look for, or no way to tell
    T0 = ctx.arm.T_cmd()
    for view in views_deg:
        T = T0.copy()
        T[:3, :3] = rot_z(np.radians(view))[:3, :3] @ T0[:3, :3]
        try:
            ctx.arm.move_to(T, duration_s=max(0.5, np.radians(abs(view)) / cfg.yaw_rate_rad_s), settle_s=0.3)
        except IKError:
            continue  # the wrist cannot turn that far: the next view
        ctx.log.arm_steps += 1
        rescan_own_turn(tracker, name, ctx.clock, cfg)
        if getattr(tracker, "last_own_turn_sure", True):
            break
    turned = rotation_angle_rad(T0[:3, :3], ctx.arm.T_cmd()[:3, :3])
    ctx.arm.move_to(T0, duration_s=max(0.5, turned / cfg.yaw_rate_rad_s), settle_s=0.3)


def settle_in_hand(run: InsertionRun) -> None:
    """After the lift: the closing fingers may have turned the peg; let the tracker look for its
    own turn, then match the hole's yaw high above everything while the peg is upright (the hand
    cannot turn it about the vertical, and a large wrist turn later would sweep it around)."""
    cfg = run.config.align
    rescan_own_turn(run.tracker, run.peg.peg_name, run.clock, cfg)
    look_for_own_turn(run.ctx, run.tracker, run.peg.peg_name, cfg)
    run.log.phase("align_yaw", run.clock.now())
    align_yaw(run.ctx, run.symmetry, cfg)


def beta0_rad(run: InsertionRun) -> float:
    """The start angle used: the configured one, or beta0_scale of the paper's atan(d_o / 2h)."""
    cfg = run.config.align
    return cfg.beta0_rad if cfg.beta0_rad is not None else cfg.beta0_scale * start_angle_rad(run.d_o, run.grip_height_m)


def tilt_to_beta0(run: InsertionRun) -> float:
    """Algorithm 2 with theta = beta0: tilt the peg along pi_1 by beta0 from the hole's axis. Returns beta0."""
    cfg = run.config.align
    beta = beta0_rad(run)
    run.log.phase("rotate_beta0", run.clock.now())

    def tilted(T_peg: NDArray[np.float64], T_hole: NDArray[np.float64]) -> NDArray[np.float64]:
        pi1 = T_peg[:3, :2] @ run.frame.pi_1
        pi1 = pi1 - (pi1 @ T_hole[:3, 2]) * T_hole[:3, 2]
        pi1 /= np.linalg.norm(pi1)
        return np.cos(beta) * T_hole[:3, 2] + np.sin(beta) * pi1

    rotation_servo(run.ctx, tilted, cfg.tol_rad, max_actions=cfg.max_actions)
    return beta


def rotate_upright(run: InsertionRun) -> None:
    """Algorithm 2 with theta = beta_f: with the edge pressed into the hole (delta_c), turn the
    peg upright; where it jams, the arm rises a little so the fingers can turn it (bounded, the
    edge must stay below the rim). Then the wrist matches the yaw again, and once more after a
    tracker's look at the held peg's own turn."""
    cfg = run.config.align
    run.log.phase("rotate_beta_f", run.clock.now())
    eased_m = 0.0

    def ease_push() -> None:
        nonlocal eased_m
        if eased_m < cfg.max_ease_m:
            try:
                run.cart.move_by([0.0, 0.0, cfg.ease_step_m], block=False)
            except IKError:  # at a wrist limit: the hold alone must do
                eased_m = cfg.max_ease_m
                return
            eased_m += cfg.ease_step_m

    rotation_servo(run.ctx, lambda T_peg, T_hole: T_hole[:3, 2], cfg.beta_f_rad,
                   max_actions=cfg.max_actions, relieve=ease_push)
    align_yaw(run.ctx, run.symmetry, cfg)
    if rescan_own_turn(run.tracker, run.peg.peg_name, run.clock, cfg):  # and the turns in the hand since
        align_yaw(run.ctx, run.symmetry, cfg)
