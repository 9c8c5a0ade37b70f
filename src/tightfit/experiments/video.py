"""Writing side-by-side videos of a trial (MP4 through imageio-ffmpeg, GIF as a fallback)."""
from __future__ import annotations

import pathlib

import imageio.v2 as imageio
import numpy as np
from numpy.typing import NDArray


def side_by_side(*images: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Concatenate RGB images horizontally, padding shorter ones with black at the bottom."""
    h = max(im.shape[0] for im in images)
    padded = [np.pad(im, ((0, h - im.shape[0]), (0, 0), (0, 0))) for im in images]
    return np.concatenate(padded, axis=1)


class VideoWriter:
    """Collects frames and writes them to .mp4 (H.264) or .gif, chosen by the file suffix."""

    def __init__(self, path: str | pathlib.Path, fps: float = 15.0):
        self.path = pathlib.Path(path)
        if self.path.suffix.lower() not in (".mp4", ".gif"):
            raise ValueError(f"video path must end in .mp4 or .gif, got {self.path.name!r}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fps = fps
        if self.path.suffix.lower() == ".mp4":
            self._writer = imageio.get_writer(self.path, fps=fps, codec="libx264", quality=7,
                                              macro_block_size=8, ffmpeg_log_level="error")
        else:
            self._writer = imageio.get_writer(self.path, mode="I", duration=1.0 / fps)
        self.n_frames = 0

    def add(self, frame: NDArray[np.uint8]) -> None:
        self._writer.append_data(np.ascontiguousarray(frame))
        self.n_frames += 1

    def close(self) -> None:
        self._writer.close()

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
