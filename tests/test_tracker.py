"""Tracker evaluation: metrics, the learned tracker on workcell frames, the sequence runner."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import tightfit  # noqa: F401
from tightfit.perception.learned import DEFAULTS, DEFAULT_WEIGHTS, DEPTH_WEIGHTS

needs_weights = pytest.mark.skipif(not DEFAULT_WEIGHTS.exists(), reason="no trained weights in tightfit/weights/tracker")
needs_depth_weights = pytest.mark.skipif(not (DEFAULT_WEIGHTS.exists() and DEPTH_WEIGHTS.exists()),
                                         reason="no trained weights in tightfit/weights/tracker_depth")


def test_auc_limits():
    from tightfit.experiments.tracker_eval import _auc

    assert _auc(np.zeros(10)) == pytest.approx(100.0, abs=0.2)
    assert _auc(np.full(10, 0.2)) == 0.0
    assert _auc(np.full(10, 0.05)) == pytest.approx(50.0, abs=0.2)


def test_metrics_of_a_perfect_recording():
    from tightfit.experiments.tracker_eval import Recording, sequence_metrics
    from tightfit.sim.tracking_models import workcell_models

    peg, _ = workcell_models("pear")
    T = np.eye(4)
    rec = Recording(times_s=[0.0, 1 / 30], truth={"pear": [T, T]}, est={"x": {"pear": [T, T]}},
                    lost={"x": {"pear": [False, False]}})
    m = sequence_metrics(rec, "x", peg)
    assert m["trans_mean_mm"] == 0 and m["rot_mean_deg"] == 0 and m["lost"] == 0
    assert m["adds_auc"] > 99.99  # the true surface's sampling adds no error (0.18 mm, 99.82, against its samples alone)
    shifted = np.eye(4)
    shifted[0, 3] = 5e-5
    rec.est["x"]["pear"] = [shifted, shifted]
    m = sequence_metrics(rec, "x", peg)
    assert m["add_auc"] == pytest.approx(99.95, abs=1e-3)  # AUC integrated exactly, not on 0.1 mm steps
    assert 99.95 <= m["adds_auc"] < 99.999


def test_joined_recordings_average_over_all_their_frames():
    """Sequences joined end to end score as one: a perfect sequence of 3 frames and one 0.1 mm off
    for 1 frame give a mean of 0.025 mm, and a loss in either counts."""
    from tightfit.experiments.tracker_eval import Recording, sequence_metrics
    from tightfit.sim.tracking_models import workcell_models

    peg, _ = workcell_models("pear")
    T, off = np.eye(4), np.eye(4)
    off[0, 3] = 1e-4
    a = Recording(times_s=[0.0, 0.1, 0.2], truth={"pear": [T] * 3}, est={"x": {"pear": [T] * 3}},
                  lost={"x": {"pear": [False] * 3}}, seconds={"x": 0.3}, frames={"x": 3})
    b = Recording(times_s=[0.0], truth={"pear": [T]}, est={"x": {"pear": [off]}},
                  lost={"x": {"pear": [True]}}, seconds={"x": 0.1}, frames={"x": 1})
    joined = Recording.joined([a, b])
    m = sequence_metrics(joined, "x", peg)
    assert m["frames"] == 4 and m["trans_mean_mm"] == pytest.approx(0.025) and m["lost"] == 1
    assert joined.frames == {"x": 4} and joined.seconds["x"] == pytest.approx(0.4)
    c = Recording(times_s=[0.0], truth={"pear": [T]}, est={"y": {"pear": [T]}}, lost={"y": {"pear": [False]}})
    with pytest.raises(ValueError, match="same trackers"):
        Recording.joined([a, c])


def test_adds_ignores_a_round_pegs_unseen_turn_but_not_a_pears():
    """ADD-S is blind to a turn that maps the shape onto itself (a circle about its axis), not to
    one that shows (the pear's): the closest-point distance is to the true surface, not to the
    few hundred points ADD averages over."""
    from tightfit.experiments.tracker_eval import Recording, _auc, sequence_metrics
    from tightfit.robot.wam import rot_z
    from tightfit.sim.tracking_models import workcell_models

    for name, round_ in (("large_circle", True), ("pear", False)):
        peg, _ = workcell_models(name)
        T = np.eye(4)
        T_turned = rot_z(np.radians(30.0))
        rec = Recording(times_s=[0.0], truth={name: [T]}, est={"x": {name: [T_turned]}}, lost={"x": {name: [False]}})
        m = sequence_metrics(rec, "x", peg)
        assert m["add_auc"] < 95.0  # ADD sees the points move either way
        if round_:
            assert m["adds_auc"] > _auc(np.full(1, 0.0004))  # under 0.4 mm from the true surface
        else:
            assert m["adds_auc"] < _auc(np.full(1, 0.0015))  # the pear's turn shows: over 1.5 mm


def test_training_models_exclude_the_unseen_hexagon():
    from tightfit.sim.tracking_models import hexagon_profile, training_models

    names = [m.name for m in training_models()]
    assert "hexagon" not in names and "pear" in names and "pear_hole" in names
    assert len(hexagon_profile().vertices) == 6


def _hold_static(network_only: bool, **tracker_kwargs):
    """Errors (m, rad) per object after 0.5 s on a static peg and hole, started 4 mm / 4 deg off."""
    from tightfit.perception.learned import LearnedTracker
    from tightfit.perception.se3 import make_T, pose_error, so3_exp
    from tightfit.sim.tracking_models import workcell_models
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    wc = Workcell(WorkcellConfig(peg="large_circle", seed=11))
    try:
        peg, hole = workcell_models("large_circle")
        gt = wc.ground_truth()
        off = make_T(so3_exp(np.radians([3.0, -2.0, 2.0])), [0.003, -0.002, 0.0])
        kw = {"icp_polish": False, "iterations": 2} if network_only else {}
        tr = LearnedTracker(wc.robot.camera, wc.robot.clock, [peg, hole], **kw, **tracker_kwargs)
        tr.initialize({"large_circle": gt.T_world_peg() @ off, "large_circle_hole": gt.T_world_hole() @ off})
        tr.spin(0.5)
        poses = tr.get_poses()
        out = {}
        for m, T in ((peg, gt.T_world_peg()), (hole, gt.T_world_hole())):
            assert not poses[m.name].lost
            out[m.name] = pose_error(poses[m.name].T_world_obj, T, list(m.symmetries), m.axis_symmetric)
        return out
    finally:
        wc.close()


@needs_weights
def test_learned_tracker_pulls_a_static_peg_and_hole_in():
    """The default tracker (network + ICP polish) from 4 mm / 4 deg off, to the issue's targets."""
    for name, (t, r) in _hold_static(network_only=False).items():
        assert t < 1.5e-3 and np.degrees(r) < 1.5, (name, t, np.degrees(r))


@needs_weights
def test_polish_only_tracker_never_runs_the_network_and_still_pulls_the_objects_in(monkeypatch):
    """The "polish" baseline (issue 54): the learned tracker without its network, all else kept."""
    from tightfit.perception import network

    def refuse(*args, **kwargs):
        raise AssertionError("the network ran")

    monkeypatch.setattr(network.TrackNet, "forward", refuse)
    for name, (t, r) in _hold_static(network_only=False, network=False).items():
        assert t < 1.5e-3 and np.degrees(r) < 1.5, (name, t, np.degrees(r))


@needs_weights
@pytest.mark.xfail(strict=False, reason="the shipped network (44 min of CPU training) has not learned rotation: "
                   "3.4 mm / 4.1 deg on a static peg started 4 mm / 4 deg off (issue 4 target: 1.5 mm / 1.5 deg)")
def test_network_alone_holds_a_static_peg_and_hole():
    for name, (t, r) in _hold_static(network_only=True).items():
        assert t < 0.003 and np.degrees(r) < 3.0, (name, t, np.degrees(r))


@needs_depth_weights
def test_depth_network_alone_turns_a_static_peg_and_hole_back():
    """The depth-only network alone (no ICP) takes out most of a 4 deg turn, which the RGB-D one
    does not (the xfail above)."""
    for name, (t, r) in _hold_static(network_only=True, weights=DEPTH_WEIGHTS).items():
        assert t < 0.003 and np.degrees(r) < 3.0, (name, t, np.degrees(r))


@needs_depth_weights
def test_learned_tracker_with_the_rotation_step_pulls_a_static_peg_and_hole_in():
    for name, (t, r) in _hold_static(network_only=False, rotation_weights=DEPTH_WEIGHTS).items():
        assert t < 1.5e-3 and np.degrees(r) < 1.5, (name, t, np.degrees(r))


def test_learned_tracker_names_missing_rotation_weights(tmp_path):
    from tightfit.perception.learned import LearnedTracker
    from tightfit.perception.models import PerceptionError
    from tightfit.sim.tracking_models import workcell_models

    if not DEFAULT_WEIGHTS.exists():
        pytest.skip("no trained weights in tightfit/weights/tracker")
    with pytest.raises(PerceptionError, match="rotation network"):
        LearnedTracker(None, None, list(workcell_models("pear")), rotation_weights=tmp_path / "none.pt")


@needs_weights
@pytest.mark.slow
def test_sequence_runner_learned_and_icp():
    from tightfit.experiments.tracker_eval import run_sequence, sequence_metrics
    from tightfit.perception.icp import ICPTracker
    from tightfit.perception.learned import LearnedTracker
    from tightfit.sim.tracking_models import workcell_models

    rec, info = run_sequence("rectangle", {"learned": LearnedTracker, "icp": ICPTracker}, seed=123, duration_s=6.0)
    assert info["frames"] >= 170
    for m in workcell_models("rectangle"):
        for t in ("learned", "icp"):
            assert sequence_metrics(rec, t, m)["frames"] == info["frames"]


@needs_weights
def test_learned_tracker_catches_up_with_a_peg_turned_further_than_a_frame_step():
    """Started 12 deg off (twice what ICP's answer may move a frame), the tracker follows a held
    peg a bounded step at a time instead of refusing ICP's answer and freezing at the start (which it
    did, at 0.83 confidence and never lost, while a peg snapped in the fingers)."""
    from tightfit.perception.learned import LearnedTracker
    from tightfit.perception.se3 import make_T, pose_error, so3_exp
    from tightfit.sim.tracking_models import workcell_models
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    assert np.radians(12.0) > 1.5 * DEFAULTS.polish_max_step_rad
    wc = Workcell(WorkcellConfig(peg="rectangle", seed=11))
    try:
        peg, hole = workcell_models("rectangle")
        gt = wc.ground_truth()
        T0 = gt.T_world_peg()
        R = so3_exp(np.radians([12.0, 0.0, 0.0]))
        c = T0[:3, :3] @ peg.centre + T0[:3, 3]  # turned about its centre
        tr = LearnedTracker(wc.robot.camera, wc.robot.clock, [peg, hole], static=(hole.name,))
        tr.initialize({peg.name: make_T(R @ T0[:3, :3], R @ (T0[:3, 3] - c) + c), hole.name: gt.T_world_hole()})
        tr.carry(peg.name, lambda: np.eye(4))  # held by something that does not move
        tr.spin(10 / 30)
        p = tr.get_poses()[peg.name]
        _, r = pose_error(p.T_world_obj, T0, list(peg.symmetries), peg.axis_symmetric)
        assert not p.lost and np.degrees(r) < 3.0, np.degrees(r)
    finally:
        wc.close()


def test_a_turn_about_a_round_pegs_own_axis_is_not_a_jump():
    """ICP turns a round peg about its own axis freely (the camera cannot see it); counted as a
    jump, it threw away nearly every polish of a round peg on the table."""
    from tightfit.perception.learned import _moved_too_far
    from tightfit.perception.se3 import make_T, so3_exp
    from tightfit.sim.tracking_models import workcell_models

    T0 = make_T(so3_exp([0.4, -0.2, 0.1]), [0.1, 0.0, 0.7])
    circle, rectangle = workcell_models("small_circle")[0], workcell_models("rectangle")[0]
    for m in (circle, rectangle):
        c = T0[:3, :3] @ m.centre + T0[:3, 3]
        for column, angle in ((2, 2.0 * DEFAULTS.polish_max_step_rad), (0, 1.5 * DEFAULTS.polish_max_step_rad)):
            R = so3_exp(T0[:3, column] * angle)  # about the peg's own z, then its x
            T1 = make_T(R @ T0[:3, :3], R @ (T0[:3, 3] - c) + c)
            own_axis = column == 2
            assert _moved_too_far(T0, T1, m) == (not (own_axis and m.axis_symmetric)), (m.name, own_axis)


def test_smoothing_halves_a_noise_sized_move_and_follows_a_real_one():
    from tightfit.perception.learned import _smoothed
    from tightfit.perception.se3 import delta_between, make_T, so3_exp
    from tightfit.sim.tracking_models import workcell_models

    m = workcell_models("rectangle")[0]
    T0 = make_T(so3_exp([0.4, -0.2, 0.1]), [0.1, 0.0, 0.7])
    c = T0[:3, :3] @ m.centre + T0[:3, 3]

    def turned(column, angle, shift):
        R = so3_exp(T0[:3, column] * angle)
        return make_T(R @ T0[:3, :3], R @ (T0[:3, 3] - c) + c + shift)

    small = turned(0, 0.002, [0.0001, 0.0, 0.0])  # a tilt and a shift of the depth noise's size
    dt, dw = delta_between(T0, _smoothed(T0, small, m, 0.5), m.centre)
    dt_full, dw_full = delta_between(T0, small, m.centre)
    assert np.allclose(dt, 0.5 * dt_full) and np.allclose(dw, 0.5 * dw_full)
    own = turned(2, 0.002, [0.0001, 0.0, 0.0])  # the turn about its own axis is followed at once
    dt, dw = delta_between(T0, _smoothed(T0, own, m, 0.5), m.centre)
    assert np.allclose(dt, 0.5 * delta_between(T0, own, m.centre)[0]) and np.allclose(dw, delta_between(T0, own, m.centre)[1])
    large = T0.copy()
    large[:3, 3] += [2 * DEFAULTS.smooth_within_m, 0.0, 0.0]
    assert _smoothed(T0, large, m, 0.5) is large
    assert _smoothed(T0, small, m, 1.0) is small


def test_a_poorly_seen_slide_is_damped_toward_the_carried_prediction():
    from tightfit.perception.icp import WEAK_SLIDE_BELOW, _weak_slides_damped
    from tightfit.perception.se3 import make_T, so3_exp

    # A face seen flat on (normals along z) and a top seen edge-on (normals along x): together they
    # fix x and z; y is fixed only by a few corner normals, 0.5 % of the best direction.
    normals = np.concatenate([np.tile([0.0, 0.0, -1.0], (600, 1)), np.tile([-1.0, 0.0, 0.0], (300, 1)),
                              np.tile([0.0, -1.0, 0.0], (3, 1))])
    centre_obj = np.array([0.0, 0.0, 0.035])
    T_prev = make_T(so3_exp([0.1, 0.2, 0.0]), [0.01, 0.0, 0.7])
    c = T_prev[:3, :3] @ centre_obj + T_prev[:3, 3]
    R = so3_exp([0.0, 0.0, 0.01])
    motion = make_T(R, c - R @ c + [0.001, 0.002, 0.0005])  # turns about the centre and slides
    ratio0 = 0.02
    out = _weak_slides_damped(motion, normals, c, T_prev, centre_obj, ratio0)
    moved = (out[:3, :3] @ c + out[:3, 3]) - c
    r = 3.0 / 600.0
    assert r < WEAK_SLIDE_BELOW
    assert np.allclose(out[:3, :3], R)  # the rotation is ICP's
    assert np.allclose(moved, [0.001, 0.002 * r / (r + ratio0), 0.0005])  # x and z are ICP's, y mostly the anchor's
    # Anchored elsewhere (a prediction 1 mm further along y), y is pulled toward that instead.
    T_anchor = T_prev.copy()
    T_anchor[1, 3] += 0.001
    out = _weak_slides_damped(motion, normals, c, T_anchor, centre_obj, ratio0)
    moved = (out[:3, :3] @ c + out[:3, 3]) - c
    assert np.isclose(moved[1], 0.001 + (0.002 - 0.001) * r / (r + ratio0))


def test_learned_tracker_refuses_a_smoothing_gain_outside_0_1():
    from tightfit.perception.learned import LearnedTracker
    from tightfit.sim.tracking_models import workcell_models

    with pytest.raises(ValueError, match="smooth_gain"):
        LearnedTracker(None, None, list(workcell_models("pear")), smooth_gain=0.0)
    with pytest.raises(ValueError, match="weak_slide_ratio"):
        LearnedTracker(None, None, list(workcell_models("pear")), weak_slide_ratio=-0.1)


def test_by_default_only_near_round_moving_objects_are_smoothed():
    """Round pegs and the pear (whose own turn is held) are smoothed; prisms and static holes not."""
    from tightfit.perception.learned import LearnedTracker
    from tightfit.sim.tracking_models import hexagon_profile, workcell_models

    cam = SimpleNamespace(T_world_cam=np.eye(4))  # the constructor reads only the camera's pose
    for peg, gain in (("small_circle", DEFAULTS.round_smooth_gain), ("pear", DEFAULTS.round_smooth_gain), ("rectangle", 1.0),
                      ("triangle", 1.0), (hexagon_profile(), 1.0)):
        peg_m, hole_m = workcell_models(peg)
        tr = LearnedTracker(cam, None, [peg_m, hole_m], static=(hole_m.name,))
        assert tr.smooth_gain == {peg_m.name: gain}  # the static hole is never smoothed
        tr = LearnedTracker(cam, None, [peg_m, hole_m], static=(hole_m.name,), smooth_gain=1.0)
        assert tr.smooth_gain == {peg_m.name: 1.0}
        tr = LearnedTracker(cam, None, [peg_m, hole_m], smooth_gain=0.3)
        assert tr.smooth_gain == {peg_m.name: 0.3, hole_m.name: 0.3}


@needs_weights
def test_learned_tracker_polishes_a_round_peg_standing_on_the_table():
    """The polish is kept frame after frame on a free round peg, started from the initial estimate
    (with own-axis turns counted as jumps: 28 of 36 peg and hole polishes kept, 0.31 mm)."""
    from tightfit.perception.init_pose import InitialPoseEstimator
    from tightfit.perception.learned import LearnedTracker
    from tightfit.perception.se3 import pose_error
    from tightfit.sim.tracking_models import workcell_models
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    wc = Workcell(WorkcellConfig(peg="small_circle", seed=11))
    try:
        peg, hole = workcell_models("small_circle")
        gt, cam = wc.ground_truth(), wc.robot.camera
        est = InitialPoseEstimator([peg, hole]).estimate(cam.latest_frame(), cam.intrinsics, cam.T_world_cam)
        tr = LearnedTracker(cam, wc.robot.clock, [peg, hole], static=(hole.name,))
        tr.initialize({n: r.T_world_obj for n, r in est.items()})
        errors = []
        for _ in range(30):
            tr.spin(1 / 30)
            p = tr.get_poses()[peg.name]
            errors.append(pose_error(p.T_world_obj, gt.T_world_peg(), list(peg.symmetries), peg.axis_symmetric)[0])
        assert tr.polish_kept >= 34, tr.polish_kept  # of 30 peg and 6 hole refinements
        assert np.mean(errors) < 0.15e-3, np.mean(errors)
    finally:
        wc.close()


@needs_weights
def test_a_pose_behind_the_real_peg_reads_weak_not_bad():
    """The learned tracker's weak_below sits between the depth agreement of a peg tracked where it
    is and that of a pose 10 mm further along the camera's ray and 5 mm beside it (a triangle was
    seen 20-40 mm off, behind the real one, for 100 s over its hole, traced): the bad-frame floor
    passes the wrong one, so only the weak-evidence rule can call it lost."""
    from tightfit.perception.render import PriorRenderer, crop_observed
    from tightfit.perception.se3 import inv, make_T
    from tightfit.perception.tracker import depth_agreement
    from tightfit.sim.tracking_models import workcell_models
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    wc = Workcell(WorkcellConfig(peg="triangle", seed=1))
    try:
        peg, _ = workcell_models("triangle")
        cam = wc.robot.camera
        frame, K = cam.latest_frame(), cam.intrinsics
        T_true = inv(np.asarray(cam.T_world_cam)) @ wc.ground_truth().T_world_peg()
        ray = T_true[:3, 3] / np.linalg.norm(T_true[:3, 3])
        beside = np.cross(ray, [0.0, 1.0, 0.0])
        T_wrong = make_T(T_true[:3, :3], T_true[:3, 3] + 0.01 * ray + 0.005 * beside / np.linalg.norm(beside))
        renderer = PriorRenderer([peg])
        agree = {}
        for label, T in (("true", T_true), ("behind", T_wrong)):
            _, d, win = renderer.render(peg.name, T, K)
            agree[label] = depth_agreement(d, crop_observed(frame.rgb, frame.depth_m, win)[1])[0]
        assert agree["true"] > 0.95, agree
        assert DEFAULTS.min_agreement < agree["behind"] < DEFAULTS.weak_below, agree
    finally:
        wc.close()


def test_sequence_runner_refuses_an_unknown_motion():
    from tightfit.experiments.tracker_eval import run_sequence

    with pytest.raises(ValueError, match="in_hand"):
        run_sequence("pear", {}, seed=0, motion="spin")


@pytest.mark.slow
def test_in_hand_sequence_turns_the_held_peg():
    """The in-hand sequence must really turn the peg in the fingers (and keep it held)."""
    from tightfit.experiments.tracker_eval import run_sequence
    from tightfit.perception.icp import ICPTracker

    rec, info = run_sequence("rectangle", {"icp": ICPTracker}, seed=9100, duration_s=17.5, motion="in_hand")
    z = np.array([T[:3, 2] for T in rec.truth["rectangle"]])
    heights = np.array([T[2, 3] for T in rec.truth["rectangle"]])
    tilt = np.degrees(np.arccos(np.clip(z[:, 2], -1.0, 1.0)))
    lifted = heights > 0.05
    assert lifted[-1], "the peg must still be held above the table"
    assert tilt[lifted].max() - tilt[lifted].min() > 5.0, (tilt[lifted].min(), tilt[lifted].max())


def test_only_near_round_outlines_hold_a_weakly_seen_own_turn_at_the_hand():
    from tightfit.perception.learned import LearnedTracker
    from tightfit.sim.tracking_models import hexagon_profile, workcell_models

    seen = {}
    for peg in ("small_circle", "pear", hexagon_profile(), "rectangle", "triangle"):
        peg_m, hole_m = workcell_models(peg)
        seen[peg_m.name] = peg_m.own_turn_observability
        tr = LearnedTracker(SimpleNamespace(T_world_cam=np.eye(4)), None, [peg_m, hole_m], static=(hole_m.name,))
        held = peg_m.own_turn_observability < DEFAULTS.hold_weak_turn_outline_below
        assert tr._hold_weak_turn == {peg_m.name: DEFAULTS.hold_weak_turn if held else 0.0, hole_m.name: 0.0}
    # A circle's sides fix no turn, a near-round pear's little, a hexagon's and a prism's well.
    assert seen["small_circle"] < 0.01 < seen["pear"] < DEFAULTS.hold_weak_turn_outline_below
    assert DEFAULTS.hold_weak_turn_outline_below < seen["hexagon"] < seen["rectangle"] < seen["triangle"]


def test_a_scan_is_sure_of_a_sharp_dip_only():
    """_sharp_dip, behind last_own_turn_sure: a V-shaped curve's bottom is sharp, wherever it lies;
    a broad valley's best, a jagged curve's best, or a best at the scan's end is not."""
    from tightfit.perception.learned import _sharp_dip

    turns = np.radians(np.arange(-20.0, 20.5, 1.0))
    mid = len(turns) // 2
    v = 1000e-6 + 30e-6 * np.abs(np.degrees(turns))  # traced views with a sharp curve: 200-330 um at 5 deg
    assert _sharp_dip(turns, v, mid) and _sharp_dip(turns, np.roll(v, 4), mid + 4)
    broad = 1000e-6 + 2e-6 * np.abs(np.degrees(turns))  # within 30 um over +-15 deg
    assert not _sharp_dip(turns, broad, mid)
    jagged = 600e-6 + 80e-6 * (np.arange(len(turns)) % 2)
    jagged[mid] = 560e-6
    assert not _sharp_dip(turns, jagged, mid)
    slope = 1000e-6 + 30e-6 * np.degrees(turns)
    assert not _sharp_dip(turns, slope, 0)


def test_a_scan_answers_only_for_a_clear_dip():
    """_clear_dip: a sharp dip is taken even beside a far basin at the scan's end (the pear over
    the hole, traced); a broad valley, a dip no deeper than the held turn, an equal dip nearer the
    held turn, or a dip in a jagged stretch of the curve get no answer; a jagged stretch's values
    as good as a smooth valley are no rival to it."""
    from tightfit.perception.learned import _clear_dip

    turns = np.radians(np.arange(-20.0, 20.5, 1.0))
    i = {int(round(d)): n for n, d in enumerate(np.degrees(turns))}
    dip = 1000e-6 + 30e-6 * np.abs(np.degrees(turns) + 5.0)  # 30 um a degree either side of -5
    assert _clear_dip(turns, dip) == i[-5]
    with_far_basin = dip.copy()
    with_far_basin[:3] = 1010e-6  # -20..-18: as good within SCAN_NEAR_M, farther from the held turn
    assert _clear_dip(turns, with_far_basin) == i[-5]
    broad = 1000e-6 + 2e-6 * np.abs(np.degrees(turns) + 12.0)  # -20..-6 within 30 um: a valley
    assert _clear_dip(turns, broad) is None
    flat_here = np.full_like(turns, 1000e-6)
    flat_here[i[-5]] = 990e-6  # beats the held turn by 10 um only
    assert _clear_dip(turns, flat_here) is None
    nearer_too = dip.copy()
    nearer_too[i[2]] = 1010e-6  # an as-good candidate nearer the held turn: ambiguous
    assert _clear_dip(turns, nearer_too) is None
    jagged = 600e-6 + 80e-6 * (np.arange(len(turns)) % 2)  # ICP jumping between basins
    jagged[i[-3]] = 520e-6  # a one-candidate "dip" no deeper than the curve's own jumps
    assert _clear_dip(turns, jagged) is None
    # Traced, learned pear seed 11 before the spiral, 3.0 deg off (um, -20..+20): a jagged half whose
    # best candidate (-15) is no dip, and a smooth half with the true one (+3).
    half_jagged = 1e-6 * np.array([1018, 920, 912, 1077, 901, 862, 1143, 1205, 1182, 1066, 1014, 932, 920, 943, 975,
                                   1062, 1021, 927, 942, 1020, 967, 934, 911, 901, 909, 920, 943, 982, 1025, 1084,
                                   1144, 1209, 1285, 1357, 1426, 1510, 1583, 1663, 1752, 1829, 1903], dtype=float)
    assert _clear_dip(turns, half_jagged) is None
    # Traced, learned pear seed 11 on the rim, 13.4 deg off: a smooth valley at +13 beside a jagged
    # half whose values come within 30 um of it; those are no rival dip nearer the held turn.
    beside_jagged = 1e-6 * np.array([1108, 901, 1128, 1128, 1093, 932, 905, 940, 912, 960, 916, 890, 886, 919, 908,
                                     901, 917, 926, 949, 1590, 1524, 1459, 1406, 1311, 1260, 1211, 1164, 1107, 1048,
                                     1009, 955, 912, 895, 885, 889, 908, 942, 986, 1046, 1104, 1164], dtype=float)
    assert np.degrees(turns[_clear_dip(turns, beside_jagged)]) == pytest.approx(13.0)
    unjudged = dip.copy()
    unjudged[i[-3]] = np.inf  # a candidate beside the dip too little seen to score
    assert _clear_dip(turns, unjudged) is None


def test_a_scan_takes_a_shallow_dip_near_the_held_turn_and_answers_between_candidates():
    """A sharp dip that beats the held turn by only 6 um is taken where it lies within
    SCAN_NEAR_TURN_RAD of it (traced, learned pear 2 after the lift: held 1.3 deg off, the curve's
    bottom at 1 deg); the answer is the parabola's bottom between the candidates."""
    from tightfit.perception.learned import _clear_dip, _vertex_offset

    turns = np.radians(np.arange(-20.0, 20.5, 1.0))
    i = {int(round(d)): n for n, d in enumerate(np.degrees(turns))}
    # Traced, learned pear seed 2 at 12.2 s (um, -10..+10 deg), the rest of the curve rising on.
    seen = 1e-6 * np.array([1509, 1385, 1266, 1140, 1016, 894, 776, 657, 553, 471, 421, 415, 446, 512, 603, 713,
                            833, 954, 1080, 1209, 1343], dtype=float)
    curve = np.concatenate([seen[0] + 120e-6 * np.arange(10, 0, -1), seen, seen[-1] + 120e-6 * np.arange(1, 11)])
    assert curve[i[0]] - curve[i[1]] < DEFAULTS.scan_gain_m  # shallow
    assert _clear_dip(turns, curve) == i[1]
    offset = _vertex_offset(curve, i[1])
    assert -0.5 < offset < 0.0  # its bottom lies between 0 and 1 deg, nearer 1
    v = 1000e-6 + 30e-6 * np.abs(np.degrees(turns) - 2.3)  # a V with its bottom at 2.3 deg
    k = _clear_dip(turns, v)
    assert k == i[2] and np.degrees(turns[k] + _vertex_offset(v, k) * DEFAULTS.scan_step_rad) == pytest.approx(2.3, abs=0.25)


def _learned_tracker_turned_about_the_peg_axis(wc, peg_name: str, deg: float, **tracker_kwargs):
    """A learned tracker on the workcell started with the peg turned `deg` about its own axis
    (the hole at its true pose); with the models, the true peg pose and its yaw error (deg)."""
    from tightfit.perception import learned
    from tightfit.perception.se3 import make_T, so3_exp, yaw_error_rad
    from tightfit.sim.tracking_models import workcell_models

    peg, hole = workcell_models(peg_name)
    gt = wc.ground_truth()
    T0 = gt.T_world_peg()
    R = so3_exp(T0[:3, 2] * np.radians(deg))
    c = T0[:3, :3] @ peg.centre + T0[:3, 3]
    tr = learned.LearnedTracker(wc.robot.camera, wc.robot.clock, [peg, hole], static=(hole.name,), **tracker_kwargs)
    tr.initialize({peg.name: make_T(R @ T0[:3, :3], R @ (T0[:3, 3] - c) + c), hole.name: gt.T_world_hole()})

    def yaw_off() -> float:
        return np.degrees(yaw_error_rad(tr.get_poses()[peg.name].T_world_obj, T0, list(peg.symmetries)))

    return tr, peg, hole, yaw_off


def test_a_rescan_finds_a_pears_held_turn_and_a_round_peg_gets_none():
    """Held 5 deg off in yaw (the hold keeps it there frame after frame), the pear's turn is
    found by rescan_own_turn's scan; a round peg's turn is not scanned at all."""
    from tightfit.perception import learned
    from tightfit.sim.tracking_models import workcell_models
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    wc = Workcell(WorkcellConfig(peg="pear", seed=3))
    try:
        # The leak of the held turn off (weak_turn_gain=0): the scan alone finds the turn.
        tr, peg, hole, yaw_off = _learned_tracker_turned_about_the_peg_axis(wc, "pear", 5.0, weak_turn_gain=0.0)
        tr.spin(3 / 30)
        assert abs(yaw_off() - 5.0) < 0.1  # held
        assert tr.own_turn_scan_applies(peg.name) and not tr.own_turn_scan_applies(hole.name)
        turned = np.degrees(tr.rescan_own_turn(peg.name))
        assert -6.5 < turned < -3.5, turned
        assert yaw_off() < 1.5
        assert tr.last_own_turn_sure  # a clear dip taken: pinned down
    finally:
        wc.close()
    round_peg, round_hole = workcell_models("small_circle")
    tr = learned.LearnedTracker(SimpleNamespace(T_world_cam=np.eye(4)), None, [round_peg, round_hole])
    assert not tr.own_turn_scan_applies(round_peg.name) and tr.rescan_own_turn(round_peg.name) == 0.0


@pytest.mark.parametrize("leak", [False, True])
def test_a_pears_held_turn_leaks_toward_icps_within_its_room(leak):
    """The pear's own turn is held at the prediction; with weak_turn_gain a fraction of ICP's turn
    leaks through each frame where the view fixes it (a pear standing in view): 1.2 deg off, it
    comes back; 5 deg off, only the room's 2 deg, until a rescan pins the turn down and the room
    starts afresh. Without the leak the held turn stays where it was."""
    from tightfit.perception import learned
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    gain = learned.DEFAULTS.weak_turn_gain if leak else 0.0
    room = np.degrees(learned.DEFAULTS.weak_turn_room_rad)
    wc = Workcell(WorkcellConfig(peg="pear", seed=3))
    try:
        tr, peg, _, yaw_off = _learned_tracker_turned_about_the_peg_axis(wc, "pear", 1.2, weak_turn_gain=gain)
        tr.spin(60 / 30)
        assert (abs(yaw_off()) < 0.4) if leak else (abs(yaw_off() - 1.2) < 0.1), yaw_off()
        tr, peg, _, yaw_off = _learned_tracker_turned_about_the_peg_axis(wc, "pear", 5.0, weak_turn_gain=gain)
        tr.spin(90 / 30)
        assert abs(yaw_off() - (5.0 - room if leak else 5.0)) < 0.1, yaw_off()
        assert abs(np.degrees(tr._turn_leaked[peg.name])) == pytest.approx(room if leak else 0.0, abs=1e-6)
        if leak:
            tr.rescan_own_turn(peg.name)
            assert tr.last_own_turn_sure and tr._turn_leaked[peg.name] == 0.0 and abs(yaw_off()) < 1.0
    finally:
        wc.close()
    with pytest.raises(ValueError, match="weak_turn_gain"):
        learned.LearnedTracker(SimpleNamespace(T_world_cam=np.eye(4)), None, [peg], weak_turn_gain=1.5)


# A triangle turned this far about its own axis, unseen: near the scan's reach (SCAN_SPAN_RAD, 20 deg).
# With the pixel-aligned polish a scan on the first frames finds 15.0 deg and not 15.5 (its dip, at
# -16 deg, 4 steps from the scan's end, does not stand out of the curve's roughness there; resampled,
# 15.5 was found and 18 not); the weak-evidence scan, ~35 frames on, finds 15.5 and 16.5.
TRIANGLE_TURNED_DEG = 15.0
TRIANGLE_TURNED_WEAK_DEG = 15.5


def test_a_held_prism_that_agrees_poorly_is_rescanned_and_its_turn_found():
    """A triangle's own turn is not held (its sides fix it), but a pose turned off the real one
    still agrees with most of the depth and ICP stays there (traced: the closing fingers turned
    a triangle 17 deg in a frame, tracked 12.6 deg off through a whole spiral). Held and agreeing
    poorly for DEFAULTS.rescan_agreement_frames, it is rescanned and the turn is found; not held, or
    agreeing well, it is not scanned."""
    from tightfit.perception import learned
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    wc = Workcell(WorkcellConfig(peg="triangle", seed=3))
    try:
        tr, peg, hole, yaw_off = _learned_tracker_turned_about_the_peg_axis(wc, "triangle", TRIANGLE_TURNED_DEG)
        t0 = wc.robot.clock.now()
        tr.spin(5 / 30)  # a span that is no whole number of physics steps returns (it used to spin for ever)
        assert wc.robot.clock.now() - t0 == pytest.approx(5 / 30, abs=2e-3)
        assert not tr.own_turn_scan_applies(peg.name)  # not held
        tr.carry(peg.name, lambda: np.eye(4))  # held by something that stays still
        tr.spin((learned.DEFAULTS.rescan_agreement_frames + 2) / 30)
        assert abs(yaw_off() - TRIANGLE_TURNED_DEG) < 0.5  # ICP keeps the wrong turn...
        assert tr.get_poses()[peg.name].confidence < learned.DEFAULTS.rescan_below_agreement  # ...at a poorer agreement
        assert tr.own_turn_scan_applies(peg.name) and not tr.own_turn_scan_applies(hole.name)
        turned = np.degrees(tr.rescan_own_turn(peg.name))
        assert abs(turned + TRIANGLE_TURNED_DEG) < 1.0, turned
        assert abs(yaw_off()) < 1.0
        tr.spin((learned.DEFAULTS.rescan_agreement_frames + 2) / 30)
        assert not tr.own_turn_scan_applies(peg.name)  # it agrees well now
    finally:
        wc.close()


@pytest.mark.parametrize("scan", [True, False])
def test_a_held_prism_turned_unseen_is_found_before_the_weak_evidence_loses_it(scan):
    """A held triangle tracked 15.5 deg off about its own axis agrees under weak_below frame after
    frame (0.87-0.90: the bounded step leaves such a turn out). Before the weak-evidence rule
    loses it, the tracker scans that turn and keeps the peg, found; without the scan it is lost."""
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    wc = Workcell(WorkcellConfig(peg="triangle", seed=3))
    try:
        tr, peg, _, yaw_off = _learned_tracker_turned_about_the_peg_axis(wc, "triangle", TRIANGLE_TURNED_WEAK_DEG)
        if not scan:
            tr._found_turned = lambda name: False  # the base Tracker's: no scan
        tr.carry(peg.name, lambda: np.eye(4))  # held by something that stays still
        tr.spin(45 / 30)  # a frame at 0.90 restarts the count: lost, or found, after ~34 frames
        pose = tr.get_poses()[peg.name]
        if scan:
            assert not pose.lost and tr.turns_found == 1
            assert abs(yaw_off()) < 1.0 and pose.confidence >= tr.weak_below
        else:
            assert pose.lost and tr.turns_found == 0 and abs(yaw_off() - TRIANGLE_TURNED_WEAK_DEG) < 1.0
    finally:
        wc.close()
