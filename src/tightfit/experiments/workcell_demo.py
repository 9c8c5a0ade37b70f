"""The workcell demo (`make demo` until the insertion controller exists).

The arm carries the hand to a peg on the table, the hand grasps and lifts it, then rolls it in
the hand about two axes. This is a scripted demo of the simulated hardware, not the controller:
it reads the peg's pose and the true flange position from ground truth (the tracker that would
provide them is not built yet) and says so. The arm's imprecision is real: the script plans on
the arm's nominal model, then corrects the approach from the measured (true) flange error, the
way a camera-based hand-eye correction would.
"""
from __future__ import annotations

import pathlib
import time

import numpy as np
from numpy.typing import NDArray

from tightfit.experiments.video import VideoWriter, side_by_side
from tightfit.robot import openhand
from tightfit.sim.workcell import R_WORLD_FLANGE_DOWN, Workcell, WorkcellConfig

VIDEO_FPS = 15.0
VIEW_SIZE = (480, 360)  # each of the two side-by-side views, pixels
GRASP_BELOW_TOP_M = 0.022  # fingertip contacts this far below the peg's top face
LIFT_M = 0.12
ROLL_AMOUNT_RAD = 0.25  # actuator offset of the differential rotation patterns


def _yaw_down(yaw: float) -> NDArray[np.float64]:
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return Rz @ R_WORLD_FLANGE_DOWN


def flange_offset_for_grasp(width_m: float) -> float:
    """Height of the flange above the fingertip contacts for a grasp of this width (palm down)."""
    a = openhand.grasp_command(width_m)
    tips = [openhand.fingertip_position(i, *openhand.free_finger_angles(a[i] - openhand.GRASP_SQUEEZE_RAD))
            for i in range(openhand.N_FINGERS)]
    return float(np.mean([t[2] for t in tips])) + openhand.PALM_THICKNESS_M


class _Mover:
    """Cartesian moves planned on the arm's nominal model (with an optional learned offset)."""

    def __init__(self, wc: Workcell):
        self.wc = wc
        self.kin = wc.arm.nominal_model()
        self.offset = np.zeros(3)  # world-frame correction of the nominal model near the task

    def move_to(self, p_world: NDArray, R_world: NDArray, duration_s: float, n: int = 8) -> None:
        q = self.wc.arm.joint_positions()
        start = self.kin.fk(q)[:3, 3]
        goal = np.asarray(p_world) - self.offset
        way = []
        for s in np.linspace(0.0, 1.0, n + 1)[1:]:
            T = np.eye(4)
            T[:3, :3] = R_world
            T[:3, 3] = (1 - s) * start + s * goal
            q = self.kin.ik(T, q_init=q)
            way.append(q)
        self.wc.arm.execute(np.array(way), duration_s=duration_s, settle_s=0.4)

    def correct(self, p_world: NDArray, R_world: NDArray) -> float:
        """Measure the true flange error at a pose (ground truth, see module doc) and absorb it."""
        err = self.wc.arm.true_flange_pose()[:3, 3] - np.asarray(p_world)
        self.offset = self.offset + err
        self.move_to(p_world, R_world, duration_s=1.0, n=2)
        return float(np.linalg.norm(err))


def run_workcell_demo(peg: str = "large_circle", seed: int = 0, video: str | pathlib.Path = "out/demo.mp4") -> dict:
    t_wall = time.perf_counter()
    wc = Workcell(WorkcellConfig(peg=peg, seed=seed))
    gt = wc.ground_truth()
    writer = VideoWriter(video, fps=VIDEO_FPS)

    def record(w: Workcell) -> None:
        cam = w.camera.latest_frame().rgb
        writer.add(side_by_side(_resize(cam, VIEW_SIZE), w.render_view("overview", *VIEW_SIZE)))

    wc.add_observer(record, 1.0 / VIDEO_FPS)
    T_peg = gt.T_world_peg()
    width = wc.config.peg_profile.min_width_m
    # Thumb-to-fingers axis (palm x) across the peg's narrowest width.
    yaw = _narrow_axis_yaw(wc, T_peg)
    R = _yaw_down(yaw)
    top_z = T_peg[2, 3] + 0.070
    grasp_z = top_z - GRASP_BELOW_TOP_M + flange_offset_for_grasp(width)
    above = np.array([T_peg[0, 3], T_peg[1, 3], grasp_z + 0.10])
    at = np.array([T_peg[0, 3], T_peg[1, 3], grasp_z])

    mover = _Mover(wc)
    wc.hand.set_actuators(openhand.OPEN_COMMAND, 0.3)
    mover.move_to(above, R, duration_s=3.0)
    error_before_mm = mover.correct(above, R) * 1e3
    mover.move_to(at, R, duration_s=2.0)
    base = openhand.grasp_command(width)
    wc.hand.set_actuators(base, 1.0)
    wc.clock.sleep(0.5)
    z0 = gt.T_world_peg()[2, 3]
    mover.move_to(at + [0.0, 0.05, LIFT_M], R, duration_s=3.0)
    wc.clock.sleep(0.5)
    lifted_mm = (gt.T_world_peg()[2, 3] - z0) * 1e3

    # Roll the held peg about palm y, then palm x, measuring the achieved rotation.
    R_hold = gt.T_world_peg()[:3, :3]
    rolls = {}
    for axis in ("y", "x"):
        angles = []
        for sign in (+1, -1):
            wc.hand.set_actuators(openhand.rotation_command(base, axis, sign * ROLL_AMOUNT_RAD), 1.5)
            wc.clock.sleep(0.3)
            dR = R_hold.T @ gt.T_world_peg()[:3, :3]
            angles.append(float(np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))))
            wc.hand.set_actuators(base, 1.0)
        rolls[f"palm_{axis}_deg"] = [round(a, 2) for a in angles]
    held = bool(gt.T_world_peg()[2, 3] - z0 > 0.5 * LIFT_M)
    sim_time = wc.clock.now()
    writer.close()
    wc.close()
    return {
        "peg": peg,
        "seed": seed,
        "arm_error_before_correction_mm": round(error_before_mm, 2),
        "lifted_mm": round(lifted_mm, 1),
        "in_hand_rotation": rolls,
        "still_held": held,
        "sim_time_s": round(sim_time, 2),
        "wall_time_s": round(time.perf_counter() - t_wall, 1),
        "video": str(writer.path),
        "video_frames": writer.n_frames,
    }


def _narrow_axis_yaw(wc: Workcell, T_peg: NDArray) -> float:
    prof = wc.config.peg_profile
    n = min(prof.edge_normals, key=lambda u: prof.width(u))
    n_world = T_peg[:2, :2] @ n
    return float(np.arctan2(n_world[1], n_world[0]))


def _resize(img: NDArray[np.uint8], size: tuple[int, int]) -> NDArray[np.uint8]:
    """Nearest-neighbour resize (enough for a preview video)."""
    w, h = size
    ys = (np.arange(h) * img.shape[0] / h).astype(int)
    xs = (np.arange(w) * img.shape[1] / w).astype(int)
    return img[ys][:, xs]
