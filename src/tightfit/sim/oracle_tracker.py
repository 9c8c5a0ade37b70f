"""The oracle tracker: ground-truth poses from the simulator, an upper-bound baseline only.

Named as such and never a default: it reads the workcell's ground truth, which the controller
must not see (docs/architecture.md). It has the Tracker interface so that it can replace the learned
tracker in ablations.
"""
from __future__ import annotations

import math

import numpy as np

from tightfit.perception.tracker import Tracker
from tightfit.robot.interfaces import RGBDFrame
from tightfit.sim.tracking_models import workcell_models
from tightfit.sim.workcell import Workcell


class OracleTracker(Tracker):
    """Exact peg and hole poses (confidence 1, never lost), at the camera's frame times."""

    def __init__(self, wc: Workcell) -> None:
        peg, hole = workcell_models(wc.config.peg_profile)
        super().__init__(wc.robot.camera, wc.robot.clock, [peg, hole])
        self._gt = wc.ground_truth()
        self._names = {peg.name: self._gt.T_world_peg, hole.name: self._gt.T_world_hole}
        self.initialize({n: f() for n, f in self._names.items()})

    def _latest_frame(self) -> RGBDFrame:
        """The current frame time without an image: ground truth needs none, and rendering every
        frame would triple a trial's wall time."""
        rate = self.camera.frame_rate_hz
        return RGBDFrame(rgb=None, depth_m=None, time_s=math.floor(self.clock.now() * rate + 1e-6) / rate)

    def reinitialize(self, names=None, estimator=None, near=None) -> dict[str, bool]:
        """Ground truth is never lost: there is nothing to detect again."""
        return {n: True for n in (names or [])}

    def _track(self, frame, T_cam_prev):
        return {n: (self._T_cam_world @ self._names[n](), 1.0, True) for n in T_cam_prev}
