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
    wall = Box(T_world_box=_down([0.55, 0.17, 0.35]), half_size_m=np.array([0.12, 0.02, 0.12]))
    planner = JointPlanner(KIN, PlanningScene(boxes=[wall]))
    path = planner.plan(Q_READY, q_goal, time_limit_s=2.0)
    np.testing.assert_allclose(path[0], Q_READY, atol=1e-9)
    np.testing.assert_allclose(path[-1], q_goal, atol=1e-9)
    # Every way-point and the segments between them are valid in the planner's scene.
    fine = np.concatenate([np.linspace(a, b, 10) for a, b in zip(path[:-1], path[1:])])
    assert all(planner.is_valid(q) for q in fine)
    assert planner.last_planning_time_s > 0  # measured; speed targets live in benchmarks


def test_goal_in_collision_is_refused() -> None:
    low = KIN.ik(_down([0.5, 0.0, 0.05]), q_init=Q_READY)
    with pytest.raises(PlanningError, match="goal"):
        JointPlanner(KIN).plan(Q_READY, low)


def test_unreachable_pose_raises_ik_error() -> None:
    from tightfit.robot.wam import IKError

    with pytest.raises(IKError):
        JointPlanner(KIN).plan_to_pose(Q_READY, _down([1.6, 0.0, 0.3]))
