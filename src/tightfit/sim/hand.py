"""The simulated underactuated 3-finger hand (Yale OpenHand Model O) and its Hand binding.

`add_hand` builds the hand from the constants in `tightfit.robot.openhand` under any body (the
arm's flange in the workcell): a palm, three 2-link fingers with joint springs, one fixed tendon
per finger (coefficients r_p, r_d) and one position actuator per tendon whose control is the
actuator pulley angle a (gear 1/r_a, so the actuator length is (r_p q_p + r_d q_d)/r_a). The
actuator force is the motor torque, limited to [0, MOTOR_TORQUE_LIMIT_NM]: a tendon only pulls.
Nothing else: no joint actuators, no sensors (the hand has none on the real robot).

`SimHand` implements `tightfit.robot.interfaces.Hand` on (model, data) and lets the owner of the
simulation step physics through a callable.
"""
from __future__ import annotations

from typing import Callable

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from tightfit.robot import openhand as oh
from tightfit.robot.interfaces import Hand
from tightfit.sim.physics import stiffen_geom

PALM_RGBA = (0.25, 0.25, 0.28, 1.0)
LINK_RGBA = (0.15, 0.15, 0.15, 1.0)
TIP_RGBA = (0.9, 0.45, 0.1, 1.0)
LINK_FRICTION = (0.5, 0.005, 0.0001)  # 3-D printed links: only the pads are meant to grip
FINGERTIP_CONDIM = 4  # soft-finger pads: torsional friction steadies the object about the normals
JOINT_LIMIT_SOLREF = (0.004, 1.0)  # joint stops: time constant (>= 2 steps), damping ratio


def _yaw_quat(yaw: float) -> list[float]:
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def _finger_base_quat(yaw: float) -> list[float]:
    """Finger frame yawed about palm z, then the proximal link leaned outward by the splay."""
    q = np.zeros(4)
    tilt = np.array([np.cos(-oh.PROXIMAL_SPLAY_RAD / 2), 0.0, np.sin(-oh.PROXIMAL_SPLAY_RAD / 2), 0.0])
    mujoco.mju_mulQuat(q, np.asarray(_yaw_quat(yaw)), tilt)
    return q.tolist()


def joint_names(prefix: str = "hand/") -> list[str]:
    """The six finger joint names, (proximal, distal) per finger, thumb first."""
    return [f"{prefix}f{i}_{j}" for i in range(oh.N_FINGERS) for j in ("prox", "dist")]


def actuator_names(prefix: str = "hand/") -> list[str]:
    """The three tendon actuator names, thumb first."""
    return [f"{prefix}a{i}" for i in range(oh.N_FINGERS)]


def fingertip_geom_names(prefix: str = "hand/") -> list[str]:
    """The three fingertip sphere geom names, thumb first."""
    return [f"{prefix}f{i}_tip" for i in range(oh.N_FINGERS)]


