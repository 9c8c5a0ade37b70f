"""Simulated static RGB-D camera (RealSense-D415-like): MuJoCo rendering plus a sensor noise model.

The controller sees the world only through camera frames (docs/architecture.md), so this module is where
the simulated workcell decides how good those frames are. Geometry follows the D415 (docs/facts.md):
65 deg horizontal FOV, 55 mm stereo baseline, subpixel disparity error ~0.08 px, giving a depth
RMS error sigma(Z) = Z^2 * s / (f_native * B). Frames come at 30 Hz of *simulated* time.

Conventions: SI units (metres, seconds); camera frame is OpenCV's (x right, y down, z forward);
depth is metric distance along the optical axis (not along the ray); depth 0 means "no depth".
"""
from __future__ import annotations

import functools
import math
import time
import warnings
from dataclasses import dataclass
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from tightfit.robot.interfaces import Camera, CameraIntrinsics, RGBDFrame
from tightfit.rendering import metric_depth

if TYPE_CHECKING:
    from tightfit.sim.calibration import CalibrationError
    from tightfit.sim.colour import CameraColourModel
    from tightfit.sim.stereo_depth import StereoDepthModel

# --- D415-like sensor constants (docs/facts.md where facts, "choice" where ours) -------------------
IMAGE_WIDTH_PX = 640
IMAGE_HEIGHT_PX = 480
HFOV_DEG = 65.0  # D415 depth horizontal field of view
FRAME_RATE_HZ = 30.0  # the tracker runs at 30 Hz (paper)
STEREO_BASELINE_M = 0.055  # D415 baseline
SUBPIXEL_DISPARITY_PX = 0.08  # D415 subpixel disparity RMS error
NATIVE_DEPTH_WIDTH_PX = 1280  # disparity is measured on the native 1280-wide depth image
# Focal length (px) of the native 1280-wide depth image: the noise formula uses this one, not
# the focal length of our 640-wide output, because that is where disparity is matched.
NATIVE_DEPTH_FOCAL_PX = (NATIVE_DEPTH_WIDTH_PX / 2.0) / math.tan(math.radians(HFOV_DEG) / 2.0)
DEPTH_UNIT_M = 1.0e-4  # choice: 0.1 mm depth unit, a D415 setting (z16 then spans 6.5 m)
MIN_DEPTH_M = 0.16  # choice: D415 minimum range at 640x480 (~0.16 m); closer -> 0
MAX_DEPTH_M = 3.0  # choice: beyond this the D415 is useless for us; farther -> 0
# choice: neighbouring-pixel depth jump (m) above which stereo matching fails at an edge
EDGE_JUMP_THRESHOLD_M = 0.01
EDGE_DROP_PROBABILITY = 0.6  # choice: fraction of edge pixels that come back empty
RANDOM_DROPOUT_RATE = 0.001  # choice: 0.1 % of pixels missing anywhere
RGB_NOISE_SIGMA_LEVELS = 2.0  # choice: per-pixel Gaussian RGB noise, in 8-bit intensity levels
# Multisampling makes llvmpipe rendering ~2x slower and blends depth-edge colours; a stereo depth
# camera has crisp (missing) edges anyway, so render without it.
RENDER_MSAA_SAMPLES = 0


def fovy_deg_for(width: int, height: int, hfov_deg: float) -> float:
    """MuJoCo's vertical FOV (deg) for an image whose horizontal FOV is hfov_deg (square pixels)."""
    f_px = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return math.degrees(2.0 * math.atan((height / 2.0) / f_px))


def intrinsics_for(width: int, height: int, hfov_deg: float) -> CameraIntrinsics:
    """Pinhole intrinsics (OpenCV pixel convention) of a MuJoCo camera with this horizontal FOV."""
    f_px = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    # OpenGL's symmetric frustum puts the optical axis at the image centre; with OpenCV's
    # convention (integer coordinates at pixel centres) that is (W-1)/2, (H-1)/2.
    return CameraIntrinsics(
        width=width, height=height, fx=f_px, fy=f_px, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0
    )


