"""A trial's trace: what the peg really did beside what the tracker saw, every 0.1 s of sim time.

For reading a failed trial: the evaluator's ground truth next to the tracker's estimate and the
controller's phase. Recording reads state only (ground truth, the tracker's current poses
without processing a frame, the hand's command), so a traced trial is the same trial.
"""
from __future__ import annotations

import csv
import pathlib

import numpy as np

from tightfit.geometry.insertion import rotational_symmetry_order, yaw_error_rad

TRACE_PERIOD_S = 0.1
FIELDS = (
    "t_s", "phase",
    "peg_x_mm", "peg_y_mm", "peg_z_mm",  # true peg position (world)
    "peg_tilt_deg", "tracked_tilt_deg",  # peg axis from the world's vertical: true, tracked
    "tracked_error_mm", "confidence", "lost",  # tracker against the truth
    "above_rim_mm", "off_axis_mm",  # true peg bottom above the hole's rim, and off its axis
    "off_x_mm", "off_y_mm",  # the true offset from the axis, in the hole's frame
    "tracked_off_x_mm", "tracked_off_y_mm",  # that offset as the controller sees it (tracked peg, tracked hole)
    "yaw_error_deg", "tracked_yaw_error_deg",  # peg yaw from the hole's, modulo the outline's symmetry
    "hole_error_x_mm", "hole_error_y_mm",  # the tracked hole's position error (world)
    "finger_contacts", "hand_cmd_rad",  # hand geoms touching the peg; mean tendon command
)


def _tilt_from_vertical_deg(T) -> float:
    return float(np.degrees(np.arccos(np.clip(T[2, 2], -1.0, 1.0))))


class TraceRecorder:
    """Appends one row (FIELDS) per call; attach with workcell.add_observer(rec, TRACE_PERIOD_S)."""

    def __init__(self, workcell, tracker, log) -> None:
        self._wc, self._tracker, self._log = workcell, tracker, log
        self._gt = workcell.ground_truth()
        self.rows: list[dict] = []
        self._symmetry = rotational_symmetry_order(workcell.config.peg_profile)

    def __call__(self, _wc=None) -> None:
        gt, wc = self._gt, self._wc
        T_peg = gt.T_world_peg()
        T_hole_peg = gt.T_hole_peg()
        T_hole = gt.T_world_hole()
        seen = self._tracker.current_poses()
        est, est_hole = seen.get(wc.peg_name), seen.get(wc.hole_name)
        seen_yaw = (np.degrees(yaw_error_rad(est.T_world_obj[:3, :3], est_hole.T_world_obj[:3, :3], self._symmetry))
                    if est and est_hole else None)
        seen_off = (np.linalg.inv(est_hole.T_world_obj) @ est.T_world_obj)[:2, 3] * 1e3 if est and est_hole else None
        self.rows.append({
            "t_s": round(float(wc.clock.now()), 3),
            "phase": self._log.phases[-1][0] if self._log.phases else "",
            "peg_x_mm": round(T_peg[0, 3] * 1e3, 2),
            "peg_y_mm": round(T_peg[1, 3] * 1e3, 2),
            "peg_z_mm": round(T_peg[2, 3] * 1e3, 2),
            "peg_tilt_deg": round(_tilt_from_vertical_deg(T_peg), 2),
            "tracked_tilt_deg": round(_tilt_from_vertical_deg(est.T_world_obj), 2) if est else "",
            "tracked_error_mm": round(float(np.linalg.norm(est.T_world_obj[:3, 3] - T_peg[:3, 3])) * 1e3, 2)
            if est else "",
            "confidence": round(float(est.confidence), 3) if est else "",
            "lost": int(est.lost) if est else "",
            "above_rim_mm": round(-gt.insertion_depth_m() * 1e3, 2),
            "off_axis_mm": round(float(np.hypot(T_hole_peg[0, 3], T_hole_peg[1, 3])) * 1e3, 2),
            "off_x_mm": round(T_hole_peg[0, 3] * 1e3, 2),
            "off_y_mm": round(T_hole_peg[1, 3] * 1e3, 2),
            "tracked_off_x_mm": round(float(seen_off[0]), 2) if seen_off is not None else "",
            "tracked_off_y_mm": round(float(seen_off[1]), 2) if seen_off is not None else "",
            "yaw_error_deg": round(float(np.degrees(yaw_error_rad(T_peg[:3, :3], T_hole[:3, :3],
                                                                   self._symmetry))), 2),
            "tracked_yaw_error_deg": round(float(seen_yaw), 2) if seen_yaw is not None else "",
            "hole_error_x_mm": round(float(est_hole.T_world_obj[0, 3] - T_hole[0, 3]) * 1e3, 2) if est_hole else "",
            "hole_error_y_mm": round(float(est_hole.T_world_obj[1, 3] - T_hole[1, 3]) * 1e3, 2) if est_hole else "",
            "finger_contacts": sum(1 for c in gt.contacts_of(wc.peg_name) if c[1].startswith("hand/")),
            "hand_cmd_rad": round(float(np.mean(wc.hand.commanded())), 3),
        })


