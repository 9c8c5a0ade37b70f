"""The simulated Barrett WAM: MuJoCo bodies from DH parameters, its real imprecision, its controller.

What is simulated and why:
- `add_wam` builds the arm from a WamParams. The workcell builds it from the *true* parameters
  returned by `sample_arm_errors`; the controller only ever gets the *nominal* (published) ones.
- `LowImpedanceController` is a WAM-like compliant joint PD with gravity compensation computed
  from the nominal model plus a badly known payload (the hand). The gravity error bends the
  compliant joints, so the arm sags differently in every configuration.
- `SimArm` implements the `tightfit.robot.interfaces.Arm` ABC; whoever owns the physics loop
  (the workcell) calls `SimArm.apply_control` before every `mj_step` and gives the arm a
  `step_fn(n_steps)` for the blocking calls.
- `measure_arm_error` measures the resulting end-effector error (commanded through the nominal
  model vs where the true flange goes), which the paper reports as up to 2.6 cm.

Wiring in a scene (what the workcell does)::

    true, nominal, perr = sample_arm_errors(seed)
    flange = add_wam(spec, true)            # attach the hand under `flange`
    model = spec.compile(); data = mujoco.MjData(model)
    arm = ArmDriver(model, data, true, nominal, perr, step_fn=workcell_step)
    # workcell_step(n) runs arm.apply_control(model, data) (and the hand's control) before
    # each of n mj_steps. ArmDriver weighs what hangs under the flange (the hand) and gives
    # the controller perr.estimate(...) of it; SimArm takes a ready-made controller instead.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from tightfit.robot.interfaces import Arm
from tightfit.robot.wam import DOF, IKError, WamKinematics, WamParams, rot_z
from tightfit.sim.physics import apply_default_options

StepFn = Callable[[int], None]

DEFAULT_PREFIX = "arm/"

# ---------------------------------------------------------------------------------------------
# Mechanical model (choices; the WAM's drive parameters are not in docs/facts.md)
# ---------------------------------------------------------------------------------------------
# Capsule radii of the links (m), shoulder to wrist; roughly the WAM's housings and tubes.
LINK_RADII_M = (0.07, 0.06, 0.05, 0.05, 0.045, 0.045, 0.035)
BASE_RADIUS_M = 0.10
# Viscous friction of the cable drives (N m s/rad); integrated implicitly by MuJoCo.
JOINT_DAMPING_NMS_PER_RAD = (1.5, 1.5, 0.8, 0.8, 0.1, 0.1, 0.03)
# Reflected motor-rotor inertia (kg m^2): real (gear ratio^2 x rotor inertia) and it keeps the
# light wrist links stable under an explicit PD at 2 ms steps.
JOINT_ARMATURE_KGM2 = (0.15, 0.15, 0.06, 0.06, 0.01, 0.01, 0.003)
# Motor torque limits (N m), a choice of the order of the WAM's peak joint torques.
TORQUE_LIMIT_NM = (60.0, 60.0, 45.0, 30.0, 10.0, 10.0, 3.0)

# ---------------------------------------------------------------------------------------------
# Controller (choices): a compliant joint PD, ~10-30x softer than libbarrett's default WAM gains
# (kp 900 2500 600 500 40 40 8), so that the arm gives way in contact like the paper's. Kd is set
# for a damping ratio of ~0.7-0.9 with the joint inertias seen at READY_Q (0.6 kg payload).
# Translational stiffness at the flange over the target box: 80-900 N/m depending on direction
# and pose (vertical: 120-400 N/m), i.e. a 1 N push moves the hand by millimetres.
# ---------------------------------------------------------------------------------------------
KP_NM_PER_RAD = (75.0, 75.0, 25.0, 30.0, 10.0, 10.0, 2.0)
KD_NMS_PER_RAD = (16.0, 16.0, 4.0, 4.0, 0.5, 0.6, 0.12)

# ---------------------------------------------------------------------------------------------
# Payload (the hand) and the arm's error model (choices, calibrated; see measure_arm_error)
# ---------------------------------------------------------------------------------------------
DEFAULT_PAYLOAD_MASS_KG = 0.6
DEFAULT_PAYLOAD_COM_M = (0.0, 0.0, 0.08)  # in the flange frame: the hand hangs below the flange
DEFAULT_SEED = 0
# Kinematic calibration errors of the true arm. Their *shape* is random: Gaussian draws with
# these 1-sigma values, independent per joint / link ...
JOINT_OFFSET_ERROR_RAD = 0.004  # encoder zero offsets
LINK_LENGTH_ERROR_M = 0.002  # every DH a and d, including the nominally zero ones
LINK_TWIST_ERROR_RAD = 0.001  # DH alpha (axis misalignment)
# ... and their *size* is fixed: all draws are scaled together so that, at the same joint
# angles, the true flange is this far (RMS) from where the nominal model puts it, over
# hand-down configurations in the target box. For seeds 0-9 the largest joint offset of an arm
# is 2.5-6.5 mrad (seed 8: 8.7 mrad on J1-J4 and 11.6 on J5, its draws cancel), the largest
# link-length error 1.3-4.2 mm and the largest twist error 0.7-2.9 mrad.
KINEMATIC_ERROR_RMS_M = 0.005
# Limits on that common scale, so that no single draw is blown up to an implausible size when
# the others happen to cancel (without them seed 8 would get a 16 mrad joint offset).
KINEMATIC_ERROR_SCALE_RANGE = (0.4, 1.25)
# True link masses vs the manual's: 0 by default (the brief's model: the arm itself is known,
# the hand is not); kept as a knob.
LINK_MASS_ERROR_FRACTION = 0.0
# The hand's mass and centre of mass as the controller's gravity compensation knows them: the
# estimate is light by this fraction (cables, tendon-motor brackets and fasteners are not in an
# unweighed hand's CAD mass), so the compliant arm sags more the further it reaches ...
PAYLOAD_MASS_ERROR_FRACTION = 0.4
# ... and its centre of mass is off by this distance, in a random direction.
PAYLOAD_COM_ERROR_M = 0.02
# Together with the gains above (0.6 kg payload, 2 s settle, 50 hand-down targets) these give a
# median / max flange error of 1.09 / 2.31 cm for seed 0; seeds 0-4: medians 1.03-1.42 cm, maxima
# 2.31-2.87 cm; seeds 5-9 all in 0.8-1.6 / 2-3 cm except seed 7 (0.60 / 1.92 cm: its kinematic
# error happens to cancel the sag). The error grows with reach (gravity sag, ~0.6-1.8 cm) on top
# of the seed's kinematic error field; error-vector spread / |mean| is 0.4-1.0. The sag scales
# with the payload mass, so a heavier hand gives larger errors.

# Targets for measure_arm_error: a box in front of the robot (world frame, base at the origin
# on the table surface), the hand pointing straight down.
TARGET_BOX_LOW_M = (0.35, -0.30, 0.05)
TARGET_BOX_HIGH_M = (0.75, 0.30, 0.35)
TARGETS_SEED = 20210712  # fixed, so that arm seeds are compared on the same targets
REFERENCE_TARGETS_SEED = 7  # the configurations that define KINEMATIC_ERROR_RMS_M
# Flange pointing down (z_flange = -z_world), x_flange = -x_world: reached from READY_Q without
# turning the last joint half a revolution.
R_WORLD_HAND_DOWN = np.diag([-1.0, 1.0, -1.0])
# A nominal elbow-up configuration with the flange above the work area, pointing down.
READY_Q = (0.0, 0.8, 0.0, 1.8, 0.0, 0.5, 0.0)
HOME_GUESS_Q = READY_Q  # IK seed for hand-down poses over the table (the workcell's name)
SETTLE_S = 2.0


# ---------------------------------------------------------------------------------------------
# Model building
# ---------------------------------------------------------------------------------------------
def _quat(R: NDArray[np.float64]) -> NDArray[np.float64]:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).reshape(9))
    return q


def _set_pose(element, T: NDArray[np.float64]) -> None:
    element.pos = T[:3, 3].copy()
    element.quat = _quat(T[:3, :3])


def _link_segments(params: WamParams) -> list[list[tuple[NDArray[np.float64], NDArray[np.float64]]]]:
    """Capsule segments (start, end) of links 1..7 in each link body's own frame (metres).

    Body i's frame is DH frame i-1 (turned by the joint offset); the link's fixed transform
    F_i = Tz(d_i) Tx(a_i) Rx(alpha_i) leads to frame i. The forearm (DH d5) physically belongs
    to link 4 (the elbow), since joint 5 only turns the wrist about the forearm axis.
    """
    F = params.fixed_transforms()
    d, a = params.d_m, params.a_m
    segs: list[list[tuple[NDArray[np.float64], NDArray[np.float64]]]] = []
    z = np.array([0.0, 0.0, 1.0])
    o = np.zeros(3)
    # Link 1: shoulder yaw housing, a vertical drum below the shoulder.
    segs.append([(np.array([0.0, 0.0, -0.18]), np.array([0.0, 0.0, -0.02]))])
    # Link 2: shoulder pitch housing along the J2 axis.
    segs.append([(np.array([0.0, 0.0, -0.06]), np.array([0.0, 0.0, 0.06]))])
    # Link 3: upper arm along z (d3), then the elbow offset along x (a3).
    segs.append([(0.10 * z, d[2] * z), (d[2] * z, d[2] * z + np.array([a[2], 0.0, 0.0]))])
    # Link 4: elbow offset (a4) and the forearm along z of frame 4, ending 10 cm short of the
    # wrist centre so that the flange disc clears it at any J6 angle.
    p4, z4 = F[3][:3, 3], F[3][:3, 2]
    segs.append([(o, p4), (p4, p4 + (d[4] - 0.10) * z4)])
    # Link 5: wrist-rotate housing at the end of the forearm.
    segs.append([((d[4] - 0.10) * z, (d[4] - 0.03) * z)])
    # Link 6: wrist pitch housing along the J6 axis.
    segs.append([(np.array([0.0, 0.0, -0.04]), np.array([0.0, 0.0, 0.04]))])
    # Link 7: the flange disc, the last 4 cm before the flange (a cylinder, see add_wam).
    segs.append([(max(d[6] - 0.04, 0.0) * z, max(d[6], 0.01) * z)])
    return segs


def add_wam(spec: mujoco.MjSpec, params: WamParams, prefix: str = DEFAULT_PREFIX) -> mujoco.MjsBody:
    """Add a WAM under spec.worldbody at params.T_world_base; returns the flange body.

    The flange body's frame equals WamKinematics(params).fk(q) for the same joint angles q.
    Names: bodies `{prefix}base`, `{prefix}link{i}`, `{prefix}flange`; joints `{prefix}joint{i}`;
    torque motors `{prefix}j{i}` (i = 1..7); a site `{prefix}flange` on the flange. Contacts
    between links at most two apart are excluded: the shoulder and the wrist are spherical
    (links 2 and 6 have zero length), so such links overlap by construction.
    """
    base = spec.worldbody.add_body(name=f"{prefix}base")
    _set_pose(base, np.asarray(params.T_world_base))
    # The base column, a fixed body up to just under the shoulder drum.
    column_top = params.base_height_m - 0.18 - LINK_RADII_M[0]
    g = base.add_geom(name=f"{prefix}base_geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                      size=[BASE_RADIUS_M, column_top / 2.0, 0.0], pos=[0.0, 0.0, column_top / 2.0],
                      rgba=[0.25, 0.25, 0.28, 1.0])
    g.mass = params.base_mass_kg

    fixed = params.fixed_transforms()
    segs = _link_segments(params)
    T_parent = np.eye(4)
    T_parent[2, 3] = params.base_height_m  # frame 0 (shoulder) in the base body
    parent = base
    bodies = [base]
    for i in range(DOF):
        body = parent.add_body(name=f"{prefix}link{i + 1}")
        # Body i+1 sits at DH frame i turned by the joint offset: the hinge about z then adds
        # theta, so the body turns by theta + offset exactly as in the DH convention.
        _set_pose(body, T_parent @ rot_z(params.joint_offsets_rad[i]))
        j = body.add_joint(name=f"{prefix}joint{i + 1}", type=mujoco.mjtJoint.mjJNT_HINGE,
                           axis=[0.0, 0.0, 1.0])
        j.range = [float(params.joint_lower_rad[i]), float(params.joint_upper_rad[i])]
        j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        j.damping = [JOINT_DAMPING_NMS_PER_RAD[i], 0.0, 0.0]  # MuJoCo 4: linear term first
        j.armature = JOINT_ARMATURE_KGM2[i]
        # Split the link mass over its capsules by length, so the body mass is the published one.
        lengths = np.array([max(np.linalg.norm(e - s), 1e-3) for s, e in segs[i]])
        for k, ((s, e), length) in enumerate(zip(segs[i], lengths)):
            # Capsules, except the flange disc: a capsule's round end would reach the wrist.
            gtype = mujoco.mjtGeom.mjGEOM_CYLINDER if i == DOF - 1 else mujoco.mjtGeom.mjGEOM_CAPSULE
            cg = body.add_geom(name=f"{prefix}link{i + 1}_geom{k}", type=gtype,
                               size=[LINK_RADII_M[i], 0.0, 0.0], fromto=np.concatenate([s, e]),
                               rgba=[0.75, 0.75, 0.78, 1.0] if i % 2 == 0 else [0.45, 0.45, 0.5, 1.0])
            cg.mass = float(params.link_masses_kg[i] * length / lengths.sum())
        bodies.append(body)
        parent = body
        T_parent = fixed[i]
    T_tool = np.eye(4)
    T_tool[2, 3] = params.tool_offset_m
    flange = parent.add_body(name=f"{prefix}flange")
    _set_pose(flange, T_parent @ T_tool)
    flange.add_site(name=f"{prefix}flange", size=[0.005, 0.0, 0.0], rgba=[1.0, 0.2, 0.2, 1.0])

    for i in range(len(bodies)):
        for k in (1, 2):
            if i + k < len(bodies):
                spec.add_exclude(bodyname1=bodies[i].name, bodyname2=bodies[i + k].name)
    for i in range(DOF):
        act = spec.add_actuator(name=f"{prefix}j{i + 1}", target=f"{prefix}joint{i + 1}",
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_motor()
        act.ctrlrange = [-TORQUE_LIMIT_NM[i], TORQUE_LIMIT_NM[i]]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    return flange


@dataclass(frozen=True)
class Payload:
    """A rigid load on the flange (the hand): mass and centre of mass in the flange frame."""

    mass_kg: float = DEFAULT_PAYLOAD_MASS_KG
    com_m: tuple[float, float, float] = DEFAULT_PAYLOAD_COM_M
    # Principal inertia about the COM (kg m^2); None: a solid 10 cm cube of that mass.
    inertia_kgm2: tuple[float, float, float] | None = None

    def inertia(self) -> NDArray[np.float64]:
        """Principal moments of inertia about the COM (kg m^2)."""
        if self.inertia_kgm2 is not None:
            return np.array(self.inertia_kgm2, dtype=float)
        side_m = 0.10
        return np.full(3, self.mass_kg * side_m**2 / 6.0)


@dataclass(frozen=True)
class PayloadError:
    """How badly the controller knows the payload: mass x (1 + mass_fraction), COM + com_m."""

    mass_fraction: float
    com_m: tuple[float, float, float]

    def estimate(self, true: Payload) -> Payload:
        """The payload as the controller's gravity compensation believes it to be."""
        return Payload(mass_kg=max(true.mass_kg * (1.0 + self.mass_fraction), 0.0),
                       com_m=tuple(float(c + e) for c, e in zip(true.com_m, self.com_m)),
                       inertia_kgm2=true.inertia_kgm2)


