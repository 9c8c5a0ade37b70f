"""Workcell benchmark: physics real-time factor, RGB-D render time, arm error, clearances.

Run: `make bench` or `.venv/bin/python benchmarks/workcell.py`. Writes
benchmarks/results/workcell.json. Targets (issue 2): physics >= 10x real time on one core with
the arm, the hand and a held peg in the hole touching its walls; <= 12 ms per 640x480 RGB-D
frame; arm error median 0.8-1.6 cm, max 2-3 cm over 50 targets; the arm controller's call (run
every physics step) well under 30 us. Also the depth noise on a flat plate at 0.3-1.0 m through the
ideal and the realistic (D415 stereo) depth model (issue 54).
"""
from __future__ import annotations

import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.dirname(__file__))

import numpy as np  # noqa: E402

from _common import SENSING, write_result  # noqa: E402
from tightfit.geometry.profiles import PEG_PROFILES  # noqa: E402
from tightfit.robot.wam import DOF  # noqa: E402
from tightfit.sim.arm import READY_Q, LowImpedanceController, Payload, measure_arm_error, sample_arm_errors  # noqa: E402
from tightfit.sim.camera import measure_render_ms  # noqa: E402
from tightfit.sim.hole_physics import measure_wall_penetration_m
from tightfit.sim.objects import measure_clearance_m  # noqa: E402
from tightfit.sim.scripted import scripted_grasp  # noqa: E402
from tightfit.sim.workcell import Workcell, WorkcellConfig  # noqa: E402

PHYSICS_SECONDS = 5.0


def physics_rtf(peg: str = "large_circle") -> dict:
    """Real-time factor with the hand holding the peg inside its hole, pressed against a wall."""
    wc = Workcell(WorkcellConfig(peg=peg, peg_in_hole=True, seed=0))
    mover, at, R = scripted_grasp(wc)
    mover.move_to(at + [0.004, 0.0, -0.002], R, duration_s=0.5, n=1)  # lean on a wall
    gt = wc.ground_truth()
    t0 = time.perf_counter()
    wc.step_for(PHYSICS_SECONDS)
    wall = time.perf_counter() - t0
    contacts = [c for c in gt.contacts_of(wc.peg_name) if "_wall" in c[1]]
    fingers = [c for c in gt.contacts_of(wc.peg_name) if c[1].startswith("hand/")]
    wc.close()
    return {"timestep_s": float(wc.model.opt.timestep), "real_time_factor": round(PHYSICS_SECONDS / wall, 2),
            "scene": f"arm+hand+{peg} held in its hole", "wall_contacts_at_end": len(contacts),
            "finger_contacts_at_end": len(fingers), "peg_depth_in_hole_mm": round(gt.insertion_depth_m() * 1e3, 2)}


def controller_call_us(calls: int = 2000, batches: int = 5) -> float:
    """Wall time of one LowImpedanceController.torques call (best of batches: the machine is
    shared). It runs every 2 ms physics step, so it must stay far below the step's own cost."""
    _, nominal, perr = sample_arm_errors(0)
    ctrl = LowImpedanceController(nominal, perr.estimate(Payload()))
    q, z = np.array(READY_Q), np.zeros(DOF)
    best = np.inf
    for _ in range(batches):
        t = time.perf_counter()
        for _ in range(calls):
            ctrl.torques(q, z, q, z)
        best = min(best, (time.perf_counter() - t) / calls)
    return best * 1e6


def plate_noise(depths_m=(0.3, 0.5, 0.7, 1.0), frames: int = 16) -> dict:
    """A flat plate facing the camera, through the ideal and the realistic depth model (issue 54):
    residual standard deviation (mm) against the D415's measured power law, correlation length
    (px), fixed-pattern fraction (what the mean of `frames` frames keeps)."""
    from tightfit.sim.camera import DepthNoiseModel
    from tightfit.sim.stereo_depth import StereoDepthModel, plate_statistics

    out = {}
    for label, model in (("ideal", DepthNoiseModel()), ("realistic", StereoDepthModel())):
        rows = {}
        for z in depths_m:
            st = plate_statistics(model, z, frames=frames)
            rows[f"{z:.1f}m"] = {"residual_sd_mm": round(st["residual_sd_m"] * 1e3, 3),
                                 "d415_measured_law_mm": round(float(StereoDepthModel().sigma_m(z)) * 1e3, 3),
                                 "correlation_px": st["correlation_px"], "fixed_fraction": st["fixed_fraction"]}
        out[label] = rows
    out["frames_averaged"] = frames
    return out


def main() -> None:
    result: dict = {"sensing": SENSING}  # the render-with-noise time depends on the camera model
    print("physics ...", flush=True)
    result["physics"] = physics_rtf()
    print(result["physics"], flush=True)

    print("render ...", flush=True)
    wc = Workcell(WorkcellConfig(seed=0))
    render_ms = measure_render_ms(wc.model, "workcell_cam", n=60, data=wc.data)
    t0 = time.perf_counter()
    for k in range(30):  # full frames with the sensor noise model, one per 30 Hz tick
        wc.step_for(1 / 30)
        wc.camera.latest_frame()
    noisy_ms = (time.perf_counter() - t0) / 30 * 1e3
    wc.close()
    result["render"] = {"rgbd_640x480_ms": round(render_ms, 2), "rgbd_with_noise_and_physics_ms": round(noisy_ms, 2)}
    print(result["render"], flush=True)

    print("controller ...", flush=True)
    result["controller_call_us"] = round(controller_call_us(), 2)
    print(result["controller_call_us"], flush=True)

    print("arm error ...", flush=True)
    arm = measure_arm_error(seed=0, n_targets=50)
    result["arm_error_cm"] = {"median": round(arm["median_cm"], 3), "max": round(arm["max_cm"], 3),
                              "n_targets": len(arm["errors_cm"]), "seed": 0}
    per_seed = {}
    for seed in range(1, 5):
        a = measure_arm_error(seed=seed, n_targets=50)
        per_seed[str(seed)] = {"median": round(a["median_cm"], 3), "max": round(a["max_cm"], 3)}
    result["arm_error_cm"]["other_seeds"] = per_seed
    print(result["arm_error_cm"], flush=True)

    print("clearance and penetration ...", flush=True)
    result["clearance_mm"] = {}
    for name in PEG_PROFILES:
        wc = Workcell(WorkcellConfig(peg=name, seed=0))
        result["clearance_mm"][name] = round(measure_clearance_m(wc.model, wc.hole_name, wc.peg_name) * 1e3, 5)
        wc.close()
    pen = {name: round(measure_wall_penetration_m(name, side_force_n=10.0) * 1e3, 4) for name in PEG_PROFILES}
    result["wall_penetration_mm_at_10N"] = max(pen.values())
    result["wall_penetration_mm_at_10N_per_peg"] = pen
    result["depth_noise_on_a_plate"] = plate_noise()
    print(result["depth_noise_on_a_plate"], flush=True)
    path = write_result("workcell", result)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
