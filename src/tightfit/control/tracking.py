"""What the controller needs from a tracker: world poses of named objects, or 'lost'."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Protocol

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class TrackedPose:
    """A tracked object's pose in the world frame at a camera frame time."""

    T_world: NDArray[np.float64]
    time_s: float = 0.0
    confidence: float = 1.0
    lost: bool = False


class PoseTracker(Protocol):
    """Anything with get_poses(): the learned tracker, ICP, the oracle, a scripted fake."""

    def get_poses(self) -> Mapping[str, TrackedPose]: ...


class TrackerLost(RuntimeError):
    """The tracker reports an object lost: the trial ends with this reason."""


def poses_or_raise(tracker: PoseTracker, *names: str) -> list[NDArray[np.float64]]:
    """The world poses of the named objects; raises TrackerLost if any is lost or missing."""
    poses = tracker.get_poses()
    out = []
    for name in names:
        p = poses.get(name)
        if p is None or p.lost or not np.all(np.isfinite(p.T_world)):
            raise TrackerLost(f"tracker lost {name!r}")
        out.append(np.asarray(p.T_world, dtype=float))
    return out
