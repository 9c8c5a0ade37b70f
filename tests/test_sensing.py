"""Realistic sensing (issue 54): the stereo depth model (sim/stereo_depth.py) against the D415 figures
of shared/FACTS.md, and the calibration the controller gets (sim/calibration.py)."""
from __future__ import annotations

import numpy as np
import pytest

from tightfit.sim.camera import DepthNoiseModel
from tightfit.sim.stereo_depth import SCALE_ERROR_MAX, StereoDepthModel, plate_statistics

SHAPE = (480, 640)


def test_the_power_law_goes_through_the_measured_residuals() -> None:
    m = StereoDepthModel()
    assert m.sigma_m(0.2) == pytest.approx(0.35e-3, rel=1e-6)
    assert m.sigma_m(1.0) == pytest.approx(4.7e-3, rel=1e-6)
    assert m.sigma_m(0.7) == pytest.approx(2.6e-3, rel=0.05)


@pytest.mark.parametrize("z_m", [0.3, 0.5, 0.7, 1.0])
def test_plate_residual_matches_the_d415_within_30_percent(z_m: float) -> None:
    real = plate_statistics(StereoDepthModel(), z_m, frames=2)
    assert real["residual_sd_m"] == pytest.approx(StereoDepthModel().sigma_m(z_m), rel=0.3)
    # the ideal model is 3-4x better than a real D415 there: the point of this model
    assert plate_statistics(DepthNoiseModel(), z_m, frames=2)["residual_sd_m"] < 0.5 * real["residual_sd_m"]


def test_error_is_correlated_over_the_matching_window() -> None:
    assert 5 <= plate_statistics(StereoDepthModel(), 0.7, frames=1)["correlation_px"] <= 9
    assert plate_statistics(DepthNoiseModel(), 0.7, frames=1)["correlation_px"] == 1


def test_averaging_frames_leaves_the_fixed_pattern() -> None:
    assert 0.4 < plate_statistics(StereoDepthModel(camera_seed=4), 0.7, frames=16)["fixed_fraction"] < 0.7
    assert plate_statistics(DepthNoiseModel(), 0.7, frames=16)["fixed_fraction"] < 0.1  # white: 1/16
    # another camera has another pattern
    a, b = StereoDepthModel(camera_seed=4).fixed_pattern(SHAPE), StereoDepthModel(camera_seed=5).fixed_pattern(SHAPE)
    assert abs(np.corrcoef(a.ravel(), b.ravel())[0, 1]) < 0.1


def test_each_camera_has_its_own_depth_scale_error() -> None:
    scales = [StereoDepthModel(camera_seed=s).scale_error for s in range(20)]
    assert max(abs(e) for e in scales) <= SCALE_ERROR_MAX and len(set(scales)) == 20
    assert np.std(scales) > 1e-3
    m = StereoDepthModel(camera_seed=int(np.argmax(np.abs(scales))))
    f = m.apply(np.full(SHAPE, 0.7, np.float32), np.random.default_rng(0))
    assert f[f > 0].mean() / 0.7 - 1.0 == pytest.approx(m.scale_error, abs=5e-4)


def _box_in_front_of_wall() -> np.ndarray:
    d = np.full(SHAPE, 0.9, np.float32)
    d[200:280, 280:360] = 0.5
    return d


def test_near_objects_fatten_and_flying_pixels_appear_at_depth_edges() -> None:
    m = StereoDepthModel()
    f = m.apply(_box_in_front_of_wall(), np.random.default_rng(3))
    near_cols = np.flatnonzero(((f[240] > 0) & (f[240] < 0.6)))
    assert near_cols.min() <= 280 - m.edge_fatten_px + 1 and near_cols.max() >= 359 + m.edge_fatten_px - 1
    rows = np.flatnonzero(((f[:, 320] > 0) & (f[:, 320] < 0.6)))
    assert len(rows) >= 80 + m.edge_fatten_px  # wider than the true 80 rows
    between = (f > 0.55) & (f < 0.85)  # neither surface: mixed depths
    assert 20 < between.sum() < 400
    assert between[:190].sum() == 0  # only at the edges


def test_dark_and_glancing_surfaces_leave_holes() -> None:
    m = StereoDepthModel()
    rgb = np.full(SHAPE + (3,), 180, np.uint8)
    rgb[100:200, 100:200] = 5  # a black patch on a grey plate
    f = m.apply(np.full(SHAPE, 0.7, np.float32), np.random.default_rng(0), rgb=rgb)
    assert np.mean(f[100:200, 100:200] == 0) > 0.7 and np.mean(f[300:400, 300:400] == 0) < 0.01
    # A plane whose normal is 80 deg off the optical axis along the rows, and one 30 deg off.
    cols = np.arange(SHAPE[1], dtype=np.float32)
    for deg, lo, hi in ((80.0, 0.5, 1.0), (30.0, 0.0, 0.01)):
        slope = np.tan(np.radians(deg)) * 0.7 / m.focal_px  # metres of depth a pixel at 0.7 m
        d = np.broadcast_to(np.clip(0.7 + slope * (cols - 320), 0.0, None), SHAPE).astype(np.float32)
        f = m.apply(d, np.random.default_rng(1))
        missing = np.mean(f[:, 300:340] == 0)
        assert lo <= missing <= hi, (deg, missing)


