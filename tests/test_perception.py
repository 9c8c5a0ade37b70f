"""Tracker pieces: SE(3) laws, models, prior renderer, wrappers, ICP, initial pose, bad input."""
from __future__ import annotations

import pathlib

import numpy as np
import pytest

import tightfit  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from tightfit.perception.models import MeshUnitsError, ObjectModel, PerceptionError
from tightfit.perception.se3 import apply_delta, delta_between, inv, make_T, pose_error, so3_exp, so3_log
from tightfit.perception.tracker import Tracker, depth_agreement
from tightfit.robot.interfaces import Camera, CameraIntrinsics, Clock, RGBDFrame

K = CameraIntrinsics(640, 480, 502.0, 502.0, 319.5, 239.5)


class FakeClock(Clock):
    def __init__(self):
        self.t = 0.0

    def now(self):
        return self.t

    def sleep(self, duration_s):
        self.t += duration_s


class FakeCamera(Camera):
    """Frames from a function of time; the camera is the world frame."""

    def __init__(self, clock, frame_fn):
        self.clock, self.frame_fn = clock, frame_fn

    @property
    def intrinsics(self):
        return K

    @property
    def T_world_cam(self):
        return np.eye(4)

    @property
    def frame_rate_hz(self):
        return 30.0

    def latest_frame(self):
        tick = int(np.floor(self.clock.now() * 30 + 1e-6))
        rgb, depth = self.frame_fn(tick)
        return RGBDFrame(rgb, depth, tick / 30.0)


@pytest.fixture(scope="module")
def pear_models():
    from tightfit.sim.tracking_models import workcell_models

    return workcell_models("pear")


def test_so3_exp_log_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        w = rng.normal(size=3) * 0.5
        assert np.allclose(so3_log(so3_exp(w)), w, atol=1e-9)


def test_delta_round_trip_and_inverse():
    rng = np.random.default_rng(1)
    T0 = make_T(so3_exp(rng.normal(size=3)), rng.normal(size=3))
    T1 = make_T(so3_exp(rng.normal(size=3)), rng.normal(size=3))
    dt, dw = delta_between(T0, T1)
    assert np.allclose(apply_delta(T0, dt, dw), T1, atol=1e-9)
    assert np.allclose(inv(T0) @ T0, np.eye(4), atol=1e-12)
    c = np.array([0.0, 0.0, 0.035])
    dt_c, dw_c = delta_between(T0, T1, c)
    assert np.allclose(apply_delta(T0, dt_c, dw_c, c), T1, atol=1e-9)
    assert np.allclose(dw_c, dw)


def test_rotation_about_centre_leaves_the_centre_in_place():
    T0 = make_T(np.eye(3), np.array([0.1, 0.0, 0.6]))
    c = np.array([0.0, 0.0, 0.035])
    T1 = apply_delta(T0, np.zeros(3), np.radians([10.0, 0.0, 0.0]), c)
    assert np.allclose(T1[:3, :3] @ c + T1[:3, 3], T0[:3, :3] @ c + T0[:3, 3], atol=1e-12)
    # about the origin instead, the centre moves by 2 * 35 mm * sin(5 deg) = 6.1 mm
    T2 = apply_delta(T0, np.zeros(3), np.radians([10.0, 0.0, 0.0]))
    moved = np.linalg.norm((T2[:3, :3] @ c + T2[:3, 3]) - (T0[:3, :3] @ c + T0[:3, 3]))
    assert moved == pytest.approx(2 * 0.035 * np.sin(np.radians(5.0)), rel=1e-9)


def test_yaw_error_is_the_turn_about_the_objects_own_axis():
    from tightfit.perception.se3 import yaw_error_rad

    rng = np.random.default_rng(3)
    T_true = make_T(so3_exp(rng.normal(size=3)), rng.normal(size=3))
    turned = T_true.copy()
    turned[:3, :3] = T_true[:3, :3] @ so3_exp([0.0, 0.0, np.radians(25.0)])  # about its own z
    assert np.degrees(yaw_error_rad(turned, T_true)) == pytest.approx(25.0, abs=1e-6)
    tilted = T_true.copy()
    tilted[:3, :3] = T_true[:3, :3] @ so3_exp([np.radians(20.0), 0.0, 0.0])  # a tilt has no twist
    assert yaw_error_rad(tilted, T_true) == pytest.approx(0.0, abs=1e-9)
    # modulo a 3-fold symmetry, 110 deg of turn is 10 deg
    sym = [so3_exp([0.0, 0.0, k * 2 * np.pi / 3]) for k in (1, 2)]
    turned[:3, :3] = T_true[:3, :3] @ so3_exp([0.0, 0.0, np.radians(110.0)])
    assert np.degrees(yaw_error_rad(turned, T_true, sym)) == pytest.approx(10.0, abs=1e-6)


def test_pose_error_respects_symmetry(pear_models):
    from tightfit.sim.tracking_models import workcell_models

    rect, _ = workcell_models("rectangle")
    T = np.eye(4)
    T_half = make_T(so3_exp([0, 0, np.pi]), [0, 0, 0])
    assert pose_error(T_half, T, list(rect.symmetries))[1] < 1e-6
    circle, _ = workcell_models("large_circle")
    assert circle.axis_symmetric
    assert pose_error(make_T(so3_exp([0, 0, 1.0]), [0, 0, 0]), T, axis_symmetric=True)[1] < 1e-6


def test_mesh_in_millimetres_is_refused(pear_models):
    peg = pear_models[0]
    with pytest.raises(MeshUnitsError, match="millimetres"):
        ObjectModel("pear_mm", peg.vertices * 1000.0, peg.faces)


def test_renderer_matches_the_workcell_camera(pear_models):
    from tightfit.perception.render import PriorRenderer, crop_observed
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    wc = Workcell(WorkcellConfig(peg="pear", seed=1, camera_noise=False))
    try:
        r = PriorRenderer(list(pear_models))
        frame = wc.camera.latest_frame()
        T = inv(wc.camera.T_world_cam) @ wc.ground_truth().T_world_peg()
        _, d, win = r.render("pear", T, wc.camera.intrinsics)
        _, od = crop_observed(frame.rgb, frame.depth_m, win)
        m = (d > 0) & (od > 0)
        assert m.sum() > 300
        assert np.median(np.abs(d[m] - od[m])) < 1e-3
        assert win.side_px > 20
    finally:
        wc.close()


def test_object_behind_the_camera_is_a_clear_error(pear_models):
    from tightfit.perception.render import crop_window_for

    with pytest.raises(PerceptionError, match="behind"):
        crop_window_for(make_T(np.eye(3), [0, 0, -0.5]), pear_models[0], K)


