"""The energy-based equilibrium model (tightfit.handmodel.equilibrium), also against the sim."""
from __future__ import annotations

import numpy as np
import pytest

from tightfit.geometry.profiles import PEG_PROFILES
from tightfit.handmodel.equilibrium import (HandModel, UnreachableTriangleError, _sides, first_contact_centres,
                                            grasp_model)
from tightfit.handmodel.geometry import ContactTriangleError, contact_triangle, rotation_log
from tightfit.robot import openhand as oh


@pytest.fixture(scope="module")
def grasp():
    w = np.array([0.04, 0.045, 0.05])
    return grasp_model(w), oh.grasp_command(w)


def test_equilibrium_keeps_the_triangle_and_the_limits(grasp):
    model, cmd = grasp
    eq = model.solve(cmd)
    np.testing.assert_allclose(contact_triangle(eq.centres), model.centre_triangle, atol=2e-5)
    np.testing.assert_allclose(contact_triangle(eq.contacts), model.triangle, atol=5e-5)
    assert np.all(eq.q[:, 0] >= oh.Q_P_RANGE_RAD[0]) and np.all(eq.q[:, 0] <= oh.Q_P_RANGE_RAD[1])
    assert np.all(eq.q[:, 1] >= oh.Q_D_RANGE_RAD[0]) and np.all(eq.q[:, 1] <= oh.Q_D_RANGE_RAD[1])
    # Squeezed past contact: every tendon pulls, below the motor's limit.
    assert np.all(eq.tension_nm > 0.05) and np.all(eq.tension_nm < oh.MOTOR_TORQUE_LIMIT_NM)
    assert not eq.slack.any()


def test_equilibrium_is_a_constrained_energy_minimum(grasp):
    model, cmd = grasp
    eq = model.solve(cmd)
    q = eq.q.ravel()
    # KKT: the energy gradient has no component along the constraint manifold.
    _, g = model._energy_grad(q, cmd)
    _, J = _sides(q)
    null = np.linalg.svd(J)[2][3:]  # tangent directions of the triangle constraint
    assert np.max(np.abs(null @ g)) < 1e-4 * np.linalg.norm(g) + 1e-7
    # Second order: nearby points on the manifold have more energy.
    for k in range(3):
        for s in (-1, 1):
            q2 = model.reach(q + 0.02 * s * null[k])
            assert model.energy(cmd, q2) >= eq.energy_j - 1e-9


def test_open_command_leaves_the_tendons_slack(grasp):
    model, _ = grasp
    eq = model.solve(np.zeros(3))
    assert eq.slack.all()
    assert eq.energy_j == pytest.approx(float(np.sum(oh.spring_energy(eq.q[:, 0], eq.q[:, 1]))))


@pytest.mark.parametrize("axis,k", [("x", 0), ("y", 1)])
def test_rotation_patterns_turn_the_object_frame_the_documented_way(grasp, axis, k):
    model, cmd = grasp
    eq0 = model.solve(cmd)
    for sign in (1.0, -1.0):
        eq = model.solve(oh.rotation_command(cmd, axis, sign * 0.05), eq0.q)
        w = rotation_log(eq0.X[:3, :3].T @ eq.X[:3, :3])
        assert sign * w[k] > np.radians(5.0)
        assert abs(w[k]) > 2 * abs(w[1 - k])


def test_unreachable_and_malformed_inputs_raise_named_errors(grasp):
    with pytest.raises(UnreachableTriangleError, match="cannot form"):
        HandModel([0.25, 0.25, 0.25])  # far wider than the fingers reach
    with pytest.raises(UnreachableTriangleError, match="cannot form"):
        HandModel([0.16, 0.16, 0.02])  # two pads 2 cm apart, the third 16 cm away
    with pytest.raises(UnreachableTriangleError):
        HandModel([0.001, 0.001, 0.001])  # the pad spheres would overlap
    with pytest.raises(ContactTriangleError):
        HandModel([0.02, 0.02, 0.05])  # not a triangle
    model, _ = grasp
    with pytest.raises(ValueError, match="finite"):
        model.solve([np.nan, 1.0, 1.0])
    with pytest.raises(ValueError):
        model.solve([1.0, 1.0])


def test_model_agrees_with_the_simulated_hand_on_one_grasp():
    from tightfit.handmodel.simrig import PEG_YAW_RAD, GraspSetup, HandRig

    rig = HandRig(GraspSetup(PEG_PROFILES["large_circle"], PEG_YAW_RAD["large_circle"]))
    cmd = rig.grasp_and_lift()
    assert rig.holding()
    tips = rig.fingertips_in_palm()
    eq = HandModel.from_centres(tips).solve(cmd)
    assert np.linalg.norm(eq.centres - tips, axis=1).max() < 3e-3


@pytest.mark.slow
def test_model_agrees_with_the_simulated_hand_on_24_grasps():
    from tightfit.handmodel.evaluate import equilibrium_vs_sim

    r = equilibrium_vs_sim()
    assert r["grasps"] >= 20
    assert r["max_fingertip_error_mm"] < 3.0
