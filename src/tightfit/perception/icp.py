"""Depth-only ICP tracker (Open3D point-to-plane): the peer baseline.

Each frame the model is rendered at the previous pose (so only its visible surface takes part);
the observed points near the object are registered onto that surface. The object is lost when
too few observed points fit it (fitness) or the depth image no longer agrees with the model.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tightfit.perception.models import ObjectModel
from tightfit.perception.pointcloud import backproject, backproject_crop, to_o3d, transform
from tightfit.perception.render import CropWindow, PriorRenderer, crop_observed, crop_window_for
from tightfit.perception.se3 import inv
from tightfit.perception.tracker import Tracker, depth_agreement
from tightfit.robot.interfaces import Camera, Clock, RGBDFrame

ICP_MAX_CORRESPONDENCE_M = 0.01
ICP_ITERATIONS = 20
MIN_FITNESS = 0.3
MIN_AGREEMENT = 0.3


class ICPTracker(Tracker):
    """Frame-to-model point-to-plane ICP on depth alone."""

    def __init__(self, camera: Camera, clock: Clock, models: list[ObjectModel], render_px: int = 96,
                 stride: int = 2) -> None:
        super().__init__(camera, clock, models)
        self.renderer = PriorRenderer(models, crop_px=render_px)
        self.stride = stride

    def _track(self, frame: RGBDFrame, T_cam_prev: dict[str, NDArray]) -> dict:
        import open3d as o3d

        K = self.camera.intrinsics
        out = {}
        for name, T_prev in T_cam_prev.items():
            m = self.models[name]
            try:
                win = crop_window_for(T_prev, m, K)
            except ValueError:
                out[name] = (T_prev, 0.0, False)
                continue
            if not (0 <= win.u < K.width and 0 <= win.v < K.height):
                out[name] = (T_prev, 0.0, False)
                continue
            _, d_model, _ = self.renderer.render(name, T_prev, K, win)
            model_pts = backproject_crop(d_model, win, K)
            half = win.side_px / 2
            obs = backproject(frame.depth_m, K, self.stride,
                              (win.u - half, win.v - half, win.u + half + 1, win.v + half + 1))
            c = transform(T_prev, m.centre[None])[0]
            obs = obs[np.linalg.norm(obs - c, axis=1) < m.radius_m + 0.02] if len(obs) else obs
            if len(model_pts) < 30 or len(obs) < 30:
                out[name] = (T_prev, 0.0, False)
                continue
            target = to_o3d(model_pts)
            target.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(12))
            target.orient_normals_towards_camera_location(np.zeros(3))
            source = to_o3d(obs)
            loss = o3d.pipelines.registration.TukeyLoss(k=0.005)
            reg = o3d.pipelines.registration.registration_icp(
                source, target, ICP_MAX_CORRESPONDENCE_M, np.eye(4),
                o3d.pipelines.registration.TransformationEstimationPointToPlane(loss),
                o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=ICP_ITERATIONS))
            # reg maps observed points onto the model at T_prev: the object moved by its inverse.
            T_new = inv(np.asarray(reg.transformation)) @ T_prev
            _, d_new, _ = self.renderer.render(name, T_new, K, win)
            _, d_obs = crop_observed(frame.rgb, frame.depth_m, _same_res(win))
            agree, _ = depth_agreement(_resize_nearest(d_new, d_obs.shape[0]), d_obs)
            ok = reg.fitness >= MIN_FITNESS and agree >= MIN_AGREEMENT
            out[name] = (T_new, float(agree), bool(ok))
        return out


def _same_res(win: CropWindow) -> CropWindow:
    return win


def _resize_nearest(img: NDArray, n: int) -> NDArray:
    if img.shape[0] == n:
        return img
    idx = (np.arange(n) * img.shape[0] / n).astype(int)
    return img[np.ix_(idx, idx)]
