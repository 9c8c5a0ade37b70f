"""Colour like a real camera's (issue 54, realistic sensing): a light that differs per seed, exposure
and white balance that drift during a trial, and shot noise that grows with the signal.

The tracker's own renderer keeps its plain look (perception/render.py builds its own scene), so
the domain gap is in the observed image only, as in the paper. Sizes are choices of what an
uncontrolled lab and an auto-exposing camera give.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from tightfit.sim import camera as ideal

EXPOSURE_SWING = 0.12  # choice: auto-exposure swings the image's gain by up to +-12 %...
EXPOSURE_PERIOD_S = (6.0, 20.0)  # ...over a period drawn per camera from this range
WHITE_BALANCE_SWING = 0.04  # choice: each channel's gain by up to +-4 % more
READ_NOISE_LEVELS = 2.0  # as the ideal camera's noise
SHOT_NOISE_LEVELS_PER_LEVEL = 0.05  # choice: variance per level of signal (4.1 levels sd at 255)


def lighting(seed: int) -> dict:
    """The workcell's lights for realistic sensing, drawn from the seed: the key light moved and
    tinted (warm or cool), brighter or dimmer, with specular highlights; the fill dimmer or brighter."""
    rng = np.random.default_rng([seed % 2**63, 5402])
    tint = rng.uniform(-0.08, 0.08)  # + warm, - cool
    k = rng.uniform(0.5, 0.95)
    key_pos = np.array([0.8, -0.6, 1.6]) + np.array([*rng.uniform(-0.3, 0.3, 2), 0.0])
    target = np.array([0.55, 0.0, 0.0])
    key_dir = target - key_pos
    return {"key": {"pos": key_pos.tolist(), "dir": (key_dir / np.linalg.norm(key_dir)).tolist(),
                    "diffuse": [k * (1 + tint), k, k * (1 - tint)], "specular": [float(rng.uniform(0.2, 0.5))] * 3},
            "fill": {"diffuse": [float(rng.uniform(0.2, 0.5))] * 3}}


@dataclass(frozen=True)
class CameraColourModel:
    """The colour image's gain (exposure times white balance, smooth in time) and its noise: read
    noise plus shot noise. camera_seed fixes the camera's own drift (periods and phases)."""

    camera_seed: int = 0
    exposure_swing: float = EXPOSURE_SWING
    white_balance_swing: float = WHITE_BALANCE_SWING
    read_noise_levels: float = READ_NOISE_LEVELS
    shot_noise: float = SHOT_NOISE_LEVELS_PER_LEVEL
    _drift: tuple = field(init=False, repr=False)

    def __post_init__(self) -> None:
        rng = np.random.default_rng([self.camera_seed % 2**63, 5404])
        periods = rng.uniform(*EXPOSURE_PERIOD_S, 4)  # exposure, then one per channel
        phases = rng.uniform(0.0, 2 * math.pi, 4)
        object.__setattr__(self, "_drift", (tuple(periods), tuple(phases)))

    def gain(self, time_s: float) -> NDArray[np.float32]:
        """The per-channel gain (R, G, B) at time_s."""
        (p_e, *p_c), (f_e, *f_c) = self._drift
        exposure = 1.0 + self.exposure_swing * math.sin(2 * math.pi * time_s / p_e + f_e)
        return np.array([exposure * (1.0 + self.white_balance_swing * math.sin(2 * math.pi * time_s / p + f))
                         for p, f in zip(p_c, f_c)], dtype=np.float32)

    def apply(self, rgb: NDArray[np.uint8], rng: np.random.Generator, time_s: float = 0.0) -> NDArray[np.uint8]:
        """The image as the camera delivers it at time_s: gained, noisy, clipped to 8 bits."""
        signal = rgb.astype(np.float32) * self.gain(time_s)
        np.clip(signal, 0.0, 255.0, out=signal)
        # sd = sqrt(read^2 + shot * signal), by a table over whole levels (a per-pixel sqrt cost 3x)
        table = np.sqrt(self.read_noise_levels ** 2 + self.shot_noise * np.arange(256, dtype=np.float32))
        noise = ideal._noise_window(ideal._standard_normal_pool(), rng, rgb.shape)
        signal += table[signal.astype(np.uint8)] * noise
        np.rint(signal, out=signal)
        np.clip(signal, 0.0, 255.0, out=signal)
        return signal.astype(np.uint8)
