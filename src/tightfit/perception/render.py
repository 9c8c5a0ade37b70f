"""Prior-frame renderer: the object's model alone, at a pose, in a square crop window.

It builds its own small MuJoCo model holding only object meshes (never the workcell). The
camera sits at the model's origin, so an object's pose in the model is its pose in the camera
frame. A crop is rendered directly at network resolution by narrowing the GL frustum to the
crop window, which costs a fraction of a full-frame render.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from tightfit.perception.models import ObjectModel, PerceptionError  # noqa: E402
from tightfit.robot.interfaces import CameraIntrinsics  # noqa: E402
from tightfit.rendering import metric_depth  # noqa: E402

CROP_PX = 64  # network input resolution (a throwaway prototype found 64x64 crops enough on a CPU)
CROP_MARGIN = 1.25  # choice: crop side = margin x projected bounding-sphere diameter
ZNEAR_M = 0.05
ZFAR_M = 5.0
_R_MJ_CV = np.diag([1.0, -1.0, -1.0])  # OpenCV camera axes -> MuJoCo camera axes
MEMO_RENDERS = 8  # the renders kept for reuse (a frame makes about eight)
_PARK_Z_M = 50.0  # hidden objects sit behind the camera (MuJoCo cameras look along -z)


@dataclass(frozen=True)
class CropWindow:
    """A square window of the camera image: centre (u, v) and side, in pixels (OpenCV coords)."""

    u: float
    v: float
    side_px: float

    def sample_offsets(self, n: int = CROP_PX) -> NDArray:
        """Offsets (px) of the n output pixel centres from the window's centre, along u or v."""
        return (np.arange(n) + 0.5) * self.side_px / n - self.side_px / 2.0

    def pixel_aligned(self) -> "CropWindow":
        """The window grown to an even whole number of camera pixels with its edges on pixel
        boundaries, so that an n = side render samples exactly the camera's pixels (pixel
        centres at whole coordinates, OpenCV). An aligned window is returned unchanged."""
        n = int(np.ceil(self.side_px / 2.0 - 1e-9)) * 2
        return CropWindow(float(np.floor(self.u) + 0.5), float(np.floor(self.v) + 0.5), float(n))

    def sample_grid(self, n: int = CROP_PX) -> tuple[NDArray, NDArray]:
        """Image coordinates (u, v) of the n x n output pixel centres."""
        s = self.sample_offsets(n)
        return np.meshgrid(self.u + s, self.v + s)


def crop_window_for(T_cam_obj: NDArray, model: ObjectModel, K: CameraIntrinsics,
                    margin: float = CROP_MARGIN) -> CropWindow:
    """The window around the object's projected bounding sphere at this pose."""
    c = T_cam_obj[:3, :3] @ model.centre + T_cam_obj[:3, 3]
    if c[2] <= ZNEAR_M:
        raise PerceptionError(f"object {model.name!r} is behind or too close to the camera (z={c[2]:.3f} m)")
    u = K.fx * c[0] / c[2] + K.cx
    v = K.fy * c[1] / c[2] + K.cy
    side = 2.0 * margin * model.radius_m * K.fx / c[2]
    return CropWindow(float(u), float(v), float(side))


def crop_observed(rgb: NDArray, depth_m: NDArray, window: CropWindow,
                  n: int = CROP_PX) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """Resample a window of an RGB-D frame to n x n (nearest pixel; 0 depth outside the image)."""
    # The window is axis-aligned, so the sampled columns and rows are separable: index with
    # one row vector and one column vector instead of an n x n grid of pixel coordinates.
    s = window.sample_offsets(n)
    ui = np.rint(window.u + s).astype(np.int64)
    vi = np.rint(window.v + s).astype(np.int64)
    h, w = depth_m.shape
    inside = ((vi >= 0) & (vi < h))[:, None] & ((ui >= 0) & (ui < w))[None, :]
    rows, cols = np.clip(vi, 0, h - 1), np.clip(ui, 0, w - 1)
    rgb_c = rgb[rows][:, cols]  # rows, then columns: faster than one (n, n) gather, the same pixels
    d_c = depth_m[rows][:, cols].astype(np.float32)
    rgb_c[~inside] = 0
    d_c[~inside] = 0.0
    return rgb_c.astype(np.uint8, copy=False), d_c