def test_depth_agreement_of_an_empty_frame_is_zero():
    rendered = np.full((8, 8), 0.5, np.float32)
    assert depth_agreement(rendered, np.zeros((8, 8), np.float32)) == (0.0, 0.0)
    assert depth_agreement(rendered, rendered)[0] == 1.0


def _empty_frames(_tick):
    return np.zeros((480, 640, 3), np.uint8), np.zeros((480, 640), np.float32)


def test_icp_tracker_reports_lost_on_empty_depth_and_does_not_crash(pear_models):
    from tightfit.perception.icp import ICPTracker

    clock = FakeClock()
    tr = ICPTracker(FakeCamera(clock, _empty_frames), clock, list(pear_models))
    with pytest.raises(PerceptionError, match="not initialised"):
        tr.update()
    T0 = make_T(np.eye(3), [0.0, 0.0, 0.6])
    tr.initialize({"pear": T0, "pear_hole": make_T(np.eye(3), [0.1, 0.0, 0.7])})
    tr.spin(0.2)
    poses = tr.get_poses()
    assert poses["pear"].lost and poses["pear_hole"].lost
    assert np.allclose(poses["pear"].T_world_obj, T0)  # last trusted pose, not garbage
    assert tr.frames_processed == 6


def test_a_static_object_without_evidence_is_hidden_not_lost(pear_models):
    """The hole is fixed to the table: a hand over it hides it, it cannot have gone anywhere."""
    from tightfit.perception.icp import ICPTracker

    clock = FakeClock()
    tr = ICPTracker(FakeCamera(clock, _empty_frames), clock, list(pear_models), static=("pear_hole",))
    T_hole = make_T(np.eye(3), [0.1, 0.0, 0.7])
    tr.initialize({"pear": make_T(np.eye(3), [0.0, 0.0, 0.6]), "pear_hole": T_hole})
    tr.spin(1.0)
    poses = tr.get_poses()
    assert poses["pear"].lost and not poses["pear_hole"].lost
    assert np.allclose(poses["pear_hole"].T_world_obj, T_hole)


def test_out_of_view_object_is_lost(pear_models):
    from tightfit.perception.icp import ICPTracker

    clock = FakeClock()
    tr = ICPTracker(FakeCamera(clock, _empty_frames), clock, [pear_models[0]])
    tr.initialize({"pear": make_T(np.eye(3), [3.0, 0.0, 0.6])})  # far outside the image
    tr.spin(0.2)
    assert tr.get_poses()["pear"].lost


def test_evidence_that_stays_weak_means_lost_but_a_short_dip_does_not(pear_models):
    """Frames judged good (above the bad-frame floor) but under weak_below: a run of
    weak_lost_after_frames of them loses a carried object; a shorter run, or an object on the
    table (a static hole, a peg not yet in the hand), not."""
    class Scripted(Tracker):
        weak_below = 0.9
        confidences: list = []

        def _track(self, frame, prev):
            return {n: (T, self.confidences.pop(0) if n == "pear" else 0.5, True) for n, T in prev.items()}

    clock = FakeClock()
    tr = Scripted(FakeCamera(clock, _empty_frames), clock, list(pear_models), static=("pear_hole",))
    tr.initialize({"pear": make_T(np.eye(3), [0.0, 0.0, 0.6]), "pear_hole": make_T(np.eye(3), [0.1, 0.0, 0.7])})
    n = tr.weak_lost_after_frames
    tr.static_every = 1
    tr.confidences[:] = [0.7] * (n + 1)
    tr.spin((n + 1) / 30)
    assert not tr.get_poses()["pear"].lost  # on the table
    tr.carry("pear", lambda: np.eye(4))
    tr.confidences[:] = [0.7] * (n - 1) + [0.95] + [0.7] * (n - 1)  # two runs one frame short
    tr.spin((2 * n - 1) / 30)
    assert tr.frames_processed == 3 * n
    assert not tr.get_poses()["pear"].lost
    tr.confidences[:] = [0.7]
    tr.spin(1 / 30)
    poses = tr.get_poses()
    assert poses["pear"].lost and not poses["pear_hole"].lost  # the hole read 0.5 all along


def test_tracker_starts_each_frame_from_a_damped_constant_velocity_prediction(pear_models):
    speed = 0.06  # m/s along camera x: a fast lift, 2 mm a frame

    class Exact(Tracker):
        starts: list = []

        def _track(self, frame, prev):
            self.starts.append(prev["pear"][0, 3])
            return {"pear": (make_T(np.eye(3), [speed * frame.time_s, 0.0, 0.6]), 1.0, True)}

    clock = FakeClock()
    tr = Exact(FakeCamera(clock, _empty_frames), clock, [pear_models[0]])
    tr.initialize({"pear": make_T(np.eye(3), [0.0, 0.0, 0.6])})
    tr.spin(0.5)
    truth = speed * np.arange(1, len(tr.starts) + 1) / 30.0
    lag = truth - np.array(tr.starts)
    assert lag[0] == pytest.approx(0.002, abs=1e-9)  # no motion seen yet: starts where it was
    assert np.allclose(lag[2:], (1 - tr.motion_prior) * 0.002, atol=1e-9)  # then 70 % of it predicted


def test_a_carried_object_starts_each_frame_moved_with_its_carrier(pear_models):
    """With a carrier (the hand), the prediction is the carrier's motion, and a frame without
    evidence still moves the object with it instead of leaving it behind."""
    speed = 0.06

    class Blind(Tracker):
        starts: list = []

        def _track(self, frame, prev):
            self.starts.append(prev["pear"][:3, 3].copy())
            return {"pear": (prev["pear"], 0.0, 0.4 < frame.time_s < 0.6)}  # evidence only briefly

    clock = FakeClock()
    tr = Blind(FakeCamera(clock, _empty_frames), clock, [pear_models[0]])
    tr.lost_after_frames = 1000
    tr.initialize({"pear": make_T(np.eye(3), [0.0, 0.0, 0.6])})
    flange = lambda: make_T(so3_exp([0.0, 0.0, 0.3 * clock.now()]), [speed * clock.now(), 0.1, 0.0])
    tr.carry("pear", flange)
    tr.spin(1.0)
    T_expected = flange() @ inv(make_T(np.eye(3), [0.0, 0.1, 0.0])) @ make_T(np.eye(3), [0.0, 0.0, 0.6])
    assert np.allclose(tr.get_poses()["pear"].T_world_obj, T_expected, atol=1e-9)
    assert np.allclose(np.diff(np.array(tr.starts)[:, 2]), 0.0)  # turning about z keeps the height
    tr.carry("pear", None)
    tr.spin(0.2)  # free again, no evidence: it stays where it was last seen
    assert np.allclose(tr.get_poses()["pear"].T_world_obj[:3, 3], T_expected[:3, 3], atol=1e-9)
    with pytest.raises(PerceptionError, match="not being tracked"):
        tr.carry("peg", flange)


