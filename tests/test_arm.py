"""Tests of the WAM model: kinematics, the MuJoCo arm, the controller and the measured imprecision."""
from __future__ import annotations

import mujoco
import numpy as np
import pytest

from tightfit.robot.interfaces import Arm
from tightfit.robot.wam import DOF, IKError, WamKinematics, WamParams, rotation_error
from tightfit.sim import arm as simarm
from tightfit.sim.arm import (
    READY_Q,
    ArmDriver,
    LowImpedanceController,
    Payload,
    SimArm,
    add_wam,
    build_arm_scene,
    make_step_fn,
    measure_arm_error,
    sample_arm_errors,
)
from tightfit.sim.physics import apply_default_options


def _pose(R: np.ndarray, p) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def _make_arm(seed: int = 0, payload: Payload | None = Payload()) -> tuple[SimArm, mujoco.MjModel, mujoco.MjData]:
    true_params, nominal, perr = sample_arm_errors(seed)
    model, data = build_arm_scene(true_params, payload)
    est = perr.estimate(payload) if payload is not None else None
    arm = SimArm(model, data, nominal, LowImpedanceController(nominal, est))
    arm.step_fn = make_step_fn(model, data, [arm.apply_control])
    return arm, model, data


# ------------------------------------------------------------------------------------ kinematics
def test_nominal_params_are_the_published_ones():
    p = WamParams.nominal()
    np.testing.assert_allclose(p.a_m, [0, 0, 0.045, -0.045, 0, 0, 0])
    np.testing.assert_allclose(p.d_m, [0, 0, 0.55, 0, 0.30, 0, 0.06])
    np.testing.assert_allclose(p.alpha_rad, np.array([-1, 1, -1, 1, -1, 1, 0]) * np.pi / 2)
    np.testing.assert_allclose(p.joint_lower_rad, [-2.6, -2.0, -2.8, -0.9, -4.76, -1.6, -3.0])
    np.testing.assert_allclose(p.joint_upper_rad, [2.6, 2.0, 2.8, 3.1, 1.24, 1.6, 3.0])
    np.testing.assert_allclose(p.link_masses_kg, [10.77, 3.88, 1.80, 2.40, 0.124, 0.418, 0.069])
    assert p.base_mass_kg == 9.97 and p.base_height_m == 0.346
    # Straight up at q = 0: shoulder height + upper arm + forearm + last link.
    top = WamKinematics(p).fk(np.zeros(DOF))[:3, 3]
    np.testing.assert_allclose(top, [0, 0, 0.346 + 0.55 + 0.30 + 0.06], atol=1e-12)


def _placed_params(seed: int = 3) -> WamParams:
    """True params of a seed, moved to a non-trivial base pose, with a tool offset."""
    true_params, _, _ = sample_arm_errors(seed)
    T = _pose(mujoco_rot([0.1, -0.2, 0.3]), [0.2, -0.1, 0.05])
    return true_params.replace(T_world_base=T, tool_offset_m=0.03)


def mujoco_rot(rotvec) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, np.asarray(rotvec) / np.linalg.norm(rotvec), float(np.linalg.norm(rotvec)))
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, q)
    return R.reshape(3, 3)


def test_fk_equals_mujoco_flange_pose():
    params = _placed_params()
    spec = mujoco.MjSpec()
    apply_default_options(spec)
    add_wam(spec, params, prefix="w/")
    model = spec.compile()
    data = mujoco.MjData(model)
    kin = WamKinematics(params)
    flange = model.body("w/flange").id
    qadr = [model.joint(f"w/joint{i + 1}").qposadr[0] for i in range(DOF)]
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(kin.lower, kin.upper)
        data.qpos[qadr] = q
        mujoco.mj_kinematics(model, data)
        T = kin.fk(q)
        np.testing.assert_allclose(data.xpos[flange], T[:3, 3], atol=1e-12)
        np.testing.assert_allclose(data.xmat[flange].reshape(3, 3), T[:3, :3], atol=1e-12)


