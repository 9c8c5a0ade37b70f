"""Tests of the simulated D415-like RGB-D camera: geometry, depth accuracy, noise, scheduling."""
from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must be set before mujoco loads

import mujoco
import numpy as np
import pytest

from tightfit.sim import camera as cam_mod
from tightfit.sim.camera import (
    DepthNoiseModel,
    SimCamera,
    T_world_cam_opencv,
    add_camera,
    intrinsics_for,
    measure_render_ms,
)
from tightfit.sim.physics import apply_default_options

FAR_AWAY = np.array([-20.0, 0.0, 0.0])  # behind both cameras: where unused props are parked
SPHERE_RADIUS_M = 0.008


class _Clock:
    """A settable simulated clock."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture(scope="module")
def scene() -> tuple[mujoco.MjModel, mujoco.MjData]:
    """A wall, a box and a small sphere on mocap bodies, seen by a frontal and an oblique camera."""
    spec = mujoco.MjSpec()
    apply_default_options(spec)
    wb = spec.worldbody
    wb.add_light(pos=[0.0, 0.0, 2.0], dir=[0.3, 0.0, -1.0])
    for name, size, rgba in [
        ("wall", [0.01, 2.0, 2.0], [0.7, 0.7, 0.7, 1.0]),  # thin in x: its face is a plane
        ("box", [0.05, 0.1, 0.1], [0.2, 0.4, 0.8, 1.0]),
        ("sphere", [SPHERE_RADIUS_M, 0.0, 0.0], [1.0, 0.1, 0.1, 1.0]),
    ]:
        body = wb.add_body(name=name, mocap=True, pos=FAR_AWAY.tolist())
        gtype = mujoco.mjtGeom.mjGEOM_SPHERE if name == "sphere" else mujoco.mjtGeom.mjGEOM_BOX
        body.add_geom(type=gtype, size=size, rgba=rgba)
    add_camera(spec, "front", position_m=(0.0, 0.0, 0.0), lookat_m=(1.0, 0.0, 0.0))
    add_camera(spec, "oblique", position_m=(0.2, -0.5, 0.6), lookat_m=(0.9, 0.1, -0.1))
    model = spec.compile()
    data = mujoco.MjData(model)
    return model, data


def _place(model: mujoco.MjModel, data: mujoco.MjData, **positions: np.ndarray) -> None:
    """Put the named props at the given positions and park the others far away."""
    for name in ("wall", "box", "sphere"):
        mocap_id = model.body(name).mocapid[0]
        data.mocap_pos[mocap_id] = positions.get(name, FAR_AWAY)
    mujoco.mj_forward(model, data)


def _wall_at(distance_m: float) -> np.ndarray:
    """Wall position whose front face is distance_m ahead of the frontal camera."""
    return np.array([distance_m + 0.01, 0.0, 0.0])


def test_intrinsics_from_65_deg_hfov() -> None:
    K = intrinsics_for(640, 480, 65.0)
    f = 320.0 / math.tan(math.radians(32.5))
    assert K.fx == pytest.approx(f) and K.fy == pytest.approx(f)
    assert (K.cx, K.cy) == (319.5, 239.5)
    assert cam_mod.FOVY_DEG == pytest.approx(math.degrees(2 * math.atan(240.0 / f)))
    # fx = 320 / tan(32.5 deg) ~ 502.3 px; the native 1280-wide depth image has twice that.
    assert cam_mod.NATIVE_DEPTH_FOCAL_PX == pytest.approx(2 * f)


def test_depth_noise_model_matches_d415_figures() -> None:
    m = DepthNoiseModel()
    assert m.sigma_m(0.5) == pytest.approx(0.4e-3, rel=0.15)  # docs/facts.md: ~0.4 mm at 0.5 m
    assert m.sigma_m(1.0) == pytest.approx(1.5e-3, rel=0.1)  # ~1.5 mm at 1 m
    # Range limits: too near or too far comes back empty (no dropouts here: these are "edges").
    depth = np.array([[0.1, 0.5, 3.5]], dtype=np.float32)
    no_drop = DepthNoiseModel(random_dropout_rate=0.0, edge_drop_probability=0.0)
    out = no_drop.apply(depth, np.random.default_rng(0))
    assert out[0, 0] == 0 and out[0, 1] > 0 and out[0, 2] == 0


def test_sphere_projects_where_rendered(scene: tuple[mujoco.MjModel, mujoco.MjData]) -> None:
    model, data = scene
    _place(model, data)
    with SimCamera(model, data, "oblique", _Clock(), seed=0) as cam:
        T = cam.T_world_cam
        np.testing.assert_allclose(T, T_world_cam_opencv(model, data, "oblique"), atol=1e-9)
        # OpenCV convention: z is the viewing direction, towards the look-at point.
        forward = np.array([0.7, 0.6, -0.7]) / np.linalg.norm([0.7, 0.6, -0.7])
        np.testing.assert_allclose(T[:3, 2], forward, atol=1e-9)
        K = cam.intrinsics.K
        for p in ([0.9, 0.1, -0.1], [0.75, 0.2, -0.05], [1.0, -0.15, 0.05]):
            p_w = np.array(p)
            _place(model, data, sphere=p_w)
            _, depth = cam.render_rgbd()
            p_c = np.linalg.inv(T) @ np.r_[p_w, 1.0]
            uv = (K @ p_c[:3])[:2] / p_c[2]
            rows, cols = np.nonzero(depth > 0)
            assert len(rows) > 20
            assert abs(cols.mean() - uv[0]) < 1.0 and abs(rows.mean() - uv[1]) < 1.0
            # The nearest rendered point is the sphere's front, about one radius before its centre.
            assert depth[depth > 0].min() == pytest.approx(p_c[2] - SPHERE_RADIUS_M, abs=1e-3)


@pytest.mark.parametrize("distance_m", [0.5, 0.8])
def test_plane_depth_and_noise(
    scene: tuple[mujoco.MjModel, mujoco.MjData], distance_m: float
) -> None:
    model, data = scene
    _place(model, data, wall=_wall_at(distance_m))
    clock = _Clock()
    with SimCamera(model, data, "front", clock, seed=3) as cam:
        # Noise-free: metric depth along the optical axis, the same at every pixel of a plane.
        _, depth = cam.render_rgbd()
        assert np.abs(depth - distance_m).max() < 0.5e-3
        # Noisy: the spread over the centre pixels matches the model (incl. quantisation).
        centre = cam.latest_frame().depth_m[60:-60, 80:-80]
        valid = centre > 0
        err = centre[valid] - distance_m
        predicted = float(cam.depth_noise.sigma_quantised_m(distance_m))
        assert abs(err.std() / predicted - 1.0) < 0.25
        assert abs(err.mean()) < 0.1 * predicted
        # A flat plane has no edges: hardly anything is missing.
        assert 1.0 - valid.mean() < 0.005


def test_missing_pixels_at_depth_edges(scene: tuple[mujoco.MjModel, mujoco.MjData]) -> None:
    model, data = scene
    _place(model, data, wall=_wall_at(0.8), box=np.array([0.55, 0.0, 0.0]))  # box face at 0.5 m
    with SimCamera(model, data, "front", _Clock(), seed=1) as cam:
        _, true = cam.render_rgbd()
        noisy = cam.latest_frame().depth_m
        edges = cam.depth_noise.edge_mask(true)
        assert edges.sum() > 500  # the box's outline
        missing = noisy == 0
        p = cam.depth_noise.edge_drop_probability
        assert missing[edges].mean() == pytest.approx(p, abs=0.1)
        assert missing[~edges].mean() < 0.005


def test_same_seed_same_frames(scene: tuple[mujoco.MjModel, mujoco.MjData]) -> None:
    model, data = scene
    _place(model, data, wall=_wall_at(0.8), box=np.array([0.55, 0.05, 0.0]))
    frames = []
    for seed in (7, 7, 8):
        with SimCamera(model, data, "front", _Clock(), seed=seed) as cam:
            frames.append(cam.latest_frame())
    a, b, c = frames
    np.testing.assert_array_equal(a.depth_m, b.depth_m)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    assert not np.array_equal(a.depth_m, c.depth_m)
    assert not np.array_equal(a.rgb, c.rgb)


def test_frames_scheduled_at_30_hz(scene: tuple[mujoco.MjModel, mujoco.MjData]) -> None:
    model, data = scene
    _place(model, data, wall=_wall_at(0.8))
    clock = _Clock()
    with SimCamera(model, data, "front", clock, seed=0) as cam:
        assert cam.frame_rate_hz == 30.0
        first = cam.latest_frame()
        clock.t = 0.02  # still the tick at t = 0
        assert cam.latest_frame() is first
        clock.t = 1.0 / 30.0  # the next tick, exactly on time
        second = cam.latest_frame()
        assert second is not first and second.time_s == pytest.approx(1.0 / 30.0)
        assert not np.array_equal(first.depth_m, second.depth_m)  # fresh noise each tick
        clock.t = 0.06
        assert cam.latest_frame() is second
        clock.t = 0.25  # ticks skipped while nobody asked are never rendered
        assert cam.latest_frame().time_s == pytest.approx(7.0 / 30.0)
        assert cam.frames_rendered == 3


def test_measure_render_ms(scene: tuple[mujoco.MjModel, mujoco.MjData]) -> None:
    model, _ = scene
    ms = measure_render_ms(model, "front", n=3)
    assert 0.0 < ms < 1000.0


def test_depth_noise_is_uncorrelated_between_neighbours_and_ticks(
    scene: tuple[mujoco.MjModel, mujoco.MjData],
) -> None:
    # Frames take their noise as windows of one fixed sample sequence (cheap); that must still
    # look like fresh independent noise at every pixel and every tick.
    model, data = scene
    _place(model, data, wall=_wall_at(0.8))
    clock = _Clock()
    with SimCamera(model, data, "front", clock, seed=5) as cam:
        errs = []
        for tick in range(3):
            clock.t = tick / 30.0
            d = cam.latest_frame().depth_m[60:-60, 80:-80].astype(np.float64)
            errs.append(np.where(d > 0, d - 0.8, np.nan))
    a, b = errs[0], errs[1]

    def corr(x: np.ndarray, y: np.ndarray) -> float:
        ok = np.isfinite(x) & np.isfinite(y)
        return float(np.corrcoef(x[ok], y[ok])[0, 1])

    assert abs(corr(a[:, 1:], a[:, :-1])) < 0.02  # horizontal neighbours
    assert abs(corr(a[1:], a[:-1])) < 0.02  # vertical neighbours
    assert abs(corr(a, b)) < 0.02  # the same pixel one tick later
    assert abs(corr(a, errs[2])) < 0.02
    # ... and with the error the model predicts at every tick.
    sigma = float(cam.depth_noise.sigma_quantised_m(0.8))
    for e in errs:
        assert np.nanstd(e) == pytest.approx(sigma, rel=0.1)