def test_a_static_object_is_only_nudged_by_each_frame(pear_models):
    class Jumpy(Tracker):
        def _track(self, frame, prev):
            return {"pear_hole": (make_T(np.eye(3), [0.01, 0.0, 0.7]), 1.0, True)}  # 1 cm off, steadily

    clock = FakeClock()
    tr = Jumpy(FakeCamera(clock, _empty_frames), clock, [pear_models[1]], static=("pear_hole",))
    tr.initialize({"pear_hole": make_T(np.eye(3), [0.0, 0.0, 0.7])})
    tr.spin(1 / 30)
    assert tr.get_poses()["pear_hole"].T_world_obj[0, 3] == pytest.approx(0.01 * tr.static_gain)
    tr.spin(6.0)  # a lasting change is followed within seconds
    assert tr.get_poses()["pear_hole"].T_world_obj[0, 3] == pytest.approx(0.01, abs=1e-4)
    with pytest.raises(PerceptionError, match="static objects"):
        Jumpy(FakeCamera(clock, _empty_frames), clock, [pear_models[1]], static=("peg",))


def test_a_static_object_can_be_the_running_mean_of_its_refinements(pear_models):
    class Jumpy(Tracker):
        def _track(self, frame, prev):
            return {"pear_hole": (make_T(np.eye(3), [0.01, 0.0, 0.7]), 1.0, True)}  # 1 cm off, steadily

    clock = FakeClock()
    tr = Jumpy(FakeCamera(clock, _empty_frames), clock, [pear_models[1]], static=("pear_hole",), static_window=100)
    tr.initialize({"pear_hole": make_T(np.eye(3), [0.0, 0.0, 0.7])})
    tr.spin(1 / 30)  # the first refinement replaces the initial estimate
    assert tr.get_poses()["pear_hole"].T_world_obj[0, 3] == pytest.approx(0.01)

    class Alternating(Tracker):  # 1 cm off on every other refinement
        def _track(self, frame, prev):
            x = 0.01 * (self.frames_processed // self.static_every % 2)
            return {"pear_hole": (make_T(np.eye(3), [x, 0.0, 0.7]), 1.0, True)}

    tr = Alternating(FakeCamera(clock, _empty_frames), clock, [pear_models[1]], static=("pear_hole",), static_window=100)
    tr.initialize({"pear_hole": make_T(np.eye(3), [0.0, 0.0, 0.7])})
    tr.spin(10.0)  # 60 refinements: their mean, 0.5 cm (averaging the last ~7, it swings 0.4-0.6)
    assert tr.get_poses()["pear_hole"].T_world_obj[0, 3] == pytest.approx(0.005, abs=0.0002)
    with pytest.raises(ValueError, match="static_window"):
        Jumpy(FakeCamera(clock, _empty_frames), clock, [pear_models[1]], static=("pear_hole",), static_window=0)


@pytest.mark.parametrize("window", [None, 100])
def test_a_static_objects_running_mean_averages_out_noisy_refinements(pear_models, window):
    rng = np.random.default_rng(0)

    class Noisy(Tracker):
        def _track(self, frame, prev):
            return {"pear_hole": (make_T(np.eye(3), [rng.normal(0.0, 0.0005), 0.0, 0.7]), 1.0, True)}  # 0.5 mm

    clock = FakeClock()
    tr = Noisy(FakeCamera(clock, _empty_frames), clock, [pear_models[1]], static=("pear_hole",), static_window=window)
    tr.initialize({"pear_hole": make_T(np.eye(3), [0.0, 0.0, 0.7])})
    xs = []
    for _ in range(600):  # 20 s
        tr.spin(1 / 30)
        xs.append(abs(tr.get_poses()["pear_hole"].T_world_obj[0, 3]))
    # The default averages the last ~7 refinements: ~0.14 mm of the noise is left (0.11 mm mean).
    if window is None:
        assert np.mean(xs[150:]) > 0.08e-3
    else:
        assert np.mean(xs[150:]) < 0.06e-3


def test_noise_wrapper_bounds_and_determinism(pear_models):
    from tightfit.perception.noise import NoisyTracker

    class Still(Tracker):
        def _track(self, frame, prev):
            return {n: (T, 1.0, True) for n, T in prev.items()}

    clock = FakeClock()
    inner = Still(FakeCamera(clock, _empty_frames), clock, [pear_models[0]])
    T0 = make_T(np.eye(3), [0.0, 0.0, 0.6])
    inner.initialize({"pear": T0})
    noisy = NoisyTracker.level(inner, "noise5", seed=3)
    errs = []
    for _ in range(60):
        clock.sleep(1 / 30)
        a, b = noisy.get_poses()["pear"], noisy.get_poses()["pear"]
        assert np.allclose(a.T_world_obj, b.T_world_obj)
        d = a.T_world_obj[:3, 3] - T0[:3, 3]
        assert np.all(np.abs(d) <= 0.005 + 1e-12)
        errs.append(np.linalg.norm(so3_log(a.T_world_obj[:3, :3])))
    assert max(errs) <= np.radians(5) * np.sqrt(3) + 1e-9
    assert np.std(errs) > 0


def test_oracle_tracker_is_ground_truth():
    from tightfit.sim.oracle_tracker import OracleTracker
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    wc = Workcell(WorkcellConfig(peg="triangle", seed=2))
    try:
        tr = OracleTracker(wc)
        wc.robot.clock.sleep(0.1)
        p = tr.get_poses()
        assert np.allclose(p["triangle"].T_world_obj, wc.ground_truth().T_world_peg(), atol=1e-9)
        assert p["triangle_hole"].confidence == 1.0 and not p["triangle_hole"].lost
    finally:
        wc.close()


def test_initial_pose_on_the_table_within_5mm_5deg():
    from tightfit.experiments.tracker_eval import init_errors
    from tightfit.perception.init_pose import InitialPoseEstimator
    from tightfit.sim.tracking_models import workcell_models
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    wc = Workcell(WorkcellConfig(peg="triangle", seed=5))
    try:
        peg, hole = workcell_models("triangle")
        cam = wc.camera
        est = InitialPoseEstimator([peg, hole]).estimate(cam.latest_frame(), cam.intrinsics, cam.T_world_cam)
        gt = wc.ground_truth()
        errs = init_errors(est, {"triangle": gt.T_world_peg(), "triangle_hole": gt.T_world_hole()},
                           {"triangle": peg, "triangle_hole": hole})
        for e in errs.values():
            assert e["success"] and e["trans_mm"] < 5.0 and e["rot_deg"] < 5.0, errs
    finally:
        wc.close()


def test_initial_pose_near_a_point_looks_only_there():
    """near: a re-detection where the hand has just let go fits the peg only to what lies within
    the radius (traced: a fit 0.40 m from the hand, on something else, sent the arm after it);
    around the peg it is found as without, around an empty spot of the table it is not."""
    from tightfit.perception.init_pose import InitialPoseEstimator
    from tightfit.sim.tracking_models import workcell_models
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    wc = Workcell(WorkcellConfig(peg="triangle", seed=5))
    try:
        peg, hole = workcell_models("triangle")
        cam, gt = wc.camera, wc.ground_truth()
        p_peg, p_hole = gt.T_world_peg()[:3, 3], gt.T_world_hole()[:3, 3]
        est = InitialPoseEstimator([peg, hole])
        there = est.estimate(cam.latest_frame(), cam.intrinsics, cam.T_world_cam, near={peg.name: (p_peg + [0.03, 0, 0], 0.1)})
        assert there[peg.name].success and np.linalg.norm(there[peg.name].T_world_obj[:3, 3] - p_peg) < 0.005
        assert there[hole.name].success  # the bound is the peg's only
        away = p_peg + 0.25 * (p_peg - p_hole) / np.linalg.norm(p_peg - p_hole)  # beyond the peg, from the hole
        elsewhere = est.estimate(cam.latest_frame(), cam.intrinsics, cam.T_world_cam, near={peg.name: (away, 0.1)})
        assert not elsewhere[peg.name].success
    finally:
        wc.close()


def test_initial_pose_does_not_find_a_peg_held_above_the_table():
    """An object on the table rests on it: the peg lifted 6 cm in the hand (or the fingers left
    above a peg) is not a peg found on the table, while the hole standing there still is."""
    from tightfit.perception.init_pose import InitialPoseEstimator
    from tightfit.sim.scripted import scripted_grasp
    from tightfit.sim.tracking_models import workcell_models
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    wc = Workcell(WorkcellConfig(peg="large_circle", seed=1))
    try:
        mover, at, R = scripted_grasp(wc)
        mover.move_to(at + [0.0, 0.0, 0.06], R, duration_s=2.0)
        wc.clock.sleep(0.5)
        assert wc.ground_truth().T_world_peg()[2, 3] > 0.04  # it is up in the hand
        cam = wc.camera
        est = InitialPoseEstimator(workcell_models("large_circle")).estimate(cam.latest_frame(), cam.intrinsics,
                                                                             cam.T_world_cam)
        assert not est["large_circle"].success
        assert est["large_circle_hole"].success
    finally:
        wc.close()


def test_an_object_stands_on_the_table_not_beyond_its_edge():
    from tightfit.perception.init_pose import stands_on_table

    gx, gy = np.meshgrid(np.linspace(0.0, 1.0, 101), np.linspace(-0.5, 0.5, 101))
    table = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    table = table[np.hypot(table[:, 0] - 0.5, table[:, 1]) > 0.03]  # hidden under the peg
    z_up = np.array([0.0, 0.0, 1.0])
    a = np.linspace(0.0, 2.0 * np.pi, 40)
    peg = np.column_stack([0.5 + 0.02 * np.cos(a), 0.02 * np.sin(a), np.full(40, 0.03)])
    assert stands_on_table(peg, table, z_up, 0.0, 0.03)
    rng = np.random.default_rng(0)
    wall_foot = np.column_stack([-0.4 + rng.uniform(-0.003, 0.003, 40), np.linspace(-0.1, 0.1, 40),
                                 np.linspace(0.005, 0.1, 40)])
    assert not stands_on_table(wall_foot, table, z_up, 0.0, 0.03)  # beyond the table's edge
    # The wall's strip at the table's height fits the plane too: inliers, but only along the wall.
    strip = np.column_stack([-0.4 + rng.uniform(-0.003, 0.003, 60), np.linspace(-0.3, 0.3, 60), np.zeros(60)])
    assert not stands_on_table(wall_foot, np.vstack([table, strip]), z_up, 0.0, 0.03)
    # A peg whose shadow hides the table on one side still stands on it.
    shadowed = table[~((table[:, 0] > 0.5) & (np.abs(table[:, 1]) < 0.03) & (table[:, 0] < 0.6))]
    assert stands_on_table(peg, shadowed, z_up, 0.0, 0.03)


def test_initial_pose_refuses_an_empty_depth_frame(pear_models):
    from tightfit.perception.init_pose import InitialPoseEstimator

    frame = RGBDFrame(*_empty_frames(0), 0.0)
    with pytest.raises(PerceptionError, match="valid points"):
        InitialPoseEstimator(list(pear_models)).estimate(frame, K, np.eye(4))


def test_synthetic_pairs_are_consistent(pear_models):
    from tightfit.perception.synthetic import SceneGenerator

    gen = SceneGenerator(list(pear_models), seed=0)
    it = gen.samples()
    for _ in range(4):
        s = next(it)
        assert s["obs_rgb"].shape == (64, 64, 3) and s["prior_depth"].shape == (64, 64)
        assert np.linalg.norm(s["dt"]) <= 0.02 * np.sqrt(3) + 1e-6
        assert np.linalg.norm(s["dw"]) <= np.radians(15) + 1e-6
        assert np.isfinite(s["prior_depth"]).any()


def test_network_shapes_and_bounds():
    import torch

    from tightfit.perception.network import TrackNet

    net = TrackNet().eval()
    x = torch.randn(2, 4, 64, 64)
    with torch.inference_mode():
        t, r = net(x, x)
    assert t.shape == (2, 3) and r.shape == (2, 3)
    assert t.abs().max() < 1 and r.abs().max() < 1


def test_depth_only_network_ignores_colour_and_survives_export(tmp_path):
    import json

    import torch

    from tightfit.perception.network import TrackNet
    from tightfit.perception.train import TrainConfig, export, load_network

    with pytest.raises(ValueError, match="inputs"):
        TrackNet(inputs="rgb")
    with pytest.raises(ValueError, match="depth_scale_m"):
        TrackNet(depth_scale_m=0.0)
    net = TrackNet(inputs="depth", depth_scale_m=0.01).eval()
    x = torch.randn(2, 4, 64, 64)
    y = x.clone()
    y[:, :3] = torch.rand(2, 3, 64, 64)  # other colours, same depth
    z = x.clone()
    z[:, 3] += 0.01  # 0.5 mm deeper: 0.05 units of the 10 mm scale
    with torch.inference_mode():
        a, b, c = net(x, x), net(y, y), net(x, z)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert not torch.equal(a[0], c[0])
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "objects.json").write_text(json.dumps({"objects": [], "seed": 0, "config": {}}))
    path = export(net, TrainConfig(data_dir=str(tmp_path / "data"), inputs="depth", depth_scale_m=0.01), {},
                  tmp_path / "w")
    back = load_network(path)
    assert back.inputs == "depth" and back.depth_scale_m == 0.01
    with torch.inference_mode():
        assert torch.allclose(back(x, z)[0], c[0], atol=2e-3)  # float16 on disk


