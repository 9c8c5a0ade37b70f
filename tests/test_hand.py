"""Tests of the simulated underactuated hand (tightfit.sim.hand) and its constants module.

The rig: a table (box, top at z = 0), a peg standing on it, and a wrist carriage driven by three
stiff slide-joint position servos, with the hand mounted palm down (palm z = world -z) like on
the arm's flange. Ground truth (data.xquat / xpos, contacts) is read only by the tests.
"""
from __future__ import annotations

import mujoco
import numpy as np
import pytest

from tightfit.geometry.profiles import PEG_PROFILES
from tightfit.robot import openhand as oh
from tightfit.robot.interfaces import Hand
from tightfit.handmodel.simrig import (CONTACT_BELOW_TOP_M, FLANGE_DOWN_QUAT, LIFT_M, PEG_YAW_RAD, GraspSetup,
                                       HandRig)
from tightfit.sim.hand import SimHand, actuator_names, add_hand, fingertip_geom_names, joint_names
from tightfit.sim.objects import PEG_HEIGHT_M
from tightfit.sim.physics import apply_default_options, stiffen_geom


# --- rig ---------------------------------------------------------------------------------------
class Rig(HandRig):
    """The hand-model rig (tightfit.handmodel.simrig) with the paper's pegs by name, plus what
    only these tests look at."""

    def __init__(self, peg: str | None = None, flange_quat=FLANGE_DOWN_QUAT, wrist_pos=(0.0, 0.0, 0.32),
                 gravity: bool = True, extra=None) -> None:
        setup = GraspSetup(PEG_PROFILES[peg], PEG_YAW_RAD[peg]) if peg is not None else None
        super().__init__(setup, wrist_pos=wrist_pos, flange_quat=flange_quat, gravity=gravity, extra=extra)
        self.peg_name = peg

    def q(self) -> np.ndarray:
        """Joint angles (f0 prox, f0 dist, f1 prox, ...) from ground truth."""
        return super().q().ravel()

    def wrist(self) -> np.ndarray:
        return self.data.ctrl[self.wrist_ids].copy()

    def move_wrist_trapezoid(self, delta, v_max: float = 0.2, a_max: float = 1.5) -> None:
        """Straight wrist move with a trapezoidal speed profile (cruise at v_max)."""
        delta = np.asarray(delta, dtype=float)
        length = float(np.linalg.norm(delta))
        u = delta / length
        t_acc = v_max / a_max
        if length < v_max * t_acc:
            t_acc = np.sqrt(length / a_max)
            v_max = a_max * t_acc
        t_cruise = (length - v_max * t_acc) / v_max
        total = 2 * t_acc + t_cruise
        p0 = self.wrist()
        dt = self.model.opt.timestep
        for k in range(1, int(np.ceil(total / dt)) + 1):
            t = min(k * dt, total)
            if t < t_acc:
                s = 0.5 * a_max * t * t
            elif t < t_acc + t_cruise:
                s = 0.5 * a_max * t_acc**2 + v_max * (t - t_acc)
            else:
                s = length - 0.5 * a_max * (total - t) ** 2
            self.data.ctrl[self.wrist_ids] = p0 + u * s
            mujoco.mj_step(self.model, self.data)

    def peg_contacts(self) -> list[tuple[str, np.ndarray]]:
        """(other geom name, world contact point) for every contact on the peg."""
        out = []
        for c in self.data.contact[: self.data.ncon]:
            if self.peg_geom in (c.geom1, c.geom2):
                other = c.geom2 if c.geom1 == self.peg_geom else c.geom1
                out.append((self.model.geom(other).name, c.pos.copy()))
        return out


