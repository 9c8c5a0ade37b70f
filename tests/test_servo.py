"""The servo loops against a scripted fake world: a kinematic peg that obeys hand and arm commands.

No physics and no simulator: the fake arm moves the flange exactly as commanded plus a fixed
calibration error, the fake hand tilts the held peg in proportion to the tendon pattern, and a
fake tracker reports the resulting poses. The loops must converge anyway.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tightfit.control.cartesian import CartesianArm
from tightfit.control.hand_policy import PatternPolicy
from tightfit.control import servo
from tightfit.control.config import SpiralConfig
from tightfit.control.servo import GraspSlipped, PegDropped, ServoContext, rotation_servo, translation_servo
from tightfit.control.tracking import ObjectPose, TrackerLost
from tightfit.robot import openhand
from tightfit.robot.interfaces import Arm, Clock, Hand
from tightfit.robot.wam import IKError, WamKinematics, WamParams
from tightfit.geometry.insertion import tilt_about, yaw_error_rad
from tightfit.perception.se3 import so3_exp


# The spiral as these tests drive it: every mechanism beyond the plain spiral off unless a test
# turns it on by its SpiralConfig field (the hooks by their keywords).
BARE_SPIRAL = dict(max_hover_s=np.inf, max_yaw_turn_rad=np.radians(10.0), resume_when_straight=False,
                   hover_when_tilted=False, max_grip_offset_rad=np.inf, hover_yaw_rad=np.inf, coarse_xy_m=np.inf,
                   max_coarse_hover_s=np.inf, seated_sure_m=np.inf, left_hand_m=np.inf, let_go_in_m=np.inf,
                   descend_inside_m_s=None)
SPIRAL_HOOKS = ("yaw_error", "grip_command", "grip_point_peg", "rescan", "let_go", "lost_inside")


def spiral_insertion(ctx, seated_tol_m, timeout_s, amplitude_rad, period_s, descend_m_s, **kwargs) -> bool:
    hooks = {k: kwargs.pop(k) for k in SPIRAL_HOOKS if k in kwargs}
    cfg = SpiralConfig(**{**BARE_SPIRAL, "seated_tol_m": seated_tol_m, "amplitude_rad": amplitude_rad,
                          "period_s": period_s, "descend_m_s": descend_m_s, **kwargs})
    return servo.spiral_insertion(ctx, cfg, timeout_s, **hooks)


class FakeClock(Clock):
    def __init__(self):
        self.t = 0.0

    def now(self):
        return self.t

    def sleep(self, d):
        self.t += d


class FakeArm(Arm):
    """Goes exactly where commanded, but the world is offset from the nominal model by 15 mm."""

    ERROR_M = np.array([0.012, -0.008, -0.005])

    def __init__(self, clock):
        self.kin = WamKinematics(WamParams.nominal())
        T = np.eye(4)
        T[:3, :3] = np.diag([-1.0, 1.0, -1.0])
        T[:3, 3] = [0.55, 0.0, 0.25]
        self.q = self.kin.ik(T, q_init=np.array([0.0, 0.6, 0.0, 2.0, 0.0, 0.5, 0.0]))
        self.clock = clock

    dof = 7

    def joint_positions(self):
        return self.q.copy()

    def nominal_model(self):
        return self.kin

    def command_joint_positions(self, q_target):
        self.q = np.asarray(q_target, float)

    def execute(self, trajectory, duration_s, settle_s=0.3):
        self.q = np.asarray(trajectory, float)[-1]
        self.clock.sleep(duration_s + settle_s)

    def T_world_flange(self):
        T = self.kin.fk(self.q)
        T[:3, 3] += self.ERROR_M
        return T


class FakeHand(Hand):
    """Tilts the peg in the palm frame by K * (pattern coordinates of the command change)."""

    K = 2.5  # rad of object roll per rad of pattern offset

    def __init__(self, clock):
        self.a = openhand.grasp_command(0.045)
        self.a0 = self.a.copy()
        self.clock = clock

    n_actuators = 3
    actuator_range = (np.zeros(3), np.full(3, 2.9))

    def commanded(self):
        return self.a.copy()

    def set_actuators(self, a, duration_s=0.2):
        self.a = np.asarray(a, float)
        self.clock.sleep(duration_s)

    def R_palm_peg(self):
        d = self.a - self.a0
        px, py = openhand.ROTATION_PATTERNS["x"], openhand.ROTATION_PATTERNS["y"]
        cx, cy = d @ px / (px @ px), d @ py / (py @ py)
        return tilt_about([1, 0], self.K * cx) @ tilt_about([0, 1], self.K * cy)


class FakeWorld:
    """Peg held 120 mm below the flange; hole on the table; a tracker that reports both."""

    def __init__(self):
        self.clock = FakeClock()
        self.arm = FakeArm(self.clock)
        self.hand = FakeHand(self.clock)
        self.T_world_hole = np.eye(4)
        self.T_world_hole[:3, 3] = [0.56, 0.01, 0.01]
        self.lost = False
        self.peg_noise_m = 0.0  # the tracker's error on the peg's xy position (uniform, +-)
        self.peg_yaw_noise_rad = 0.0  # the tracker's error on the peg's yaw (a round peg's is arbitrary)
        self._rng = np.random.default_rng(0)

    def T_world_peg(self):
        T_f = self.arm.T_world_flange()
        T = np.eye(4)
        # The peg hangs below the flange, upright until the hand rolls it (in the palm frame).
        T[:3, :3] = T_f[:3, :3] @ self.hand.R_palm_peg() @ T_f[:3, :3].T
        T[:3, 3] = T_f[:3, 3] + np.array([0.0, 0.0, -0.12])
        return T

    def get_poses(self):
        t = self.clock.now()
        T_peg = self.T_world_peg()
        T_peg[:2, 3] += self._rng.uniform(-self.peg_noise_m, self.peg_noise_m, 2)
        yaw = self._rng.uniform(-self.peg_yaw_noise_rad, self.peg_yaw_noise_rad)
        T_peg[:3, :3] = T_peg[:3, :3] @ tilt_about([0.0, 0.0, 1.0], yaw) if yaw else T_peg[:3, :3]
        return {"peg": ObjectPose("peg", T_peg, 1.0, self.lost, t),
                "hole": ObjectPose("hole", self.T_world_hole, 1.0, False, t)}


def _yaw_of(T):
    return float(np.arctan2(T[1, 0], T[0, 0]))


def _translate(x, y, z):
    T = np.eye(4)
    T[:3, 3] = [x, y, z]
    return T


def _ctx(world: FakeWorld, T_peg_M=None, any_yaw: bool = False) -> ServoContext:
    return ServoContext(arm=CartesianArm(world.arm), hand=world.hand, clock=world.clock, tracker=world,
                        policy=PatternPolicy(), peg="peg", hole="hole",
                        T_peg_M=np.eye(4) if T_peg_M is None else T_peg_M, hole_depth_m=0.025, any_yaw=any_yaw)


@pytest.mark.parametrize("axis", [np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([0.6, 0.8, 0.0])])
def test_rotation_servo_reaches_a_tilt(axis) -> None:
    world = FakeWorld()
    ctx = _ctx(world)
    target = tilt_about(axis[:2], np.radians(12)) @ np.array([0.0, 0.0, 1.0])
    err = rotation_servo(ctx, lambda T_peg, T_hole: target, tol_rad=np.radians(1.0))
    assert err <= np.radians(1.0)
    assert 0 < ctx.log.hand_actions < 60
    assert np.degrees(np.arccos(world.T_world_peg()[:3, 2] @ target)) <= 1.0


def test_rotation_servo_holds_the_hand_while_the_peg_does_not_follow() -> None:
    """A jammed peg (it stays put whatever the tendons do): the hand stops winding its command up
    after a few actions, the relief is asked for, and the loop gives up after max_hold_s."""
    world = FakeWorld()
    world.hand.R_palm_peg = lambda: np.eye(3)
    ctx = _ctx(world)
    a0 = world.hand.commanded()
    target = tilt_about([1.0, 0.0], np.radians(10)) @ np.array([0.0, 0.0, 1.0])
    relieved = []
    t0 = world.clock.now()
    err = rotation_servo(ctx, lambda T_peg, T_hole: target, tol_rad=np.radians(1.0), max_actions=120,
                         stall_actions=5, max_hold_s=2.0, relieve=lambda: relieved.append(world.clock.now()))
    assert np.degrees(err) == pytest.approx(10.0, abs=0.1)
    assert ctx.log.hand_actions == 5  # five actions, none followed: then it holds
    assert len(relieved) == 20  # 2 s of holding at one relief per 0.1 s action
    assert world.clock.now() - t0 == pytest.approx(2.5, abs=0.05)
    # 5 actions of at most 0.35 rad/s for 0.1 s: the wound-up command stays small
    assert np.linalg.norm(world.hand.commanded() - a0) < 5 * 0.035 * 2.0


def test_rotation_servo_turns_on_once_the_relief_frees_the_peg() -> None:
    world = FakeWorld()
    rolling = world.hand.R_palm_peg
    relieved = []
    world.hand.R_palm_peg = lambda: rolling() if len(relieved) >= 3 else np.eye(3)
    ctx = _ctx(world)
    target = tilt_about([1.0, 0.0], np.radians(10)) @ np.array([0.0, 0.0, 1.0])
    err = rotation_servo(ctx, lambda T_peg, T_hole: target, tol_rad=np.radians(1.0), max_actions=120,
                         relieve=lambda: relieved.append(1))
    assert len(relieved) == 3
    assert err <= np.radians(1.0)


def test_translation_servo_aligns_despite_the_arm_error() -> None:
    world = FakeWorld()
    ctx = _ctx(world)
    dz = translation_servo(ctx, np.array([0.0, 0.0, 0.025]), delta_c_m=0.002, gamma_m=0.0008, sigma_m=0.002)
    p = world.T_world_peg()[:3, 3]
    top = world.T_world_hole[:3, 3] + [0, 0, 0.025]
    assert dz <= 0.002 and p[2] - top[2] == pytest.approx(dz, abs=1e-9)
    assert np.all(np.abs(p[:2] - top[:2]) <= 0.0008 + 1e-9)  # aligned to gamma, not to the model
    assert ctx.log.arm_steps > 10


def test_translation_servo_stops_where_the_peg_no_longer_follows_the_arm_down() -> None:
    """The peg rests on something 8 mm above the hole's rim (its edge on the top face): the arm
    must not keep stepping down into it (that only tilts the peg in the fingers)."""
    world = FakeWorld()
    free = world.T_world_peg
    floor = world.T_world_hole[2, 3] + 0.025 + 0.008

    def resting():
        T = free()
        T[2, 3] = max(T[2, 3], floor)
        return T

    world.T_world_peg = resting
    dz = translation_servo(_ctx(world), np.array([0.0, 0.0, 0.025]), delta_c_m=0.002, gamma_m=0.0008,
                           sigma_m=0.002, max_lag_m=0.0025)
    assert dz == pytest.approx(0.008, abs=1e-6)  # stopped on the obstacle, short of the target
    # the hand went at most the lag and one step further down than the peg could follow
    assert floor - free()[2, 3] <= 0.0025 + 0.002 + 1e-9
    # without the bound it pushes on for all its steps
    translation_servo(_ctx(world), np.array([0.0, 0.0, 0.025]), delta_c_m=0.002, gamma_m=0.0008, sigma_m=0.002)
    assert floor - free()[2, 3] > 0.05


def _caught_3mm_off_the_axis() -> FakeWorld:
    """A world whose peg stays caught 3 mm off the hole's axis, whatever the hand does."""
    world = FakeWorld()
    free = world.T_world_peg
    caught_xy = world.T_world_hole[:2, 3] + [0.003, 0.0]

    def caught():
        T = free()
        T[:2, 3] = caught_xy
        return T

    world.T_world_peg = caught
    return world