def test_jacobian_matches_finite_differences():
    kin = WamKinematics(_placed_params())
    rng = np.random.default_rng(1)
    h = 1e-6
    for _ in range(5):
        q = rng.uniform(kin.lower, kin.upper)
        J = kin.jacobian(q)
        Jn = np.zeros((6, DOF))
        for i in range(DOF):
            dq = np.zeros(DOF)
            dq[i] = h
            Tp, Tm = kin.fk(q + dq), kin.fk(q - dq)
            Jn[:3, i] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            Jn[3:, i] = rotation_error(Tp[:3, :3], Tm[:3, :3]) / (2 * h)
        np.testing.assert_allclose(J, Jn, atol=1e-7)


def test_ik_round_trip_and_limits():
    kin = WamKinematics(WamParams.nominal())
    rng = np.random.default_rng(2)
    for _ in range(10):
        # A reachable pose: FK of random joints near the ready pose; start the IK elsewhere.
        q_true = np.clip(np.array(READY_Q) + rng.uniform(-0.5, 0.5, DOF), kin.lower, kin.upper)
        T = kin.fk(q_true)
        q = kin.ik(T, np.array(READY_Q))
        assert kin.within_limits(q)
        T2 = kin.fk(q)
        assert np.linalg.norm(T2[:3, 3] - T[:3, 3]) < 1e-4
        assert np.linalg.norm(rotation_error(T[:3, :3], T2[:3, :3])) < 1e-3
    q = kin.ik(np.array([0.5, 0.1, 0.2]), np.array(READY_Q), position_only=True)
    assert np.linalg.norm(kin.fk(q)[:3, 3] - [0.5, 0.1, 0.2]) < 1e-4


def test_ik_along_a_straight_move_stays_continuous():
    """Waypoints 1 cm apart, each solved from the one before, lie a few hundredths of a radian
    apart. A solver drifting along the redundant direction (without the pull toward q_init) put
    neighbours up to 0.9 rad apart on these moves (10 of 60 moves over 0.2 rad), and the arm swung
    between them. A move that leaves the reachable space ends there."""
    from scipy.spatial.transform import Rotation

    kin = WamKinematics(WamParams.nominal())
    rng = np.random.default_rng(0)
    worst_per_move = []
    for _ in range(60):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("xz", [np.pi, rng.uniform(-np.pi, np.pi)]).as_matrix()  # flange down
        T[:3, 3] = [rng.uniform(0.4, 0.7), rng.uniform(-0.3, 0.3), rng.uniform(0.12, 0.3)]
        q = kin.ik(T, np.array(READY_Q) + rng.normal(0.0, 0.3, DOF))
        step = rng.normal(size=3)
        step *= 0.01 / np.linalg.norm(step)
        worst = 0.0
        for _ in range(10):
            T[:3, 3] += step
            try:
                q_next = kin.ik(T, q)
            except IKError:
                break
            worst = max(worst, float(np.abs(q_next - q).max()))
            q = q_next
        worst_per_move.append(worst)
    worst_per_move = np.array(worst_per_move)
    assert worst_per_move.max() < 0.5, f"a 1 cm step moved a joint {worst_per_move.max():.2f} rad"
    assert np.sum(worst_per_move > 0.2) <= 2, np.round(np.sort(worst_per_move)[-5:], 2)


def test_ik_raises_for_unreachable_target():
    kin = WamKinematics(WamParams.nominal())
    with pytest.raises(IKError) as exc:
        kin.ik(_pose(np.eye(3), [2.0, 0.0, 0.3]), np.array(READY_Q))
    assert exc.value.residual_mm > 500
    with pytest.raises(IKError):
        kin.ik(np.array([0.0, 0.0, 2.0]), np.array(READY_Q), position_only=True)


# ---------------------------------------------------------------------------------- MuJoCo model
def test_model_names_masses_and_limits():
    true_params, _, _ = sample_arm_errors(0)
    model, _ = build_arm_scene(true_params, payload=None)
    for i in range(DOF):
        j = model.joint(f"arm/joint{i + 1}")
        np.testing.assert_allclose(j.range, [true_params.joint_lower_rad[i], true_params.joint_upper_rad[i]])
        assert model.actuator(f"arm/j{i + 1}").trnid[0] == j.id
        assert model.body(f"arm/link{i + 1}").mass[0] == pytest.approx(true_params.link_masses_kg[i])
        assert model.dof_armature[j.dofadr[0]] > 0 and model.dof_damping[j.dofadr[0]] > 0
    assert model.body("arm/base").mass[0] == pytest.approx(9.97)
    assert model.nu == DOF and model.njnt == DOF
    assert model.body("arm/flange").id > 0


