"""Hand policies: desired object rotation rate about palm x and y -> tendon velocity a_dot.

The paper's policy is the learned model g (tightfit.handmodel). `PatternPolicy` is the
hand-written baseline: a fixed linear map from the two differential tendon patterns of the
hand (tightfit.robot.openhand.ROTATION_PATTERNS), with a gain measured on the simulated hand.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tightfit.robot import openhand

# Measured on the simulated hand: 10 deg of object roll takes ~0.05-0.075 rad of pattern offset.
PATTERN_GAIN_RAD_PER_RAD = 0.35


class HandPolicy(Protocol):
    def predict(self, rot_rate_xy: ArrayLike) -> NDArray[np.float64]:
        """Tendon velocity (rad/s, 3) for a desired rotation rate (rad/s) about palm x, y."""
        ...


class PatternPolicy:
    """a_dot = gain * (w_x * pattern_x + w_y * pattern_y): a linear, object-agnostic guess."""

    def __init__(self, gain: float = PATTERN_GAIN_RAD_PER_RAD):
        self.gain = gain

    def predict(self, rot_rate_xy: ArrayLike) -> NDArray[np.float64]:
        w = np.asarray(rot_rate_xy, dtype=float).reshape(2)
        if not np.all(np.isfinite(w)):
            raise ValueError(f"rotation rate must be finite, got {w}")
        p = openhand.ROTATION_PATTERNS
        return self.gain * (w[0] * p["x"] + w[1] * p["y"])


class LearnedPolicy:
    """The paper's learned model g (tightfit.handmodel), from the committed weights.

    g maps a desired rotation rate of the contact frame X about its x and y axes to tendon
    velocities; at a centred grasp X is aligned with the palm axes, which is how the servo
    loops express their rates.
    """

    def __init__(self, weights_path: str | None = None):
        from tightfit.handmodel import HandPolicy as LearnedG

        self.g = LearnedG.load(weights_path) if weights_path else LearnedG.load()

    def predict(self, rot_rate_xy: ArrayLike) -> NDArray[np.float64]:
        return np.asarray(self.g(np.asarray(rot_rate_xy, dtype=float).reshape(2)), dtype=float)