def test_round_peg_takes_its_yaw_from_the_hand() -> None:
    """A tracker's yaw of a round peg is arbitrary: M (on the rim along pi_1) must not follow it."""
    world = FakeWorld()
    world.hand.a = world.hand.a0 + 0.05 * openhand.ROTATION_PATTERNS["x"]  # tilted in the hand
    world.peg_yaw_noise_rad = np.pi
    T_peg_M = np.eye(4)
    T_peg_M[:3, 3] = [0.015, 0.0, 0.0]  # the rim point along pi_1 = the peg's x
    ctx = _ctx(world, T_peg_M, any_yaw=True)
    ms = [(ctx.poses()[0] @ T_peg_M)[:3, 3] for _ in range(20)]
    assert np.ptp(ms, axis=0).max() < 1e-9  # the same M whatever yaw the tracker reports
    flange_x = world.arm.T_world_flange()[:3, 0]
    T_true = world.T_world_peg()
    m_dir = ms[0] - T_true[:3, 3]
    assert m_dir @ flange_x > 0.0145  # M lies on the rim towards the flange's x (pi_1 at the grasp)
    assert abs(m_dir @ T_true[:3, 2]) < 1e-9  # in the bottom face
    # Without it, the same tracker sends Algorithm 3 chasing an M that circles the axis.
    dz = translation_servo(ctx, np.array([0.0, 0.0, 0.025]), delta_c_m=0.002, gamma_m=0.0008, sigma_m=0.002)
    assert dz <= 0.002
    free = _ctx(world, T_peg_M, any_yaw=False)
    assert np.ptp([(free.poses()[0] @ T_peg_M)[:3, 3] for _ in range(20)], axis=0).max() > 0.01