def add_payload(flange: mujoco.MjsBody, payload: Payload, name: str) -> mujoco.MjsBody:
    """Attach a mass-only body (no collision geometry) to the flange; stands in for the hand."""
    body = flange.add_body(name=name)
    body.explicitinertial = True
    body.mass = max(payload.mass_kg, 1e-9)
    body.ipos = np.array(payload.com_m, dtype=float)
    body.inertia = np.maximum(payload.inertia(), 1e-12)
    return body


# ---------------------------------------------------------------------------------------------
# Error model
# ---------------------------------------------------------------------------------------------
_REFERENCE_CONFIGS: dict[bytes, NDArray[np.float64]] = {}


def reference_configurations(nominal: WamParams, n: int = 30) -> NDArray[np.float64]:
    """Hand-down joint configurations of the nominal arm over the target box (cached)."""
    key = b"".join(np.asarray(getattr(nominal, f), dtype=float).tobytes() for f in (
        "a_m", "alpha_rad", "d_m", "joint_offsets_rad", "T_world_base")) + str(n).encode()
    if key not in _REFERENCE_CONFIGS:
        kin = WamKinematics(nominal)
        qs = []
        # A fixed stream, distinct from the measurement targets.
        for p in sample_targets(4 * n, seed=REFERENCE_TARGETS_SEED):
            if len(qs) == n:
                break
            T = np.eye(4)
            T[:3, :3] = R_WORLD_HAND_DOWN
            T[:3, 3] = nominal.T_world_base[:3, :3] @ p + nominal.T_world_base[:3, 3]
            try:
                qs.append(kin.ik(T, np.array(READY_Q)))
            except IKError:
                continue
        _REFERENCE_CONFIGS[key] = np.array(qs)
    return _REFERENCE_CONFIGS[key]