def test_no_self_contact_in_the_work_poses():
    arm, model, data = _make_arm()
    kin = arm.nominal_model()
    for p in simarm.sample_targets(20):
        q = kin.ik(_pose(simarm.R_WORLD_HAND_DOWN, p), np.array(READY_Q))
        arm.reset_joints(q)
        mujoco.mj_forward(model, data)
        assert data.ncon == 0


# ----------------------------------------------------------------------------------- controller
def test_controller_torques_are_finite_and_hold_the_target_at_rest():
    # Its cost is measured in benchmarks/workcell.py (controller_call_us), not here.
    _, nominal, perr = sample_arm_errors(0)
    ctrl = LowImpedanceController(nominal, perr.estimate(Payload()))
    q, z = np.array(READY_Q), np.zeros(DOF)
    tau = ctrl.torques(q, z, q, z)
    assert tau.shape == (DOF,) and np.all(np.isfinite(tau))
    # At the target and at rest the PD part is zero: what is left is gravity compensation.
    assert np.allclose(tau, ctrl.gravity(q))


def test_controller_gravity_uses_the_estimated_payload():
    _, nominal, perr = sample_arm_errors(0)
    q = np.array(READY_Q)
    g_none = LowImpedanceController(nominal, None).gravity(q).copy()
    g_light = LowImpedanceController(nominal, perr.estimate(Payload())).gravity(q).copy()
    g_true = LowImpedanceController(nominal, Payload()).gravity(q).copy()
    # The estimate is light: its shoulder-pitch torque lies between no payload and the true one.
    assert abs(g_none[1]) < abs(g_light[1]) < abs(g_true[1])
    assert perr.estimate(Payload()).mass_kg == pytest.approx(0.6 * (1 - simarm.PAYLOAD_MASS_ERROR_FRACTION))


def test_pd_with_gravity_comp_holds_still():
    arm, model, data = _make_arm()
    assert isinstance(arm, Arm)
    arm.reset_joints(READY_Q)
    arm.wait(2.0)
    p0 = arm.true_flange_pose()[:3, 3].copy()
    q0 = arm.joint_positions()
    arm.wait(5.0)
    p1 = arm.true_flange_pose()[:3, 3]
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))
    assert np.linalg.norm(p1 - p0) < 1e-4  # no drift (< 0.1 mm in 5 s)
    assert np.abs(data.qvel).max() < 1e-4
    # Near the set-point: only the gravity-compensation error bends the joints.
    assert np.abs(q0 - np.array(READY_Q)).max() < 0.05


def test_execute_follows_a_trajectory_and_respects_limits():
    arm, model, data = _make_arm()
    kin = arm.nominal_model()
    arm.reset_joints(READY_Q)
    q_goal = kin.ik(_pose(simarm.R_WORLD_HAND_DOWN, [0.6, 0.2, 0.15]), np.array(READY_Q))
    t0 = data.time
    arm.execute(np.linspace(READY_Q, q_goal, 6)[1:], duration_s=2.0, settle_s=1.0)
    assert data.time - t0 == pytest.approx(3.0, abs=1e-6)
    assert np.abs(arm.joint_positions() - q_goal).max() < 0.05
    # Way-points beyond the limits are clipped; the joints stay inside them.
    lo, hi = kin.lower, kin.upper
    beyond = q_goal.copy()
    beyond[3] = hi[3] + 0.5
    beyond[5] = lo[5] - 0.5
    qmax, qmin = np.full(DOF, -np.inf), np.full(DOF, np.inf)
    arm.execute(beyond[None, :], duration_s=1.0, settle_s=0.0)
    for _ in range(20):
        arm.wait(0.1)
        q = arm.joint_positions()
        qmax, qmin = np.maximum(qmax, q), np.minimum(qmin, q)
    np.testing.assert_allclose(arm.setpoint(data.time)[0][[3, 5]], [hi[3], lo[5]])
    assert np.all(qmax <= hi + 0.01) and np.all(qmin >= lo - 0.01)