def test_spiral_stops_when_seated_and_times_out_otherwise() -> None:
    world = FakeWorld()
    world.T_world_hole[:3, 3] = world.T_world_peg()[:3, 3] - [0, 0, 0.0005]  # peg already at the floor
    ctx = _ctx(world)
    assert spiral_insertion(ctx, 0.001, timeout_s=5, amplitude_rad=0.02, period_s=2, descend_m_s=0.004)
    world.T_world_hole[:3, 3] -= [0, 0, 0.5]  # far below: never seated
    assert not spiral_insertion(ctx, 0.001, timeout_s=2, amplitude_rad=0.02, period_s=2, descend_m_s=0.004)
    assert world.clock.now() >= 2.0


def test_spiral_goes_down_faster_only_once_the_peg_is_well_into_the_hole() -> None:
    """A peg sliding freely into the hole seats sooner with descend_inside_m_s; on the rim, before it
    is descend_inside_in deep, it goes down at descend_m_s either way."""
    def run(descend_inside_m_s):
        world = FakeWorld()
        world.T_world_hole[:3, 3] = world.T_world_peg()[:3, 3] - [0, 0, 0.0253]  # bottom 0.3 mm over the rim
        ctx = _ctx(world)
        reached, get = {}, world.get_poses

        def watched():  # ...and the hole has a floor: the peg stops on it, the arm's push does not
            depth_in = 0.025 - (world.T_world_peg()[2, 3] - world.T_world_hole[2, 3])
            reached.setdefault(depth_in >= 0.002, world.clock.now())
            poses = get()
            poses["peg"].T_world_obj[2, 3] = max(poses["peg"].T_world_obj[2, 3], world.T_world_hole[2, 3])
            return poses

        world.get_poses = watched
        t0 = world.clock.now()
        assert spiral_insertion(ctx, 0.001, timeout_s=20, amplitude_rad=0.0, period_s=2, descend_m_s=0.004,
                                descend_inside_m_s=descend_inside_m_s)
        return reached[True] - t0, world.clock.now() - t0

    rim_slow, seated_slow = run(None)
    rim_fast, seated_fast = run(0.010)
    assert rim_fast == pytest.approx(rim_slow)  # 2.3 mm at 4 mm/s, both
    # the last 22 mm: 5.5 s at 4 mm/s against 2.2 s at 10 mm/s
    assert seated_fast < seated_slow - 2.5


@pytest.mark.parametrize("max_hover_s", [np.inf, 1.0])
def test_spiral_hovers_over_a_noisy_reading_only_for_max_hover_s(max_hover_s) -> None:
    world = FakeWorld()
    world.T_world_hole[:3, 3] = world.T_world_peg()[:3, 3] - [0, 0, 0.0253]  # bottom 0.3 mm over the rim
    world.peg_noise_m = 0.001  # the tracker cannot resolve the 0.1 mm the hover waits for
    ctx = _ctx(world)
    seated = spiral_insertion(ctx, 0.001, timeout_s=15, amplitude_rad=0.0, period_s=2, descend_m_s=0.004,
                              hover_xy_m=0.0001, max_hover_s=max_hover_s)
    depth = world.T_world_peg()[2, 3] - world.T_world_hole[2, 3]
    if np.isinf(max_hover_s):
        assert not seated and depth > 0.025  # it never pushed into the hole
    else:
        assert seated and depth < 0.001


def test_spiral_calls_a_peg_low_beside_the_hole_dropped_but_not_a_one_frame_glitch() -> None:
    world = FakeWorld()
    world.T_world_hole[:3, 3] = world.T_world_peg()[:3, 3] + [0.03, 0.0, 0.005]  # low, 3 cm aside
    with pytest.raises(PegDropped, match="30 mm from the hole axis"):
        spiral_insertion(_ctx(world), 0.001, timeout_s=5, amplitude_rad=0.0, period_s=2, descend_m_s=0.004)
    assert world.clock.now() >= 0.5  # decided on a reading that held, not on the first one

    # Over the rim, with one glitched reading 3 cm aside and far too low: the spiral goes on.
    world = FakeWorld()
    world.T_world_hole[:3, 3] = world.T_world_peg()[:3, 3] - [0, 0, 0.0253]
    calls, clean = [0], world.get_poses

    def glitchy():
        calls[0] += 1
        poses = clean()
        if calls[0] == 5:
            T = poses["peg"].T_world_obj.copy()
            T[:3, 3] += [0.03, 0.0, -0.03]
            poses["peg"] = ObjectPose("peg", T, 1.0, False, world.clock.now())
        return poses

    world.get_poses = glitchy
    assert not spiral_insertion(_ctx(world), 0.001, timeout_s=3, amplitude_rad=0.0, period_s=2, descend_m_s=0.004,
                                max_hover_s=0.0)
    assert calls[0] > 5


def test_spiral_backs_a_tilted_peg_out_of_the_hole() -> None:
    world = FakeWorld()
    world.T_world_hole[:3, 3] = world.T_world_peg()[:3, 3] - [0, 0, 0.020]  # 5 mm in
    ctx = _ctx(world)
    z0 = world.T_world_peg()[2, 3]
    R_tilted = tilt_about(np.array([1.0, 0.0]), np.radians(8.0))
    world.hand.R_palm_peg = lambda: R_tilted  # wedged: the hand cannot straighten it here
    assert not spiral_insertion(ctx, 0.001, timeout_s=3, amplitude_rad=0.0, period_s=2, descend_m_s=0.004,
                                backout_tilt_rad=np.radians(4.0))
    assert world.T_world_peg()[2, 3] - world.T_world_hole[2, 3] > 0.025  # lifted back to the rim
    assert world.T_world_peg()[2, 3] > z0


