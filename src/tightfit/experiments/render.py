"""Trial videos: the workcell camera beside a second view."""
from __future__ import annotations

import numpy as np

from tightfit.experiments.video import VideoWriter, side_by_side
from tightfit.sim.workcell import Workcell

VIEW_SIZE = (480, 360)
VIDEO_FPS = 10.0


def _resize(img, size):
    w, h = size
    ys = (np.arange(h) * img.shape[0] / h).astype(int)
    xs = (np.arange(w) * img.shape[1] / w).astype(int)
    return img[ys][:, xs]


def attach_video(wc: Workcell, path, fps: float = VIDEO_FPS) -> VideoWriter:
    writer = VideoWriter(path, fps=fps)

    def record(w: Workcell) -> None:
        writer.add(side_by_side(_resize(w.camera.latest_frame().rgb, VIEW_SIZE), w.render_view("overview", *VIEW_SIZE)))

    wc.add_observer(record, 1.0 / fps)
    return writer
