"""The assembled workcell: builds for every peg, is deterministic, exposes the right facts."""
from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest
from typer.testing import CliRunner

from tightfit.cli import app
from tightfit.geometry.profiles import PEG_PROFILES, Profile
from tightfit.robot.interfaces import Arm, Camera, Clock, Hand
from tightfit.sim.objects import measure_clearance_m
from tightfit.sim.workcell import Workcell, WorkcellConfig


@pytest.mark.parametrize("peg", list(PEG_PROFILES))
def test_every_peg_builds_steps_and_renders(peg: str) -> None:
    wc = Workcell(WorkcellConfig(peg=peg, seed=1))
    gt = wc.ground_truth()
    z0 = gt.T_world_peg()[2, 3]
    wc.step_for(0.3)
    assert np.all(np.isfinite(wc.data.qpos))
    # The peg stands on the table: neither sinks nor jumps, stays upright.
    assert abs(gt.T_world_peg()[2, 3] - z0) < 1e-3
    assert gt.T_world_peg()[2, 2] > np.cos(np.radians(1.0))
    frame = wc.camera.latest_frame()
    assert frame.rgb.shape == (480, 640, 3) and frame.depth_m.shape == (480, 640)
    assert 0.3 < np.median(frame.depth_m[frame.depth_m > 0]) < 1.5
    assert abs(measure_clearance_m(wc.model, wc.hole_name, wc.peg_name) - 0.25e-3) < 1e-6
    wc.close()


def test_robot_interfaces_are_the_abstract_ones() -> None:
    wc = Workcell(WorkcellConfig(seed=0))
    r = wc.robot
    assert isinstance(r.arm, Arm) and isinstance(r.hand, Hand)
    assert isinstance(r.camera, Camera) and isinstance(r.clock, Clock)
    # The controller's model of the arm is the nominal one, which differs from the simulated arm.
    q = r.arm.joint_positions()
    p_nominal = r.arm.nominal_model().fk(q)[:3, 3]
    p_true = wc.arm.true_flange_pose()[:3, 3]
    assert np.linalg.norm(p_nominal - p_true) > 1e-3
    wc.close()


def _run_script(seed: int) -> np.ndarray:
    wc = Workcell(WorkcellConfig(seed=seed))
    q = wc.robot.arm.joint_positions()
    wc.robot.arm.execute(np.array([q + 0.1]), duration_s=0.5, settle_s=0.1)
    wc.robot.hand.set_actuators(np.full(3, 0.5), 0.3)
    state = np.concatenate([wc.data.qpos, wc.camera.latest_frame().depth_m.ravel()[::97]])
    wc.close()
    return state


