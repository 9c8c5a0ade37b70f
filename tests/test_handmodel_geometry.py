"""Laws of the contact geometry (tightfit.handmodel.geometry)."""
from __future__ import annotations

import numpy as np
import pytest

from tightfit.handmodel.equilibrium import first_contact_centres
from tightfit.handmodel.geometry import (ContactTriangleError, centre_triangle, check_triangle, contact_points,
                                         contact_triangle, object_frame, object_velocity, rotation_log)
from tightfit.robot import openhand as oh


def _rot(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _random_points(rng):
    return rng.normal(size=(3, 3)) * 0.03


def test_symmetric_grasp_frame_is_the_palm_frame():
    X = object_frame(contact_points(first_contact_centres(0.04)))
    np.testing.assert_allclose(X[:3, :3], np.eye(3), atol=1e-9)
    assert X[2, 3] > 0.05  # origin in front of the palm
    np.testing.assert_allclose(X[:2, 3], 0.0, atol=1e-9)


def test_frame_is_orthonormal_right_handed_and_moves_with_the_points():
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = _random_points(rng)
        X = object_frame(p)
        R = X[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(X[:3, 3], p.mean(axis=0))
        # Equivariance: moving the points rigidly moves the frame the same way.
        Q, t = _rot(rng.normal(size=3), rng.uniform(0, np.pi)), rng.normal(size=3)
        X2 = object_frame(p @ Q.T + t)
        np.testing.assert_allclose(X2[:3, :3], Q @ R, atol=1e-10)
        np.testing.assert_allclose(X2[:3, 3], Q @ X[:3, 3] + t, atol=1e-12)
        # ... and leaves the contact triangle alone.
        np.testing.assert_allclose(contact_triangle(p @ Q.T + t), contact_triangle(p), atol=1e-12)


def test_contact_points_lie_one_radius_inward():
    c = first_contact_centres([0.03, 0.05, 0.04])
    p = contact_points(c)
    np.testing.assert_allclose(np.linalg.norm(p - c, axis=1), oh.FINGERTIP_RADIUS_M)
    assert np.all(contact_triangle(p) < contact_triangle(c))


def test_centre_triangle_inverts_the_contact_map():
    rng = np.random.default_rng(1)
    for _ in range(10):
        c = first_contact_centres(rng.uniform(0.02, 0.07, 3))
        T = contact_triangle(contact_points(c))
        np.testing.assert_allclose(centre_triangle(T), contact_triangle(c), atol=1e-9)


def test_rotation_log_and_object_velocity():
    rng = np.random.default_rng(2)
    for _ in range(20):
        w = rng.normal(size=3)
        w *= rng.uniform(0.0, 3.0) / np.linalg.norm(w)
        np.testing.assert_allclose(rotation_log(_rot(w, np.linalg.norm(w))), w, atol=1e-8)
    X0 = object_frame(_random_points(rng))
    w, v, dt = np.array([0.1, -0.2, 0.05]), np.array([0.01, 0.0, -0.02]), 0.1
    X1 = X0.copy()
    X1[:3, :3] = X0[:3, :3] @ _rot(w, np.linalg.norm(w) * dt)
    X1[:3, 3] = X0[:3, 3] + X0[:3, :3] @ v * dt
    np.testing.assert_allclose(object_velocity(X0, X1, dt), np.r_[v, w], atol=1e-9)


@pytest.mark.parametrize("bad", [[0.04, 0.04, 0.09], [0.04, np.nan, 0.04], [40.0, 40.0, 40.0], [0.04, 0.04],
                                 [0.0, 0.04, 0.04]])
def test_bad_triangles_are_refused(bad):
    with pytest.raises(ContactTriangleError):
        check_triangle(bad)


def test_degenerate_points_have_no_frame():
    with pytest.raises(ContactTriangleError):
        object_frame([[0, 0, 0], [0.01, 0, 0], [0.01, 0, 0]])


def test_model_modules_do_not_import_the_simulator():
    # The controller imports tightfit.handmodel: only the evaluation modules may see the sim.
    import ast
    import pathlib

    pkg = pathlib.Path(__file__).resolve().parents[1] / "src" / "tightfit" / "handmodel"
    for name in ("__init__", "geometry", "equilibrium", "policy", "datagen"):
        tree = ast.parse((pkg / f"{name}.py").read_text())
        mods = [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
        mods += [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        assert not [m for m in mods if m.startswith("tightfit.sim") or m == "mujoco"
                    or m.startswith("tightfit.handmodel.simrig") or m.startswith("tightfit.handmodel.evaluate")], name