@pytest.mark.parametrize("resume", [False, True])
def test_spiral_pushes_on_once_a_backed_out_peg_is_straight_in_the_hole(resume) -> None:
    """A peg 5 mm in wedges at 8 deg; the back-out straightens it within 0.6 s. Told to resume,
    the spiral pushes it on from there (it never leaves the hole); else it pulls out to the rim."""
    world = FakeWorld()
    world.T_world_hole[:3, 3] = world.T_world_peg()[:3, 3] - [0, 0, 0.020]  # 5 mm in
    R_tilted = tilt_about(np.array([1.0, 0.0]), np.radians(8.0))
    world.hand.R_palm_peg = lambda: R_tilted if world.clock.now() < 0.6 else np.eye(3)
    clean, highest = world.get_poses, [0.0]

    def watched():
        highest[0] = max(highest[0], world.T_world_peg()[2, 3] - world.T_world_hole[2, 3])
        return clean()

    world.get_poses = watched
    seated = spiral_insertion(_ctx(world), 0.001, timeout_s=8, amplitude_rad=0.0, period_s=2, descend_m_s=0.004,
                              backout_tilt_rad=np.radians(4.0), resume_when_straight=resume)
    if resume:
        assert seated and highest[0] < 0.025
    else:
        assert highest[0] > 0.025  # pulled out above the rim


@pytest.mark.parametrize("hover_when_tilted", [False, True])
def test_spiral_does_not_push_a_peg_tilted_on_the_rim_until_its_own_hover_budget_is_spent(hover_when_tilted) -> None:
    R_tilted = tilt_about(np.array([1.0, 0.0]), np.radians(6.0))

    def depth_after(timeout_s: float) -> float:
        world = FakeWorld()
        world.T_world_hole[:3, 3] = world.T_world_peg()[:3, 3] - [0, 0, 0.0253]  # bottom 0.3 mm over the rim
        world.hand.R_palm_peg = lambda: R_tilted  # the hand cannot straighten it
        spiral_insertion(_ctx(world), 0.001, timeout_s=timeout_s, amplitude_rad=0.0, period_s=2,
                         descend_m_s=0.004, max_hover_s=1.0, backout_tilt_rad=np.radians(4.0),
                         hover_when_tilted=hover_when_tilted)
        return world.T_world_peg()[2, 3] - world.T_world_hole[2, 3]

    if hover_when_tilted:
        assert depth_after(1.8) > 0.025  # still hovering over the rim after the 1 s budget for a fine reading
        assert depth_after(4.0) < 0.025  # its own budget spent too
    else:
        assert depth_after(1.8) < 0.025  # pushed once the hover budget was spent


@pytest.mark.parametrize("bounded", [False, True])
def test_spiral_keeps_every_finger_near_its_grip_while_a_caught_peg_does_not_turn(bounded) -> None:
    """A peg caught tilted on the rim does not follow the hand: the upright servo winds on. With
    grip_command given, no finger's command leaves max_grip_offset of it (a finger wound open
    past first contact lets go); without, the thumb is wound far open."""
    world = FakeWorld()
    world.T_world_hole[:3, 3] = world.T_world_peg()[:3, 3] - [0, 0, 0.0253]  # bottom 0.3 mm over the rim
    R_tilted = tilt_about(np.array([0.0, 1.0]), np.radians(10.0))
    world.hand.R_palm_peg = lambda: R_tilted  # caught: the hand cannot straighten it
    grip = world.hand.commanded()
    seen = []
    set_actuators = world.hand.set_actuators
    world.hand.set_actuators = lambda a, duration_s=0.2: (seen.append(np.asarray(a, float)), set_actuators(a, duration_s))
    spiral_insertion(_ctx(world), 0.001, timeout_s=20.0, amplitude_rad=0.01, period_s=2, descend_m_s=0.004,
                     slipped_tilt_rad=np.pi, grip_command=grip if bounded else None, max_grip_offset_rad=0.3)
    worst = float(np.max(np.abs(np.array(seen) - grip)))
    if bounded:
        assert worst <= 0.3 + 0.01 * np.sqrt(2) + 1e-9  # the bound, plus the spiral on top (both patterns)
    else:
        assert worst > 0.5


def _on_the_rim_read_yaw_off(world: FakeWorld, bias_rad: float) -> list[float]:
    """Set world up with the peg hanging 0.3 mm over its hole's rim, turning with the wrist; it
    rests on the rim unless within 1 deg of the hole's yaw, then it goes down to the floor. The
    tracker reads its yaw off by bias_rad: the returned one-element list, which a test may change."""
    hang = world.T_world_peg
    world.T_world_hole[:3, 3] = hang()[:3, 3] - [0, 0, 0.0253]  # bottom 0.3 mm over the rim
    rim_z = world.T_world_hole[2, 3] + 0.025
    yaw0 = _yaw_of(world.arm.T_world_flange())

    def turning_with_the_wrist():
        T = hang()
        turn = np.angle(np.exp(1j * (_yaw_of(world.arm.T_world_flange()) - yaw0)))
        T[:3, :3] = so3_exp([0.0, 0.0, turn]) @ T[:3, :3]
        T[2, 3] = max(T[2, 3], rim_z if abs(_yaw_of(T)) > np.radians(1.0) else world.T_world_hole[2, 3])
        return T

    world.T_world_peg = turning_with_the_wrist
    clean = world.get_poses
    bias = [bias_rad]

    def yaw_biased():
        poses = clean()
        T = poses["peg"].T_world_obj.copy()
        T[:3, :3] = so3_exp([0.0, 0.0, bias[0]]) @ T[:3, :3]
        poses["peg"] = ObjectPose("peg", T, 1.0, False, world.clock.now())
        return poses

    world.get_poses = yaw_biased
    return bias


def _yaw_spiral(world: FakeWorld, timeout_s: float, **kwargs) -> tuple[bool, float]:
    """A spiral (no tendon pattern) with the yaw servo on a one-yaw outline: (seated, peg depth above the floor)."""
    seated = spiral_insertion(_ctx(world), 0.001, timeout_s=timeout_s, amplitude_rad=0.0, period_s=2, descend_m_s=0.004,
                              yaw_error=lambda T_peg, T_hole: yaw_error_rad(T_peg[:3, :3], T_hole[:3, :3], 1), **kwargs)
    return seated, world.T_world_peg()[2, 3] - world.T_world_hole[2, 3]


@pytest.mark.parametrize("search_rad", [0.0, np.radians(8.0)])
def test_spiral_searches_yaw_by_touch_where_the_tracker_reads_it_wrong(search_rad) -> None:
    """The tracker reads the peg's yaw 5 deg off (a near-round outline in the fingers): the yaw
    servo lines the wrong yaw up and the peg, turning with the wrist, sits on the rim. It goes in
    only within 1 deg of the hole's yaw. The yaw search swings through that; without it the
    spiral times out."""
    world = FakeWorld()
    _on_the_rim_read_yaw_off(world, np.radians(5.0))
    seated, depth = _yaw_spiral(world, 100, yaw_search_rad=search_rad)
    if search_rad:
        assert seated and depth < 0.001
    else:
        assert not seated and depth >= 0.025