def add_hand(parent: mujoco.MjsBody, prefix: str = "hand/") -> dict:
    """Add the hand under `parent` (its back face on the parent's origin, palm z = parent z).

    Returns the names of what was added: palm body, joints, tendons, actuators, fingertip and
    link geoms, all starting with `prefix`.
    """
    child = mujoco.MjSpec()
    child.compiler.degree = False
    palm = child.worldbody.add_body(name="palm", pos=[0.0, 0.0, oh.PALM_THICKNESS_M])
    hx, hy = oh.PALM_HALF_SIZE_M
    pg = palm.add_geom(name="palm_geom", type=mujoco.mjtGeom.mjGEOM_BOX,
                       size=[hx, hy, oh.PALM_THICKNESS_M / 2], pos=[0.0, 0.0, -oh.PALM_THICKNESS_M / 2],
                       mass=oh.PALM_MASS_KG, rgba=list(PALM_RGBA), friction=list(LINK_FRICTION))
    stiffen_geom(pg)
    palm.add_site(name="palm_frame", size=[0.004, 0.0, 0.0], rgba=[1.0, 1.0, 1.0, 0.3])
    tips, links = [], []
    for i in range(oh.N_FINGERS):
        base, _ = oh.finger_frame(i)
        yaw = float(oh.FINGER_BASE_YAW_RAD[i])
        # Knuckle block: looks only (contype 0); the joint axis sits on it.
        palm.add_geom(name=f"f{i}_knuckle", type=mujoco.mjtGeom.mjGEOM_BOX,
                      size=[0.008, 0.011, oh.KNUCKLE_HEIGHT_M / 2],
                      pos=[base[0], base[1], oh.KNUCKLE_HEIGHT_M / 2], quat=_yaw_quat(yaw),
                      contype=0, conaffinity=0, mass=0.0, rgba=list(PALM_RGBA))
        prox = palm.add_body(name=f"f{i}_proximal", pos=base.tolist(), quat=_finger_base_quat(yaw))
        _add_finger_joint(prox, f"f{i}_prox", oh.K_P_NM_RAD, oh.Q_P_REST_RAD, oh.Q_P_RANGE_RAD)
        g = prox.add_geom(name=f"f{i}_prox_link", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                          fromto=[0.0, 0.0, 0.0, 0.0, 0.0, oh.PROXIMAL_LENGTH_M],
                          size=[oh.PROXIMAL_LINK_RADIUS_M, 0.0, 0.0], mass=oh.PROXIMAL_MASS_KG,
                          rgba=list(LINK_RGBA), friction=list(LINK_FRICTION))
        stiffen_geom(g)
        links.append(g.name)
        dist = prox.add_body(name=f"f{i}_distal", pos=[0.0, 0.0, oh.PROXIMAL_LENGTH_M])
        _add_finger_joint(dist, f"f{i}_dist", oh.K_D_NM_RAD, oh.Q_D_REST_RAD, oh.Q_D_RANGE_RAD)
        # The distal capsule stops short of the pad so that the sphere makes the contact.
        g = dist.add_geom(name=f"f{i}_dist_link", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                          fromto=[0.0, 0.0, 0.0, 0.0, 0.0, oh.DISTAL_LENGTH_M - oh.FINGERTIP_RADIUS_M],
                          size=[oh.DISTAL_LINK_RADIUS_M, 0.0, 0.0], mass=0.7 * oh.DISTAL_MASS_KG,
                          rgba=list(LINK_RGBA), friction=list(LINK_FRICTION))
        stiffen_geom(g)
        links.append(g.name)
        tip = dist.add_geom(name=f"f{i}_tip", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                            pos=[0.0, 0.0, oh.DISTAL_LENGTH_M], size=[oh.FINGERTIP_RADIUS_M, 0.0, 0.0],
                            mass=0.3 * oh.DISTAL_MASS_KG, rgba=list(TIP_RGBA),
                            friction=list(oh.FINGERTIP_FRICTION), condim=FINGERTIP_CONDIM)
        stiffen_geom(tip)
        tips.append(tip.name)
        # The proximal link starts inside the knuckle: never collide it with the palm.
        child.add_exclude(bodyname1="palm", bodyname2=f"f{i}_proximal")
        tendon = child.add_tendon(name=f"f{i}_tendon")
        tendon.wrap_joint(f"f{i}_prox", oh.R_P_M)
        tendon.wrap_joint(f"f{i}_dist", oh.R_D_M)
        act = child.add_actuator(name=f"a{i}", target=tendon.name, trntype=mujoco.mjtTrn.mjTRN_TENDON)
        # Position servo on the actuator angle: length = tendon / r_a, force = motor torque.
        act.gear = [1.0 / oh.R_A_M, 0.0, 0.0, 0.0, 0.0, 0.0]
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        act.gainprm[0] = oh.SERVO_STIFFNESS_NM_RAD
        act.biasprm[0] = 0.0
        act.biasprm[1] = -oh.SERVO_STIFFNESS_NM_RAD
        act.biasprm[2] = -oh.SERVO_DAMPING_NMS_RAD
        act.ctrlrange = list(oh.ACTUATOR_RANGE_RAD)
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        # A tendon cannot push: the motor torque is one-sided.
        act.forcerange = [0.0, oh.MOTOR_TORQUE_LIMIT_NM]
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    parent.add_frame().attach_body(palm, prefix, "")
    return {
        "palm_body": f"{prefix}palm",
        "palm_site": f"{prefix}palm_frame",
        "joints": joint_names(prefix),
        "tendons": [f"{prefix}f{i}_tendon" for i in range(oh.N_FINGERS)],
        "actuators": actuator_names(prefix),
        "fingertip_geoms": [prefix + t for t in tips],
        "link_geoms": [prefix + g for g in links] + [f"{prefix}palm_geom"],
        "bodies": [f"{prefix}palm"] + [f"{prefix}f{i}_{b}" for i in range(oh.N_FINGERS)
                                       for b in ("proximal", "distal")],
    }


def _add_finger_joint(body: mujoco.MjsBody, name: str, stiffness: float, rest: float,
                      limits: tuple[float, float]) -> None:
    body.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0.0, 1.0, 0.0],
                   stiffness=stiffness, springref=rest, damping=oh.JOINT_DAMPING_NMS_RAD,
                   armature=oh.JOINT_ARMATURE_KG_M2, range=list(limits),
                   limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                   # Hard stops: the default (0.02 s) limit lets the full tendon pull push the
                   # light distal link ~0.05 rad through its stop.
                   solref_limit=list(JOINT_LIMIT_SOLREF))


class SimHand(Hand):
    """The Hand interface over a compiled model that contains `add_hand(..., prefix)`.

    step_fn(n) must advance the simulation by n physics steps (the workcell's stepping, which
    also runs its clock and camera); set_actuators ramps the controls one step at a time.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, step_fn: Callable[[int], None],
                 prefix: str = "hand/") -> None:
        self.model = model
        self.data = data
        self._step = step_fn
        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in actuator_names(prefix)]
        if min(ids) < 0:
            raise KeyError(f"model has no hand actuators named {actuator_names(prefix)}")
        self._ids = np.asarray(ids)
        self._lo = model.actuator_ctrlrange[self._ids, 0].copy()
        self._hi = model.actuator_ctrlrange[self._ids, 1].copy()
        self._cmd = np.clip(data.ctrl[self._ids].copy(), self._lo, self._hi)

    @property
    def n_actuators(self) -> int:
        return oh.N_FINGERS

    @property
    def actuator_range(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self._lo.copy(), self._hi.copy()

    def commanded(self) -> NDArray[np.float64]:
        return self._cmd.copy()

    def set_actuators(self, a: ArrayLike, duration_s: float = 0.2) -> None:
        """Ramp the three actuator angles linearly to a (rad, clipped to range) over duration_s."""
        target = np.clip(np.asarray(a, dtype=float).reshape(oh.N_FINGERS), self._lo, self._hi)
        if not np.all(np.isfinite(target)):
            raise ValueError(f"non-finite hand command {a!r}")
        start = self._cmd.copy()
        n = max(1, int(round(duration_s / self.model.opt.timestep)))
        for k in range(1, n + 1):
            self._cmd = start + (target - start) * (k / n)
            self.data.ctrl[self._ids] = self._cmd
            self._step(1)
        self._cmd = target