@pytest.mark.parametrize("seed", [0, 2])
def test_icp_leaves_out_points_of_the_other_tracked_object(seed):
    """A seated peg is surrounded by its hole's top face: fitting those points pulled the
    triangle ~13 mm off (measured); the hole's model, at its tracked pose, explains them."""
    from tightfit.perception.icp import ICPTracker
    from tightfit.sim.tracking_models import workcell_models
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    wc = Workcell(WorkcellConfig(peg="triangle", seed=seed, peg_in_hole=True))
    try:
        gt = wc.ground_truth()
        tr = ICPTracker(wc.robot.camera, wc.robot.clock, list(workcell_models("triangle")))
        T = gt.T_world_peg().copy()
        T[:3, 3] += [0.002, -0.002, -0.004]
        tr.initialize({"triangle": T, "triangle_hole": gt.T_world_hole()})
        tr.spin(0.5)
        p = tr.current_poses()
        assert np.linalg.norm(p["triangle"].T_world_obj[:3, 3] - gt.T_world_peg()[:3, 3]) < 1.5e-3
        assert np.linalg.norm(p["triangle_hole"].T_world_obj[:3, 3] - gt.T_world_hole()[:3, 3]) < 1e-3
        assert not p["triangle"].lost
    finally:
        wc.close()


