"""Trial videos: the workcell camera with the tracked poses drawn over it, beside a second view."""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tightfit.experiments.video import VideoWriter, side_by_side
from tightfit.sim.workcell import Workcell

VIEW_SIZE = (480, 360)
VIDEO_FPS = 10.0
TRACKED_RGB = (40, 230, 90)
LOST_RGB = (240, 40, 40)


def _resize(img, size):
    w, h = size
    ys = (np.arange(h) * img.shape[0] / h).astype(int)
    xs = (np.arange(w) * img.shape[1] / w).astype(int)
    return img[ys][:, xs]


def _mesh_edges(faces: NDArray[np.int64]) -> NDArray[np.int64]:
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def draw_wireframe(img: NDArray[np.uint8], vertices: NDArray, edges: NDArray, T_cam_obj: NDArray,
                   K: NDArray, rgb) -> None:
    """Project a mesh's edges into an OpenCV-convention camera image, in place."""
    p = vertices @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
    if np.any(p[:, 2] <= 0.05):
        return
    uv = (p @ K.T)[:, :2] / p[:, 2:3]
    h, w = img.shape[:2]
    t = np.linspace(0.0, 1.0, 24)[:, None]
    for a, b in edges:
        pts = np.round(uv[a] + t * (uv[b] - uv[a])).astype(int)
        ok = (pts[:, 0] >= 0) & (pts[:, 0] < w) & (pts[:, 1] >= 0) & (pts[:, 1] < h)
        img[pts[ok, 1], pts[ok, 0]] = rgb


def attach_video(wc: Workcell, path, tracker=None, fps: float = VIDEO_FPS) -> VideoWriter:
    """Record the trial: tracked model outlines (green, red when lost) on the workcell camera."""
    writer = VideoWriter(path, fps=fps)
    cam = wc.camera
    K = cam.intrinsics.K
    T_cam_world = np.linalg.inv(cam.T_world_cam)
    edges = {}

    def record(w: Workcell) -> None:
        # The tracker's own frame where it has one (at most a tick old): a frame is rendered on its
        # first request, and asking first would move the instant its image shows.
        frame = cam.last_rendered_frame()
        if frame is None or w.clock.now() - frame.time_s > 2.0 / cam.frame_rate_hz:
            frame = cam.latest_frame()  # nobody else renders (the oracle): render one
        img = np.array(frame.rgb)
        if tracker is not None and hasattr(tracker, "current_poses"):
            for name, pose in tracker.current_poses().items():
                model = tracker.models[name]
                if name not in edges:
                    edges[name] = _mesh_edges(np.asarray(model.faces))
                draw_wireframe(img, np.asarray(model.vertices), edges[name], T_cam_world @ pose.T_world_obj, K,
                               LOST_RGB if pose.lost else TRACKED_RGB)
        writer.add(side_by_side(_resize(img, VIEW_SIZE), w.render_view("overview", *VIEW_SIZE)))

    wc.add_observer(record, 1.0 / fps)
    return writer