def _rotvec_in_palm(R0: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Rotation from grasp pose R0 to R (both in the palm frame) as a palm-frame vector (deg)."""
    dR = R @ R0.T
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, dR.ravel())
    vel = np.zeros(3)
    mujoco.mju_quat2Vel(vel, quat, 1.0)
    return np.degrees(vel)


# --- structure and constants ---------------------------------------------------------------------
def test_model_has_only_tendon_actuators_and_no_sensors():
    rig = Rig()
    m = rig.model
    hand_acts = [m.actuator(n) for n in actuator_names()]
    assert len(hand_acts) == 3
    for i, act in enumerate(hand_acts):
        assert act.trntype[0] == mujoco.mjtTrn.mjTRN_TENDON
        assert m.tendon(int(act.trnid[0])).name == f"hand/f{i}_tendon"
        assert act.gear[0] == pytest.approx(1.0 / oh.R_A_M)
        np.testing.assert_allclose(act.ctrlrange, oh.ACTUATOR_RANGE_RAD)
        np.testing.assert_allclose(act.forcerange, (0.0, oh.MOTOR_TORQUE_LIMIT_NM))
    assert m.nu == 3 + 3  # the hand's three plus the rig's wrist servos
    assert m.nsensor == 0
    for name in joint_names():
        j = m.joint(name)
        assert j.type[0] == mujoco.mjtJoint.mjJNT_HINGE
        assert m.dof_armature[j.dofadr[0]] == pytest.approx(oh.JOINT_ARMATURE_KG_M2)
        assert j.limited[0]
    assert m.body_subtreemass[rig.palm] == pytest.approx(oh.HAND_MASS_KG, abs=1e-6)
    assert oh.HAND_MASS_KG == pytest.approx(0.6, abs=0.01)
    # Palm/proximal contacts are excluded.
    assert m.nexclude == 3
    # The palm frame is the flange frame moved PALM_THICKNESS_M along flange z.
    d = rig.data
    flange = m.body("flange").id
    Rf = d.xmat[flange].reshape(3, 3)
    np.testing.assert_allclose(d.xpos[rig.palm], d.xpos[flange] + Rf[:, 2] * oh.PALM_THICKNESS_M, atol=1e-12)
    np.testing.assert_allclose(d.xmat[rig.palm].reshape(3, 3), Rf, atol=1e-12)


def test_forward_kinematics_and_tendon_match_the_simulator():
    rig = Rig(gravity=False)
    m, d = rig.model, rig.data
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = rng.uniform([oh.Q_P_RANGE_RAD[0], oh.Q_D_RANGE_RAD[0]], [oh.Q_P_RANGE_RAD[1], oh.Q_D_RANGE_RAD[1]],
                        size=(3, 2))
        d.qpos[rig.joint_adr] = q.ravel()
        mujoco.mj_forward(m, d)
        Rp = d.xmat[rig.palm].reshape(3, 3)
        for i, name in enumerate(fingertip_geom_names()):
            tip = Rp.T @ (d.geom_xpos[m.geom(name).id] - d.xpos[rig.palm])
            np.testing.assert_allclose(tip, oh.fingertip_position(i, q[i, 0], q[i, 1]), atol=1e-9)
            np.testing.assert_allclose(d.actuator_length[m.actuator(f"hand/a{i}").id],
                                       oh.tendon_actuator_angle(q[i, 0], q[i, 1]), atol=1e-9)
    # Vectorised FK.
    qp = np.linspace(0, 1, 5)
    assert oh.fingertip_position(1, qp, qp).shape == (5, 3)


def test_palm_frame_conventions():
    # Thumb at -x, the two fingers at +x, one each side of y = 0; all close toward the palm axis.
    assert oh.FINGER_BASE_POS_M[oh.THUMB, 0] < 0 < oh.FINGER_BASE_POS_M[oh.FINGER_POS_Y, 0]
    assert oh.FINGER_BASE_POS_M[oh.FINGER_POS_Y, 1] > 0 > oh.FINGER_BASE_POS_M[oh.FINGER_NEG_Y, 1]
    for i in range(3):
        o, R = oh.finger_frame(i)
        inward = -o[:2] / np.linalg.norm(o[:2])
        np.testing.assert_allclose(R[:2, 0], inward, atol=1e-12)
        open_tip = oh.fingertip_position(i, 0.0, 0.0)
        closed_tip = oh.fingertip_position(i, 0.5, 0.5)
        assert np.linalg.norm(closed_tip[:2]) < np.linalg.norm(open_tip[:2])
        assert open_tip[2] > 0.1  # fingers stand out along palm z


def test_free_finger_follows_spring_equilibrium_and_tendon_constraint():
    rig = Rig(gravity=False)
    for i in range(3):  # one finger at a time: closed fingertips would meet at the palm axis
        for a in (0.3, 0.8, 1.4, 2.0):  # beyond ~2.2 the curled fingertip meets the palm
            cmd = np.zeros(3)
            cmd[i] = a
            rig.hand.set_actuators(cmd, 0.3)
            rig.step(400)
            q = rig.q().reshape(3, 2)[i]
            qp, qd = oh.free_finger_angles(a)
            assert _on_tendon_constraint(qp, qd, a)
            # The servo is compliant: the tendon constraint holds to a few hundredths of a rad.
            assert abs(oh.tendon_actuator_angle(*q) - a) < 0.07
            assert q[0] == pytest.approx(qp, abs=0.06)
            assert q[1] == pytest.approx(qd, abs=0.06)


def _on_tendon_constraint(qp: float, qd: float, a: float) -> bool:
    """Whether (qp, qd) satisfy r_a a = r_p q_p + r_d q_d exactly."""
    return abs(oh.R_A_M * a - (oh.R_P_M * qp + oh.R_D_M * qd)) < 1e-9


# --- adaptivity ---------------------------------------------------------------------------------
def _blocking_post(spec: mujoco.MjSpec) -> None:
    """A small box just inside the thumb's proximal link (hand palm up at the origin)."""
    block_at = 0.25  # proximal angle (rad) at which the link meets the box
    t = block_at - oh.PROXIMAL_SPLAY_RAD
    o = oh.FINGER_BASE_POS_M[oh.THUMB]
    along = 0.035
    x = o[0] + along * np.sin(t) + (oh.PROXIMAL_LINK_RADIUS_M + 0.004) * np.cos(t)
    z = oh.PALM_THICKNESS_M + o[2] + along * np.cos(t) - (oh.PROXIMAL_LINK_RADIUS_M + 0.004) * np.sin(t)
    g = spec.worldbody.add_geom(name="post", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.004, 0.012, 0.005],
                                pos=[x, 0.0, z + 0.3], rgba=[0.8, 0.2, 0.2, 1])
    stiffen_geom(g)


