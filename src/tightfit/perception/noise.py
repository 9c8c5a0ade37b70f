"""Noise wrapper: the paper's ablation of pose noise (uniform +-5 mm/+-5 deg, +-10 mm/+-10 deg)."""
from __future__ import annotations

import numpy as np

from tightfit.perception.se3 import so3_exp
from tightfit.perception.tracker import ObjectPose, Tracker

NOISE_LEVELS = {"noise5": (0.005, np.radians(5.0)), "noise10": (0.010, np.radians(10.0))}


class NoisyTracker:
    """Wraps a tracker and adds uniform noise to every pose it returns.

    Each axis of the translation gets U(-trans_m, trans_m); the rotation is a perturbation whose
    axis-angle components are each U(-rot_rad, rot_rad), applied about the object's origin. The
    noise is drawn once per frame time and object, so repeated reads of one frame agree.
    """

    def __init__(self, inner: Tracker, trans_m: float, rot_rad: float, seed: int = 0) -> None:
        if trans_m < 0 or rot_rad < 0:
            raise ValueError("noise amplitudes must be >= 0")
        if trans_m > 0.1:
            raise ValueError(f"translation noise {trans_m} m is over 10 cm: metres expected")
        self.inner = inner
        self.trans_m, self.rot_rad, self.seed = float(trans_m), float(rot_rad), int(seed)

    @classmethod
    def level(cls, inner: Tracker, name: str, seed: int = 0) -> "NoisyTracker":
        """NoisyTracker.level(t, "noise5") or "noise10"."""
        t, r = NOISE_LEVELS[name]
        return cls(inner, t, r, seed)

    def __getattr__(self, item):
        return getattr(self.inner, item)

    def get_poses(self) -> dict[str, ObjectPose]:
        out = {}
        for k, (name, p) in enumerate(sorted(self.inner.get_poses().items())):
            tick = int(round(p.time_s * 1000.0))
            rng = np.random.default_rng([self.seed, k, tick & 0x7FFFFFFF])
            T = np.array(p.T_world_obj)
            T[:3, :3] = so3_exp(rng.uniform(-self.rot_rad, self.rot_rad, 3)) @ T[:3, :3]
            T[:3, 3] += rng.uniform(-self.trans_m, self.trans_m, 3)
            out[name] = ObjectPose(name, T, p.confidence, p.lost, p.time_s)
        return out