def check_trace_path(path: str | pathlib.Path) -> pathlib.Path:
    """The trace's path, refused unless it names a .csv file (checked before a trial runs)."""
    path = pathlib.Path(path)
    if path.suffix.lower() != ".csv":
        raise ValueError(f"trace file must end in .csv, got {path.name!r}")
    return path


def write_trace(rows: list[dict], path: str | pathlib.Path) -> list[pathlib.Path]:
    """Write the trace as CSV at path and a plot beside it (same name, .png); returns both paths."""
    path = check_trace_path(path)
    if not rows:
        raise ValueError("empty trace: the trial recorded no rows")
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    png = path.with_suffix(".png")
    plot_trace(rows, png)
    return [path, png]


def plot_trace(rows: list[dict], png: str | pathlib.Path, title: str = "") -> None:
    """Three panels over sim time: tilt (true, tracked), height over the rim and offset from the
    hole's axis, tracker error and confidence; the controller's phases marked on each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def col(name):
        return np.array([np.nan if r[name] == "" else float(r[name]) for r in rows])

    t = col("t_s")
    fig, ax = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    ax[0].plot(t, col("peg_tilt_deg"), label="true")
    ax[0].plot(t, col("tracked_tilt_deg"), "--", label="tracked")
    ax[0].plot(t, col("yaw_error_deg"), lw=0.8, label="yaw off the hole's, true")
    ax[0].plot(t, col("tracked_yaw_error_deg"), ":", lw=0.8, label="yaw off, tracked")
    ax[0].set_ylabel("tilt from vertical, yaw (deg)")
    ax[1].plot(t, col("above_rim_mm"), label="peg bottom above rim")
    ax[1].plot(t, col("off_axis_mm"), label="off the hole's axis")
    ax[1].plot(t, np.hypot(col("tracked_off_x_mm"), col("tracked_off_y_mm")), ":", label="off the axis, tracked")
    ax[1].set_ylabel("mm")
    ax[1].set_yscale("symlog", linthresh=1.0)
    ax[2].plot(t, col("tracked_error_mm"), label="tracker position error (mm)")
    ax[2].set_yscale("symlog", linthresh=1.0)
    ax2 = ax[2].twinx()
    ax2.plot(t, col("confidence"), color="tab:gray", lw=0.8, label="confidence")
    ax2.set_ylim(0, 1.05)
    ax2.set_ylabel("confidence")
    ax[2].set_xlabel("simulated time (s)")
    last = None
    for r in rows:  # phase boundaries
        if r["phase"] != last:
            for a in ax:
                a.axvline(r["t_s"], color="k", lw=0.4, alpha=0.4)
            ax[0].text(r["t_s"], ax[0].get_ylim()[1], r["phase"], rotation=90, va="top", fontsize=7)
            last = r["phase"]
    for a in ax:
        a.legend(loc="upper right", fontsize=8)
        a.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)