def test_blocked_proximal_link_lets_the_distal_joint_keep_closing():
    # Palm up (flange not rotated), gravity on; the post stops the thumb's proximal link.
    rig = Rig(flange_quat=(1.0, 0.0, 0.0, 0.0), wrist_pos=(0.0, 0.0, 0.3), extra=_blocking_post)
    qs = []
    for a in np.linspace(0.2, 2.4, 12):  # qs[4]: a = 1.0
        rig.hand.set_actuators([a, 0.0, 0.0], 0.1)
        rig.step(150)
        qs.append(rig.q()[:2])
    qs = np.array(qs)
    names = {(rig.model.geom(c.geom1).name, rig.model.geom(c.geom2).name) for c in rig.data.contact[: rig.data.ncon]}
    assert any("post" in pair and "hand/f0_prox_link" in pair for pair in names)
    blocked = qs[:, 0] > 0.2
    assert blocked.sum() >= 6
    # Once blocked the proximal joint stays put while the distal joint keeps closing.
    qp_blocked, qd_blocked = qs[blocked, 0], qs[blocked, 1]
    assert np.ptp(qp_blocked) < 0.08
    closing = qd_blocked[:-1] < oh.Q_D_RANGE_RAD[1] - 0.05
    assert closing.sum() >= 4
    assert np.all(np.diff(qd_blocked)[closing] > 0.05)
    # ... all the way to its limit, further than a free finger at the same command.
    assert qd_blocked[-1] > oh.Q_D_RANGE_RAD[1] - 0.05
    assert oh.free_finger_angles(1.0)[1] < 0.8 < qs[4, 1]


# --- grasp and hold -------------------------------------------------------------------------------
@pytest.mark.parametrize("peg", list(PEG_PROFILES))
def test_fingertip_grasp_holds_peg_through_lift_and_transport(peg):
    rig = Rig(peg)
    cmd, wrist_z = rig.grasp_plan()
    rig.move_wrist([0.0, 0.0, wrist_z], 0.8)
    rig.hand.set_actuators(cmd, 0.4)
    rig.step(150)
    # A fingertip grasp: three pads on the peg, no links or palm, near the top.
    contacts = rig.peg_contacts()
    hand_contacts = [(n, p) for n, p in contacts if n.startswith("hand/")]
    assert rig.tips_touching() == 3
    assert {n for n, _ in hand_contacts} <= set(fingertip_geom_names())
    top = rig.data.xpos[rig.peg][2] + PEG_HEIGHT_M
    assert all(top - 0.025 < p[2] <= top for _, p in hand_contacts)
    p0, _ = rig.peg_in_palm()
    rig.move_wrist(rig.wrist() + [0.0, 0.0, LIFT_M], 0.8)
    assert rig.data.xpos[rig.peg][2] > LIFT_M - 0.01
    # Sideways at 0.2 m/s with 1.5 m/s^2 accelerations, then a faster move back, then hold 3 s.
    rig.move_wrist_trapezoid([0.0, 0.2, 0.0])
    rig.move_wrist_trapezoid([0.15, 0.0, 0.0])
    rig.move_wrist_trapezoid([-0.15, -0.2, 0.0], v_max=0.3, a_max=3.0)
    p1, _ = rig.peg_in_palm()
    rig.step(int(3.0 / rig.model.opt.timestep))
    p2, _ = rig.peg_in_palm()
    assert rig.tips_touching() == 3
    assert rig.data.xpos[rig.peg][2] > LIFT_M - 0.01
    assert np.linalg.norm(p2 - p1) < 2e-3  # creep while holding still
    assert np.linalg.norm(p2 - p0) < 2e-3  # total slip since the grasp


