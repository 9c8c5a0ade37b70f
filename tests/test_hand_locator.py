"""The open hand located by the camera (tightfit.perception.hand) and the grasp centred with it."""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np

from tightfit.experiments.trial import run_trial
from tightfit.robot import openhand
from tightfit.robot.interfaces import RGBDFrame
from tightfit.tasks.insertion import default_config


class _FirstClose(Exception):
    pass


def _offsets_at_first_close(task: str, seed: int, centre: bool):
    """Ground truth as the fingers first close: the peg's top minus the palm axis at the
    fingertips' height (xy, m); and the trial's looks at the hand."""
    seen = {}

    def factory(wc):
        from tightfit.sim.oracle_tracker import OracleTracker

        gt, hand, set_actuators = wc.ground_truth(), wc.robot.hand, wc.robot.hand.set_actuators

        def recording(a, duration_s=0.2):
            if not np.allclose(a, openhand.OPEN_COMMAND):
                T_f, T_p = gt.T_world_flange(), gt.T_world_peg()
                top = T_p[:3, 3] + T_p[:3, 2] * 0.06
                seen["offset"] = top[:2] - (T_f @ [0.0, 0.0, 0.13, 1.0])[:2]
                raise _FirstClose
            return set_actuators(a, duration_s)

        hand.set_actuators = recording
        return OracleTracker(wc)

    cfg = dataclasses.replace(default_config(task), grasp_centre_hand=centre)
    r = run_trial(task, seed=seed, tracker="oracle", config=cfg, tracker_factory=factory)
    return seen["offset"], r.hand_fixes


def test_the_open_hand_is_moved_over_the_peg_before_the_fingers_close() -> None:
    """The arm puts the open hand 7.1 mm off the rectangle (oracle seed 2: the compliant arm's
    sag and its model's error, which the encoders do not see); located by the camera, it is
    moved over it before it closes. The fit reads the offset to within 2.5 mm of the truth."""
    off_without, fixes_without = _offsets_at_first_close("rectangle", 2, centre=False)
    off_with, fixes = _offsets_at_first_close("rectangle", 2, centre=True)
    assert not fixes_without
    assert np.linalg.norm(off_without) > 0.006, off_without
    assert np.linalg.norm(off_with) < 0.002, off_with
    t, agreement, read_mm = fixes[0]
    assert agreement > 0.8
    assert np.linalg.norm(np.asarray(read_mm) * 1e-3 - off_without) < 0.0025, (read_mm, off_without)


def test_a_hand_the_camera_does_not_see_is_not_moved() -> None:
    """An empty depth frame: the fit has nothing to agree with, and says so (agreement 0) from
    where it started, so the grasp does not move on it."""
    from tightfit.perception.hand import HandLocator
    from tightfit.sim.workcell import Workcell, WorkcellConfig

    wc = Workcell(WorkcellConfig(peg="large_circle", seed=0))
    try:
        cam = wc.robot.camera
        empty = SimpleNamespace(intrinsics=cam.intrinsics, T_world_cam=cam.T_world_cam,
                                latest_frame=lambda: RGBDFrame(rgb=np.zeros((cam.intrinsics.height, cam.intrinsics.width, 3), np.uint8),
                                                               depth_m=np.zeros((cam.intrinsics.height, cam.intrinsics.width), np.float32),
                                                               time_s=0.0))
        T0 = wc.robot.arm.nominal_model().fk(np.asarray(wc.robot.arm.joint_positions()))
        loc = HandLocator(empty)
        T, agreement = loc.locate(T0)
        loc.close()
    finally:
        wc.close()
    assert agreement == 0.0 and np.allclose(T, T0)


def test_the_open_hand_model_is_the_hands_size() -> None:
    from tightfit.perception.hand import open_hand_model

    m = open_hand_model()
    lo, hi = m.vertices.min(axis=0), m.vertices.max(axis=0)
    assert np.all(lo[:2] <= -np.asarray(openhand.PALM_HALF_SIZE_M)) and np.all(hi[:2] >= openhand.PALM_HALF_SIZE_M)
    splay = openhand.BASE_RADIUS_M + (openhand.PROXIMAL_LENGTH_M + openhand.DISTAL_LENGTH_M) * np.sin(openhand.PROXIMAL_SPLAY_RAD)
    assert abs(np.max(np.hypot(m.vertices[:, 0], m.vertices[:, 1])) - splay) < openhand.FINGERTIP_RADIUS_M + 1e-3
    assert lo[2] == 0.0  # the palm's back face is on the flange
    tips = [openhand.fingertip_position(i, 0.0, 0.0)[2] + openhand.PALM_THICKNESS_M for i in range(3)]
    assert abs(hi[2] - (max(tips) + openhand.FINGERTIP_RADIUS_M)) < 1e-3  # the open fingertips' reach