D415_INTRINSICS = intrinsics_for(IMAGE_WIDTH_PX, IMAGE_HEIGHT_PX, HFOV_DEG)
FOVY_DEG = fovy_deg_for(IMAGE_WIDTH_PX, IMAGE_HEIGHT_PX, HFOV_DEG)

# MuJoCo cameras look along -z with y up; OpenCV looks along +z with y down.
_R_MJCAM_CVCAM = np.diag([1.0, -1.0, -1.0])


# --- noise models -------------------------------------------------------------------------------
@dataclass(frozen=True)
class DepthNoiseModel:
    """Stereo depth error model of a D415-like sensor: noise, quantisation, range and dropouts."""

    baseline_m: float = STEREO_BASELINE_M
    subpixel_disparity_px: float = SUBPIXEL_DISPARITY_PX
    native_focal_px: float = NATIVE_DEPTH_FOCAL_PX
    depth_unit_m: float = DEPTH_UNIT_M
    min_depth_m: float = MIN_DEPTH_M
    max_depth_m: float = MAX_DEPTH_M
    edge_jump_threshold_m: float = EDGE_JUMP_THRESHOLD_M
    edge_drop_probability: float = EDGE_DROP_PROBABILITY
    random_dropout_rate: float = RANDOM_DROPOUT_RATE

    def sigma_m(self, z_m: ArrayLike) -> NDArray[np.float64]:
        """Depth RMS error (m) at depth z_m: Z^2 s / (f B), the disparity error mapped to depth."""
        z = np.asarray(z_m, dtype=np.float64)
        return z * z * self.subpixel_disparity_px / (self.native_focal_px * self.baseline_m)

    def sigma_quantised_m(self, z_m: ArrayLike) -> NDArray[np.float64]:
        """Total RMS error (m) with rounding to the depth unit (uniform, variance unit^2/12)."""
        return np.sqrt(self.sigma_m(z_m) ** 2 + self.depth_unit_m**2 / 12.0)

    def edge_mask(self, depth_m: NDArray[np.floating]) -> NDArray[np.bool_]:
        """Pixels next to a depth discontinuity larger than the threshold (both sides of it)."""
        # Empty pixels count as very far, so silhouettes against "nothing" are edges too.
        d = np.array(depth_m, dtype=np.float32)
        d[d <= 0] = 1e3
        return step_mask(d, self.edge_jump_threshold_m)

    def apply(self, depth_m: NDArray[np.floating], rng: np.random.Generator,
              rgb: NDArray[np.uint8] | None = None) -> NDArray[np.float32]:
        """A noisy float32 sensor reading of the true depth image depth_m (0 = no surface); rgb
        is not used (stereo_depth.StereoDepthModel, the realistic model, uses it)."""
        true = np.asarray(depth_m, dtype=np.float32)
        # float32 and in place throughout: this runs on 0.3 M pixels 30 times a simulated second.
        k = np.float32(self.subpixel_disparity_px / (self.native_focal_px * self.baseline_m))
        noisy = true * true
        noisy *= k
        noisy *= _noise_window(_standard_normal_pool(), rng, true.shape)
        noisy += true
        # The sensor reports integer multiples of the depth unit.
        unit = np.float32(self.depth_unit_m)
        noisy *= np.float32(1.0) / unit
        np.rint(noisy, out=noisy)
        noisy *= unit
        valid = true > 0
        valid &= noisy >= self.min_depth_m
        valid &= noisy <= self.max_depth_m
        # Stereo matching fails near depth edges (occlusion, mixed windows), now and then anywhere.
        u = _noise_window(_uniform_pool(), rng, true.shape)  # one draw decides both kinds of dropout
        edge = self.edge_mask(true)
        valid &= ~(edge & (u < self.edge_drop_probability))
        valid &= ~(~edge & (u < self.random_dropout_rate))
        noisy[~valid] = 0.0
        return noisy