def test_same_seed_same_trial_other_seed_other_trial() -> None:
    a, b, c = _run_script(4), _run_script(4), _run_script(5)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[: len(a) // 2], c[: len(a) // 2])


def test_object_poses_drawn_from_seed_in_reach() -> None:
    from tightfit.sim.workcell import HOLE_REGION_M, PEG_REGION_M, _sample_poses

    seen = set()
    for s in range(20):
        peg, hole = _sample_poses(WorkcellConfig(seed=s))
        seen.add(round(peg[0], 6))
        for (x, y, _), ((x0, x1), (y0, y1)) in ((peg, PEG_REGION_M), (hole, HOLE_REGION_M)):
            assert x0 <= x <= x1 and y0 <= y <= y1
        assert np.hypot(peg[0] - hole[0], peg[1] - hole[1]) > 0.1
    assert len(seen) == 20


def test_user_outline_and_other_clearance() -> None:
    hexagon = Profile.from_outline("hexagon", [[0.02 * np.cos(t), 0.02 * np.sin(t)]
                                              for t in np.linspace(0, 2 * np.pi, 6, endpoint=False)])
    wc = Workcell(WorkcellConfig(profile=hexagon, clearance_m=0.1e-3, hole_mount="compliant"))
    assert wc.peg_name == "hexagon"
    assert abs(measure_clearance_m(wc.model, wc.hole_name, wc.peg_name) - 0.1e-3) < 1e-6
    wc.step_for(0.2)
    assert np.all(np.isfinite(wc.data.qpos))
    wc.close()


def test_describe_json_reports_measured_facts() -> None:
    result = CliRunner().invoke(app, ["describe", "--object", "pear", "--json"])
    assert result.exit_code == 0, result.output
    facts = json.loads(result.output)
    assert facts["object"] == "pear"
    assert abs(facts["clearance_mm"] - 0.25) < 1e-3
    assert facts["hole_depth_mm"] >= 20
    assert facts["camera"]["width"] == 640 and abs(facts["camera"]["hfov_deg"] - 65) < 0.1
    assert 0.5 <= facts["camera"]["distance_to_hole_m"] <= 0.8
    assert facts["hand"]["r_p_m"] > 0 and facts["peg"]["mass_g"] > 10


def test_describe_refuses_bad_input(tmp_path) -> None:
    outline = tmp_path / "big.json"
    outline.write_text(json.dumps([[0, 0], [45, 0], [45, 30], [0, 30]]))  # millimetres by mistake
    result = CliRunner().invoke(app, ["describe", "--outline", str(outline)])
    assert result.exit_code == 2 and "millimetres" in result.output
    result = CliRunner().invoke(app, ["describe", "--clearance-mm", "0"])
    assert result.exit_code == 2 and "clearance" in result.output


@pytest.mark.parametrize("peg", ["large_circle", "rectangle"])
def test_hand_on_the_arm_grasps_lifts_and_carries_the_peg(peg: str) -> None:
    from tightfit.sim.scripted import scripted_grasp

    wc = Workcell(WorkcellConfig(peg=peg, seed=2))
    gt = wc.ground_truth()
    mover, at, R = scripted_grasp(wc)
    z_table = gt.T_world_peg()[2, 3]
    mover.move_to(at + [0.0, 0.0, 0.10], R, duration_s=1.5)
    T_flange_peg0 = np.linalg.inv(gt.T_world_flange()) @ gt.T_world_peg()
    mover.move_to(at + [-0.08, 0.12, 0.12], R, duration_s=1.0)  # ~0.15 m/s sideways
    wc.clock.sleep(1.0)
    T_flange_peg1 = np.linalg.inv(gt.T_world_flange()) @ gt.T_world_peg()
    assert gt.T_world_peg()[2, 3] - z_table > 0.09  # lifted and still held
    slip_m = np.linalg.norm(T_flange_peg1[:3, 3] - T_flange_peg0[:3, 3])
    assert slip_m < 2e-3, f"peg slipped {slip_m * 1e3:.2f} mm in the hand while the arm moved"
    touching = {c[1] for c in gt.contacts_of(wc.peg_name)}
    assert touching and all(name.startswith("hand/") for name in touching)
    wc.close()


def test_camera_composite_is_the_full_render_bit_for_bit() -> None:
    """The camera renders the static scene once and composites the moving part onto it
    (camera._RgbdRenderer): every frame of a grasp, lift and carry, the peg in the fingers and
    against the table, must equal the plain render of everything, to the bit; a static geom
    changed at run time (a recoloured table) must show at once."""
    from tightfit.sim.scripted import scripted_grasp

    wc = Workcell(WorkcellConfig(peg="triangle", seed=3))
    renderer, cam_id = wc.camera._renderer, wc.camera._cam_id
    assert renderer.composite

    def same_as_full() -> None:
        (rgb, d), (rgb_full, d_full) = renderer.render(wc.data, cam_id), renderer.render_full(wc.data, cam_id)
        assert np.array_equal(rgb, rgb_full) and np.array_equal(d, d_full)

    frames = []
    wc.add_observer(lambda _wc: frames.append(same_as_full()), 0.2)
    mover, at, R = scripted_grasp(wc)
    mover.move_to(at + [0.0, 0.0, 0.10], R, duration_s=1.0)
    mover.move_to(at + [-0.08, 0.12, 0.12], R, duration_s=1.0)
    assert len(frames) > 20
    table = mujoco.mj_name2id(wc.model, mujoco.mjtObj.mjOBJ_GEOM, "table")
    before = renderer.render(wc.data, cam_id)[0].copy()
    wc.model.geom_rgba[table] = [0.2, 0.6, 0.2, 1.0]
    wc.model.geom_matid[table] = -1
    after = renderer.render(wc.data, cam_id)[0]
    assert np.mean(np.any(after != before, axis=-1)) > 0.3  # the table fills much of the view
    same_as_full()
    wc.close()


@pytest.mark.parametrize("placement", ["default", "side", "low_oblique"])
def test_every_camera_placement_sees_the_whole_workspace_and_the_peg(placement: str) -> None:
    from tightfit.sim.workcell import CAMERA_PLACEMENTS, HOLE_REGION_M, PEG_REGION_M

    assert placement in CAMERA_PLACEMENTS
    wc = Workcell(WorkcellConfig(peg="pear", seed=1, camera=placement))
    K, T_cam_world = wc.camera.true_intrinsics, np.linalg.inv(wc.camera.true_T_world_cam)
    T_peg = wc.ground_truth().T_world_peg()
    table_z = T_peg[2, 3]
    for (x0, x1), (y0, y1) in (PEG_REGION_M, HOLE_REGION_M):
        for x, y, dz in ((x, y, dz) for x in (x0, x1) for y in (y0, y1) for dz in (0.0, 0.1)):
            p = T_cam_world @ [x, y, table_z + dz, 1.0]
            u, v = K.fx * p[0] / p[2] + K.cx, K.fy * p[1] / p[2] + K.cy
            assert 0.25 < p[2] < 1.2 and 10 < u < K.width - 10 and 10 < v < K.height - 10, (placement, x, y, dz)
    # the peg's top centre is what the camera sees there
    top = T_cam_world @ T_peg @ [0.0, 0.0, 0.07, 1.0]  # the top face's centre (a 70 mm peg)
    u, v = int(round(K.fx * top[0] / top[2] + K.cx)), int(round(K.fy * top[1] / top[2] + K.cy))
    _, depth = wc.camera.render_rgbd()
    assert abs(depth[v, u] - top[2]) < 0.01
    with pytest.raises(ValueError, match="camera placement"):
        Workcell(WorkcellConfig(camera="ceiling"))
    wc.close()