def kinematic_error_rms(true_params: WamParams, nominal_params: WamParams) -> float:
    """RMS flange position difference (m), true vs nominal FK, over the reference configurations."""
    kt, kn = WamKinematics(true_params), WamKinematics(nominal_params)
    Q = reference_configurations(nominal_params)
    d = [kt.fk(q)[:3, 3] - kn.fk(q)[:3, 3] for q in Q]
    return float(np.sqrt(np.mean(np.sum(np.square(d), axis=1))))


def sample_arm_errors(
    seed: int = DEFAULT_SEED,
    nominal: WamParams | None = None,
    kinematic_error_rms_m: float | None = KINEMATIC_ERROR_RMS_M,
    joint_offset_error_rad: float = JOINT_OFFSET_ERROR_RAD,
    link_length_error_m: float = LINK_LENGTH_ERROR_M,
    link_twist_error_rad: float = LINK_TWIST_ERROR_RAD,
    link_mass_error_fraction: float = LINK_MASS_ERROR_FRACTION,
    payload_mass_error_fraction: float = PAYLOAD_MASS_ERROR_FRACTION,
    payload_com_error_m: float = PAYLOAD_COM_ERROR_M,
) -> tuple[WamParams, WamParams, PayloadError]:
    """A seeded WAM with calibration errors: (true_params, nominal_params, payload_error).

    Build the simulated arm from true_params; give the controller nominal_params and
    payload_error.estimate(true_payload). Same seed, same errors. kinematic_error_rms_m=None
    keeps the raw Gaussian draws instead of scaling them to that RMS flange error.
    """
    nominal = WamParams.nominal() if nominal is None else nominal
    rng = np.random.default_rng(seed)
    d_off = rng.normal(0.0, joint_offset_error_rad, DOF)
    d_a = rng.normal(0.0, link_length_error_m, DOF)
    d_d = rng.normal(0.0, link_length_error_m, DOF)
    d_alpha = rng.normal(0.0, link_twist_error_rad, DOF)
    mass_scale = np.clip(1.0 + rng.normal(0.0, link_mass_error_fraction, DOF), 0.5, 1.5)
    com_dir = rng.normal(size=3)
    com_dir /= np.linalg.norm(com_dir)

    def perturbed(scale: float) -> WamParams:
        return nominal.replace(
            joint_offsets_rad=nominal.joint_offsets_rad + scale * d_off,
            a_m=nominal.a_m + scale * d_a,
            d_m=nominal.d_m + scale * d_d,
            alpha_rad=nominal.alpha_rad + scale * d_alpha,
            link_masses_kg=nominal.link_masses_kg * mass_scale,
        )

    true = perturbed(1.0)
    if kinematic_error_rms_m is not None:
        raw = kinematic_error_rms(true, nominal)
        scale = kinematic_error_rms_m / raw if raw > 0 else 0.0
        true = perturbed(float(np.clip(scale, *KINEMATIC_ERROR_SCALE_RANGE)))
    payload_error = PayloadError(
        mass_fraction=-payload_mass_error_fraction,
        com_m=tuple(float(x) for x in payload_com_error_m * com_dir),
    )
    return true, nominal, payload_error