def step_mask(d: NDArray[np.float32], threshold_m: float) -> NDArray[np.bool_]:
    """Pixels beside a jump of more than threshold_m to a 4-neighbour (both sides of it)."""
    jump_x = np.abs(np.diff(d, axis=1)) > threshold_m
    jump_y = np.abs(np.diff(d, axis=0)) > threshold_m
    mask = np.zeros(d.shape, dtype=bool)
    mask[:, 1:] |= jump_x
    mask[:, :-1] |= jump_x
    mask[1:, :] |= jump_y
    mask[:-1, :] |= jump_y
    return mask


@dataclass(frozen=True)
class RgbNoiseModel:
    """Per-pixel Gaussian intensity noise of the colour image (sensor read and shot noise)."""

    sigma_levels: float = RGB_NOISE_SIGMA_LEVELS

    def apply(self, rgb: NDArray[np.uint8], rng: np.random.Generator, time_s: float = 0.0) -> NDArray[np.uint8]:
        """A noisy copy of the 8-bit RGB image (time_s is not used; colour.CameraColourModel uses it)."""
        if self.sigma_levels <= 0:
            return rgb.copy()
        out = rgb.astype(np.int16)
        # Rounding the noise to levels is exact: rint(rgb + n) == rgb + rint(n) for integer rgb.
        out += _noise_window(_gaussian_levels_pool(float(self.sigma_levels)), rng, rgb.shape)
        np.clip(out, 0, 255, out=out)
        return out.astype(np.uint8)


# Noise by window: each frame's noise is a window, at a random offset, of one long fixed sequence
# of independent samples drawn once per process. Drawing 0.3-0.9 M fresh samples a frame cost
# ~4 ms of the ~20 ms a simulated frame took (profile of a learned trial); a window costs nothing.
# Within a frame the samples are independent; two frames share values only shifted by the
# difference of their offsets (2.1 M of them), a pattern no tracker or sensor statistic sees.
NOISE_POOL_SIZE = 1 << 21  # > 640 x 480 x 3 samples of the largest (RGB) frame
_NOISE_POOL_SEED = 20261217


def _noise_window(pool: NDArray, rng: np.random.Generator, shape: tuple[int, ...]) -> NDArray:
    """A read-only (shape) view of pool at an offset drawn from rng."""
    n = math.prod(shape)
    if n > len(pool):
        raise ValueError(f"a frame of {n} samples needs a noise pool larger than {len(pool)}")
    start = int(rng.integers(0, len(pool) - n + 1))
    return pool[start:start + n].reshape(shape)


def _fixed_pool(draw: Callable[[np.random.Generator], NDArray]) -> NDArray:
    pool = draw(np.random.default_rng(_NOISE_POOL_SEED))
    pool.flags.writeable = False
    return pool


@functools.lru_cache(maxsize=1)
def _standard_normal_pool() -> NDArray[np.float32]:
    return _fixed_pool(lambda g: g.standard_normal(NOISE_POOL_SIZE, dtype=np.float32))


@functools.lru_cache(maxsize=1)
def _uniform_pool() -> NDArray[np.float32]:
    return _fixed_pool(lambda g: g.random(NOISE_POOL_SIZE, dtype=np.float32))


@functools.lru_cache(maxsize=4)
def _gaussian_levels_pool(sigma: float) -> NDArray[np.int16]:
    """N(0, sigma^2) samples rounded to whole intensity levels."""
    return _fixed_pool(lambda g: np.rint(g.standard_normal(NOISE_POOL_SIZE) * sigma).astype(np.int16))


