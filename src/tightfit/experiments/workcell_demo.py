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
from tightfit.sim.scripted import scripted_grasp
from tightfit.sim.workcell import Workcell, WorkcellConfig

VIDEO_FPS = 15.0
VIEW_SIZE = (480, 360)  # each of the two side-by-side views, pixels
LIFT_M = 0.12
ROLL_AMOUNT_RAD = 0.07  # actuator offset of the differential rotation patterns (~10-15 deg)


def run_workcell_demo(peg: str = "large_circle", seed: int = 0, video: str | pathlib.Path = "out/demo.mp4") -> dict:
    t_wall = time.perf_counter()
    wc = Workcell(WorkcellConfig(peg=peg, seed=seed))
    gt = wc.ground_truth()
    writer = VideoWriter(video, fps=VIDEO_FPS)

    def record(w: Workcell) -> None:
        cam = w.camera.latest_frame().rgb
        writer.add(side_by_side(_resize(cam, VIEW_SIZE), w.render_view("overview", *VIEW_SIZE)))

    wc.add_observer(record, 1.0 / VIDEO_FPS)
    mover, at, R = scripted_grasp(wc)
    base = openhand.grasp_command(wc.config.peg_profile.min_width_m)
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
        "arm_error_before_correction_mm": round(mover.corrections_mm[0], 2),
        "lifted_mm": round(lifted_mm, 1),
        "in_hand_rotation": rolls,
        "still_held": held,
        "sim_time_s": round(sim_time, 2),
        "wall_time_s": round(time.perf_counter() - t_wall, 1),
        "video": str(writer.path),
        "video_frames": writer.n_frames,
    }


def _resize(img: NDArray[np.uint8], size: tuple[int, int]) -> NDArray[np.uint8]:
    """Nearest-neighbour resize (enough for a preview video)."""
    w, h = size
    ys = (np.arange(h) * img.shape[0] / h).astype(int)
    xs = (np.arange(w) * img.shape[1] / w).astype(int)
    return img[ys][:, xs]