def test_icp_keeps_the_unconstrained_slide_of_a_cylinder_at_the_prediction():
    """Seen from the side, a cylinder's surface fixes every motion but the slide along (and the
    turn about) its axis: that part of an ICP answer is noise and is dropped."""
    from types import SimpleNamespace

    from tightfit.perception.icp import _well_constrained_part

    a, z = np.meshgrid(np.linspace(-1.2, 1.2, 30), np.linspace(0.0, 0.07, 30))
    r = 0.02  # axis along camera y, 0.6 m away; the visible half faces the camera (-z)
    pts = np.column_stack([r * np.sin(a).ravel(), z.ravel(), 0.6 - r * np.cos(a).ravel()])
    normals = np.column_stack([np.sin(a).ravel(), np.zeros(a.size), -np.cos(a).ravel()])
    centre = np.array([0.0, 0.035, 0.6])
    reg = SimpleNamespace(correspondence_set=np.column_stack([np.arange(len(pts))] * 2))
    motion = make_T(np.eye(3), [0.001, 0.004, 0.0005])  # 4 mm along the axis: not observable
    out = _well_constrained_part(motion, reg, pts, normals, centre, 0.04)
    assert np.allclose(out[:3, 3], [0.001, 0.0, 0.0005], atol=1e-6)
    assert np.allclose(out[:3, :3], np.eye(3), atol=1e-9)
    box = np.vstack([normals, [[0.0, 1.0, 0.0]] * 50])  # add a face across the axis: all observable
    pts_box = np.vstack([pts, np.column_stack([np.linspace(-0.01, 0.01, 50), np.full(50, 0.07), np.full(50, 0.59)])])
    reg_box = SimpleNamespace(correspondence_set=np.column_stack([np.arange(len(pts_box))] * 2))
    assert np.allclose(_well_constrained_part(motion, reg_box, pts_box, box, centre, 0.04), motion)


def test_a_held_peg_turn_the_view_hardly_fixes_stays_with_the_hand():
    """A cylinder seen from the side does not fix its turn about its own axis: for a held peg
    that turn is taken out of ICP's answer (about the peg's centre), the rest kept; a box's
    visible faces fix it, and nothing is taken out."""
    from tightfit.perception.icp import TurnLeak, _own_turn_view, _without_turn_about
    from tightfit.perception.learned import DEFAULTS

    a, y = np.meshgrid(np.linspace(-1.2, 1.2, 30), np.linspace(0.0, 0.07, 30))
    r = 0.02  # the peg's own axis along camera y, 0.6 m away, its visible half facing the camera
    pts = np.column_stack([r * np.sin(a).ravel(), y.ravel(), 0.6 - r * np.cos(a).ravel()])
    normals = np.column_stack([np.sin(a).ravel(), np.zeros(a.size), -np.cos(a).ravel()])
    centre = np.array([0.0, 0.035, 0.6])
    T_peg = make_T(so3_exp([-np.pi / 2, 0.0, 0.0]), [0.0, 0.0, 0.6])  # its z along camera y
    assert _own_turn_view(T_peg, pts, normals, centre, 0.04) < DEFAULTS.hold_weak_turn  # weak: held
    axis = T_peg[:3, 2]
    assert np.allclose(axis, [0.0, 1.0, 0.0], atol=1e-9)
    turn = make_T(so3_exp([0.0, 0.2, 0.0]), [0.0, 0.0, 0.0])  # 11 deg about the camera's y...
    motion = make_T(np.eye(3), [0.001, 0.0, 0.0]) @ make_T(np.eye(3), centre) @ turn @ make_T(np.eye(3), -centre)
    out, kept = _without_turn_about(motion, axis, centre)  # ...through the centre, plus 1 mm across
    assert kept == 0.0 and np.allclose(out, make_T(np.eye(3), [0.001, 0.0, 0.0]), atol=1e-9)
    tilt = make_T(so3_exp([0.1, 0.0, 0.0]), [0.0, 0.0, 0.0])  # a turn across the axis stays
    assert np.allclose(_without_turn_about(tilt, axis, np.zeros(3))[0], tilt, atol=1e-12)
    # A leak keeps its fraction of the turn, about the same centre, within the room it is given.
    for leak, want in ((TurnLeak(gain=0.1), 0.02), (TurnLeak(gain=0.1, lo_rad=-0.01, hi_rad=0.005), 0.005)):
        out, kept = _without_turn_about(motion, axis, centre, leak)
        assert np.isclose(kept, want)
        kept_turn = make_T(np.eye(3), centre) @ make_T(so3_exp([0.0, want, 0.0]), [0.0, 0.0, 0.0]) @ make_T(np.eye(3), -centre)
        assert np.allclose(out, make_T(np.eye(3), [0.001, 0.0, 0.0]) @ kept_turn, atol=1e-9)
    # Two flat faces along the axis (a box's corner): the turn is fixed by them.
    u = np.linspace(-0.02, 0.02, 30)  # a 40 mm square section, like the rectangle's long side
    box_pts = np.vstack([np.column_stack([np.full(30, -0.02), np.full(30, 0.035), 0.6 + u]),
                         np.column_stack([u, np.full(30, 0.035), np.full(30, 0.58)])])
    box_n = np.vstack([[[-1.0, 0.0, 0.0]] * 30, [[0.0, 0.0, -1.0]] * 30])
    box_pts = np.vstack([box_pts + [0.0, dy, 0.0] for dy in (-0.03, 0.0, 0.03)])
    box_n = np.vstack([box_n] * 3)
    assert _own_turn_view(T_peg, box_pts, box_n, centre, 0.04) >= DEFAULTS.hold_weak_turn


