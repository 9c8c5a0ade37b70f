"""Depth like a real D415's: the errors of active-stereo block matching (issue 54).

The ideal camera's depth noise (`camera.DepthNoiseModel`) is white and zero-mean: averaged over the
few thousand pixels of a peg it vanishes, so trackers reach 0.1 mm where a real D415 gives millimetres.
A D415 matches windows of its two infrared images along the epipolar line, with a static projected
dot pattern for texture (shared/FACTS.md, "Sensing, as a real cell has it"). That gives:

- an error whose size follows the measured plane residuals: sigma(Z) = SIGMA_AT_1M_M * Z^p, the power
  law through the two measured figures (0.35 mm at 0.2 m, 4.7 mm at 1 m; 2.6 mm at 0.7 m);
- correlated over the matching window (neighbouring windows share most of their pixels);
- half of it fixed-pattern: the dot pattern and the lens do not move, so the same pixels err the
  same way in every frame and averaging frames does not remove it;
- a depth-scale error per camera (absolute accuracy, up to 0.5 % at this range);
- near objects fattened by a few pixels at depth edges (the window straddling an edge matches the
  nearer, better textured surface), flying pixels between the two depths, and missing pixels;
- holes where the surface returns too little of the pattern: dark surfaces and glancing ones;
- quantisation to the depth unit and the range limits, as the ideal model.

Every random part is seeded: the camera's own (scale, fixed pattern) by the camera's seed, a frame's
by the generator the camera hands in. Noise fields are windows of fixed pools drawn once per process
(as camera.py does), so a frame costs no fresh correlated noise.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from tightfit.sim import camera as ideal

# The power law through the measured plane residuals (FACTS.md): 0.35 mm at 0.2 m, 4.7 mm at 1.0 m.
SIGMA_AT_1M_M = 4.7e-3
SIGMA_EXPONENT = math.log(4.7 / 0.35) / math.log(1.0 / 0.2)  # 1.61
MATCH_CORRELATION_PX = 6.0  # choice: 1/e correlation length of the error, within a 5-9 px window
FIXED_PATTERN_FRACTION = 0.5  # choice: of the error's variance ("a large part", FACTS.md)
SCALE_ERROR_SD = 0.0025  # choice: per camera, clipped to the +-0.5 % the issue names
SCALE_ERROR_MAX = 0.005
EDGE_FATTEN_PX = 2  # choice: "a few pixels" of foreground fattening at a depth edge
FLYING_PIXEL_PROBABILITY = 0.3  # choice: of the pixels at a depth edge, those given a mixed depth
EDGE_DROP_PROBABILITY = 0.3  # choice: of the other edge pixels, those left empty
DARK_BELOW = 0.12  # choice: luminance (0-1) under which the pattern returns too weakly...
DARK_DROP_MAX = 0.9  # ...and the probability of a hole at black
GLANCING_FROM_DEG = 70.0  # choice: holes grow from this angle between ray and surface normal...
GLANCING_ALL_DEG = 85.0  # ...to every pixel at this one
POOL_SHAPE = (1024, 1280)  # > 480 x 640 with room for offsets
_POOL_SEEDS = {"frame": 20261225, "fixed": 20261226}


@functools.lru_cache(maxsize=2)
def correlated_pool(kind: str, correlation_px: float = MATCH_CORRELATION_PX) -> NDArray[np.float32]:
    """A fixed unit-variance Gaussian field whose autocorrelation falls to 1/e at correlation_px:
    white noise through a Gaussian filter of sigma correlation_px / 2 (its autocorrelation is a
    Gaussian of twice that variance), renormalised."""
    white = np.random.default_rng(_POOL_SEEDS[kind]).standard_normal(POOL_SHAPE, dtype=np.float32)
    field = ndimage.gaussian_filter(white, correlation_px / 2.0, mode="wrap")
    field /= field.std()
    field.flags.writeable = False
    return field


def _window(pool: NDArray, rng: np.random.Generator, shape: tuple[int, int]) -> NDArray:
    if shape[0] > pool.shape[0] or shape[1] > pool.shape[1]:
        raise ValueError(f"a {shape} frame needs a noise pool larger than {pool.shape}")
    i = int(rng.integers(0, pool.shape[0] - shape[0] + 1))
    j = int(rng.integers(0, pool.shape[1] - shape[1] + 1))
    return pool[i:i + shape[0], j:j + shape[1]]


@dataclass(frozen=True)
class StereoDepthModel:
    """The depth errors of one active-stereo camera (see the module's doc). camera_seed fixes what
    belongs to the camera: its depth-scale error and its fixed pattern."""

    camera_seed: int = 0
    sigma_at_1m_m: float = SIGMA_AT_1M_M
    exponent: float = SIGMA_EXPONENT
    correlation_px: float = MATCH_CORRELATION_PX
    fixed_fraction: float = FIXED_PATTERN_FRACTION
    edge_fatten_px: int = EDGE_FATTEN_PX
    flying_pixel_probability: float = FLYING_PIXEL_PROBABILITY
    edge_drop_probability: float = EDGE_DROP_PROBABILITY
    edge_jump_threshold_m: float = ideal.EDGE_JUMP_THRESHOLD_M
    random_dropout_rate: float = ideal.RANDOM_DROPOUT_RATE
    dark_below: float = DARK_BELOW
    glancing_from_deg: float = GLANCING_FROM_DEG
    glancing_all_deg: float = GLANCING_ALL_DEG
    depth_unit_m: float = ideal.DEPTH_UNIT_M
    min_depth_m: float = ideal.MIN_DEPTH_M
    max_depth_m: float = ideal.MAX_DEPTH_M
    focal_px: float = ideal.D415_INTRINSICS.fx  # for the glancing angle: depth slope per pixel
    scale_error: float = field(init=False)

    def __post_init__(self) -> None:
        if not 0.0 <= self.fixed_fraction <= 1.0:
            raise ValueError(f"fixed_fraction must be within [0, 1], got {self.fixed_fraction}")
        if self.sigma_at_1m_m < 0 or self.correlation_px <= 0 or self.edge_fatten_px < 0:
            raise ValueError("sigma_at_1m_m and edge_fatten_px must be >= 0, correlation_px > 0")
        rng = np.random.default_rng([self.camera_seed % 2**63, 54])
        scale = float(np.clip(rng.normal(0.0, SCALE_ERROR_SD), -SCALE_ERROR_MAX, SCALE_ERROR_MAX))
        object.__setattr__(self, "scale_error", scale)

    def sigma_m(self, z_m: ArrayLike) -> NDArray[np.float64]:
        """RMS depth error (m) at depth z_m, before quantisation and the scale error."""
        return self.sigma_at_1m_m * np.asarray(z_m, dtype=np.float64) ** self.exponent

    def fixed_pattern(self, shape: tuple[int, int]) -> NDArray[np.float32]:
        """This camera's fixed part of the unit error field (the same every frame)."""
        rng = np.random.default_rng([self.camera_seed % 2**63, 55])
        return _window(correlated_pool("fixed", self.correlation_px), rng, shape)

    def apply(self, depth_m: NDArray[np.floating], rng: np.random.Generator,
              rgb: NDArray[np.uint8] | None = None) -> NDArray[np.float32]:
        """A noisy float32 reading of the true depth image (0 = no surface); rgb (the true colour
        image) decides where dark surfaces leave holes."""
        true = np.asarray(depth_m, dtype=np.float32)
        shape = true.shape
        unit = (np.float32(np.sqrt(self.fixed_fraction)) * self.fixed_pattern(shape)
                + np.float32(np.sqrt(1.0 - self.fixed_fraction)) * _window(correlated_pool("frame", self.correlation_px), rng, shape))
        u = ideal._noise_window(ideal._uniform_pool(), rng, shape)  # decides every kind of dropout
        mix = ideal._noise_window(ideal._uniform_pool(), rng, shape)
        far = np.where(true > 0, true, np.float32(1e3))  # empty pixels count as far away
        z = true.copy()
        if self.edge_fatten_px > 0:
            near = _minimum_filter(far, self.edge_fatten_px)
            fat = (true > 0) & (far - near > self.edge_jump_threshold_m)  # a nearer surface within reach
            z[fat] = near[fat]
        # Pixels at a remaining depth step: some take a depth between its two sides, some none.
        edge = ideal.step_mask(np.where(z > 0, z, np.float32(1e3)), self.edge_jump_threshold_m) & (z > 0)
        iv, iu = np.nonzero(edge)
        z_near, z_far = _neighbourhood_extremes(z, iv, iu)
        flying = u[iv, iu] < self.flying_pixel_probability
        z[iv[flying], iu[flying]] = z_near[flying] + mix[iv, iu][flying] * (z_far[flying] - z_near[flying])
        noisy = np.power(z, np.float32(self.exponent))  # sigma(z) = a z^p, in float32 and in place
        noisy *= np.float32(self.sigma_at_1m_m)
        noisy *= unit
        noisy += z
        noisy *= np.float32((1.0 + self.scale_error) / self.depth_unit_m)
        np.rint(noisy, out=noisy)
        noisy *= np.float32(self.depth_unit_m)
        valid = (z > 0) & (noisy >= self.min_depth_m) & (noisy <= self.max_depth_m)
        p = self.flying_pixel_probability
        dropped = np.zeros(shape, dtype=bool)
        dropped[iv, iu] = ~flying & (u[iv, iu] < p + (1 - p) * self.edge_drop_probability)
        valid &= ~dropped
        valid &= ~(~edge & (u < self.random_dropout_rate))
        valid &= ~(u > 1.0 - self.hole_probability(z, rgb, edge))
        noisy[~valid] = 0.0
        return noisy

    def hole_probability(self, z: NDArray[np.float32], rgb: NDArray[np.uint8] | None,
                         edge: NDArray[np.bool_] | None = None) -> NDArray[np.float32]:
        """The chance that too little of the pattern comes back: dark surfaces, glancing ones.
        edge: the pixels at a depth step (a step is not a glancing surface)."""
        p = np.zeros(z.shape, dtype=np.float32)
        if rgb is not None and self.dark_below > 0:
            # Rec. 601 luminance in whole levels (integer weights: a third of the float version's time).
            lum = (rgb[..., 0].astype(np.uint16) * 77 + rgb[..., 1].astype(np.uint16) * 150
                   + rgb[..., 2].astype(np.uint16) * 29) >> 8
            dark = lum < self.dark_below * 255.0
            if dark.any():
                p[dark] = DARK_DROP_MAX * (1.0 - lum[dark] / np.float32(self.dark_below * 255.0))
        # The angle between the ray and the surface, from the depth's slope per pixel (a pixel
        # spans z / f metres): tan(angle) = |dz/dpx| f / z; forward differences.
        gx = np.zeros_like(z)
        gy = np.zeros_like(z)
        np.subtract(z[:, 1:], z[:, :-1], out=gx[:, :-1])
        np.subtract(z[1:], z[:-1], out=gy[:-1])
        slope = np.hypot(gx, gy)
        tan_from = np.float32(math.tan(math.radians(self.glancing_from_deg)) / self.focal_px)
        steep = (z > 0) & (slope > tan_from * z)
        if edge is not None:
            steep &= ~edge
        steep &= slope < self.edge_jump_threshold_m  # a step, not a surface
        if steep.any():
            angle = np.degrees(np.arctan(slope[steep] * np.float32(self.focal_px) / z[steep]))
            span = max(self.glancing_all_deg - self.glancing_from_deg, 1e-6)
            p[steep] = np.maximum(p[steep], np.clip((angle - self.glancing_from_deg) / span, 0.0, 1.0))
        return p


def _minimum_filter(a: NDArray, radius: int) -> NDArray:
    """The minimum of every (2 radius + 1)^2 square, edges replicated: scipy.ndimage's
    minimum_filter(mode="nearest") by shifted views, 3x faster on a frame."""
    h, w = a.shape
    padded = np.pad(a, radius, mode="edge")
    rows = padded[:, :w].copy()
    for k in range(1, 2 * radius + 1):
        np.minimum(rows, padded[:, k:k + w], out=rows)
    out = rows[:h].copy()
    for k in range(1, 2 * radius + 1):
        np.minimum(out, rows[k:k + h], out=out)
    return out


def _neighbourhood_extremes(z: NDArray[np.float32], iv: NDArray, iu: NDArray) -> tuple[NDArray, NDArray]:
    """The nearest and the farthest surface (0 = none) in the 3x3 neighbourhood of each pixel (iv, iu)."""
    h, w = z.shape
    near = np.full(len(iv), np.float32(1e3))
    far = np.zeros(len(iv), dtype=np.float32)
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            v = z[np.clip(iv + dv, 0, h - 1), np.clip(iu + du, 0, w - 1)]
            near = np.minimum(near, np.where(v > 0, v, np.float32(1e3)))
            far = np.maximum(far, v)
    return near, far


def plate_statistics(model, z_m: float, frames: int = 16, seed: int = 1,
                     shape: tuple[int, int] = (ideal.IMAGE_HEIGHT_PX, ideal.IMAGE_WIDTH_PX)) -> dict:
    """What a flat plate facing the camera at z_m reads like through a depth model (this one or the
    ideal camera's): the residual's standard deviation in one frame (m, from each frame's own mean,
    as a plane fit leaves it), its correlation length (the first lag along rows, in pixels, at which
    the autocorrelation falls below 1/e), and the fixed-pattern fraction (the residual variance left
    in the mean of `frames` frames, over one frame's)."""
    res = []
    for k in range(frames):
        f = model.apply(np.full(shape, z_m, np.float32), np.random.default_rng([seed, k]))
        res.append(np.where(f > 0, f - f[f > 0].mean(), 0.0))
    h, w = shape
    inner = np.s_[h // 5:h - h // 5, w // 5:w - w // 5]
    a = res[0][inner]
    var = float(np.mean(a * a))
    corr = next((lag for lag in range(1, 60) if np.mean(a[:, :-lag] * a[:, lag:]) / var < math.exp(-1)), 60)
    fixed = float(np.mean(res, axis=0)[inner].var() / np.mean([r[inner].var() for r in res]))
    return {"residual_sd_m": float(np.mean([r.std() for r in res])), "correlation_px": corr,
            "fixed_fraction": round(fixed, 3)}