class PriorRenderer:
    """Renders object models alone (RGB + metric depth) in a crop window of a camera.

    pixel_aligned: every window is first snapped to whole camera pixels and rendered at one
    render pixel per camera pixel (up to max_px; crop_px is then unused). A render resampled
    to another size aliases a silhouette against the camera's pixels: a direction only the
    silhouette fixes then settles a fraction of a pixel off (0.37 mm on a rectangle's hole)."""

    def __init__(self, models: list[ObjectModel], crop_px: int = CROP_PX, pixel_aligned: bool = False,
                 max_px: int = 192) -> None:
        if not models:
            raise PerceptionError("PriorRenderer needs at least one object model")
        names = [m.name for m in models]
        if len(set(names)) != len(names):
            raise PerceptionError(f"object names must be unique, got {names}")
        self.models = {m.name: m for m in models}
        self.crop_px = crop_px
        self.pixel_aligned = pixel_aligned
        self.max_px = max_px if pixel_aligned else crop_px
        self._model = _build_model(models)
        self._data = mujoco.MjData(self._model)
        self._mocap = {m.name: int(self._model.body(f"obj_{m.name}").mocapid[0]) for m in models}
        for name in self._mocap:
            self._park(name)
        self._renderer = mujoco.Renderer(self._model, height=self.max_px, width=self.max_px)
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                     mujoco.mjtRndFlag.mjRND_SKYBOX, mujoco.mjtRndFlag.mjRND_HAZE):
            self._renderer.scene.flags[flag] = 0
        self._camera = mujoco.MjvCamera()
        self._camera.type, self._camera.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, 0
        self._buffers: dict[int, tuple[NDArray, NDArray]] = {}
        self._memo: dict[tuple, tuple[NDArray, NDArray]] = {}  # the newest renders, oldest first
        self.memo_hits = 0

    def _park(self, name: str) -> None:
        i = self._mocap[name]
        self._data.mocap_pos[i] = [0.0, 0.0, _PARK_Z_M]
        self._data.mocap_quat[i] = [1.0, 0.0, 0.0, 0.0]

    def render(self, name: str, T_cam_obj: NDArray, K: CameraIntrinsics,
               window: CropWindow | None = None) -> tuple[NDArray[np.uint8], NDArray[np.float32], CropWindow]:
        """RGB (n, n, 3), depth (n, n) in metres along the optical axis (0 = no surface), and the
        window rendered (n = crop_px, or the pixel-aligned window's side)."""
        if name not in self.models:
            raise PerceptionError(f"unknown object {name!r}; renderer holds {list(self.models)}")
        T_cam_obj = np.asarray(T_cam_obj, dtype=float)
        if window is None:
            window = crop_window_for(T_cam_obj, self.models[name], K)
        n = self.crop_px
        if self.pixel_aligned:
            window = window.pixel_aligned()
            n = min(int(window.side_px), self.max_px)  # a window that large is resampled
        # A pose rendered again in the same window (the network's prior, where the polish kept
        # the prediction; a rival start scored twice) is the same image: render it once.
        key = (name, T_cam_obj.tobytes(), window, n, K)
        if key in self._memo:
            rgb, depth = self._memo[key]
            self.memo_hits += 1
            return rgb.copy(), depth.copy(), window
        i = self._mocap[name]
        T_mj = _R_MJ_CV @ T_cam_obj[:3, :3]
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, T_mj.flatten())
        self._data.mocap_pos[i] = _R_MJ_CV @ T_cam_obj[:3, 3]
        self._data.mocap_quat[i] = q
        mujoco.mj_kinematics(self._model, self._data)
        mujoco.mj_camlight(self._model, self._data)
        r = self._renderer
        mujoco.mjv_updateScene(self._model, self._data, r._scene_option, None, self._camera,
                               mujoco.mjtCatBit.mjCAT_ALL.value, r.scene)
        # The crop window's edges on the near plane (GL: x right, y up).
        half = window.side_px / 2.0
        left = (window.u - half - K.cx) / K.fx * ZNEAR_M
        right = (window.u + half - K.cx) / K.fx * ZNEAR_M
        top = -(window.v - half - K.cy) / K.fy * ZNEAR_M
        bottom = -(window.v + half - K.cy) / K.fy * ZNEAR_M
        for cam in r.scene.camera:
            cam.frustum_center = (left + right) / 2.0
            cam.frustum_width = (right - left) / 2.0
            cam.frustum_bottom = bottom
            cam.frustum_top = top
            cam.frustum_near = ZNEAR_M
            cam.frustum_far = ZFAR_M
        if r._gl_context:
            r._gl_context.make_current()
        rect = mujoco.MjrRect(0, 0, n, n)
        if n not in self._buffers:  # read into the same arrays each time (the results are copies)
            self._buffers[n] = (np.empty((n, n, 3), dtype=np.uint8), np.empty((n, n), dtype=np.float32))
        rgb, zbuf = self._buffers[n]
        mujoco.mjr_render(rect, r.scene, r._mjr_context)
        mujoco.mjr_readPixels(rgb, zbuf, rect, r._mjr_context)
        self._park(name)
        rgb = np.flipud(rgb).copy()
        depth = _metric_depth(np.flipud(zbuf))
        self._memo[key] = (rgb.copy(), depth.copy())
        if len(self._memo) > MEMO_RENDERS:
            del self._memo[next(iter(self._memo))]
        return rgb, depth, window

    def aligned_for_static(self, static: tuple[str, ...], enabled: bool) -> "PriorRenderer":
        """The renderer for the static objects' polish (a tracker's static_pixel_aligned): this one,
        or where it is enabled, there are static objects and this one resamples, a pixel-aligned
        twin of it over the same models."""
        if not (enabled and static) or self.pixel_aligned:
            return self
        return PriorRenderer(list(self.models.values()), crop_px=self.crop_px, pixel_aligned=True)

    def close(self) -> None:
        self._renderer.close()