def test_icp_starts_from_the_rival_the_depth_image_agrees_with():
    """A network's answer 25 mm off (beyond ICP's reach) beside a good prediction: ICP must start
    from the prediction, and without that rival it cannot recover."""
    from tightfit.perception.icp import icp_step
    from tightfit.perception.render import PriorRenderer
    from tightfit.sim.tracking_models import workcell_models
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    wc = Workcell(WorkcellConfig(peg="pear", seed=0))
    try:
        models = list(workcell_models("pear"))
        cam = wc.robot.camera
        T_true = inv(cam.T_world_cam) @ wc.ground_truth().T_world_peg()
        far, near = T_true.copy(), T_true.copy()
        far[:3, 3] += [0.025, 0.0, 0.0]
        near[:3, 3] += [0.0, 0.001, 0.001]
        renderer, frame = PriorRenderer(models, crop_px=96), cam.latest_frame()
        T, _, _ = icp_step(renderer, models[0], far, frame, cam.intrinsics, keep_start=True, rivals=[near])
        assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 1.5e-3
        T_alone, _, _ = icp_step(renderer, models[0], far, frame, cam.intrinsics, keep_start=True)
        assert np.linalg.norm(T_alone[:3, 3] - T_true[:3, 3]) > 0.005
    finally:
        wc.close()


def test_icp_answer_beats_the_kept_start_unless_the_start_agrees_clearly_better():
    """keep_start with a margin: the true pose as the start agrees a little better than ICP's
    answer (0.3-0.6 mm off on one noisy frame), so without a margin the start is kept, and with
    the learned tracker's margin ICP's answer is taken (depth agreement does not resolve that)."""
    from tightfit.perception.icp import icp_step
    from tightfit.perception.learned import DEFAULTS
    from tightfit.perception.render import PriorRenderer
    from tightfit.sim.tracking_models import workcell_models
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    wc = Workcell(WorkcellConfig(peg="pear", seed=0))
    try:
        models = list(workcell_models("pear"))
        cam = wc.robot.camera
        start = inv(cam.T_world_cam) @ wc.ground_truth().T_world_peg()
        renderer, frame = PriorRenderer(models, crop_px=96), cam.latest_frame()
        kw = dict(tol_m=DEFAULTS.polish_tol_m, keep_start=True)
        T, _, _ = icp_step(renderer, models[0], start, frame, cam.intrinsics, start_margin=0.0, **kw)
        assert T is start
        T, _, _ = icp_step(renderer, models[0], start, frame, cam.intrinsics, start_margin=DEFAULTS.polish_start_margin, **kw)
        assert T is not start and np.linalg.norm(T[:3, 3] - start[:3, 3]) < 0.001
    finally:
        wc.close()


def test_open3d_registration_gives_the_same_pose_for_the_same_input():
    # Open3D sums ICP terms on TBB threads in a different order each call unless it is held to
    # one thread; a trial amplifies those last bits into a different outcome for the same seed.
    from tightfit.perception.pointcloud import open3d, to_o3d

    o3d = open3d()
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(5000, 3)) * [0.05, 0.05, 0.01]
    target = to_o3d(pts)
    target.estimate_normals()
    source = to_o3d(pts[::2] + 0.001)
    reg = o3d.pipelines.registration
    poses = {np.asarray(reg.registration_icp(source, target, 0.01, np.eye(4),
                                             reg.TransformationEstimationPointToPlane()).transformation).tobytes()
             for _ in range(10)}
    assert len(poses) == 1


def test_icp_surface_normals_from_the_render_grid_lie_along_the_box_faces():
    """A rectangular peg rendered at a slant shows three faces: each point's normal, taken from its
    neighbouring render pixels, faces the camera and is one of the mesh's face normals, but for
    the one-pixel band along the edges between faces (the steps there straddle both)."""
    from tightfit.perception.icp import _surface_with_normals
    from tightfit.perception.render import PriorRenderer, crop_window_for
    from tightfit.sim.tracking_models import peg_model

    m = peg_model("rectangle")
    T = make_T(so3_exp(np.array([2.3, 0.4, 0.5])), [0.03, -0.02, 0.65])
    renderer = PriorRenderer([m], crop_px=96)
    win = crop_window_for(T, m, K)
    depth = renderer.render(m.name, T, K, win)[1]
    pts, normals = _surface_with_normals(depth, win, K)
    assert len(pts) > 0.9 * np.count_nonzero(depth)  # only pixels with no same-surface neighbour are left out
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)
    assert np.all(np.einsum("ij,ij->i", normals, pts) < 0)  # towards the camera at the origin
    v, f = m.vertices, m.faces
    face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    face_n = face_n / np.linalg.norm(face_n, axis=1, keepdims=True) @ T[:3, :3].T
    best = np.max(normals @ face_n.T, axis=1)  # cosine to the nearest face normal
    assert np.mean(best > np.cos(np.radians(2.0))) > 0.9
    assert np.min(best) > np.cos(np.radians(50.0))


