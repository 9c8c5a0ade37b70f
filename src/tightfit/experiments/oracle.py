"""The ORACLE tracker: poses from simulator ground truth. An upper-bound baseline, never a default.

It samples ground truth at the camera's frame ticks (30 Hz of simulated time), so it has the
same one-frame latency as a real tracker, and nothing else of one.
"""
from __future__ import annotations

import numpy as np

from tightfit.control.tracking import TrackedPose
from tightfit.sim.workcell import Workcell


class OracleTracker:
    """Ground-truth peg and hole poses at 30 Hz (named as such: for upper bounds and tests)."""

    name = "oracle"

    def __init__(self, wc: Workcell, rate_hz: float = 30.0):
        self.wc = wc
        self.rate_hz = rate_hz
        self._tick = -1
        self._poses: dict[str, TrackedPose] = {}

    def get_poses(self) -> dict[str, TrackedPose]:
        t = self.wc.clock.now()
        tick = int(np.floor(t * self.rate_hz + 1e-9))
        if tick != self._tick:
            gt = self.wc.ground_truth()
            self._poses = {
                self.wc.peg_name: TrackedPose(gt.T_world_peg(), time_s=tick / self.rate_hz),
                self.wc.hole_name: TrackedPose(gt.T_world_hole(), time_s=tick / self.rate_hz),
            }
            self._tick = tick
        return self._poses