def _metric_depth(zbuf: NDArray[np.float32]) -> NDArray[np.float32]:
    """Metric depth from MuJoCo's reversed-Z buffer with our near/far planes (0 = cleared)."""
    return metric_depth(zbuf, ZNEAR_M, ZFAR_M)


def add_model_to_spec(spec: mujoco.MjSpec, body: mujoco.MjsBody, m: ObjectModel, prefix: str) -> mujoco.MjsGeom:
    """Add a model's mesh and material to a spec under body (used by the synthetic scenes too)."""
    mesh = spec.add_mesh(name=f"{prefix}_mesh")
    mesh.uservert = m.vertices.ravel().tolist()
    mesh.userface = m.faces.ravel().tolist()
    if m.texcoords is not None:
        mesh.usertexcoord = np.asarray(m.texcoords, dtype=float).ravel().tolist()
    # MuJoCo recentres a mesh on its centre of mass and moves the geom frame to match, so the
    # body frame stays the model's frame.
    mat = spec.add_material(name=f"{prefix}_mat")
    if m.texture is not None and m.texcoords is not None:
        tex = spec.add_texture(name=f"{prefix}_tex", type=mujoco.mjtTexture.mjTEXTURE_2D,
                               builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=256, height=256,
                               rgb1=list(m.texture.rgb1), rgb2=list(m.texture.rgb2))
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
        mat.texrepeat = list(m.texture.repeat)
    else:
        mat.rgba = list(m.rgba)
    return body.add_geom(name=f"{prefix}_geom", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh.name,
                         material=mat.name)


def _build_model(models: list[ObjectModel]) -> mujoco.MjModel:
    spec = mujoco.MjSpec()
    spec.modelname = "tightfit_prior_renderer"
    spec.stat.extent = 1.0
    spec.visual.map.znear = ZNEAR_M
    spec.visual.map.zfar = ZFAR_M
    spec.visual.quality.offsamples = 0
    spec.visual.headlight.ambient = [0.3, 0.3, 0.3]
    spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]
    spec.worldbody.add_camera(name="cam", pos=[0, 0, 0], quat=[1, 0, 0, 0], fovy=60.0)
    # A canonical light from above-behind the camera (camera frame: y up, -z forward).
    spec.worldbody.add_light(name="key", pos=[0.3, 0.6, 0.3], dir=[-0.3, -0.6, -1.0],
                             diffuse=[0.6, 0.6, 0.6], specular=[0.1, 0.1, 0.1], castshadow=False)
    for m in models:
        body = spec.worldbody.add_body(name=f"obj_{m.name}", mocap=True)
        add_model_to_spec(spec, body, m, f"obj_{m.name}")
    return spec.compile()
