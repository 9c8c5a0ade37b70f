"""A small standalone MuJoCo rig for checking the hand model against the simulated hand.

A table, one peg standing on it, and the hand palm down on a wrist carriage driven by three stiff
slide-joint servos (tests/test_hand.py builds its rig on this one). Ground truth (fingertip
positions, peg pose) is read only by evaluation code: the learned model g never sees it.
"""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from tightfit.geometry.profiles import Profile
from tightfit.robot import openhand as oh
from tightfit.sim.hand import SimHand, add_hand, fingertip_geom_names, joint_names
from tightfit.sim.objects import PEG_HEIGHT_M, PegSpec, add_peg
from tightfit.sim.physics import apply_default_options, stiffen_geom

CONTACT_BELOW_TOP_M = 0.012  # where the fingertips should land on the peg
LIFT_M = 0.10
FLANGE_DOWN_QUAT = (0.0, 1.0, 0.0, 0.0)  # 180 deg about x: palm z = world -z, palm y = world -y
# How the paper's pegs stand for the grasp (yaw about world z), as in tests/test_hand.py.
PEG_YAW_RAD = {"small_circle": 0.0, "large_circle": 0.0, "pear": np.pi, "triangle": np.pi / 6,
               "rectangle": np.pi / 2}


@dataclass(frozen=True)
class GraspSetup:
    """One grasp: which outline, how it stands, where the hand goes and how hard it squeezes."""

    profile: Profile
    yaw_rad: float = 0.0
    offset_m: tuple[float, float] = (0.0, 0.0)  # wrist placement error in world x, y
    squeeze_rad: float = oh.GRASP_SQUEEZE_RAD


