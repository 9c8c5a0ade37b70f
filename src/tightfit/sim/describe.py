"""Measured facts of a workcell (from the compiled model), for `tightfit describe`."""
from __future__ import annotations

import numpy as np

from tightfit.robot import openhand
from tightfit.sim.objects import (
    measure_clearance_m,
    measure_hole_depth_m,
    peg_hull_vertices,
    wall_offset_m,
)
from tightfit.sim.workcell import Workcell, WorkcellConfig


def _constants(module) -> dict:
    """A module's upper-case numeric constants (units are in their names)."""
    out = {}
    for name in dir(module):
        if not name.isupper() or name.startswith("_"):
            continue
        value = getattr(module, name)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            out[name.lower()] = float(value)
        elif isinstance(value, (tuple, list, np.ndarray)) and np.asarray(value).dtype.kind in "fi":
            out[name.lower()] = np.asarray(value, dtype=float).round(6).tolist()
    return out


def describe_workcell(config: WorkcellConfig) -> dict:
    wc = Workcell(config)
    try:
        m = wc.model
        prof = config.peg_profile
        hull = peg_hull_vertices(m, wc.peg_name)
        intr = wc.camera.intrinsics
        T = wc.camera.T_world_cam
        peg_bid = m.body(wc.peg_name).id
        return {
            "object": wc.peg_name,
            "clearance_mm": round(measure_clearance_m(m, wc.hole_name, wc.peg_name) * 1e3, 5),
            "wall_gap_per_side_mm": round(wall_offset_m(prof, config.clearance_m) * 1e3, 5),
            "hole_depth_mm": round(measure_hole_depth_m(m, wc.hole_name) * 1e3, 3),
            "hole_mount": config.hole_mount,
            "hole_walls": int(len(prof.vertices)),
            "peg": {
                "vertices": int(len(prof.vertices)),
                "height_mm": round(float(np.ptp(hull[:, 2])) * 1e3, 3),
                "min_width_mm": round(prof.min_width_m * 1e3, 3),
                "max_width_mm": round(prof.max_width_m * 1e3, 3),
                "area_mm2": round(prof.area_m2 * 1e6, 2),
                "mass_g": round(float(m.body_mass[peg_bid]) * 1e3, 2),
                "textured": config.textured,
            },
            "peg_pose_on_table": dict(zip(("x_m", "y_m", "yaw_rad"), map(float, wc.peg_pose))),
            "hole_pose": dict(zip(("x_m", "y_m", "yaw_rad"), map(float, wc.hole_pose))),
            "camera": {
                "width": intr.width, "height": intr.height,
                "fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy,
                "hfov_deg": float(np.degrees(2 * np.arctan(intr.width / (2 * intr.fx)))),
                "rate_hz": wc.camera.frame_rate_hz,
                "position_m": T[:3, 3].round(4).tolist(),
                "distance_to_hole_m": round(float(np.linalg.norm(T[:3, 3] - [*wc.hole_pose[:2], 0.0])), 4),
            },
            "hand": _constants(openhand),
            "physics": {"timestep_s": float(m.opt.timestep), "impratio": float(m.opt.impratio),
                        "noslip_iterations": int(m.opt.noslip_iterations)},
        }
    finally:
        wc.close()