# ---------------------------------------------------------------------------------------------
# Controller
# ---------------------------------------------------------------------------------------------
class LowImpedanceController:
    """Compliant joint PD plus gravity compensation from the nominal model and a payload estimate.

    tau = Kp (q_target - q) + Kd (qdot_target - qdot) + g_nominal(q), clipped to the motor
    limits. g_nominal comes from a private MuJoCo model of the nominal arm carrying the estimated
    payload (mj_rne at zero velocity), so it is wrong exactly where the controller's beliefs are.
    """

    def __init__(
        self,
        nominal_params: WamParams,
        payload_estimate: Payload | None = None,
        kp_nm_per_rad: Sequence[float] = KP_NM_PER_RAD,
        kd_nms_per_rad: Sequence[float] = KD_NMS_PER_RAD,
    ):
        self.kp = np.array(kp_nm_per_rad, dtype=float)
        self.kd = np.array(kd_nms_per_rad, dtype=float)
        self.torque_limit = np.array(TORQUE_LIMIT_NM, dtype=float)
        spec = mujoco.MjSpec()
        apply_default_options(spec)
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        flange = add_wam(spec, nominal_params, prefix="")
        if payload_estimate is not None and payload_estimate.mass_kg > 0:
            add_payload(flange, payload_estimate, "payload_estimate")
        self._m = spec.compile()
        self._d = mujoco.MjData(self._m)
        self._g = np.zeros(self._m.nv)
        self._qpos = self._d.qpos  # views: writing them in place avoids allocations per call

    def gravity(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """Gravity torques (N m) the nominal model predicts at q (an internal buffer: copy to keep)."""
        m, d = self._m, self._d
        self._qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_rne(m, d, 0, self._g)  # qvel is always zero here: bias = gravity
        return self._g

    def torques(
        self,
        q: NDArray[np.float64],
        qdot: NDArray[np.float64],
        q_target: NDArray[np.float64],
        qdot_target: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """Motor torques (N m, 7) for encoder angles q, velocities qdot and set-point q_target."""
        err_v = -qdot if qdot_target is None else qdot_target - qdot
        tau = self.kp * (q_target - q) + self.kd * err_v + self.gravity(q)
        return np.clip(tau, -self.torque_limit, self.torque_limit)


# ---------------------------------------------------------------------------------------------
# The Arm interface on top of MuJoCo
# ---------------------------------------------------------------------------------------------
def make_step_fn(model: mujoco.MjModel, data: mujoco.MjData,
                 controls: Sequence[Callable[[mujoco.MjModel, mujoco.MjData], None]]) -> StepFn:
    """A minimal physics loop for standalone use: run every control callback, then mj_step."""

    def step_fn(n_steps: int) -> None:
        for _ in range(n_steps):
            for c in controls:
                c(model, data)
            mujoco.mj_step(model, data)

    return step_fn


class SimArm(Arm):
    """The simulated WAM behind the Arm interface; the owner of the physics loop steps it.

    Protocol: the owner (the workcell) calls `apply_control(model, data)` before every mj_step
    and passes `step_fn(n_steps)`, which advances physics by n steps (running every device's
    control and any scheduled sensors). The blocking calls (`execute`, `wait`) set a
    time-stamped set-point trajectory and call step_fn; `apply_control` evaluates that
    trajectory at data.time, so the owner may step in chunks of any size. After placing the
    arm by hand (mj_resetData, writing qpos) call `reset_joints`, which also restarts the
    set-point at the current data.time.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        nominal_params: WamParams,
        controller: LowImpedanceController,
        step_fn: StepFn | None = None,
        prefix: str = DEFAULT_PREFIX,
        encoder_noise_rad: float = 0.0,
        seed: int = DEFAULT_SEED,
    ):
        self._model, self._data = model, data
        self._nominal = WamKinematics(nominal_params)
        self.controller = controller
        self.step_fn = step_fn
        jids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{prefix}joint{i + 1}") for i in range(DOF)]
        aids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{prefix}j{i + 1}") for i in range(DOF)]
        if min(jids) < 0 or min(aids) < 0:
            raise ValueError(f"no WAM with prefix {prefix!r} in this model")
        self._qadr = np.array([model.jnt_qposadr[j] for j in jids])
        self._vadr = np.array([model.jnt_dofadr[j] for j in jids])
        self._aids = np.array(aids)
        self.flange_body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{prefix}flange")
        self._encoder_noise = float(encoder_noise_rad)
        self._rng = np.random.default_rng(seed)
        # Set-point trajectory: way-point times (s, absolute sim time) and joint way-points.
        q0 = self._true_q()
        self._times = np.array([data.time])
        self._points = q0[None, :].copy()

    # -- what the controller may read ---------------------------------------------------------
    @property
    def dof(self) -> int:
        return DOF

    def joint_positions(self) -> NDArray[np.float64]:
        """Encoder readings (rad): the true joint angles plus optional Gaussian noise."""
        q = self._true_q()
        if self._encoder_noise > 0:
            q = q + self._rng.normal(0.0, self._encoder_noise, DOF)
        return q

    def nominal_model(self) -> WamKinematics:
        """The arm's own (wrong) kinematic model: WamKinematics of the nominal parameters."""
        return self._nominal

    # -- commands -------------------------------------------------------------------------------
    def command_joint_positions(self, q_target: NDArray[np.float64]) -> None:
        """Jump the set-point to q_target (clipped to the joint limits); returns at once."""
        q = self._clip(np.asarray(q_target, dtype=float).reshape(DOF))
        self._times = np.array([self._data.time])
        self._points = q[None, :]

    def execute(self, trajectory: NDArray[np.float64], duration_s: float, settle_s: float = 0.3) -> None:
        """Follow way-points evenly spaced over duration_s, then hold the last for settle_s.

        The set-point is interpolated linearly (with the segment velocity fed forward). If the
        first way-point is not the current set-point, the motion starts from the current
        set-point and the way-points come at duration_s * k / N, k = 1..N. Way-points are
        clipped to the joint limits. Blocks: steps physics through step_fn.
        """
        traj = np.atleast_2d(np.asarray(trajectory, dtype=float))
        if traj.shape[1] != DOF or len(traj) == 0:
            raise ValueError(f"trajectory must be N x {DOF}, got {traj.shape}")
        if duration_s < 0 or settle_s < 0:
            raise ValueError("duration_s and settle_s must be >= 0")
        traj = self._clip(traj)
        t0 = self._data.time
        current = self.setpoint(t0)[0]
        if not np.allclose(traj[0], current, atol=1e-6):
            traj = np.vstack([current, traj])
        if len(traj) == 1 or duration_s == 0:
            times = np.array([t0])
            traj = traj[-1:]
        else:
            times = t0 + np.linspace(0.0, duration_s, len(traj))
        self._times, self._points = times, traj
        self.wait(duration_s + settle_s)

    def wait(self, duration_s: float) -> None:
        """Let duration_s of simulated time pass under control (blocks)."""
        if self.step_fn is None:
            raise RuntimeError("SimArm has no step_fn: the owner of the physics loop must supply one")
        n = int(round(duration_s / self._model.opt.timestep))
        if n > 0:
            self.step_fn(n)

    # -- called by the physics loop ----------------------------------------------------------
    def setpoint(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Set-point position and velocity of the current trajectory at sim time t."""
        times, pts = self._times, self._points
        if len(times) == 1 or t <= times[0]:
            return pts[0], np.zeros(DOF)
        if t >= times[-1]:
            return pts[-1], np.zeros(DOF)
        k = int(np.searchsorted(times, t, side="right")) - 1
        dt = times[k + 1] - times[k]
        s = (t - times[k]) / dt
        v = (pts[k + 1] - pts[k]) / dt
        return pts[k] + s * (pts[k + 1] - pts[k]), v

    def apply_control(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Write the controller's motor torques into data.ctrl; call before every mj_step."""
        q_t, v_t = self.setpoint(data.time)
        q = data.qpos[self._qadr]
        qd = data.qvel[self._vadr]
        data.ctrl[self._aids] = self.controller.torques(q, qd, q_t, v_t)

    # -- ground truth (simulation only: evaluator and tests) ---------------------------------------
    def true_flange_pose(self) -> NDArray[np.float64]:
        """4x4 world pose of the true flange (ground truth; not for the controller)."""
        T = np.eye(4)
        T[:3, :3] = self._data.xmat[self.flange_body_id].reshape(3, 3)
        T[:3, 3] = self._data.xpos[self.flange_body_id]
        return T

    def reset_joints(self, q: ArrayLike) -> None:
        """Place the arm at rest at q and hold it there (scene set-up, not a motion)."""
        q = self._clip(np.asarray(q, dtype=float).reshape(DOF))
        self._data.qpos[self._qadr] = q
        self._data.qvel[self._vadr] = 0.0
        self.command_joint_positions(q)

    reset = reset_joints  # the workcell's name for it

    def _true_q(self) -> NDArray[np.float64]:
        return self._data.qpos[self._qadr].copy()

    def _clip(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.clip(q, self._nominal.lower, self._nominal.upper)


def payload_from_model(model: mujoco.MjModel, flange_body_id: int) -> Payload:
    """What hangs under the flange (the hand at its qpos0 state): mass and COM in the flange frame."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    mass = float(model.body_subtreemass[flange_body_id])
    if mass <= 0:
        return Payload(mass_kg=0.0, com_m=(0.0, 0.0, 0.0))
    R = data.xmat[flange_body_id].reshape(3, 3)
    com = R.T @ (data.subtree_com[flange_body_id] - data.xpos[flange_body_id])
    return Payload(mass_kg=mass, com_m=tuple(float(c) for c in com))


class ArmDriver(SimArm):
    """A SimArm that builds its own controller: nominal model + the payload as badly known.

    The true payload is weighed from the model (everything under the flange body: the hand);
    the controller gets payload_error.estimate(that). true_params is only used to check that
    the model's arm really is the one built from them (flange pose at the current qpos).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        true_params: WamParams,
        nominal_params: WamParams,
        payload_error: PayloadError,
        step_fn: StepFn | None = None,
        prefix: str = DEFAULT_PREFIX,
        seed: int = DEFAULT_SEED,
        encoder_noise_rad: float = 0.0,
    ):
        flange_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{prefix}flange")
        if flange_id < 0:
            raise ValueError(f"no WAM with prefix {prefix!r} in this model")
        self.true_payload = payload_from_model(model, flange_id)
        self.payload_estimate = payload_error.estimate(self.true_payload)
        controller = LowImpedanceController(nominal_params, self.payload_estimate)
        super().__init__(model, data, nominal_params, controller, step_fn=step_fn, prefix=prefix,
                         encoder_noise_rad=encoder_noise_rad, seed=seed)
        self._check_model(true_params)

    def _check_model(self, true_params: WamParams) -> None:
        d = mujoco.MjData(self._model)
        d.qpos[:] = self._data.qpos
        mujoco.mj_kinematics(self._model, d)
        T = WamKinematics(true_params).fk(d.qpos[self._qadr])
        if np.abs(d.xpos[self.flange_body_id] - T[:3, 3]).max() > 1e-9:
            raise ValueError("the model's arm was not built from true_params")


# ---------------------------------------------------------------------------------------------
# Standalone scene and the error measurement
# ---------------------------------------------------------------------------------------------
def build_arm_scene(
    true_params: WamParams,
    payload: Payload | None = None,
    prefix: str = DEFAULT_PREFIX,
) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """A scene with only the (true) arm and an optional payload: for tests and calibration."""
    spec = mujoco.MjSpec()
    apply_default_options(spec)
    flange = add_wam(spec, true_params, prefix=prefix)
    if payload is not None and payload.mass_kg > 0:
        add_payload(flange, payload, f"{prefix}payload")
    model = spec.compile()
    return model, mujoco.MjData(model)


def sample_targets(n: int, seed: int = TARGETS_SEED) -> NDArray[np.float64]:
    """n positions uniformly in the target box (world frame, metres)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(TARGET_BOX_LOW_M, TARGET_BOX_HIGH_M, size=(n, 3))


def measure_arm_error(
    seed: int = DEFAULT_SEED,
    n_targets: int = 50,
    payload_mass_kg: float = DEFAULT_PAYLOAD_MASS_KG,
    settle_s: float = SETTLE_S,
    targets_seed: int = TARGETS_SEED,
) -> dict:
    """End-effector error of the simulated WAM commanded through its nominal model.

    For each reachable target (hand pointing down) in the box in front of the robot: IK on the
    nominal model, command those joints, let the arm settle for settle_s, compare the true
    flange position with the target. The arm carries a payload of payload_mass_kg (the hand)
    that the controller's gravity compensation underestimates. Returns a dict: median_cm,
    max_cm, errors_cm (list), error_vectors_m (list of [x, y, z], true - target), targets_m,
    n_in_contact (targets where the arm touched itself: should be 0) and seed.
    """
    true_params, nominal_params, payload_error = sample_arm_errors(seed)
    payload = Payload(mass_kg=payload_mass_kg)
    model, data = build_arm_scene(true_params, payload)
    # Wired as the workcell wires it: the driver weighs the payload and misjudges it.
    arm = ArmDriver(model, data, true_params, nominal_params, payload_error)
    arm.step_fn = make_step_fn(model, data, [arm.apply_control])
    kin = arm.nominal_model()
    q_ready = np.array(READY_Q)
    errors_m: list[NDArray[np.float64]] = []
    targets: list[NDArray[np.float64]] = []
    n_contacts = 0
    # Candidates come from one fixed stream; unreachable ones are skipped (none are, so far).
    candidates = sample_targets(20 * n_targets, targets_seed)
    for p in candidates:
        if len(errors_m) == n_targets:
            break
        T = np.eye(4)
        T[:3, :3] = R_WORLD_HAND_DOWN
        T[:3, 3] = p
        try:
            q_cmd = kin.ik(T, q_ready)
        except IKError:
            continue
        mujoco.mj_resetData(model, data)
        arm.reset_joints(q_cmd)
        arm.wait(settle_s)
        n_contacts += int(data.ncon > 0)  # a self-collision would spoil the measurement
        errors_m.append(arm.true_flange_pose()[:3, 3] - p)
        targets.append(p)
    if len(errors_m) < n_targets:
        raise RuntimeError(f"only {len(errors_m)} of {n_targets} targets were reachable")
    E = np.array(errors_m)
    err_cm = np.linalg.norm(E, axis=1) * 100.0
    return {
        "seed": seed,
        "median_cm": float(np.median(err_cm)),
        "max_cm": float(np.max(err_cm)),
        "errors_cm": err_cm.tolist(),
        "error_vectors_m": E.tolist(),
        "targets_m": np.array(targets).tolist(),
        "n_in_contact": n_contacts,
    }