def test_spiral_rescans_a_held_yaw_after_pushing_on_the_rim_and_goes_in_once_it_reads_true() -> None:
    """As above (the yaw read 5 deg off, no yaw search), but a rescan finds the tracker's yaw
    error: it is called once rescan_every_s of pushing has passed, and then the peg goes in."""
    world = FakeWorld()
    bias = _on_the_rim_read_yaw_off(world, np.radians(5.0))
    called_at = []

    def rescan():
        called_at.append(world.clock.now())
        found, bias[0] = -bias[0], 0.0
        return found

    seated, depth = _yaw_spiral(world, 100, rescan=rescan, rescan_every_s=8.0)
    assert seated and depth < 0.001
    assert len(called_at) == 1 and 7.5 <= called_at[0] < 20.0  # after ~8 s of pushing


@pytest.mark.parametrize("wiggle_rad", [0.0, np.radians(0.6)])
def test_spiral_wiggles_the_yaw_of_a_peg_wedged_in_the_hole_by_a_tracked_yaw_error(wiggle_rad) -> None:
    """The tracker reads the yaw 0.5 deg off (the learned tracker's held pear yaw): the peg goes
    6 mm into the hole and wedges there, as it goes deeper only within 0.3 deg of the hole's yaw
    (the pear's 0.25 mm hole admits 0.44). Lined up on the wrong yaw it stays wedged until the
    spiral times out; wiggled once it has gone no deeper for a while, it passes and seats."""
    world = FakeWorld()
    _on_the_rim_read_yaw_off(world, np.radians(0.5))  # free past the rim (the peg starts at yaw 0)
    world.T_world_hole[:3, :3] = so3_exp([0.0, 0.0, np.radians(0.5)])  # truly 0.5 deg off, read lined up
    rim_free = world.T_world_peg
    jam_z = world.T_world_hole[2, 3] + 0.019  # bottom 6 mm below the rim
    passed = [False]

    def wedged_unless_lined_up():
        T = rim_free()
        if not passed[0] and abs(_yaw_of(T) - np.radians(0.5)) > np.radians(0.3):
            T[2, 3] = max(T[2, 3], jam_z)
        passed[0] = passed[0] or T[2, 3] < jam_z - 1e-4  # past the wedge, lined up
        return T

    world.T_world_peg = wedged_unless_lined_up
    seated, depth = _yaw_spiral(world, 60, jam_wiggle_rad=wiggle_rad)
    if wiggle_rad:
        assert seated and depth < 0.001
    else:  # it never passes the wedge (where the spiral leaves it at the timeout varies: wedged or backed out)
        assert not seated and not passed[0] and depth > 0.019 - 0.0005


@pytest.mark.parametrize("hover_yaw_rad", [np.inf, np.radians(0.5)])
def test_spiral_turns_a_peg_off_in_yaw_above_the_rim_where_pressed_on_it_it_does_not_follow(hover_yaw_rad) -> None:
    """The peg reads (truly) 4 deg off the hole's yaw. Pressed on the rim it does not turn with the
    wrist (it slips in the fingers instead); free above the rim it does. It goes in only within
    1 deg. Hovering while the yaw is off lets the wrist turn it; pushing on, it never goes in."""
    world = FakeWorld()
    hang = world.T_world_peg
    world.T_world_hole[:3, 3] = hang()[:3, 3] - [0, 0, 0.0253]  # bottom 0.3 mm over the rim
    rim_z = world.T_world_hole[2, 3] + 0.025

    yaw0 = _yaw_of(world.arm.T_world_flange())
    state = {"offset": np.radians(4.0), "pressed_yaw": None}  # the peg's yaw from the wrist's

    def slipping_when_pressed():
        T = hang()
        wrist = np.angle(np.exp(1j * (_yaw_of(world.arm.T_world_flange()) - yaw0)))
        if T[2, 3] < rim_z:  # pressed on the rim: the peg keeps its yaw, the wrist turns past it
            if state["pressed_yaw"] is None:
                state["pressed_yaw"] = wrist + state["offset"]
            state["offset"] = state["pressed_yaw"] - wrist
        else:
            state["pressed_yaw"] = None
        T[:3, :3] = so3_exp([0.0, 0.0, wrist + state["offset"]]) @ T[:3, :3]
        T[2, 3] = max(T[2, 3], rim_z if abs(_yaw_of(T)) > np.radians(1.0) else world.T_world_hole[2, 3])
        return T

    world.T_world_peg = slipping_when_pressed
    seated = spiral_insertion(_ctx(world), 0.001, timeout_s=30, amplitude_rad=0.0, period_s=2, descend_m_s=0.004,
                              yaw_error=lambda T_peg, T_hole: yaw_error_rad(T_peg[:3, :3], T_hole[:3, :3], 1),
                              max_hover_s=10.0, hover_yaw_rad=hover_yaw_rad)
    depth = world.T_world_peg()[2, 3] - world.T_world_hole[2, 3]
    if np.isfinite(hover_yaw_rad):
        assert seated and depth < 0.001
    else:
        assert not seated and depth >= 0.025
        assert abs(_yaw_of(world.T_world_peg())) > np.radians(3.0)  # still off: it never followed


def test_spiral_ends_when_the_peg_no_longer_moves_with_the_hand() -> None:
    """A peg caught on the top face 3 mm off the axis stays put while the centring steps take the
    hand on: once it has moved in the hand by left_hand_m in each of 3 windows of left_hand_s, the
    spiral raises PegDropped (GraspSlipped while it is still between the fingers). A peg that
    jumps once by 20 mm in the fingers and is held there (oracle rectangle seed 0, traced) does
    not end it."""
    kwargs = dict(amplitude_rad=0.0, period_s=2, descend_m_s=0.004, max_hover_s=0.0,
                  grip_point_peg=np.array([0.0, 0.0, 0.05]), left_hand_m=0.004, left_hand_s=2.0)
    world = _caught_3mm_off_the_axis()
    with pytest.raises(PegDropped, match="no longer moves with the hand"):
        spiral_insertion(_ctx(world), 0.001, timeout_s=60, **{**kwargs, "left_hand_s": 3.0})
    assert 9.0 <= world.clock.now() < 12.0  # three windows of 3 s: the hand 45 mm off, out of the fingers

    world = FakeWorld()
    world.T_world_hole[:3, 3] = world.T_world_peg()[:3, 3] - [0.0, 0.0, 0.125]  # 10 cm over the rim
    held = world.T_world_peg

    def sliding():  # slides along the fingers at 2.5 mm/s, still between them after 6 s
        T = held()
        T[:3, 3] += [0.0025 * world.clock.now(), 0.0, 0.0]
        return T

    world.T_world_peg = sliding
    with pytest.raises(GraspSlipped, match="no longer moves with the hand"):
        spiral_insertion(_ctx(world), 0.001, timeout_s=60, **kwargs)
    assert 6.0 <= world.clock.now() < 8.0  # three windows of 2 s

    world = FakeWorld()
    world.T_world_hole[:3, 3] = world.T_world_peg()[:3, 3] - [0.0, 0.0, 0.125]  # 10 cm over the rim
    held = world.T_world_peg

    def jumped():  # slid 20 mm across the fingers at 1 s, held there since
        T = held()
        T[:3, 3] += [0.02, 0.0, 0.0] if world.clock.now() > 1.0 else 0.0
        return T

    world.T_world_peg = jumped
    assert not spiral_insertion(_ctx(world), 0.001, timeout_s=12, **kwargs)  # goes on down, no raise


