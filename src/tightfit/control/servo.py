"""The visual servo loops: within-hand rotation (Alg. 2), arm translation (Alg. 3), spiral.

All three read poses from the tracker only, command the hand in tendon space and the arm
through CartesianArm (nominal model), and count what they do in an EventLog.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from tightfit.control.cartesian import CartesianArm
from tightfit.control.config import SpiralConfig
from tightfit.control.hand_policy import HandPolicy
from tightfit.control.tracking import PoseTracker, TrackerLost, poses_or_raise
from tightfit.errors import Outcome, TrialFailure
from tightfit.robot import openhand
from tightfit.robot.interfaces import Clock, Hand
from tightfit.robot.wam import IKError, rot_z


# A grip point further than this from the palm axis is out of the fingers' reach
BETWEEN_FINGERS_M = 0.03


class PegDropped(TrialFailure):
    """The tracker sees the peg somewhere it can only be if the hand let it go."""
    outcome = Outcome.DROP


class GraspSlipped(TrialFailure):
    """The peg is still in the hand but has turned in it so far that it cannot go in (a corner
    caught on the rim while the hand rotated it): set it down and grasp it again."""
    outcome = Outcome.SLIPPED


@dataclass
class EventLog:
    """What a trial did, for the results table: phases with their times, and hand actions."""

    hand_actions: int = 0
    arm_steps: int = 0
    planning_s: float = 0.0  # motion planning time (wall), every call to the planner
    phases: list[tuple[str, float]] = field(default_factory=list)  # (name, start time s)

    def phase(self, name: str, t: float) -> None:
        self.phases.append((name, float(t)))


@dataclass
class ServoContext:
    """Everything a servo loop uses: robot interfaces, tracker, policy, object names, frames."""

    arm: CartesianArm
    hand: Hand
    clock: Clock
    tracker: PoseTracker
    policy: HandPolicy
    peg: str
    hole: str
    T_peg_M: NDArray[np.float64]  # manipulation frame in the peg frame
    hole_depth_m: float
    log: EventLog = field(default_factory=EventLog)
    # The outline fits the hole at any yaw (a circle): the tracker's yaw of it is arbitrary and
    # drifts, and M (an edge point along pi_1) would circle the axis with it. Its yaw is then
    # taken from the hand instead: pi_1 points along the flange's x, as the grasp set it.
    any_yaw: bool = False

    def poses(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        T_peg, T_hole = poses_or_raise(self.tracker, self.peg, self.hole)
        if self.any_yaw:
            T_peg = yaw_from_direction(T_peg, self.T_peg_M[:3, 0], self.R_world_palm()[:, 0])
        return T_peg, T_hole

    def T_world_flange_seen(self) -> NDArray[np.float64]:
        # Where the encoders and the nominal model put the flange (the controller's own knowledge).
        return self.arm.kin.fk(np.asarray(self.arm.arm.joint_positions()))

    def R_world_palm(self) -> NDArray[np.float64]:
        # The palm frame is the flange frame turned by nothing (openhand: palm z = flange z).
        return self.T_world_flange_seen()[:3, :3]


def yaw_from_direction(T_world_peg: NDArray[np.float64], axis_peg: NDArray[np.float64],
                       direction_world: NDArray[np.float64]) -> NDArray[np.float64]:
    """The same pose turned about its own z so that axis_peg (a peg-frame direction in its xy
    plane) points along direction_world as nearly as the peg's z allows."""
    z = T_world_peg[:3, 2]
    a = direction_world - (direction_world @ z) * z
    if np.linalg.norm(a) < 1e-6:
        return T_world_peg  # direction along the axis: no yaw to take from it
    a /= np.linalg.norm(a)
    u = np.array([axis_peg[0], axis_peg[1], 0.0]) / np.hypot(axis_peg[0], axis_peg[1])
    R_target = np.column_stack([a, np.cross(z, a), z])
    R_local = np.column_stack([u, np.cross([0.0, 0.0, 1.0], u), [0.0, 0.0, 1.0]])
    T = T_world_peg.copy()
    T[:3, :3] = R_target @ R_local.T
    return T