# --- scene building and calibration -------------------------------------------------------------
def add_camera(
    spec: mujoco.MjSpec,
    name: str,
    position_m: Sequence[float],
    lookat_m: Sequence[float],
    up: Sequence[float] = (0.0, 0.0, 1.0),
) -> None:
    """Add a fixed D415-like camera under the worldbody, at position_m and looking at lookat_m."""
    pos = np.asarray(position_m, dtype=float)
    forward = np.asarray(lookat_m, dtype=float) - pos
    if np.linalg.norm(forward) < 1e-9:
        raise ValueError("camera position and look-at point coincide")
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, dtype=float))
    if np.linalg.norm(right) < 1e-6:
        raise ValueError("up vector is parallel to the viewing direction")
    right /= np.linalg.norm(right)
    cam_up = np.cross(right, forward)
    # MuJoCo camera axes in the world: x right, y up, z backwards (it looks along -z).
    R = np.column_stack([right, cam_up, -forward])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, R.flatten())
    cam = spec.worldbody.add_camera(name=name, pos=pos.tolist(), quat=quat.tolist())
    cam.fovy = FOVY_DEG  # MuJoCo's fovy is in degrees whatever the compiler's angle unit
    cam.resolution = [IMAGE_WIDTH_PX, IMAGE_HEIGHT_PX]


def T_world_cam_opencv(
    model: mujoco.MjModel, data: mujoco.MjData | None, camera_name: str
) -> NDArray[np.float64]:
    """4x4 pose of the named camera in the world frame, OpenCV axes (x right, y down, z forward)."""
    cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera_name)
    if cam_id < 0:
        raise ValueError(f"no camera named {camera_name!r}")
    R_mj: NDArray[np.float64]
    if data is not None and np.any(data.cam_xmat[cam_id]):
        p = np.array(data.cam_xpos[cam_id], dtype=float)
        R_mj = np.array(data.cam_xmat[cam_id], dtype=float).reshape(3, 3)
    elif model.cam_bodyid[cam_id] == 0:
        # A camera fixed to the world: its model pose is its world pose (no kinematics needed).
        p = np.array(model.cam_pos[cam_id], dtype=float)
        R9 = np.zeros(9)
        mujoco.mju_quat2Mat(R9, np.asarray(model.cam_quat[cam_id], dtype=float))
        R_mj = R9.reshape(3, 3)
    else:
        raise ValueError("camera is attached to a moving body: pass data after mj_forward")
    T = np.eye(4)
    T[:3, :3] = R_mj @ _R_MJCAM_CVCAM
    T[:3, 3] = p
    return T