class HandRig:
    """A table, a peg (none without a setup) and the hand on a servoed x-y-z wrist carriage.

    flange_quat turns the hand on the carriage (default palm down); extra(spec) adds to the
    scene before it is compiled (tests use it for obstacles).
    """

    def __init__(self, setup: GraspSetup | None, wrist_pos=(0.0, 0.0, 0.32), flange_quat=FLANGE_DOWN_QUAT,
                 gravity: bool = True, extra=None) -> None:
        self.setup = setup
        spec = mujoco.MjSpec()
        apply_default_options(spec)
        if not gravity:
            spec.option.gravity = [0.0, 0.0, 0.0]
        table = spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.4, 0.4, 0.02],
                                        pos=[0.0, 0.0, -0.02], friction=[0.5, 0.005, 0.0001])
        stiffen_geom(table)
        carriage = spec.worldbody.add_body(name="carriage")
        for axis, label in (((1, 0, 0), "x"), ((0, 1, 0), "y"), ((0, 0, 1), "z")):
            carriage.add_joint(name=f"w{label}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=list(axis))
        carriage.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.01, 0, 0], mass=0.5, contype=0, conaffinity=0)
        flange = carriage.add_body(name="flange", quat=list(flange_quat))
        add_hand(flange)
        for label in "xyz":  # stiff, critically damped wrist servos (like a well-tuned arm)
            act = spec.add_actuator(name=f"w{label}", target=f"w{label}", trntype=mujoco.mjtTrn.mjTRN_JOINT)
            act.gainprm[0] = 3e4
            act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
            act.biasprm[1] = -3e4
            act.biasprm[2] = -400.0
        if setup is not None:
            yaw = setup.yaw_rad
            add_peg(spec, PegSpec(setup.profile), "peg", quat=(np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)))
        if extra is not None:
            extra(spec)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m, d = self.model, self.data
        self.wrist_ids = np.array([m.actuator(f"w{lab}").id for lab in "xyz"])
        for k, lab in enumerate("xyz"):
            d.qpos[m.joint(f"w{lab}").qposadr[0]] = wrist_pos[k]
        d.ctrl[self.wrist_ids] = wrist_pos
        mujoco.mj_forward(m, d)
        self.hand = SimHand(m, d, self.step)
        self.palm = m.body("hand/palm").id
        self.peg = m.body("peg").id if setup is not None else -1
        self.tip_geoms = np.array([m.geom(n).id for n in fingertip_geom_names()])
        self.peg_geom = m.geom("peg_geom").id if setup is not None else -1
        self.joint_adr = np.array([m.joint(n).qposadr[0] for n in joint_names()])

    def step(self, n: int) -> None:
        for _ in range(n):
            mujoco.mj_step(self.model, self.data)

    def q(self) -> NDArray[np.float64]:
        """Joint angles, shape (3, 2): (proximal, distal) per finger, thumb first."""
        return self.data.qpos[self.joint_adr].reshape(3, 2).copy()

    def move_wrist(self, target: ArrayLike, duration_s: float) -> None:
        """Minimum-jerk wrist move."""
        p0 = self.data.ctrl[self.wrist_ids].copy()
        target = np.asarray(target, dtype=float)
        n = max(1, int(round(duration_s / self.model.opt.timestep)))
        for k in range(1, n + 1):
            s = k / n
            self.data.ctrl[self.wrist_ids] = p0 + (target - p0) * (10 * s**3 - 15 * s**4 + 6 * s**5)
            mujoco.mj_step(self.model, self.data)

    # --- ground truth ------------------------------------------------------------------------
    def fingertips_in_palm(self) -> NDArray[np.float64]:
        """Fingertip sphere centres in the palm frame (3, 3)."""
        Rp = self.data.xmat[self.palm].reshape(3, 3)
        return (self.data.geom_xpos[self.tip_geoms] - self.data.xpos[self.palm]) @ Rp

    def peg_in_palm(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Peg position and rotation in the palm frame."""
        Rp = self.data.xmat[self.palm].reshape(3, 3)
        return Rp.T @ (self.data.xpos[self.peg] - self.data.xpos[self.palm]), Rp.T @ self.data.xmat[self.peg].reshape(3, 3)

    def tips_touching(self, tol_m: float = 1e-3) -> int:
        n = 0
        for g in self.tip_geoms:
            n += mujoco.mj_geomDistance(self.model, self.data, int(g), self.peg_geom, 0.01, None) < tol_m
        return int(n)

    def peg_height_m(self) -> float:
        return float(self.data.xpos[self.peg][2])

    # --- the grasp, as a sensorless controller would do it ------------------------------------
    def grasp_plan(self) -> tuple[NDArray[np.float64], float]:
        """Grasp command from the peg's nominal outline and the wrist height for the contact."""
        s = self.setup
        c, sn = np.cos(s.yaw_rad), np.sin(s.yaw_rad)
        world_xy = s.profile.vertices @ np.array([[c, -sn], [sn, c]]).T
        palm_xy = world_xy * np.array([1.0, -1.0])  # palm y = world -y with the hand palm down
        widths = oh.grasp_widths(palm_xy)
        cmd = oh.grasp_command(widths, s.squeeze_rad)
        depth = oh.fingertip_at_contact(float(widths[oh.THUMB]), oh.THUMB)[2]
        wrist_z = PEG_HEIGHT_M - CONTACT_BELOW_TOP_M + depth + oh.PALM_THICKNESS_M
        return cmd, wrist_z

    def grasp_and_lift(self) -> NDArray[np.float64]:
        """Descend over the peg, close, lift by LIFT_M and settle; returns the grasp command."""
        cmd, wrist_z = self.grasp_plan()
        ox, oy = self.setup.offset_m
        self.move_wrist([ox, oy, wrist_z], 0.8)
        self.hand.set_actuators(cmd, 0.4)
        self.step(150)
        self.move_wrist([ox, oy, wrist_z + LIFT_M], 0.8)
        self.step(100)
        return cmd

    def holding(self) -> bool:
        return self.tips_touching() == 3 and self.peg_height_m() > LIFT_M - 0.03