# --- in-hand rotation --------------------------------------------------------------------------------
def _rotate_until(peg: str, axis: str, sign: float, target_deg: float = 12.0, max_amount: float = 0.3,
                  step: float = 0.025) -> tuple[float, float, float]:
    """Ramp a rotation command from a fresh grasp until the peg has turned target_deg about the
    palm axis; returns (rotation about the axis (signed, deg), off-axis tilt (deg), amount)."""
    rig = Rig(peg)
    cmd = rig.grasp_and_lift()
    assert rig.tips_touching() == 3
    _, R0 = rig.peg_in_palm()
    k = {"x": 0, "y": 1}[axis]
    rv = np.zeros(3)
    amount = 0.0
    while amount < max_amount - 1e-9:
        amount += step
        rig.hand.set_actuators(oh.rotation_command(cmd, axis, sign * amount), 0.1)
        rig.step(40)
        _, R = rig.peg_in_palm()
        rv = _rotvec_in_palm(R0, R)
        assert rig.tips_touching() == 3, f"{peg}: lost a fingertip at amount {sign * amount:.3f}, rot {rv}"
        assert rig.data.xpos[rig.peg][2] > 0.06, f"{peg} dropped"
        if sign * rv[k] >= target_deg:
            break
    return float(rv[k]), float(rv[1 - k]), amount


@pytest.mark.parametrize("peg", list(PEG_PROFILES))
@pytest.mark.parametrize("axis", ["x", "y"])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_differential_commands_roll_the_peg_in_the_hand(peg, axis, sign):
    about, _, amount = _rotate_until(peg, axis, sign)
    assert sign * about >= 10.0, f"{peg} turned only {about:.1f} deg about palm {axis} at amount {amount:.2f}"


@pytest.mark.slow
@pytest.mark.parametrize("peg", list(PEG_PROFILES))
def test_in_hand_rotation_range_all_pegs(peg):
    for axis in "xy":
        for sign in (1.0, -1.0):
            about, _, amount = _rotate_until(peg, axis, sign, target_deg=15.0, max_amount=0.4)
            assert sign * about >= 15.0, f"{peg}: {about:.1f} deg about {axis} at amount {amount:.2f}"


@pytest.mark.slow
@pytest.mark.parametrize("peg", list(PEG_PROFILES))
@pytest.mark.parametrize("offset", [(0.01, 0.0), (-0.01, 0.0), (0.0, 0.01)])
def test_grasp_tolerates_hand_placement_error(peg, offset):
    # The arm is imprecise (paper: up to 2.6 cm): a grasp 1 cm off centre must still hold.
    rig = Rig(peg)
    cmd, wrist_z = rig.grasp_plan()
    rig.move_wrist([offset[0], offset[1], wrist_z], 0.8)
    rig.hand.set_actuators(cmd, 0.4)
    rig.step(150)
    assert rig.tips_touching() == 3
    p0, _ = rig.peg_in_palm()
    rig.move_wrist(rig.wrist() + [0.0, 0.0, LIFT_M], 0.8)
    rig.move_wrist_trapezoid([0.0, 0.2, 0.0])
    rig.step(1500)
    p1, _ = rig.peg_in_palm()
    assert rig.tips_touching() == 3
    assert np.linalg.norm(p1 - p0) < 2e-3


# --- robustness ----------------------------------------------------------------------------------------
def test_random_commands_stay_stable():
    rig = Rig("large_circle")
    _, wrist_z = rig.grasp_plan()
    rig.move_wrist([0.0, 0.0, wrist_z], 0.5)  # fingers around the peg and near the table
    rng = np.random.default_rng(1)
    lo, hi = rig.hand.actuator_range
    lim = np.array([oh.Q_P_RANGE_RAD, oh.Q_D_RANGE_RAD] * 3)
    dofs = np.array([rig.model.joint(n).dofadr[0] for n in joint_names()])
    t_end = rig.data.time + 10.0
    while rig.data.time < t_end:
        rig.hand.set_actuators(rng.uniform(lo, hi), float(rng.uniform(0.02, 0.3)))
        q = rig.q()
        assert np.all(np.isfinite(rig.data.qpos)) and np.all(np.isfinite(rig.data.qvel))
        assert np.all(q > lim[:, 0] - 0.05) and np.all(q < lim[:, 1] + 0.05)
        assert np.max(np.abs(rig.data.qvel[dofs])) < 100.0
    for w in (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL):
        assert rig.data.warning[w].number == 0


