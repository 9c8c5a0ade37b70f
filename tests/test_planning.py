"""Motion planning on the controller's own picture of the scene."""
from __future__ import annotations

import numpy as np
import pytest

from tightfit.control.planning import Box, JointPlanner, PlanningError, PlanningScene
from tightfit.robot.wam import WamKinematics, WamParams

KIN = WamKinematics(WamParams.nominal())


def _down(p, yaw=np.pi):
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = p
    return T


Q_READY = KIN.ik(_down([0.5, 0.0, 0.4]), q_init=np.array([0.0, 0.6, 0.0, 2.0, 0.0, 0.5, 0.0]))


def test_table_and_boxes_make_states_invalid() -> None:
    planner = JointPlanner(KIN, PlanningScene(table_z_m=0.0))
    assert planner.is_valid(Q_READY)
    low = KIN.ik(_down([0.5, 0.0, 0.05]), q_init=Q_READY)  # hand would be in the table
    assert not planner.is_valid(low)
    box = Box(T_world_box=_down([0.5, 0.0, 0.40]), half_size_m=np.array([0.05, 0.05, 0.05]))
    assert not JointPlanner(KIN, PlanningScene(boxes=[box])).is_valid(Q_READY)


def test_plan_around_a_wall_is_collision_free_and_timed() -> None:
    q_goal = KIN.ik(_down([0.5, 0.35, 0.4]), q_init=Q_READY)
    # Too tall to lift the hand over within LIFT_OVER_HEIGHTS_M: RRTConnect searches.
    wall = Box(T_world_box=_down([0.55, 0.17, 0.35]), half_size_m=np.array([0.12, 0.02, 0.12]))
    planner = JointPlanner(KIN, PlanningScene(boxes=[wall]))
    path = planner.plan(Q_READY, q_goal, time_limit_s=2.0)
    np.testing.assert_allclose(path[0], Q_READY, atol=1e-9)
    np.testing.assert_allclose(path[-1], q_goal, atol=1e-9)
    # Every way-point and the segments between them are valid in the planner's scene.
    fine = np.concatenate([np.linspace(a, b, 10) for a, b in zip(path[:-1], path[1:])])
    assert all(planner.is_valid(q) for q in fine)
    assert planner.last_planning_time_s > 0  # measured; speed targets live in benchmarks


def test_a_low_block_between_the_ends_is_cleared_by_going_up_across_and_down() -> None:
    q_goal = KIN.ik(_down([0.5, 0.35, 0.4]), q_init=Q_READY)
    block = Box(T_world_box=_down([0.55, 0.17, 0.20]), half_size_m=np.array([0.12, 0.02, 0.12]))
    planner = JointPlanner(KIN, PlanningScene(boxes=[block]))
    assert not planner.is_valid(0.5 * (Q_READY + q_goal))  # the straight move would hit it
    path = planner.plan(Q_READY, q_goal)
    np.testing.assert_array_equal(path, planner.plan(Q_READY, q_goal))  # no sampling: repeats
    np.testing.assert_allclose(path[[0, -1]], [Q_READY, q_goal], atol=1e-9)
    fine = np.concatenate([np.linspace(a, b, 10) for a, b in zip(path[:-1], path[1:])])
    assert all(planner.is_valid(q) for q in fine)
    heights = np.array([KIN.fk(q)[2, 3] for q in path])
    # Up from 0.40 m to the first height in LIFT_OVER_HEIGHTS_M that clears (0.05 m does not).
    assert heights.max() == pytest.approx(0.50, abs=1e-3)
    assert np.all(np.diff(heights[: len(path) // 3]) > 0)  # the first of three legs only rises


def test_goal_in_collision_is_refused() -> None:
    low = KIN.ik(_down([0.5, 0.0, 0.05]), q_init=Q_READY)
    with pytest.raises(PlanningError, match="goal"):
        JointPlanner(KIN).plan(Q_READY, low)


def test_unreachable_pose_raises_ik_error() -> None:
    from tightfit.robot.wam import IKError

    with pytest.raises(IKError):
        JointPlanner(KIN).plan_to_pose(Q_READY, _down([1.6, 0.0, 0.3]))


class _ReachesOnlyOneYaw:
    """A Cartesian arm whose wrist reaches the goal only with its x axis along one direction."""

    def __init__(self, x_dir):
        self.x_dir, self.calls = np.asarray(x_dir, dtype=float), []

    def plan_to(self, T):
        from tightfit.robot.wam import IKError

        self.calls.append(T.copy())
        if T[:3, 0] @ self.x_dir < 0.999:
            raise IKError("IK target not reached", residual_mm=5.0, residual_mrad=190.0)
        return 0.01


@pytest.mark.parametrize("symmetry, x_dir, reachable", [(100, [0.0, 1.0, 0.0], True),   # circle: 90 deg
                                                        (3, [-0.5, np.sqrt(3) / 2, 0.0], True),  # 120 deg
                                                        (3, [0.0, 1.0, 0.0], False)])  # no symmetry gives it
def test_move_above_the_hole_turns_about_its_axis_by_a_symmetry_when_the_wrist_cannot_reach(symmetry, x_dir,
                                                                                           reachable):
    from tightfit.control.phases.approach import plan_above_hole as _plan_above_hole
    from tightfit.robot.wam import IKError

    T_hole = np.eye(4)
    T_hole[:3, 3] = [0.5, 0.1, 0.0]
    goal = np.eye(4)
    goal[:3, 3] = [0.52, 0.1, 0.3]  # 2 cm off the axis (the edge target), 30 cm up
    arm = _ReachesOnlyOneYaw(x_dir)
    if not reachable:
        with pytest.raises(IKError):
            _plan_above_hole(arm, goal, T_hole, symmetry)
        assert len(arm.calls) == symmetry  # each symmetric turn once (a higher goal cannot help)
        return
    _plan_above_hole(arm, goal, T_hole, symmetry)
    T = arm.calls[-1]
    # The same approach turned about the hole's axis: same height, same distance from the axis.
    assert T[2, 3] == pytest.approx(0.3)
    assert np.linalg.norm(T[:2, 3] - T_hole[:2, 3]) == pytest.approx(0.02)
    d = (T[:2, 3] - T_hole[:2, 3]) / 0.02
    assert d @ np.asarray(x_dir)[:2] == pytest.approx(1.0)  # the edge offset turned with the wrist


def test_link_spheres_cover_each_link_end_to_end_at_most_a_radius_apart():
    from tightfit.control.planning import LINK_SPHERE_RADIUS_M, _link_spheres

    kin = KIN
    rng = np.random.default_rng(3)
    for _ in range(20):
        frames = kin.frames(rng.uniform(kin.lower, kin.upper))
        centres, radii = _link_spheres(frames)
        assert np.all(radii == LINK_SPHERE_RADIUS_M)
        origins = [f[:3, 3] for f in frames]
        k = 0
        for a, b in zip(origins[2:-1], origins[3:]):  # upper arm, forearm, wrist
            n = max(1, int(np.ceil(np.linalg.norm(b - a) / LINK_SPHERE_RADIUS_M)))
            link = centres[k:k + n + 1]
            k += n + 1
            assert np.allclose(link[0], a) and np.allclose(link[-1], b)
            steps = np.linalg.norm(np.diff(link, axis=0), axis=1)
            assert np.all(steps <= LINK_SPHERE_RADIUS_M + 1e-12)
            assert np.allclose(np.cross(link - a, b - a), 0.0, atol=1e-12)  # on the segment
        assert k == len(centres)