def test_surface_samples_of_a_hole_block_lie_on_its_exposed_surface_only():
    """The round hole's 64 wall boxes overlap (each runs past its short edge by a wall
    thickness): most of their faces lie inside the solid ring of the wall, where no camera sees
    them. Samples must come from the exposed surface only (none inside the ring), while a
    prism's samples are drawn as before (nothing of it is hidden)."""
    from tightfit.geometry.profiles import get_profile
    from tightfit.sim.objects import HoleSpec, wall_offset_m
    from tightfit.sim.tracking_models import hole_model, peg_model

    hole = HoleSpec(get_profile("large_circle"))
    inner_r = float(np.max(np.linalg.norm(hole.profile.offset(wall_offset_m(hole.profile, hole.clearance_m)), axis=1)))
    t, depth = hole.wall_thickness_m, hole.depth_m
    m = hole_model("large_circle")
    pts, normals = m.sample_surface(4000, np.random.default_rng(0))
    r = np.hypot(pts[:, 0], pts[:, 1])
    in_ring = (r > inner_r + 5e-4) & (r < inner_r + t - 5e-4) & (pts[:, 2] > 5e-4) & (pts[:, 2] < depth - 5e-4)
    assert len(pts) == 4000 and not in_ring.any(), int(in_ring.sum())
    everything, _ = m.sample_surface(4000, np.random.default_rng(0), exposed_only=False)
    r = np.hypot(everything[:, 0], everything[:, 1])
    assert np.mean((r > inner_r + 5e-4) & (r < inner_r + t - 5e-4)
                   & (everything[:, 2] > 5e-4) & (everything[:, 2] < depth - 5e-4)) > 0.2  # the faces are there
    peg = peg_model("pear")
    a, b = peg.sample_surface(500, np.random.default_rng(1)), peg.sample_surface(500, np.random.default_rng(1), exposed_only=False)
    assert np.array_equal(a[0], b[0])


@pytest.mark.parametrize("task", ["large_circle", "pear"])
def test_initial_pose_of_a_hole_is_not_pulled_toward_the_camera(task):
    """A noiseless view: the fit lands on the hole within 0.35 mm. Fitted to every face of the
    mesh, hidden ones too, it settled 0.8-0.9 mm toward the camera on every seed."""
    from tightfit.perception.init_pose import InitialPoseEstimator
    from tightfit.sim.tracking_models import workcell_models
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    for seed in (0, 1):
        wc = Workcell(WorkcellConfig(peg=task, seed=seed, camera_noise=False))
        try:
            cam = wc.camera
            est = InitialPoseEstimator(list(workcell_models(task))).estimate(cam.latest_frame(), cam.intrinsics,
                                                                            cam.T_world_cam)
            err = est[wc.hole_name].T_world_obj[:3, 3] - wc.ground_truth().T_world_hole()[:3, 3]
            assert np.linalg.norm(err) < 0.35e-3, (seed, err * 1e3)
        finally:
            wc.close()


def test_icp_tracking_of_a_noiseless_static_peg_and_hole_is_unbiased(monkeypatch):
    """Three seconds of ICP tracking on a noiseless view keep the standing peg and its hole within
    0.1 mm. Nearest-point pairs alone (no projective refinement) drifted 0.2-0.5 mm toward the
    camera: beside a crease, observed points pair with the other face's model points."""
    from tightfit.experiments.trial import make_tracker, track_every_frame
    from tightfit.perception import icp
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    def errors_mm(refine_iterations):
        monkeypatch.setattr(icp, "PROJECTIVE_REFINE_ITERATIONS", refine_iterations)
        wc = Workcell(WorkcellConfig(peg="large_circle", seed=0, camera_noise=False))
        try:
            gt = wc.ground_truth()
            trk = make_tracker("icp", wc)
            track_every_frame(wc, trk)
            wc.clock.sleep(3.0)
            cur = trk.current_poses()
            return [float(np.linalg.norm(cur[n].T_world_obj[:3, 3] - T[:3, 3])) * 1e3
                    for n, T in ((wc.peg_name, gt.T_world_peg()), (wc.hole_name, gt.T_world_hole()))]
        finally:
            wc.close()

    assert max(errors_mm(icp.PROJECTIVE_REFINE_ITERATIONS)) < 0.1
    assert max(errors_mm(0)) > 0.2  # the test sees the bias it guards against


@pytest.mark.parametrize("tracker", ["learned", "icp"])
def test_a_hole_fixed_only_by_its_silhouette_edges_is_tracked_without_bias(tracker):
    """Rectangle seed 9's hole faces the camera with a long side: only the silhouette edges fix
    its slide along that side. Tracked from its true pose on a noiseless view, it stays put where
    the polish renders on the camera's pixel grid (the learned tracker's default; the ICP baseline's
    and static_pixel_aligned's option). Resampled to 96 px over the window's ~112 camera pixels it settled 0.33 mm off
    after 2 s, along the hole's own y (traced 2026-12-20): the test sees the bias it guards against."""
    from tightfit.experiments.trial import track_every_frame
    from tightfit.perception import icp, learned
    from tightfit.sim.tracking_models import workcell_models
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    cls = learned.LearnedTracker if tracker == "learned" else icp.ICPTracker

    def hole_error_mm(**options):
        wc = Workcell(WorkcellConfig(peg="rectangle", seed=9, camera_noise=False))
        try:
            gt = wc.ground_truth()
            models = list(workcell_models(wc.config.peg_profile))
            trk = cls(wc.robot.camera, wc.clock, models, static=(wc.hole_name,), **options)
            trk.initialize({wc.peg_name: gt.T_world_peg(), wc.hole_name: gt.T_world_hole()})
            track_every_frame(wc, trk)
            wc.clock.sleep(2.0)
            return float(np.linalg.norm(trk.current_poses()[wc.hole_name].T_world_obj[:3, 3]
                                        - gt.T_world_hole()[:3, 3])) * 1e3
        finally:
            wc.close()

    assert hole_error_mm(pixel_aligned=False, static_pixel_aligned=True) < 0.02
    assert hole_error_mm(pixel_aligned=True) < 0.02  # every object aligned (the learned tracker's default)
    # Resampled: 0.33 mm off (the ICP baseline, at stride 2: 0.13).
    assert hole_error_mm(pixel_aligned=False) > (0.2 if tracker == "learned" else 0.1)


def test_a_pixel_aligned_render_at_the_true_pose_matches_the_cameras_silhouette():
    """On the camera's own pixel grid the rendered model covers exactly the pixels where the
    workcell camera sees it (both are MuJoCo renders of the same mesh); resampled to another size
    the silhouette is off by pixels along its edges."""
    from tightfit.perception.render import PriorRenderer, crop_observed, crop_window_for
    from tightfit.sim.tracking_models import workcell_models
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    wc = Workcell(WorkcellConfig(peg="rectangle", seed=9, camera_noise=False))
    try:
        cam, gt = wc.robot.camera, wc.ground_truth()
        K, frame = cam.intrinsics, cam.latest_frame()
        models = list(workcell_models(wc.config.peg_profile))
        hole = next(m for m in models if m.name == wc.hole_name)
        T = np.linalg.inv(cam.T_world_cam) @ gt.T_world_hole()

        def mismatched_pixels(renderer):
            _, d_model, win = renderer.render(hole.name, T, K, crop_window_for(T, hole, K))
            _, d_obs = crop_observed(frame.rgb, frame.depth_m, win, n=d_model.shape[0])
            seen = (d_model > 0) & (np.abs(d_obs - d_model) < 0.001)  # the camera sees the model there
            return int(((d_model > 0) != seen).sum()), win

        aligned = PriorRenderer(models, pixel_aligned=True)
        bad, win = mismatched_pixels(aligned)
        assert win.side_px == int(win.side_px) and (win.u - 0.5) % 1 == 0 and (win.v - 0.5) % 1 == 0
        assert win.pixel_aligned() == win
        assert bad == 0
        assert mismatched_pixels(PriorRenderer(models, crop_px=96))[0] > 20
    finally:
        wc.close()