def test_spiral_gives_up_on_a_peg_turned_far_in_the_fingers_but_not_on_a_passing_tilt() -> None:
    world = FakeWorld()
    world.T_world_hole[:3, 3] = world.T_world_peg()[:3, 3] - [0, 0, 0.035]  # 1 cm over the rim
    R_turned = tilt_about(np.array([1.0, 0.0]), np.radians(30.0))
    world.hand.R_palm_peg = lambda: R_turned  # a corner caught on the rim turned it in the hand
    with pytest.raises(GraspSlipped, match="tilted 30 deg"):
        spiral_insertion(_ctx(world), 0.001, timeout_s=20, amplitude_rad=0.0, period_s=2, descend_m_s=0.004)
    assert 3.0 <= world.clock.now() < 5.0  # decided once the tilt held for slipped_s

    world = FakeWorld()
    world.T_world_hole[:3, 3] = world.T_world_peg()[:3, 3] - [0, 0, 0.035]

    def passing():  # turned for 1 s, then back
        t = world.clock.now()
        return R_turned if 0.5 < t < 1.5 else np.eye(3)

    world.hand.R_palm_peg = passing
    assert not spiral_insertion(_ctx(world), 0.001, timeout_s=6, amplitude_rad=0.0, period_s=2, descend_m_s=0.004,
                                max_hover_s=0.0)


def test_lost_tracker_ends_the_loop_with_a_reason() -> None:
    world = FakeWorld()
    world.lost = True
    with pytest.raises(TrackerLost, match="peg"):
        rotation_servo(_ctx(world), lambda a, b: np.array([0, 0, 1.0]), tol_rad=0.01)


def test_plan_to_first_rises_out_of_a_start_the_planner_calls_in_collision() -> None:
    """After a loss inside the hole the held peg's spheres start in the hole's block: the arm
    rises straight up until the planner accepts the start, then plans."""
    from tightfit.control.planning import Box, JointPlanner, PlanningScene

    world = FakeWorld()
    T0 = world.arm.kin.fk(world.arm.q)
    block = Box(T_world_box=T0 @ _translate(0.0, 0.0, 0.12), half_size_m=np.array([0.05, 0.05, 0.02]))
    cart = CartesianArm(world.arm, JointPlanner(world.arm.kin, PlanningScene(boxes=[block])))
    assert not cart.planner.is_valid(cart.q_cmd)
    goal = T0.copy()
    goal[:3, 3] += [0.0, 0.15, 0.1]
    cart.plan_to(goal)
    np.testing.assert_allclose(cart.T_cmd()[:3, 3], goal[:3, 3], atol=1e-3)


def test_a_planned_detour_is_timed_by_its_length_not_by_its_ends() -> None:
    """A plan that swings a joint out by 1.5 rad and back to near where it began takes its whole
    travel over JOINT_SPEED_RAD_S (traced: timed by its ends, 0.5 s, such a set-down flung the held
    peg out of the workcell); a straight plan is timed by its span, as before."""
    from tightfit.control.cartesian import JOINT_SPEED_RAD_S
    from tightfit.control.planning import JointPlanner, PlanningScene

    world = FakeWorld()
    cart = CartesianArm(world.arm, JointPlanner(world.arm.kin, PlanningScene()))
    q0 = cart.q_cmd.copy()
    q_goal = world.arm.kin.ik(world.arm.kin.fk(q0) @ _translate(0.0, 0.0, -0.01), q_init=q0)
    straight = np.linspace(q0, q_goal, 40)
    out = q0 + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.5])
    detour = np.vstack([np.linspace(q0, out, 20), np.linspace(out, q_goal, 20)])
    for path, travel in ((straight, np.max(np.abs(q_goal - q0))), (detour, 3.0)):
        cart.q_cmd = q0.copy()
        cart.planner.plan = lambda *_args, path=path: path
        t0 = world.clock.now()
        cart.plan_to(world.arm.kin.fk(q_goal))
        took = world.clock.now() - t0 - 0.3  # less the settle
        assert took == pytest.approx(max(0.5, travel / JOINT_SPEED_RAD_S), rel=0.02)


def test_spiral_goes_on_with_the_hand_where_the_arm_cannot_reach_its_step() -> None:
    """The wrist at a joint limit (every arm step raises IKError for a while): the spiral does
    not end there; the hand goes on spiralling and the arm holds, then follows again."""
    world = FakeWorld()
    world.T_world_hole[:3, 3] -= [0, 0, 0.5]  # far below: never seated
    ctx = _ctx(world)
    move_to, held = ctx.arm.move_to, []

    def at_a_limit(T, *args, **kwargs):
        if 1.0 < world.clock.now() < 2.0:
            held.append(world.arm.joint_positions())
            raise IKError("IK target not reached", residual_mm=0.68)
        move_to(T, *args, **kwargs)

    ctx.arm.move_to = at_a_limit
    assert not spiral_insertion(ctx, 0.001, timeout_s=3, amplitude_rad=0.02, period_s=2, descend_m_s=0.004)
    assert len(held) >= 4 and world.clock.now() >= 3.0
    assert all(np.allclose(q, held[0]) for q in held)  # the arm held while it could not step
    assert not np.allclose(world.arm.joint_positions(), held[0])  # and stepped again after
    assert ctx.log.hand_actions >= 14  # 0.2 s actions for 3 s, through the refused ones too


def test_the_controller_rescans_a_held_turn_only_where_the_tracker_can_and_holds_still_first():
    from tightfit.control.config import AlignConfig
    from tightfit.control.phases.align import rescan_own_turn

    cfg = AlignConfig()

    class Scanning:
        def __init__(self, applies):
            self.applies, self.scanned_at = applies, None

        def own_turn_scan_applies(self, name):
            return self.applies

        def rescan_own_turn(self, name):
            self.scanned_at = clock.now()
            return 0.05

    clock = FakeClock()
    assert rescan_own_turn(object(), "pear", clock, cfg) == 0.0 and clock.now() == 0.0  # a tracker without it
    not_held = Scanning(False)
    assert rescan_own_turn(not_held, "pear", clock, cfg) == 0.0 and not_held.scanned_at is None and clock.now() == 0.0
    held = Scanning(True)
    assert rescan_own_turn(held, "pear", clock, cfg) == 0.05
    assert held.scanned_at == pytest.approx(cfg.rescan_still_s)