def test_the_same_seed_gives_the_same_frame_and_bad_settings_are_refused() -> None:
    d = _box_in_front_of_wall()
    a = StereoDepthModel(camera_seed=2).apply(d, np.random.default_rng(9))
    b = StereoDepthModel(camera_seed=2).apply(d, np.random.default_rng(9))
    c = StereoDepthModel(camera_seed=2).apply(d, np.random.default_rng(10))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    with pytest.raises(ValueError, match="fixed_fraction"):
        StereoDepthModel(fixed_fraction=1.5)


def test_workcell_realistic_sensing_changes_the_depth() -> None:
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    frames = {}
    for sensing in ("ideal", "realistic"):
        wc = Workcell(WorkcellConfig(peg="pear", seed=4, sensing=sensing))
        frames[sensing] = wc.camera.latest_frame()
        wc.close()
    # the table and what stands on it (the back wall, beyond 1 m, errs by centimetres)
    both = (frames["ideal"].depth_m > 0) & (frames["ideal"].depth_m < 1.0) & (frames["realistic"].depth_m > 0)
    diff = (frames["realistic"].depth_m - frames["ideal"].depth_m)[both]
    assert 0.5e-3 < np.median(np.abs(diff)) < 4e-3  # millimetres at the table's 0.6-1 m
    assert np.mean(np.abs(diff) < 0.02) > 0.97  # but for the edges' fattened and flying pixels
    with pytest.raises(ValueError, match="sensing"):
        Workcell(WorkcellConfig(sensing="perfect"))


def test_the_controller_gets_a_calibrated_camera_that_is_not_the_truth() -> None:
    from tightfit.sim.calibration import ROTATION_MAX_RAD, TRANSLATION_MAX_M, CalibrationError
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    errors = [CalibrationError.draw(s) for s in range(30)]
    t = np.array([e.translation_m for e in errors])
    r = np.array([e.rotation_rad for e in errors])
    assert np.all(t <= np.sqrt(3) * TRANSLATION_MAX_M) and 1e-3 < np.median(t) < 6e-3  # a few mm
    assert np.all(r <= np.sqrt(3) * ROTATION_MAX_RAD) and np.radians(0.1) < np.median(r) < np.radians(0.6)
    wc = Workcell(WorkcellConfig(peg="pear", seed=6, sensing="realistic"))
    cam = wc.robot.camera
    T_off = np.linalg.inv(wc.camera.true_T_world_cam) @ cam.T_world_cam
    assert np.allclose(T_off, np.asarray(wc.calibration_error.T_true_calibrated))
    assert 1e-4 < np.linalg.norm(T_off[:3, 3]) < 0.01
    K, K_true = cam.intrinsics, wc.camera.true_intrinsics
    assert K != K_true and abs(K.fx / K_true.fx - 1) < 0.006 and abs(K.cx - K_true.cx) <= 4.0
    assert not hasattr(cam, "true_T_world_cam")  # the truth is not on the controller's interface
    wc.close()
    ideal = Workcell(WorkcellConfig(peg="pear", seed=6))
    assert np.array_equal(ideal.robot.camera.T_world_cam, ideal.camera.true_T_world_cam)
    assert ideal.robot.camera.intrinsics == ideal.camera.true_intrinsics
    ideal.close()


def test_colour_drifts_smoothly_repeats_and_its_noise_grows_with_the_signal() -> None:
    from tightfit.sim.colour import CameraColourModel

    m = CameraColourModel(camera_seed=3)
    g = np.array([m.gain(t) for t in np.arange(0.0, 40.0, 1.0 / 30.0)])
    assert np.ptp(g[:, 1]) > 0.1  # exposure swings over a trial
    assert np.max(np.abs(np.diff(g, axis=0))) < 0.005  # but smoothly, frame to frame
    assert np.ptp(g[:, 0] / g[:, 2]) > 0.02  # and the white balance with it
    assert not np.allclose(CameraColourModel(camera_seed=4).gain(5.0), m.gain(5.0))
    rgb = np.zeros((100, 200, 3), np.uint8)
    rgb[:, :100], rgb[:, 100:] = 20, 220
    a = m.apply(rgb, np.random.default_rng(1), time_s=2.0)
    assert np.array_equal(a, m.apply(rgb, np.random.default_rng(1), time_s=2.0))
    dark, bright = a[:, :100].astype(float), a[:, 100:].astype(float)
    assert bright.std() > 1.5 * dark.std()  # shot noise
    assert abs(bright.mean() / 220 - m.gain(2.0).mean()) < 0.02


def test_each_realistic_seed_has_its_own_light_and_the_ideal_cell_keeps_its_own() -> None:
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    diffuse = {}
    for sensing in ("ideal", "realistic"):
        for seed in (1, 2):
            wc = Workcell(WorkcellConfig(peg="pear", seed=seed, sensing=sensing))
            diffuse[sensing, seed] = wc.model.light_diffuse.copy()
            wc.close()
    assert np.array_equal(diffuse["ideal", 1], diffuse["ideal", 2])
    assert not np.allclose(diffuse["realistic", 1], diffuse["realistic", 2])
    assert not np.allclose(diffuse["realistic", 1], diffuse["ideal", 1])


def test_the_shifted_view_minimum_filter_is_scipys() -> None:
    from scipy import ndimage

    from tightfit.sim.stereo_depth import _minimum_filter

    a = np.random.default_rng(0).random((48, 64)).astype(np.float32)
    for radius in (1, 2, 3):
        assert np.array_equal(_minimum_filter(a, radius), ndimage.minimum_filter(a, size=2 * radius + 1, mode="nearest"))