def test_redetection_of_a_peg_seen_past_the_open_fingers_is_not_turned():
    """A recorded depth frame (0.1 mm steps) of a re-detection (learned triangle, seed 10): the triangle stands nearly edge-on to
    the camera, a finger of the open hand in front of it. Its seen face also fits the model's far
    face, 60 deg turned and 12 mm nearer the camera, at fitness 1.0: only the free-space check
    (the camera sees the table through that pose's near faces) tells them apart. The test sees
    what it guards: with the check and the shifted starts off, the fit is that turned one."""
    from tightfit.geometry.insertion import rotational_symmetry_order, yaw_error_rad
    from tightfit.perception.init_pose import InitConfig, InitialPoseEstimator
    from tightfit.robot.interfaces import CameraIntrinsics, RGBDFrame
    from tightfit.sim.tracking_models import workcell_models
    from tightfit.geometry.profiles import get_profile

    z = np.load(pathlib.Path(__file__).parent / "data" / "redetect_triangle_past_fingers.npz")
    w, h, fx, fy, cx, cy = z["K"]
    K = CameraIntrinsics(int(w), int(h), fx, fy, cx, cy)
    depth = z["depth_0p1mm"].astype(np.float32) * 1e-4
    frame = RGBDFrame(rgb=np.zeros((*depth.shape, 3), np.uint8), depth_m=depth, time_s=0.0)
    peg = [workcell_models("triangle")[0]]
    symmetry = rotational_symmetry_order(get_profile("triangle"))
    T_true = z["T_world_peg"]

    def errors(config):
        T = InitialPoseEstimator(peg, config).estimate(frame, K, z["T_world_cam"])[peg[0].name].T_world_obj
        return (abs(np.degrees(yaw_error_rad(T[:3, :3], T_true[:3, :3], symmetry))),
                np.linalg.norm(T[:3, 3] - T_true[:3, 3]) * 1e3)

    yaw_deg, dist_mm = errors(InitConfig())
    assert yaw_deg < 1.0 and dist_mm < 1.5, (yaw_deg, dist_mm)
    yaw_deg, dist_mm = errors(InitConfig(free_space_weight=0.0, behind_shift=0.0))
    assert yaw_deg > 30.0 and dist_mm > 5.0, (yaw_deg, dist_mm)


def test_free_space_violation_counts_only_points_the_camera_sees_past():
    """Points in front of the seen surface are seen through (not there); points behind it are
    hidden by it (no evidence); pixels without depth do not count."""
    from tightfit.perception.init_pose import free_space_violation

    K = CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    depth = np.full((48, 64), 1.0, np.float32)
    depth[:, :32] = 0.0  # left half: no depth
    xy = np.column_stack([np.linspace(-0.1, 0.3, 40), np.zeros(40)])
    front = np.column_stack([xy * 0.9, np.full(40, 0.9)])
    behind = np.column_stack([xy * 1.1, np.full(40, 1.1)])
    right = np.rint(50.0 * xy[:, 0] + 32.0) >= 32  # the points that land on the right half
    assert free_space_violation(front, np.eye(4), depth, K, 0.004) == 1.0
    assert free_space_violation(behind, np.eye(4), depth, K, 0.004) == 0.0
    mixed = np.vstack([front[right][:10], behind[right]])
    assert free_space_violation(mixed, np.eye(4), depth, K, 0.004) == pytest.approx(10 / (10 + right.sum()))
    assert free_space_violation(front[~right], np.eye(4), depth, K, 0.004) == 0.0


# --- the speed-ups compute what the plain versions computed (issue 60) ---------------------------

def test_cross_is_numpys_to_the_bit():
    from tightfit.perception.se3 import cross

    rng = np.random.default_rng(7)
    for a_shape, b_shape in (((5000, 3), (5000, 3)), ((64, 64, 3), (64, 64, 3)), ((300, 3), (3,))):
        a, b = rng.normal(size=a_shape), rng.normal(size=b_shape)
        assert np.array_equal(cross(a, b), np.cross(a, b))


def test_crop_observed_is_the_plain_gather_to_the_bit():
    from tightfit.perception.render import CropWindow, crop_observed

    rng = np.random.default_rng(8)
    rgb = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 1.5, (480, 640)).astype(np.float32)
    for win in (CropWindow(320.3, 240.7, 90.0), CropWindow(10.0, 470.0, 150.0), CropWindow(630.5, 5.2, 64.0)):
        got_rgb, got_d = crop_observed(rgb, depth, win)
        # The plain version: one (n, n) gather of the nearest pixels, zero outside the image.
        uu, vv = win.sample_grid()
        ui, vi = np.rint(uu).astype(int), np.rint(vv).astype(int)
        inside = (ui >= 0) & (ui < 640) & (vi >= 0) & (vi < 480)
        want_rgb = rgb[np.clip(vi, 0, 479), np.clip(ui, 0, 639)] * inside[..., None]
        want_d = depth[np.clip(vi, 0, 479), np.clip(ui, 0, 639)] * inside
        assert np.array_equal(got_rgb, want_rgb) and np.array_equal(got_d, want_d)
        assert (~inside).any() or win.u == 320.3  # the edge windows do reach outside


def test_prior_renders_reused_are_the_renders_made_again(pear_models):
    from tightfit.perception.render import PriorRenderer

    peg = pear_models[0]
    T_a = make_T(so3_exp([2.0, 0.2, 0.1]), [0.01, 0.02, 0.6])
    T_b = make_T(so3_exp([2.1, 0.1, 0.3]), [0.02, 0.01, 0.62])
    cached, plain = PriorRenderer(list(pear_models)), PriorRenderer(list(pear_models))
    first = cached.render("pear", T_a, K)
    first[0][:] = 0  # a caller writing into its result must not change what is reused
    cached.render("pear", T_b, K)
    again = cached.render("pear", T_a, K)
    assert cached.memo_hits == 1
    fresh = plain.render("pear", T_a, K)
    assert np.array_equal(again[0], fresh[0]) and np.array_equal(again[1], fresh[1]) and again[2] == fresh[2]
    assert (fresh[1] > 0).sum() > 200 and peg.name == "pear"