def test_a_held_turn_the_scan_does_not_pin_down_is_looked_at_from_other_wrist_turns_and_the_wrist_turns_back():
    """look_for_own_turn: after an unsure scan, the wrist turns the held peg to each view in turn
    and scans there until one scan is sure, then turns back; a sure scan, or a tracker that cannot
    scan, costs no motion."""
    from tightfit.control.config import AlignConfig
    from tightfit.control.phases.align import look_for_own_turn
    from tightfit.geometry.insertion import yaw_error_rad

    class Scanning:
        def __init__(self, sure_after):  # how many scans until one is sure (0: sure already)
            self.scans, self.sure_after, self.last_own_turn_sure, self.seen_at = 0, sure_after, sure_after == 0, []

        def own_turn_scan_applies(self, name):
            return True

        def rescan_own_turn(self, name):
            self.scans += 1
            self.seen_at.append(-np.degrees(yaw_error_rad(ctx.arm.T_cmd()[:3, :3], T0[:3, :3], 1)))
            self.last_own_turn_sure = self.scans >= self.sure_after
            return 0.0

    world = FakeWorld()
    ctx = _ctx(world)
    T0 = ctx.arm.T_cmd()
    for sure_after, views_seen in ((2, [60.0, -60.0]), (1, [60.0]), (3, [60.0, -60.0])):
        tracker = Scanning(sure_after)
        look_for_own_turn(ctx, tracker, "peg", AlignConfig(own_turn_views_deg=(60.0, -60.0)))
        assert tracker.seen_at == pytest.approx(views_seen, abs=0.5)  # scanned at each view, until sure
        assert np.allclose(ctx.arm.T_cmd(), T0, atol=1e-4)  # and turned back (to the IK's residual)
    t = world.clock.now()
    for tracker, views in ((Scanning(0), (60.0, -60.0)), (Scanning(2), ()), (object(), (60.0, -60.0))):
        look_for_own_turn(ctx, tracker, "peg", AlignConfig(own_turn_views_deg=views))
        assert getattr(tracker, "scans", 0) == 0 and world.clock.now() == t  # nothing to look for: no motion


@pytest.mark.parametrize("coarse_xy_m", [np.inf, 0.00035])
def test_spiral_centres_a_peg_read_clearly_off_the_axis_even_once_its_hover_budget_is_spent(coarse_xy_m) -> None:
    """A peg pressed on the rim does not slide (friction), and goes in only within 0.3 mm of the
    axis. It starts 0.6 mm off with its hover budget spent: pushed at once, it stays on the rim;
    with coarse_xy_m the spiral hovers while the reading is that far off, centres it, and it goes in."""
    world = FakeWorld()
    world.T_world_hole[:3, 3] = world.T_world_peg()[:3, 3] + [0.0006, 0.0, -0.0255]  # 0.5 mm above the rim
    rim_z = world.T_world_hole[2, 3] + 0.025
    free = world.T_world_peg
    stuck_xy = None

    def on_the_rim_it_sticks():
        nonlocal stuck_xy
        T = free()
        off = np.hypot(*(T[:2, 3] - world.T_world_hole[:2, 3]))
        if T[2, 3] <= rim_z and (off > 0.0003 or stuck_xy is not None):
            if stuck_xy is None:
                stuck_xy = T[:2, 3].copy()
            T[:2, 3] = stuck_xy
            T[2, 3] = rim_z  # resting on the top face
        elif T[2, 3] > rim_z:
            stuck_xy = None
        return T

    world.T_world_peg = on_the_rim_it_sticks
    seated = spiral_insertion(_ctx(world), 0.001, timeout_s=20, amplitude_rad=0.0, period_s=2, descend_m_s=0.004,
                              hover_xy_m=0.0001, max_hover_s=0.0, coarse_xy_m=coarse_xy_m, max_coarse_hover_s=10.0)
    off = np.hypot(*(world.T_world_peg()[:2, 3] - world.T_world_hole[:2, 3]))
    if np.isinf(coarse_xy_m):
        assert not seated and off > 0.0004  # pushed near where it was, and it stayed on the rim
    else:
        assert seated and off < 0.0003


def _sliding_in_read_deep(world: FakeWorld, slide_m_s: float, stuck_at_m: float, bias_m: float) -> None:
    """Set world up with the peg 1.2 mm above its hole's floor, sliding further in at slide_m_s
    however hard it is pushed, down to stuck_at_m above the floor; the tracker reads it bias_m
    deeper than it is."""
    hang = world.T_world_peg
    world.T_world_hole[:3, 3] = hang()[:3, 3] - [0, 0, 0.0012]
    t0 = world.clock.now()

    def sliding():
        T = hang()
        floor = world.T_world_hole[2, 3] + max(stuck_at_m, 0.0012 - slide_m_s * (world.clock.now() - t0))
        T[2, 3] = max(T[2, 3], floor)
        return T

    world.T_world_peg = sliding
    clean = world.get_poses

    def deep():
        poses = clean()
        T = poses["peg"].T_world_obj.copy()
        T[2, 3] -= bias_m
        poses["peg"] = ObjectPose("peg", T, 1.0, False, world.clock.now())
        return poses

    world.get_poses = deep


@pytest.mark.parametrize("sure_m", [np.inf, 0.0005])
def test_spiral_pushes_a_peg_read_seated_on_while_it_still_slides_in(sure_m) -> None:
    """A peg read 0.15 mm deeper than it is, still sliding in at 0.2 mm/s: read seated (1 mm) and
    stopped at once, it ends more than 1 mm short, which the evaluator calls not seated; with
    seated_sure it is pushed on until it reads within 0.5 mm, and ends within 0.7 mm of the floor."""
    world = FakeWorld()
    _sliding_in_read_deep(world, slide_m_s=0.0002, stuck_at_m=0.0, bias_m=0.00015)
    assert spiral_insertion(_ctx(world), 0.001, timeout_s=20, amplitude_rad=0.0, period_s=2, descend_m_s=0.004,
                            seated_sure_m=sure_m)
    depth = world.T_world_peg()[2, 3] - world.T_world_hole[2, 3]
    if np.isinf(sure_m):
        assert depth > 0.001
    else:
        assert 0.0003 < depth < 0.0007