def tilt_error(z_peg: NDArray[np.float64], z_target: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation vector (world) that turns the peg's axis onto the target axis (no yaw part)."""
    axis = np.cross(z_peg, z_target)
    s, c = np.linalg.norm(axis), float(np.clip(z_peg @ z_target, -1.0, 1.0))
    if s < 1e-12:
        return np.zeros(3)
    return axis / s * np.arctan2(s, c)


def rotation_servo(ctx: ServoContext, z_target: Callable[[NDArray, NDArray], NDArray], tol_rad: float,
                   max_actions: int = 60, gain_per_s: float = 2.0, max_rate_rad_s: float = 0.35,
                   action_s: float = 0.1, stall_actions: int = 5, min_follow: float = 0.15,
                   resume_rad: float = np.radians(0.5), max_hold_s: float = 2.0,
                   relieve: Callable[[], None] | None = None) -> float:
    """Algorithm 2: turn the peg in the hand until its axis is within tol of z_target(T_peg, T_hole).

    Each iteration reads the tracker, maps the tilt error into the palm frame, asks the hand
    policy for a tendon velocity and applies it for action_s (one hand action). Returns the
    final error (rad).

    The hand turns the peg only while it follows: after stall_actions actions in a row in which
    the tracked error shrank by less than min_follow of the commanded turn, the hand holds its
    tendons still. Turning on winds the command up in the fingers' compliance, and traced, it
    then snapped the peg 20-40 deg out of the grasp (a rectangle jammed on the hole's edge for
    3 s), or turned it on through upright while the tracker lagged behind (pear). While it holds,
    relieve() (if given; e.g. the arm easing its push) is called once per action; it turns again
    once the error has shrunk by resume_rad, and gives up after max_hold_s of holding in all.
    """
    err, prev_err, commanded = np.inf, None, 0.0
    unfollowed, held_s, err_held = 0, 0.0, None
    for _ in range(max_actions):
        T_peg, T_hole = ctx.poses()
        w_world = tilt_error(T_peg[:3, 2], z_target(T_peg, T_hole))
        err = float(np.linalg.norm(w_world))
        if err <= tol_rad:
            break
        if err_held is not None and err < err_held - resume_rad:
            err_held, unfollowed = None, 0  # it follows again (the jam let go): turn on
        elif prev_err is not None and err_held is None:
            unfollowed = 0 if prev_err - err > min_follow * commanded else unfollowed + 1
        prev_err = err
        if unfollowed >= stall_actions:
            if held_s >= max_hold_s:
                break
            err_held = err if err_held is None else err_held
            held_s += action_s
            if relieve is not None:
                relieve()
            ctx.clock.sleep(action_s)
            continue
        w_palm = ctx.R_world_palm().T @ w_world
        rate = gain_per_s * w_palm[:2]
        n = np.linalg.norm(rate)
        if n > max_rate_rad_s:
            rate *= max_rate_rad_s / n
        commanded = float(np.linalg.norm(rate)) * action_s
        ctx.hand.actuate(ctx.policy.predict(rate), duration_s=action_s)
        ctx.log.hand_actions += 1
    return err


def manipulation_point(ctx: ServoContext, T_peg: NDArray[np.float64]) -> NDArray[np.float64]:
    return (T_peg @ ctx.T_peg_M)[:3, 3]


def translation_servo(ctx: ServoContext, target_in_hole: NDArray[np.float64], delta_c_m: float,
                      gamma_m: float, sigma_m: float, max_steps: int = 200, step_s: float = 0.15,
                      max_lag_m: float = float("inf")) -> float:
    """Algorithm 3: step the arm by sigma toward putting M over the target, down when within gamma.

    target_in_hole is a point in the hole frame (its top-surface centre is (0, 0, depth)); the
    loop ends when M is delta_c above the target's height. Returns M's final height above it.
    It also ends where the peg stops following the arm down (the tracked M lags the commanded
    descent by more than max_lag): it rests on the rim, and every further step down only tilts
    it in the fingers (traced: a rectangle whose edge met the top face went from 10 to 27 deg
    and slipped).
    """
    dz = np.inf
    z_start, descended = None, 0.0
    for _ in range(max_steps):
        T_peg, T_hole = ctx.poses()
        p_M = manipulation_point(ctx, T_peg)
        target = (T_hole @ np.append(target_in_hole, 1.0))[:3]
        dz = float(p_M[2] - target[2])
        if dz <= delta_c_m:
            break
        if z_start is not None and descended - (z_start - p_M[2]) > max_lag_m:
            break
        e = p_M[:2] - target[:2]
        if np.all(np.abs(e) <= gamma_m):
            step = np.array([0.0, 0.0, -min(sigma_m, dz - delta_c_m + 1e-4)])
            z_start = p_M[2] if z_start is None else z_start
            descended -= step[2]
        else:
            step = np.array([*(-np.sign(e) * np.minimum(np.abs(e), sigma_m) * (np.abs(e) > gamma_m)), 0.0])
        ctx.arm.move_by(step, duration_s=step_s, settle_s=0.05)
        ctx.log.arm_steps += 1
    return dz


def spiral_insertion(ctx: ServoContext, cfg: SpiralConfig, timeout_s: float, *,
                     max_hover_s: float | None = None, yaw_search_rad: float | None = None,
                     jam_wiggle_rad: float | None = None,
                     yaw_error: Callable[[NDArray, NDArray], float] | None = None,
                     grip_command: NDArray | None = None, grip_point_peg: NDArray | None = None,
                     rescan: Callable[[], float] | None = None, let_go: Callable[[], bool] | None = None,
                     lost_inside: Callable[[NDArray], bool] | None = None) -> bool:
    """Coordinated spiral: the hand traces a roll/pitch circle while the arm slowly descends.

    Every setting is a field of cfg (named below without the prefix); max_hover_s, yaw_search_rad
    and jam_wiggle_rad, if given, replace cfg's (the caller narrows them for an outline). The
    hooks: yaw_error(T_peg, T_hole) (None: no yaw servo), grip_command, grip_point_peg, rescan,
    let_go and lost_inside, as described below.

    The arm also keeps the peg's axis over the hole's centre (a proportional step on the
    tracked xy error each action), since the compliant arm drifts as contact forces change.
    The arm only goes down while the peg follows: the commanded descent may run at most
    max_preload ahead of the tracked one (through the arm's compliance that is a bounded push,
    instead of an ever-growing one that would pop the peg out of the fingers).
    On the rim it pushes only once the peg reads centred and upright (else it hovers, at most
    max_hover_s in all); a peg that has entered but tilts past backout_tilt or stops going in
    for stall_s is pulled back to the rim, straightened and tried again; the hand pulls only as
    far as the peg follows (a jammed peg that stays put would slide out of the fingers).
    Once the peg has entered, the hole walls align it: the arm stops centring it and the hand
    stops servoing its tilt while it reads within upright_inside_above of upright (inf: at any
    tilt; a tracker's degree of tilt error, servoed to, wedged pegs at 0.25 mm).
    Ends when the tracker sees the peg within seated_tol of full depth, inside the hole (within
    inside_xy of its axis, inside_tilt of upright), for seated_hold_s (True), or on timeout.
    seated_sure_m (inf: off): a peg read seated but not within this of full depth is pushed on
    while it still goes deeper: it ends once it reads within seated_sure, or has gone no deeper
    (by 0.1 mm) for seated_still_s, or seated_max_extra_s after it first read seated. The
    evaluator's bound is the controller's seated_tol, and a tracker a tenth of a millimetre off
    ended a peg still sliding in at 24.0 of 25 mm (traced, learned pear seed 8: not seated).
    The hand's upright servo
    keeps each finger's command within max_grip_offset of grip_command (if given), so that no
    finger is wound off the peg.
    An outline that fits at one yaw only (yaw_error given) is also searched for by touch in yaw:
    after yaw_search_after_s of pushing on the rim without entering, the yaw servo's target
    swings about the tracked alignment, out to +-yaw_search_rad over yaw_search_period_s (the
    tracker cannot always see a near-round outline's yaw in the fingers: traced, pear seeds 1
    and 8 sat on the rim 6-9 deg off for 100 s). The swing stands still once the peg reads
    yaw_search_in deep.
    resume_when_straight: a back-out that began tilted ends, and the push resumes, as soon as the
    peg reads upright (within hover_tilt) while still in the hole; else it pulls on to the rim
    (traced, rectangle seed 4: straightened to 0.4 deg 3 mm in, pulled out, and on the rim it
    turned 18 deg in yaw and slipped). hover_when_tilted: a peg on the rim tilted past
    backout_tilt hovers (and straightens) for up to another max_hover_s once that is spent.
    hover_yaw_rad: a peg on the rim whose tracked yaw is off the servo's target by more than this
    hovers while the wrist turns it, on a max_hover_s budget of its own: pressed on the rim it does
    not follow the wrist (traced, oracle rectangle seed 3: 3.5-4.4 deg off for 100 s).
    rescan: called (with the hand still, it blocks) after every rescan_every_s of pushing on the
    rim without going in; it lets the tracker look afresh for a yaw that it holds (the pear's, in
    the fingers) and returns the turn it found (rad, 0 if none). A found turn restarts the yaw
    search's clock: the yaw is read again, the swing need not search it (traced, learned pear
    seed 4: the rim turned the held peg 4.9 deg in 20 s of spiral, unseen, until the search's
    swing tipped it out of the fingers).
    jam_wiggle_rad: a peg in the hole that has gone no deeper (by half a millimetre) for
    jam_wiggle_after_s has its yaw target wiggled by +-jam_wiggle_rad (a sine over
    jam_wiggle_period_s) until it goes deeper again: a tracker's few tenths of a degree of yaw
    error are as much as a tight outline's hole allows (the pear's 0.25 mm hole admits 0.44 deg),
    and the yaw servo holds the peg at that error, wedged (traced, learned pear seed 10: 90 s at
    6 mm deep, 0.4-0.7 deg off, read 0.2). Only with yaw_error.
    coarse_xy_m: a peg on the rim read off the axis by more than this hovers (and is centred) even
    once max_hover_s is spent, on a max_coarse_hover_s budget of its own: the budget is there for
    a tracker that cannot resolve hover_xy, not for one that reads the peg clearly off (traced,
    learned rectangle seed 3 with the pixel-aligned polish: pushed on the rim 0.5 mm off, read
    0.5 mm off, for 25 s, until it slipped in the fingers).
    Raises GraspSlipped when the peg, not in the hole, stays tilted past slipped_tilt for
    slipped_s: it has turned in the fingers (traced: a rectangle's corner caught on the rim
    snapped it to 25-35 deg), and the hand's small tilt range cannot bring it back.
    Raises PegDropped (GraspSlipped while it is still within BETWEEN_FINGERS_M of the palm axis)
    when the tracked grip_point_peg (where the fingers hold the peg, peg frame; default its
    origin), in the flange frame (the encoders' and nominal model's), has moved more than
    left_hand_m in each of left_hand_windows windows of left_hand_s in a row: the peg no longer
    moves with the hand (traced, learned rectangle seed 6: it stayed on the hole's top face
    while the centring steps took the hand 35 cm away from it over 80 s, until the timeout). A
    single jump in the fingers is no such drift (oracle rectangle seed 0: 20 mm in a second, then
    held there, and inserted).
    descend_inside_m_s (None: descend_m_s): the arm's descent rate once the peg reads descend_inside_in
    deep in the hole (and is not backing out); the push stays bounded by max_preload either way. A peg
    in the hole slides as fast as the arm takes it down (traced, learned triangle seed 0: the last 25 mm
    in 6.5 s at 4 mm/s), and on the rim a faster descent would only reach the preload sooner.
    lost_inside (None: off): where the tracker loses the peg within lost_inside_within_s of a reading
    at least let_go_in_m inside the hole, within lost_inside_xy of its axis and lost_inside_tilt of
    upright, the spiral returns lost_inside(that reading, hole frame) instead of raising TrackerLost.
    Deep in the hole the peg is mostly hidden, behind the fingers too: traced, learned rectangle 9 at
    e16f3c7 read 16.4 mm in, 1.5 mm off the axis, then slid 4-9 mm sideways in the tracker's estimate
    (0.2 mm in truth) over 0.7 s, and was lost 17 mm in, still sliding in. 5 mm in, 0.25 mm of
    clearance admits 3 deg of lean.
    let_go (None: never): at the timeout, where the peg reads at least let_go_in_m inside the
    hole, the spiral returns let_go(): it opens the hand and returns True where the peg, let go,
    reads seated, else it closes the hand on the peg again (False). The fingers can hold a peg
    deep in the hole against a wall: let go, it drops in (traced, learned rectangle seed 2: held
    17.7 mm in, 0.1-0.2 mm off the axis, it crept 1.5 mm in 60 s until the timeout; let go there,
    it fell to the floor in 1.5 s). Not sooner: a peg let go and not seated is gripped again, and
    the fingers closing on a peg stuck in the hole drew it back out, up to 25 mm (traced, oracle
    large circle seed 4, let go after 1 s of going no deeper: a spiral timeout, 64.9 s before).
    """
    # The settings by name (cfg's fields; max_hover_s, yaw_search_rad and jam_wiggle_rad as the
    # caller narrows them for the outline, e.g. a circle has no yaw to search).
    max_hover_s = cfg.max_hover_s if max_hover_s is None else max_hover_s
    yaw_search_rad = cfg.yaw_search_rad if yaw_search_rad is None else yaw_search_rad
    jam_wiggle_rad = cfg.jam_wiggle_rad if jam_wiggle_rad is None else jam_wiggle_rad
    seated_tol_m, amplitude_rad, period_s, descend_m_s = cfg.seated_tol_m, cfg.amplitude_rad, cfg.period_s, cfg.descend_m_s
    action_s, centring_gain, max_centring_step_m = cfg.action_s, cfg.centring_gain, cfg.max_centring_step_m
    upright_gain_per_s, max_preload_m, hover_xy_m = cfg.upright_gain_per_s, cfg.max_preload_m, cfg.hover_xy_m
    hover_tilt_rad, entered_m, backout_tilt_rad = cfg.hover_tilt_rad, cfg.entered_m, cfg.backout_tilt_rad
    stall_s, upright_inside_above_rad = cfg.stall_s, cfg.upright_inside_above_rad
    yaw_gain, max_yaw_step_rad, max_yaw_turn_rad = cfg.yaw_gain, cfg.max_yaw_step_rad, cfg.max_yaw_turn_rad
    seated_hold_s, inside_xy_m, inside_tilt_rad = cfg.seated_hold_s, cfg.inside_xy_m, cfg.inside_tilt_rad
    slipped_tilt_rad, slipped_s = cfg.slipped_tilt_rad, cfg.slipped_s
    yaw_search_after_s, yaw_search_period_s, yaw_search_in_m = (cfg.yaw_search_after_s, cfg.yaw_search_period_s,
                                                               cfg.yaw_search_in_m)
    resume_when_straight, hover_when_tilted = cfg.resume_when_straight, cfg.hover_when_tilted
    max_grip_offset_rad, hover_yaw_rad, rescan_every_s = cfg.max_grip_offset_rad, cfg.hover_yaw_rad, cfg.rescan_every_s
    jam_wiggle_after_s, jam_wiggle_period_s = cfg.jam_wiggle_after_s, cfg.jam_wiggle_period_s
    coarse_xy_m, max_coarse_hover_s = cfg.coarse_xy_m, cfg.max_coarse_hover_s
    seated_sure_m, seated_still_s, seated_max_extra_s = cfg.seated_sure_m, cfg.seated_still_s, cfg.seated_max_extra_s
    left_hand_m, left_hand_s, left_hand_windows = cfg.left_hand_m, cfg.left_hand_s, cfg.left_hand_windows
    let_go_in_m = cfg.let_go_in_m
    descend_inside_m_s, descend_inside_in_m = cfg.descend_inside_m_s, cfg.descend_inside_in_m
    lost_inside_xy_m, lost_inside_tilt_rad = cfg.lost_inside_xy_m, cfg.lost_inside_tilt_rad
    lost_inside_within_s = cfg.lost_inside_within_s

    def yaw_swing(pushed_s: float) -> float:
        # The yaw search's offset from the tracked alignment after pushed_s of pushing on the rim.
        ts = max(0.0, pushed_s - yaw_search_after_s)
        return yaw_search_rad * min(1.0, ts / yaw_search_period_s) * np.sin(2 * np.pi * ts / yaw_search_period_s)

    t0 = ctx.clock.now()
    T_peg0, _ = ctx.poses()
    grip_peg = np.append(np.zeros(3) if grip_point_peg is None else np.asarray(grip_point_peg, dtype=float), 1.0)

    def grip_in_flange(T_peg: NDArray) -> NDArray:
        return (np.linalg.inv(ctx.T_world_flange_seen()) @ T_peg @ grip_peg)[:3]

    grip_ref, grip_ref_t, drifting = grip_in_flange(T_peg0), t0, 0
    commanded_descent = 0.0
    depth0 = None
    entered, backing_out, hovered_s, best_depth, t_best = False, False, 0.0, np.inf, t0
    deepest, t_deeper = np.inf, t0  # the deepest reading since the peg entered, and when it was reached
    tilted_hover_s = 0.0
    coarse_hover_s = 0.0
    yaw_hover_s = 0.0
    yaw_turned = 0.0
    pushed_s = 0.0  # time spent pushing on the rim, not yet well in (the yaw search's clock)
    rescan_at_s = rescan_every_s  # the pushed_s of the next rescan
    low_since = None
    seat_best, t_seat_best = np.inf, t0  # the deepest reading since it first read seated, and when
    tilted_since = None
    backout_t0, backout_depth0, backout_rise, backout_tilt0 = None, 0.0, 0.0, 0.0
    base = np.asarray(ctx.hand.commanded(), dtype=float)
    lo, hi = ctx.hand.actuator_range
    px, py = openhand.ROTATION_PATTERNS["x"], openhand.ROTATION_PATTERNS["y"]
    last_inside = None  # (time, hole-frame pose) of the last reading deep inside the hole (lost_inside)
    while ctx.clock.now() - t0 < timeout_s:
        try:
            T_peg, T_hole = ctx.poses()
        except TrackerLost:
            if lost_inside is None or last_inside is None or ctx.clock.now() - last_inside[0] > lost_inside_within_s:
                raise
            return lost_inside(last_inside[1])
        T_hole_peg = np.linalg.inv(T_hole) @ T_peg
        depth = float(T_hole_peg[2, 3])  # peg bottom above the hole floor
        if (ctx.hole_depth_m - depth >= let_go_in_m and np.hypot(*T_hole_peg[:2, 3]) < lost_inside_xy_m
                and T_hole_peg[2, 2] > np.cos(lost_inside_tilt_rad)):
            last_inside = (ctx.clock.now(), T_hole_peg.copy())
        if np.isfinite(left_hand_m) and ctx.clock.now() - grip_ref_t >= left_hand_s:
            grip = grip_in_flange(T_peg)
            drifting = drifting + 1 if np.linalg.norm(grip - grip_ref) > left_hand_m else 0
            grip_ref, grip_ref_t = grip, ctx.clock.now()
            if drifting >= left_hand_windows:
                what = (f"the peg no longer moves with the hand: where the fingers held it, it has moved more than "
                        f"{left_hand_m * 1e3:.0f} mm in the hand every {left_hand_s:.0f} s for "
                        f"{left_hand_windows * left_hand_s:.0f} s")
                # Still between the fingers, it is set down as it hangs (oracle triangle seed 3, let go
                # where it was, fell over); out of them, there is nothing in the hand to set down.
                if np.hypot(grip[0], grip[1]) < BETWEEN_FINGERS_M:
                    raise GraspSlipped(what)
                raise PegDropped(what)
        # Decide on a reading that holds for seated_hold_s (a tracker's single-frame glitch must
        # neither end a good trial early nor call a peg going in "dropped"); push on meanwhile.
        seating = False  # read seated, and pushed on (seated_sure_m): no back-out now
        if depth > seated_tol_m:
            low_since = None
        else:
            now = ctx.clock.now()
            if low_since is None:
                low_since, seat_best, t_seat_best = now, depth, now
            elif depth < seat_best - 0.0001:
                seat_best, t_seat_best = depth, now  # still sliding in (seated_sure_m)
            if now - low_since >= seated_hold_s:
                # Seated only inside the hole and upright: a dropped peg on the table is "low" too.
                # A peg that low within inside_xy of the axis can only be in the hole (the hole's
                # block fills the space around it), so the bound is generous for tracking error.
                inside = np.hypot(*T_hole_peg[:2, 3]) < inside_xy_m and T_hole_peg[2, 2] > np.cos(inside_tilt_rad)
                if not (inside and depth > -0.002):
                    raise PegDropped(f"peg seen {depth * 1e3:.0f} mm below the floor level, "
                                     f"{np.hypot(*T_hole_peg[:2, 3]) * 1e3:.0f} mm from the hole axis, "
                                     f"tilted {np.degrees(np.arccos(np.clip(T_hole_peg[2, 2], -1, 1))):.1f} deg")
                if (depth <= seated_sure_m or now - t_seat_best >= seated_still_s
                        or now - low_since >= seated_hold_s + seated_max_extra_s):
                    return True
                seating = True
        depth0 = depth if depth0 is None else depth0
        # Push down only when the peg is over the hole and upright; while it is off by more
        # than the clearance (or tilted) and still on the rim, hover just above so the arm can
        # slide it across. Once it has entered, the hole holds it centred: keep pushing (an
        # xy reading near the threshold must not lift a peg that is going in), unless it has
        # tilted so far that it can only wedge: then back out to the rim and straighten it.
        xy_err = float(np.hypot(*T_hole_peg[:2, 3]))
        tilt = float(np.arccos(np.clip(T_peg[:3, 2] @ T_hole[:3, 2], -1.0, 1.0)))
        now = ctx.clock.now()
        if entered or tilt < slipped_tilt_rad:
            tilted_since = None
        elif tilted_since is None:
            tilted_since = now
        elif now - tilted_since >= slipped_s:
            raise GraspSlipped(f"peg tilted {np.degrees(tilt):.0f} deg in the hand for {slipped_s:.0f} s")
        if not entered and depth < ctx.hole_depth_m - entered_m:
            entered, best_depth, t_best = True, depth, now
            deepest, t_deeper = depth, now
        if entered and depth < best_depth - 0.0005:
            best_depth, t_best = depth, now  # still going in
        if entered and depth < deepest - 0.0005:
            deepest, t_deeper = depth, now
        if entered and not backing_out and not seating and (tilt > backout_tilt_rad or now - t_best > stall_s):
            backing_out = True  # tilted into a wedge, or jammed: pull out to the rim and retry
            backout_t0, backout_depth0, backout_rise, backout_tilt0 = now, depth, 0.0, tilt
        if (resume_when_straight and backing_out and backout_tilt0 > hover_tilt_rad
                and tilt < hover_tilt_rad and depth < ctx.hole_depth_m - entered_m):
            backing_out, t_best, best_depth = False, now, depth  # straightened in the hole: push on
        if backing_out and now - backout_t0 > stall_s and depth - backout_depth0 < 0.001:
            backing_out, t_best, best_depth = False, now, depth  # stuck fast: push and spiral again
        if depth > ctx.hole_depth_m:
            entered = backing_out = False  # out (again): straighten and centre before pushing
        # A tracker that cannot resolve hover_xy keeps reading "off centre": after max_hover_s
        # of hovering in all, stop trusting the reading and let the spiral search by touch.
        # A tilt past backout_tilt is no fine reading to distrust: pushing it snapped a peg on
        # the rim from 4 to 14 deg in the fingers (traced, rectangle seed 0), so it hovers on, on a
        # budget of its own (a hand that cannot straighten it hovered a trial away: rectangle 1).
        tilted_hover = hover_when_tilted and not entered and tilt > backout_tilt_rad and tilted_hover_s < max_hover_s
        hover = not entered and (xy_err > hover_xy_m or tilt > hover_tilt_rad) and hovered_s < max_hover_s
        if tilted_hover and not hover:
            tilted_hover_s += action_s
        coarse_hover = not entered and xy_err > coarse_xy_m and coarse_hover_s < max_coarse_hover_s
        if coarse_hover and not (hover or tilted_hover):
            coarse_hover_s += action_s
        hover = hover or tilted_hover or coarse_hover
        if yaw_error is not None and np.isfinite(hover_yaw_rad):
            yaw_off = yaw_error(T_peg, T_hole) - yaw_swing(pushed_s)
            if not hover and not entered and abs(yaw_off) > hover_yaw_rad and yaw_hover_s < max_hover_s:
                hover = True
                yaw_hover_s += action_s
        if hover or backing_out:
            hovered_s += action_s
            # Hold the peg's bottom half a millimetre above the rim (a height, not a preload:
            # a preload target would chase the peg upward while it rises with the arm).
            want_down = depth - (ctx.hole_depth_m + 0.0005)
            commanded_descent = (depth0 - depth)  # restart the preload count from here
        else:
            want_down = (depth0 - depth) + max_preload_m - commanded_descent
        # The yaw search's clock runs while the peg is not yet well in (a tracker's millimetre
        # of depth error reads a peg on the rim as "entered": that must not stop the search).
        if not hover and depth > ctx.hole_depth_m - yaw_search_in_m:
            pushed_s += action_s
        if rescan is not None and not entered and pushed_s >= rescan_at_s:
            rescan_at_s = pushed_s + rescan_every_s
            if rescan() != 0.0:
                pushed_s, rescan_at_s = 0.0, rescan_every_s
                continue  # act on the poses read afresh
        rate = descend_m_s
        if descend_inside_m_s is not None and not backing_out and depth < ctx.hole_depth_m - descend_inside_in_m:
            rate = descend_inside_m_s
        dz = float(np.clip(want_down, -rate * action_s, rate * action_s))
        if backing_out and dz < 0:
            if backout_rise - (depth - backout_depth0) > max_preload_m:
                dz = 0.0  # the peg is not coming up with the hand: do not pull further
            backout_rise -= dz
        commanded_descent += dz
        # Keep the peg upright with the hand while it goes down (the spiral rides on top).
        if not entered or backing_out or tilt > upright_inside_above_rad:
            w_palm = ctx.R_world_palm().T @ tilt_error(T_peg[:3, 2], T_hole[:3, 2])
            base = np.clip(base + ctx.policy.predict(upright_gain_per_s * w_palm[:2]) * action_s, lo, hi)
            if grip_command is not None:
                # A peg caught tilted on the rim does not turn: the servo winds on, until a finger
                # lets go of it (traced, rectangle seed 4: thumb at 0, fingers 0.7 rad past grip).
                base = np.clip(base, grip_command - max_grip_offset_rad, grip_command + max_grip_offset_rad)
        e_world = T_hole[:3, :2] @ T_hole_peg[:2, 3]
        # Inside the hole the walls hold it centred: steps on a noisy xy reading would only push
        # the peg sideways against them, and a sideways push on the hand tilts it into a wedge.
        step_xy = -centring_gain * e_world[:2] * float(not entered or backing_out)
        n = np.linalg.norm(step_xy)
        if n > max_centring_step_m:
            step_xy *= max_centring_step_m / n
        T_cmd = ctx.arm.T_cmd()
        t = ctx.clock.now() - t0
        phase = 2 * np.pi * t / period_s
        amp = amplitude_rad * min(1.0, t / period_s)  # grow the spiral out from the centre
        a = np.clip(base + amp * (np.cos(phase) * px + np.sin(phase) * py), lo, hi)
        T_cmd[:3, 3] += [step_xy[0], step_xy[1], -dz]
        if yaw_error is not None:  # keep matching the hole's yaw too (outlines that are not round)
            swing = yaw_swing(pushed_s)  # this action's swing (pushed_s has moved on since the hover read it)
            jammed_s = now - t_deeper - jam_wiggle_after_s
            if entered and jammed_s > 0.0:
                swing += jam_wiggle_rad * np.sin(2 * np.pi * jammed_s / jam_wiggle_period_s)
            yaw_step = float(np.clip(-yaw_gain * (yaw_error(T_peg, T_hole) - swing), -max_yaw_step_rad, max_yaw_step_rad))
            # A peg that slips in the fingers does not follow the wrist: bound the total turn so
            # the servo cannot wind the wrist into its joint limit.
            turn_max = max_yaw_turn_rad + yaw_search_rad
            yaw_step = float(np.clip(yaw_turned + yaw_step, -turn_max, turn_max)) - yaw_turned
            yaw_turned += yaw_step
            T_cmd[:3, :3] = rot_z(yaw_step)[:3, :3] @ T_cmd[:3, :3]
        try:
            ctx.arm.move_to(T_cmd, block=False)
        except IKError:
            # The wrist at a joint limit: the arm holds for this action and the hand's spiral goes
            # on, instead of ending the trial (a learned rectangle ended "unreachable" at 250 s on a
            # 0.68 mm IK residual; which move it was is not traced).
            commanded_descent -= dz
            if yaw_error is not None:
                yaw_turned -= yaw_step
        ctx.hand.set_actuators(a, duration_s=action_s)
        ctx.log.hand_actions += 1
    if let_go is not None:
        T_peg, T_hole = ctx.poses()
        if ctx.hole_depth_m - (np.linalg.inv(T_hole) @ T_peg)[2, 3] >= let_go_in_m:
            return let_go()
    return False