# --- rendering ----------------------------------------------------------------------------------
class _RgbdRenderer:
    """One-pass RGB + metric depth rendering on top of mujoco.Renderer.

    A frame is the scene's static part (the geoms welded to the world: table, room, hole block),
    rendered once and kept, composited with its dynamic part (arm, hand, peg) rendered alone each
    frame: the nearer surface wins at each pixel, as in a depth-tested render of everything. With
    no shadows, reflections, transparency or multisampling a pixel's colour and depth depend on
    its nearest surface alone, so the composite is the full render, bit for bit (tested), at a
    third of the cost in software GL: the textured table covers most of the image. The static
    part is rendered again whenever its geoms, materials or lights change (static_key)."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        # The MSAA sample count is read when the GL context is made: set it only for that moment,
        # so that other renderers of the same model keep their own choice.
        saved = int(model.vis.quality.offsamples)
        model.vis.quality.offsamples = RENDER_MSAA_SAMPLES
        try:
            self._renderer = mujoco.Renderer(model, height=height, width=width)
        finally:
            model.vis.quality.offsamples = saved
        self._model = model
        self.width, self.height = width, height
        flags = self._renderer.scene.flags
        # Shadows and reflections cost ~4x in software GL (docs/workcell.md); skybox and haze are
        # backdrop effects a depth camera must not see.
        for flag in (
            mujoco.mjtRndFlag.mjRND_SHADOW,
            mujoco.mjtRndFlag.mjRND_REFLECTION,
            mujoco.mjtRndFlag.mjRND_SKYBOX,
            mujoco.mjtRndFlag.mjRND_HAZE,
        ):
            flags[flag] = 0
        # One mjr_render and one read of both buffers, instead of Renderer's two full renders
        # (colour, then depth); needs Renderer internals, so fall back to the public path.
        r = self._renderer
        self._one_pass = all(hasattr(r, a) for a in ("_mjr_context", "_rect", "_gl_context", "_scene_option"))
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)
        self._zbuf = np.empty((height, width), dtype=np.float32)
        # The composite holds only where a pixel's look depends on its nearest surface alone.
        self.composite = (RENDER_MSAA_SAMPLES == 0 and not np.any(model.geom_rgba[:, 3] < 1)
                          and not np.any(model.mat_rgba[:, 3] < 1))
        self._static_geoms = np.flatnonzero(model.body_weldid[model.geom_bodyid] == 0)
        self._background: tuple[bytes, NDArray, NDArray] | None = None  # (static_key, rgb, zbuf)

    def _pass(self, data: mujoco.MjData, camera: int, catmask: int) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """The scene's categories in catmask, rendered: RGB and the raw depth buffer (GL's rows)."""
        r = self._renderer
        cam = mujoco.MjvCamera()
        cam.type, cam.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, camera
        mujoco.mjv_updateScene(self._model, data, r._scene_option, None, cam, catmask, r.scene)
        if r._gl_context:
            r._gl_context.make_current()
        mujoco.mjr_render(r._rect, r.scene, r._mjr_context)
        mujoco.mjr_readPixels(self._rgb, self._zbuf, r._rect, r._mjr_context)
        return self._rgb, self._zbuf

    def static_key(self, data: mujoco.MjData) -> bytes:
        """What the static part's look depends on that could change at run time."""
        m, g = self._model, self._static_geoms
        return b"".join(np.ascontiguousarray(a).tobytes() for a in (
            data.geom_xpos[g], data.geom_xmat[g], m.geom_rgba[g], m.geom_matid[g], m.geom_size[g],
            m.mat_rgba, data.light_xpos, data.light_xdir, m.light_diffuse, m.light_ambient, m.light_specular,
            m.light_active))

    def render(
        self, data: mujoco.MjData, camera: int | str
    ) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """Noise-free RGB (H, W, 3) uint8 and depth (H, W) float32 in metres, 0 where no surface."""
        r = self._renderer
        if isinstance(camera, str):
            camera = mujoco.mj_name2id(self._model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if not self._one_pass:
            r.update_scene(data, camera)
            rgb = r.render()
            r.enable_depth_rendering()
            try:
                r.update_scene(data, camera)
                depth = r.render()
            finally:
                r.disable_depth_rendering()
            far = self._model.vis.map.zfar * self._model.stat.extent
            return rgb, np.where(depth < 0.999 * far, depth, 0).astype(np.float32)
        flags = r.scene.flags
        if not self.composite or flags[mujoco.mjtRndFlag.mjRND_SHADOW] or flags[mujoco.mjtRndFlag.mjRND_REFLECTION]:
            # A shadow or a reflection of a moving part falls on the static scene: render it all.
            return self.render_full(data, camera)
        key = self.static_key(data)
        if self._background is None or self._background[0] != key:
            rgb, zbuf = self._pass(data, camera, mujoco.mjtCatBit.mjCAT_STATIC.value)
            self._background = (key, rgb.copy(), zbuf.copy())
        _, bg_rgb, bg_z = self._background
        rgb_dyn, z_dyn = self._pass(data, camera, mujoco.mjtCatBit.mjCAT_DYNAMIC.value)
        rgb, zbuf = bg_rgb.copy(), bg_z.copy()
        rows = np.flatnonzero(z_dyn.any(axis=1))  # only the dynamic part's bounding box
        if len(rows):
            cols = np.flatnonzero(z_dyn[rows[0]:rows[-1] + 1].any(axis=0))
            box = np.s_[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]
            nearer = z_dyn[box] > bg_z[box]  # reversed Z: a larger value is nearer (0: nothing)
            np.copyto(rgb[box], rgb_dyn[box], where=nearer[..., None])
            np.copyto(zbuf[box], z_dyn[box], where=nearer)
        return np.flipud(rgb).copy(), self._metric_depth(np.flipud(zbuf))

    def render_full(self, data: mujoco.MjData, camera: int) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """The same frame rendered the plain way, all of the scene at once (tests compare the two)."""
        rgb, zbuf = self._pass(data, camera, mujoco.mjtCatBit.mjCAT_ALL.value)
        return np.flipud(rgb).copy(), self._metric_depth(np.flipud(zbuf))

    def _metric_depth(self, zbuf: NDArray[np.float32]) -> NDArray[np.float32]:
        """Metric depth along the optical axis from MuJoCo's reversed-Z depth buffer."""
        extent = self._model.stat.extent
        return metric_depth(zbuf, self._model.vis.map.znear * extent, self._model.vis.map.zfar * extent)

    def close(self) -> None:
        """Free the GL context."""
        self._renderer.close()


def measure_render_ms(
    model: mujoco.MjModel, camera_name: str, n: int = 30, data: mujoco.MjData | None = None
) -> float:
    """Mean wall time (ms) of one noise-free 640x480 RGB + depth frame of this model's camera.

    Rendering, read-back and conversion to metric depth; the noise models are not included.
    Without data the model is rendered in its initial configuration.
    """
    if data is None:
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
    renderer = _RgbdRenderer(model, IMAGE_WIDTH_PX, IMAGE_HEIGHT_PX)
    try:
        renderer.render(data, camera_name)  # warm-up: shader compilation, buffer allocation
        t0 = time.perf_counter()
        for _ in range(n):
            renderer.render(data, camera_name)
        return (time.perf_counter() - t0) / n * 1e3
    finally:
        renderer.close()


# --- the camera -----------------------------------------------------------------------------------
class SimCamera(Camera):
    """A static D415-like RGB-D camera in a MuJoCo scene, delivering frames at 30 Hz of sim time.

    clock_fn gives the simulated time (s); frames are rendered from `data` as it is when a new
    tick's frame is first asked for. With noise=False frames are the ideal render_rgbd() output
    (no noise, quantisation, range limits or dropouts). Frame arrays are read-only because the
    same frame object is handed to every caller within a tick.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        camera_name: str,
        clock_fn: Callable[[], float],
        seed: int,
        noise: bool = True,
        *,
        depth_noise: DepthNoiseModel | StereoDepthModel | None = None,
        rgb_noise: RgbNoiseModel | CameraColourModel | None = None,
        calibration: CalibrationError | None = None,
    ) -> None:
        self._model = model
        self._data = data
        self._name = camera_name
        self._cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera_name)
        if self._cam_id < 0:
            raise ValueError(f"no camera named {camera_name!r}")
        self._clock_fn = clock_fn
        self._seed = int(seed)
        self._noise = noise
        self.depth_noise = depth_noise or DepthNoiseModel()
        self.rgb_noise = rgb_noise or RgbNoiseModel()
        fovy = float(model.cam_fovy[self._cam_id])
        if abs(fovy - FOVY_DEG) > 1e-3:
            warnings.warn(
                f"camera {camera_name!r} has fovy {fovy:.3f} deg, not the D415's {FOVY_DEG:.3f}",
                stacklevel=2,
            )
        # Intrinsics follow the model's actual fovy, so projection stays right either way.
        f_px = (IMAGE_HEIGHT_PX / 2.0) / math.tan(math.radians(fovy) / 2.0)
        self._intrinsics = CameraIntrinsics(
            width=IMAGE_WIDTH_PX,
            height=IMAGE_HEIGHT_PX,
            fx=f_px,
            fy=f_px,
            cx=(IMAGE_WIDTH_PX - 1) / 2.0,
            cy=(IMAGE_HEIGHT_PX - 1) / 2.0,
        )
        znear = model.vis.map.znear * model.stat.extent
        if znear > self.depth_noise.min_depth_m:
            warnings.warn(
                f"near clip plane {znear:.3f} m is beyond the sensor's minimum range", stacklevel=2
            )
        # The camera "from calibration" (what the controller gets): exact unless the workcell
        # injects a calibration error (sim/calibration.py); the image is rendered with the truth.
        world_fixed = model.cam_bodyid[self._cam_id] == 0
        self._T_world_cam_true = T_world_cam_opencv(model, None if world_fixed else data, camera_name)
        self._intrinsics_true = self._intrinsics
        self._T_world_cam = self._T_world_cam_true.copy()
        if calibration is not None:
            self._T_world_cam = calibration.extrinsics(self._T_world_cam_true)
            self._intrinsics = calibration.intrinsics(self._intrinsics_true)
        self._renderer: _RgbdRenderer | None = _RgbdRenderer(model, IMAGE_WIDTH_PX, IMAGE_HEIGHT_PX)
        self._cached_tick: int | None = None
        self._cached_frame: RGBDFrame | None = None
        self.frames_rendered = 0  # frames made by latest_frame: at most one per tick

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The intrinsics from calibration."""
        return self._intrinsics

    @property
    def T_world_cam(self) -> NDArray[np.float64]:
        """4x4 pose of the camera (OpenCV convention) in the world frame, from calibration."""
        return self._T_world_cam.copy()

    @property
    def true_intrinsics(self) -> CameraIntrinsics:
        """The intrinsics the image is rendered with (the simulator's side, not an interface's)."""
        return self._intrinsics_true

    @property
    def true_T_world_cam(self) -> NDArray[np.float64]:
        """The pose the image is rendered from (the simulator's side, not an interface's)."""
        return self._T_world_cam_true.copy()

    @property
    def frame_rate_hz(self) -> float:
        return FRAME_RATE_HZ

    def _tick(self, t_s: float) -> int:
        # The epsilon keeps t = k / 30 (computed in floating point) on tick k, not k - 1.
        return int(math.floor(t_s * FRAME_RATE_HZ + 1e-6))

    def latest_frame(self) -> RGBDFrame:
        """The frame of the most recent 30 Hz tick at or before now (rendered once per tick)."""
        tick = self._tick(self._clock_fn())
        if tick == self._cached_tick and self._cached_frame is not None:
            return self._cached_frame
        # Rendered lazily on first request: the image shows the state at that moment, which lags
        # the tick time by less than one frame period; time_s is the nominal capture time.
        rgb, depth = self.render_rgbd()
        self.frames_rendered += 1
        if self._noise:
            # One generator per (seed, tick): a frame's noise does not depend on which earlier
            # ticks happened to be requested.
            rng = np.random.default_rng([self._seed % 2**63, tick % 2**63])
            depth = self.depth_noise.apply(depth, rng, rgb=rgb)
            rgb = self.rgb_noise.apply(rgb, rng, time_s=tick / FRAME_RATE_HZ)
        rgb.flags.writeable = False
        depth.flags.writeable = False
        frame = RGBDFrame(rgb=rgb, depth_m=depth, time_s=tick / FRAME_RATE_HZ)
        self._cached_tick, self._cached_frame = tick, frame
        return frame

    def last_rendered_frame(self) -> RGBDFrame | None:
        """The newest frame already rendered, without rendering one (for videos: a recorder that
        asked first would pick the instant the tracker's image shows, and a trial recorded on
        video would differ from the same trial without; traced: 56.2 s against 80.6 s)."""
        return self._cached_frame

    def render_rgbd(self) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """Noise-free RGB and depth (m along the optical axis, 0 = no surface) of the state now."""
        if self._renderer is None:
            raise RuntimeError("camera is closed")
        return self._renderer.render(self._data, self._cam_id)

    def close(self) -> None:
        """Release the renderer's GL context (the camera cannot render afterwards)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> SimCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