def test_spiral_ends_a_peg_read_seated_that_goes_no_deeper_after_seated_still_s() -> None:
    """Stuck 0.8 mm above the floor (read so): seated_sure does not push it to the timeout, it
    ends seated_still_s after the peg last went deeper."""
    world = FakeWorld()
    _sliding_in_read_deep(world, slide_m_s=0.01, stuck_at_m=0.0008, bias_m=0.0)
    t0 = world.clock.now()
    assert spiral_insertion(_ctx(world), 0.001, timeout_s=20, amplitude_rad=0.0, period_s=2, descend_m_s=0.004,
                            seated_sure_m=0.0005, seated_still_s=1.0)
    assert 1.0 <= world.clock.now() - t0 < 2.0


def test_a_cartesian_move_takes_its_distance_over_its_speed() -> None:
    """The grasp's open-hand moves run at their own speed (grasp_speed_m_s): 6 cm at 0.1 m/s takes
    0.6 s, against 1.2 s at the default 0.05, and both end where commanded."""
    from tightfit.control.cartesian import CARTESIAN_SPEED_M_S
    from tightfit.tasks import default_config

    world = FakeWorld()
    cart = CartesianArm(world.arm)
    start = cart.T_cmd()[:3, 3]
    cart.move_by([0.0, 0.0, 0.06], settle_s=0.0)
    assert world.clock.now() == pytest.approx(0.06 / CARTESIAN_SPEED_M_S)
    t = world.clock.now()
    cart.move_by([0.0, 0.0, -0.06], settle_s=0.0, speed_m_s=0.1)
    assert world.clock.now() - t == pytest.approx(0.6)
    np.testing.assert_allclose(cart.T_cmd()[:3, 3], start, atol=1e-3)
    assert default_config().grasp.speed_m_s > CARTESIAN_SPEED_M_S


def _held_jammed_12mm_in(world: FakeWorld) -> dict:
    """Set world up with the peg 20 mm above its hole's rim; held, it goes down freely to 12 mm
    inside and sticks there (the fingers hold it against a wall), however hard it is pushed or
    pulled; once let go (state['free']) it lies on the floor."""
    hang = world.T_world_peg
    world.T_world_hole[:3, 3] = hang()[:3, 3] - [0, 0, 0.045]
    state = {"free": False, "stuck": False}

    def jammed():
        T = hang()
        jam_z = world.T_world_hole[2, 3] + 0.013
        state["stuck"] = state["stuck"] or T[2, 3] <= jam_z
        T[2, 3] = world.T_world_hole[2, 3] if state["free"] else (jam_z if state["stuck"] else T[2, 3])
        return T

    world.T_world_peg = jammed
    return state


@pytest.mark.parametrize("drops", [True, False])
def test_a_spiral_out_of_time_lets_go_of_a_peg_stuck_deep_in_the_hole(drops) -> None:
    """Held, the peg sticks 12 mm in until the spiral's timeout. Then, and only then, it is let go
    (once): where it drops to the floor, the spiral ends seated; where it stays, not."""
    world = FakeWorld()
    state = _held_jammed_12mm_in(world)
    calls = []

    def let_go():
        calls.append(world.clock.now())
        world.clock.sleep(1.0)  # the hand opens and looks
        state["free"] = drops
        return drops

    seated = spiral_insertion(_ctx(world), 0.001, timeout_s=30, amplitude_rad=0.0, period_s=2, descend_m_s=0.004,
                              let_go=let_go, let_go_in_m=0.005)
    assert seated is drops
    assert len(calls) == 1 and calls[0] >= 30.0


def test_a_spiral_out_of_time_keeps_a_peg_stuck_short_of_let_go_in_m() -> None:
    """Stuck 12 mm in, with let_go_in_m 15 mm: never let go."""
    world = FakeWorld()
    _held_jammed_12mm_in(world)
    calls = []
    assert not spiral_insertion(_ctx(world), 0.001, timeout_s=20, amplitude_rad=0.0, period_s=2,
                                descend_m_s=0.004, let_go=lambda: calls.append(1) or False, let_go_in_m=0.015)
    assert calls == []


@pytest.mark.parametrize("lost_at_depth_m, lost_after_s, slid_m, handed_over", [
    (0.010, 0.5, 0.0, True),     # lost 10 mm in, half a second after an on-axis reading there
    (0.010, 0.5, 0.006, True),   # ...its estimate slid 6 mm sideways before the loss: the last inside reading counts
    (0.003, 0.5, 0.0, False),    # lost 3 mm in: not deep enough to let go
    (0.010, 3.0, 0.006, False),  # the last inside reading 3 s before the loss: too old
])
def test_spiral_hands_a_peg_lost_deep_in_the_hole_to_lost_inside(lost_at_depth_m, lost_after_s, slid_m,
                                                                    handed_over) -> None:
    """The peg slides into its hole; once it is lost_at_depth in, the tracker's estimate slides
    slid_m sideways (a peg mostly hidden: traced, learned rectangle 9), and lost_after_s later the
    tracker loses it. The spiral returns lost_inside(the last reading deep in and on the axis)
    where that reading is at least let_go_in_m (5 mm) in and recent; else it raises TrackerLost."""
    world = FakeWorld()
    world.T_world_hole[:3, 3] = world.T_world_peg()[:3, 3] - [0, 0, 0.0253]  # bottom 0.3 mm over the rim
    floor_z = world.T_world_hole[2, 3]
    clean, since = world.get_poses, [None]

    def losing():
        poses = clean()
        T = poses["peg"].T_world_obj
        T[2, 3] = max(T[2, 3], floor_z + 0.025 - lost_at_depth_m)  # it stops there (a wedge)
        if T[2, 3] <= floor_z + 0.025 - lost_at_depth_m + 1e-6:
            since[0] = since[0] or world.clock.now()
            T[1, 3] += slid_m
            if world.clock.now() - since[0] > lost_after_s:
                poses["peg"] = dataclasses.replace(poses["peg"], lost=True, confidence=0.0)
        return poses

    world.get_poses = losing
    got = []
    kwargs = dict(amplitude_rad=0.0, period_s=2, descend_m_s=0.004, let_go_in_m=0.005,
                  lost_inside=lambda T_hole_peg: got.append(T_hole_peg) or True)
    if not handed_over:
        with pytest.raises(TrackerLost):
            spiral_insertion(_ctx(world), 0.001, timeout_s=30, **kwargs)
        assert not got
        return
    assert spiral_insertion(_ctx(world), 0.001, timeout_s=30, **kwargs)
    assert len(got) == 1
    assert got[0][2, 3] == pytest.approx(0.025 - lost_at_depth_m, abs=1e-3)  # the last reading deep in...
    assert np.hypot(*got[0][:2, 3]) < 0.002  # ...and on the axis, not where the estimate slid to
