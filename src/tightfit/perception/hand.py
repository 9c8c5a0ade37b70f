"""Where the open hand really is, seen by the camera.

The controller commands the flange through the arm's nominal model, and the encoders through
that model say where it went; both miss the real hand: the compliant arm settles off its
setpoint, and the model's own error moves the hand further (ground truth at the first close,
learned rectangle seed 8: the flange 11 mm from where the encoders put it, and the peg's axis
11.5 mm from the palm's). A grasp that far off-centre pushes a peg over or holds it tilted.
The open hand is a rigid body of known shape (`tightfit.robot.openhand`: the palm, the knuckle
blocks, the straight fingers at their open stops), so its pose can be fitted to the depth image
with the same ICP that tracks the objects, starting from where the encoders put it.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tightfit.perception.icp import icp_step
from tightfit.perception.models import ObjectModel, box_mesh, merge_meshes
from tightfit.perception.render import PriorRenderer
from tightfit.robot import openhand as oh
from tightfit.robot.interfaces import Camera

HAND_MODEL_NAME = "open_hand"
# choice: ICP steps per fit. From 20 mm off, a captured frame converged in 2-3 steps (scratch
# study, rectangle seed 8 at the pre-grasp pose); more only repeat the answer.
LOCATE_ITERATIONS = 4


def capsule_mesh(length_m: float, radius_m: float, n_lon: int = 12, n_lat: int = 6) -> tuple[NDArray, NDArray]:
    """Vertices and outward faces of a capsule along z, centred on its axis' midpoint: a
    latitude-longitude sphere cut at its equator, the halves moved apart by length_m."""
    h = length_m / 2
    verts: list[list[float]] = [[0.0, 0.0, h + radius_m]]
    rings = []
    for th in np.linspace(0.0, np.pi, 2 * n_lat + 1)[1:-1]:
        for z_shift in ((h,) if th < np.pi / 2 - 1e-9 else (-h,) if th > np.pi / 2 + 1e-9 else (h, -h)):
            rings.append(list(range(len(verts), len(verts) + n_lon)))
            verts += [[radius_m * np.sin(th) * np.cos(ph), radius_m * np.sin(th) * np.sin(ph),
                       radius_m * np.cos(th) + z_shift] for ph in 2 * np.pi * np.arange(n_lon) / n_lon]
    verts.append([0.0, 0.0, -h - radius_m])
    bottom = len(verts) - 1
    faces = [[0, rings[0][j], rings[0][(j + 1) % n_lon]] for j in range(n_lon)]
    for a, b in zip(rings, rings[1:]):
        for j in range(n_lon):
            k = (j + 1) % n_lon
            faces += [[a[j], b[j], b[k]], [a[j], b[k], a[k]]]
    faces += [[bottom, rings[-1][(j + 1) % n_lon], rings[-1][j]] for j in range(n_lon)]
    return np.array(verts, dtype=float), np.array(faces, dtype=np.int64)


def _capsule_between(a: NDArray, b: NDArray, radius_m: float) -> tuple[NDArray, NDArray]:
    length = float(np.linalg.norm(b - a))
    v, f = capsule_mesh(length, radius_m)
    z = (b - a) / length
    x = np.cross(z, [0.0, 0.0, 1.0]) if abs(z[2]) < 0.99 else np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z])
    return v @ R.T + (a + b) / 2, f


def open_hand_model() -> ObjectModel:
    """The open hand's surface in the flange frame (metres): the palm box, the knuckle blocks and
    each finger's two links straight at the open stops, as `tightfit.sim.hand` builds them."""
    palm_z = np.array([0.0, 0.0, oh.PALM_THICKNESS_M])  # the palm frame's origin, flange frame
    parts = [box_mesh(np.array([*oh.PALM_HALF_SIZE_M, oh.PALM_THICKNESS_M / 2]), palm_z / 2)]
    for i in range(oh.N_FINGERS):
        base, R = oh.finger_frame(i)
        parts.append(box_mesh(np.array([0.008, 0.011, oh.KNUCKLE_HEIGHT_M / 2]),
                              np.array([base[0], base[1], oh.KNUCKLE_HEIGHT_M / 2]) + palm_z, R))
        knuckle, tip = base + palm_z, oh.fingertip_position(i, 0.0, 0.0) + palm_z
        joint = oh.distal_joint_position(i, 0.0) + palm_z
        parts += [_capsule_between(knuckle, joint, oh.PROXIMAL_LINK_RADIUS_M),
                  _capsule_between(joint, tip, oh.DISTAL_LINK_RADIUS_M),
                  _capsule_between(tip - 1e-4 * (tip - joint), tip, oh.FINGERTIP_RADIUS_M)]  # the pad
    v, f = merge_meshes(parts)
    return ObjectModel(HAND_MODEL_NAME, v, f, rgba=(0.3, 0.3, 0.3, 1.0))


class HandLocator:
    """Fits the open hand's pose to the camera's newest depth frame.

    models: the tracked objects (a peg between the open fingers): their pixels, where
    `locate`'s `others` puts them, are left out of the fit."""

    def __init__(self, camera: Camera, models: list[ObjectModel] = ()) -> None:
        self.camera = camera
        self.model = open_hand_model()
        self.renderer = PriorRenderer([self.model, *models])

    def locate(self, T_world_flange_seen: NDArray, others: dict[str, NDArray] | None = None
               ) -> tuple[NDArray[np.float64], float]:
        """(the hand's flange pose in the world, the depth agreement of the hand rendered there:
        the fraction of its seen pixels within 6 mm), from ICP started at T_world_flange_seen.
        others: world poses of the objects given at construction."""
        K = self.camera.intrinsics
        T_world_cam = self.camera.T_world_cam
        T_cam_world = np.linalg.inv(T_world_cam)
        frame = self.camera.latest_frame()
        beside = [(name, T_cam_world @ T) for name, T in (others or {}).items()]
        T = T_cam_world @ T_world_flange_seen
        agree = 0.0
        for _ in range(LOCATE_ITERATIONS):
            T, _, agree = icp_step(self.renderer, self.model, T, frame, K, others=beside)
        return T_world_cam @ T, float(agree)

    def close(self) -> None:
        self.renderer.close()


__all__ = ["HandLocator", "open_hand_model", "capsule_mesh"]
