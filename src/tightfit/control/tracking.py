"""What the controller needs from a tracker: world poses of named objects, or 'lost'.

Any tracker of tightfit.perception (learned, ICP, noisy) or the oracle of tightfit.sim fits:
get_poses() returns {name: ObjectPose}. A tracker that also has `carry(name, pose_fn)` is told
when the peg is in the hand (Algorithm 1 passes the flange pose from encoders + nominal model).
The tracker must see every camera frame, not only those at which the controller asks: on the
robot it runs in its own loop; in the simulator `experiments.trial.track_every_frame` does it.
"""
from __future__ import annotations

from typing import Mapping, Protocol

import numpy as np
from numpy.typing import NDArray

from tightfit.errors import Outcome, TrialFailure
from tightfit.perception.tracker import ObjectPose


class PoseTracker(Protocol):
    def get_poses(self) -> Mapping[str, ObjectPose]: ...


class TrackerLost(TrialFailure):
    """The tracker reports an object lost: the trial ends with this reason."""
    outcome = Outcome.TRACKER_LOST


def poses_or_raise(tracker: PoseTracker, *names: str) -> list[NDArray[np.float64]]:
    """The world poses of the named objects; raises TrackerLost if any is lost or missing."""
    poses = tracker.get_poses()
    out = []
    for name in names:
        p = poses.get(name)
        if p is None or p.lost or not np.all(np.isfinite(p.T_world_obj)):
            raise TrackerLost(f"tracker lost {name!r}")
        out.append(np.asarray(p.T_world_obj, dtype=float))
    return out


__all__ = ["ObjectPose", "PoseTracker", "TrackerLost", "poses_or_raise"]