# --- the Hand interface --------------------------------------------------------------------------------
def test_simhand_implements_hand_interface():
    spec = mujoco.MjSpec()
    apply_default_options(spec)
    body = spec.worldbody.add_body(name="mount", pos=[0, 0, 0.5], mocap=True)
    add_hand(body, prefix="h2/")
    m = spec.compile()
    d = mujoco.MjData(m)
    calls: list[np.ndarray] = []

    def step_fn(n: int) -> None:
        for _ in range(n):
            calls.append(d.ctrl.copy())
            mujoco.mj_step(m, d)

    hand = SimHand(m, d, step_fn, prefix="h2/")
    assert isinstance(hand, Hand)
    assert hand.n_actuators == 3
    lo, hi = hand.actuator_range
    np.testing.assert_allclose(lo, oh.ACTUATOR_RANGE_RAD[0])
    np.testing.assert_allclose(hi, oh.ACTUATOR_RANGE_RAD[1])
    hand.set_actuators([1.0, 0.5, 0.0], 0.1)
    assert len(calls) == 50  # 0.1 s at 2 ms, one step per control update
    np.testing.assert_allclose(calls[0], [1.0 / 50, 0.5 / 50, 0.0])
    np.testing.assert_allclose(calls[-1], [1.0, 0.5, 0.0])
    np.testing.assert_allclose(hand.commanded(), [1.0, 0.5, 0.0])
    hand.actuate([1.0, 1.0, -1.0], 0.1)  # velocities, clipped at the range
    np.testing.assert_allclose(hand.commanded(), [1.1, 0.6, 0.0])
    hand.set_actuators([99.0, -5.0, 0.2], 0.0)
    np.testing.assert_allclose(hand.commanded(), [hi[0], 0.0, 0.2])
    with pytest.raises(ValueError):
        hand.set_actuators([np.nan, 0.0, 0.0])


# --- pure commands -----------------------------------------------------------------------------------
def test_grasp_command_depends_on_width_and_checks_units():
    widths = [0.02, 0.03, 0.045, 0.06]
    cmds = [oh.grasp_command(w) for w in widths]
    for narrow, wide in zip(cmds, cmds[1:]):
        assert np.all(narrow > wide)  # a narrower object needs more closing
    for w in widths:
        for i in range(3):
            a = oh.contact_command(w, i)
            tip = oh.fingertip_at_contact(w, i)
            # At first contact the pad's surface is w/2 from the palm axis.
            assert np.linalg.norm(tip[:2]) - oh.FINGERTIP_RADIUS_M == pytest.approx(w / 2, abs=1e-6)
            assert oh.ACTUATOR_RANGE_RAD[0] < a < oh.ACTUATOR_RANGE_RAD[1]
    np.testing.assert_allclose(oh.grasp_command([0.03, 0.03, 0.03]), oh.grasp_command(0.03))
    with pytest.raises(ValueError):
        oh.grasp_command(30.0)  # millimetres by mistake
    # Widths from an outline: a circle gives its diameter on every finger.
    t = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    np.testing.assert_allclose(oh.grasp_widths(0.02 * np.c_[np.cos(t), np.sin(t)]), 0.04, atol=1e-5)


def test_rotation_command_patterns():
    base = oh.grasp_command(0.04)
    a = oh.rotation_command(base, "y", 0.1)
    np.testing.assert_allclose(a - base, [-0.1, 0.1, 0.1])
    a = oh.rotation_command(base, "x", -0.1)
    np.testing.assert_allclose(a - base, [0.0, 0.1, -0.1])
    assert np.all(oh.rotation_command(base, "y", 100.0) <= oh.ACTUATOR_RANGE_RAD[1])
    with pytest.raises(ValueError):
        oh.rotation_command(base, "z", 0.1)


def test_free_finger_angles_satisfy_constraint_and_limits():
    for a in np.linspace(*oh.ACTUATOR_RANGE_RAD, 20):
        qp, qd = oh.free_finger_angles(a)
        assert oh.Q_P_RANGE_RAD[0] <= qp <= oh.Q_P_RANGE_RAD[1]
        assert oh.Q_D_RANGE_RAD[0] <= qd <= oh.Q_D_RANGE_RAD[1]
        assert _on_tendon_constraint(qp, qd, a)