def test_arm_driver_weighs_the_payload_and_misjudges_it():
    true_params, nominal, perr = sample_arm_errors(0)
    payload = Payload(mass_kg=0.45, com_m=(0.01, 0.0, 0.07))
    model, data = build_arm_scene(true_params, payload)
    arm = ArmDriver(model, data, true_params, nominal, perr, step_fn=None)
    assert arm.true_payload.mass_kg == pytest.approx(0.45)
    np.testing.assert_allclose(arm.true_payload.com_m, payload.com_m, atol=1e-9)
    assert arm.payload_estimate.mass_kg == pytest.approx(0.45 * (1 + perr.mass_fraction))
    assert np.linalg.norm(np.subtract(arm.payload_estimate.com_m, payload.com_m)) == pytest.approx(
        simarm.PAYLOAD_COM_ERROR_M)
    other, _, _ = sample_arm_errors(1)
    with pytest.raises(ValueError):
        ArmDriver(model, data, other, nominal, perr)  # a model not built from these params
    arm.reset(READY_Q)
    np.testing.assert_allclose(arm.joint_positions(), READY_Q)


def test_encoder_noise_and_nominal_model():
    true_params, nominal, perr = sample_arm_errors(0)
    model, data = build_arm_scene(true_params, Payload())
    arm = SimArm(model, data, nominal, LowImpedanceController(nominal), encoder_noise_rad=1e-4)
    assert arm.nominal_model().params is nominal
    arm.reset_joints(READY_Q)
    noise = arm.joint_positions() - np.array(READY_Q)
    assert 0 < np.abs(noise).max() < 1e-3
    with pytest.raises(RuntimeError):
        arm.wait(0.1)  # no step_fn given


# ------------------------------------------------------------------------- measured imprecision
def test_errors_are_seeded_and_plausible():
    a = sample_arm_errors(0)
    b = sample_arm_errors(0)
    c = sample_arm_errors(1)
    np.testing.assert_array_equal(a[0].joint_offsets_rad, b[0].joint_offsets_rad)
    assert a[2] == b[2]
    assert not np.allclose(a[0].joint_offsets_rad, c[0].joint_offsets_rad)
    true_params, nominal, _ = a
    assert np.abs(true_params.joint_offsets_rad).max() < 0.01  # a few mrad
    assert np.abs(true_params.d_m - nominal.d_m).max() < 0.006  # a few mm
    # The scaling to KINEMATIC_ERROR_RMS_M is exact to first order.
    rms = simarm.kinematic_error_rms(true_params, nominal)
    assert rms == pytest.approx(simarm.KINEMATIC_ERROR_RMS_M, rel=1e-3)


@pytest.fixture(scope="module")
def error_seed0() -> dict:
    return measure_arm_error(0, n_targets=50)


def test_arm_error_distribution_seed0(error_seed0):
    r = error_seed0
    assert len(r["errors_cm"]) == 50 and r["n_in_contact"] == 0
    assert 0.8 <= r["median_cm"] <= 1.6, r["median_cm"]
    assert 2.0 <= r["max_cm"] <= 3.0, r["max_cm"]
    # Configuration dependent, not a constant offset: the spread is comparable to the mean.
    E = np.array(r["error_vectors_m"])
    spread = np.sqrt(np.trace(np.cov(E.T)))
    assert spread > 0.3 * np.linalg.norm(E.mean(axis=0))
    assert np.ptp(r["errors_cm"]) > 0.5 * r["median_cm"]


def test_arm_error_is_deterministic_per_seed(error_seed0):
    again = measure_arm_error(0, n_targets=50)
    assert again["errors_cm"] == error_seed0["errors_cm"]
    other = measure_arm_error(1, n_targets=50)
    assert not np.allclose(other["errors_cm"], error_seed0["errors_cm"])


@pytest.mark.parametrize("seed", [1, 2, 3, 4])  # ~1 s each
def test_arm_error_distribution_other_seeds(seed):
    r = measure_arm_error(seed, n_targets=50)
    assert 0.8 <= r["median_cm"] <= 1.6 and 2.0 <= r["max_cm"] <= 3.0, (r["median_cm"], r["max_cm"])
