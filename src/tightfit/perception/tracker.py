"""The tracker interface: world-frame object poses with a confidence, at the camera's rate.

A tracker reads frames from a calibrated Camera and time from the Clock. `update()` processes
the newest frame if it has not seen it yet (so calling it every 1/30 s of clock time, or
`spin()`, tracks at the camera's 30 Hz); `get_poses()` catches up and returns the poses.
An object whose evidence no longer fits its model is reported `lost` (its pose is then the
last trusted one and must not be used) until `reinitialize` gives it a new start.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tightfit.perception.models import ObjectModel, PerceptionError
from tightfit.perception.se3 import inv, make_T, so3_exp, so3_log
from tightfit.robot.interfaces import Camera, Clock, RGBDFrame


@dataclass(frozen=True)
class ObjectPose:
    """One object's tracked state at frame time time_s."""

    name: str
    T_world_obj: NDArray[np.float64]  # 4x4; when lost: the last trusted pose, do not act on it
    confidence: float  # 0..1, the fraction of the rendered model that the depth image confirms
    lost: bool
    time_s: float


@dataclass
class _TrackState:
    T_cam_obj: NDArray[np.float64]
    confidence: float = 1.0
    lost: bool = False
    bad_frames: int = 0
    weak_frames: int = 0  # consecutive carried frames judged good, confidence under weak_below
    static_samples: int = 0  # a static object's refinements averaged so far (see Tracker.static_window)
    time_s: float = -1.0
    velocity_m_s: NDArray[np.float64] | None = None  # camera frame, of the object's origin
    carrier: object = None  # callable -> world pose of what holds the object (see Tracker.carry)
    T_world_carrier: NDArray[np.float64] | None = None  # its pose at the last processed frame


class Tracker(ABC):
    """Base class: frame scheduling, world/camera frames, lost state and re-initialisation."""

    def __init__(self, camera: Camera, clock: Clock, models: list[ObjectModel],
                 static: tuple[str, ...] = (), static_window: int | None = None) -> None:
        """static: objects known to stay where they are (a hole fixed to the table): refined every
        static_every-th frame, each estimate only nudging their pose (static_gain), so a peg
        working in the hole beside them, or a hand over them, cannot drag them along. A static
        object is never reported lost: where its evidence is bad it is hidden, and it keeps its pose.
        static_window (an option, off by default): a static object's pose is instead the running
        mean of its refinements, then of about the last static_window. The initial estimate is not
        one of them: another estimator, with a bias of its own (the rectangle's hole 0.8 mm off)."""
        if not models:
            raise PerceptionError("a tracker needs at least one object model")
        unknown = set(static) - {m.name for m in models}
        if unknown:
            raise PerceptionError(f"static objects {sorted(unknown)} are not among the tracked models")
        self.static = frozenset(static)
        if static_window is not None and static_window < 1:
            raise ValueError(f"static_window must be None or at least 1 refinement, got {static_window}")
        self.static_window = static_window
        self.camera = camera
        self.clock = clock
        self.models = {m.name: m for m in models}
        self.T_world_cam = np.asarray(camera.T_world_cam, dtype=float)
        self._T_cam_world = inv(self.T_world_cam)
        self._state: dict[str, _TrackState] = {}
        self._last_frame_time_s: float | None = None
        self.frames_processed = 0

    @property
    def object_names(self) -> list[str]:
        return list(self.models)

    # --- initialisation -------------------------------------------------------------------
    def initialize(self, T_world_objs: dict[str, NDArray]) -> None:
        """Start (or restart) tracking from given world poses (e.g. the initial pose estimate)."""
        for name, T in T_world_objs.items():
            if name not in self.models:
                raise PerceptionError(f"unknown object {name!r}; tracking {self.object_names}")
            T = np.asarray(T, dtype=float)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise PerceptionError(f"initial pose of {name!r} must be a finite 4x4 matrix")
            self._state[name] = _TrackState(T_cam_obj=self._T_cam_world @ T)
        self._on_initialized(list(T_world_objs))

    def reinitialize(self, names: list[str] | None = None, estimator=None,
                     near: dict[str, tuple] | None = None) -> dict[str, bool]:
        """Re-detect objects (default: the lost ones) with an InitialPoseEstimator on a new frame;
        near: per name, (world point, radius m) it must lie within (InitialPoseEstimator.estimate).

        Returns, per object, whether it was found again.
        """
        from tightfit.perception.init_pose import InitialPoseEstimator

        names = names or [n for n, s in self._state.items() if s.lost]
        if not names:
            return {}
        estimator = estimator or InitialPoseEstimator([self.models[n] for n in names])
        found = estimator.estimate(self.camera.latest_frame(), self.camera.intrinsics, self.T_world_cam, near=near)
        ok = {n: (n in found and found[n].success) for n in names}
        self.initialize({n: found[n].T_world_obj for n in names if ok[n]})
        return ok

    def carry(self, name: str, T_world_carrier=None) -> None:
        """Say that `name` is now held by something whose world pose the caller knows (the hand:
        the arm's encoders through its nominal model): each frame starts from the last pose moved
        by the carrier's motion since then. Directions the image does not fix (a round peg's
        slide along its axis under the palm) then follow the hand. None: it is free again."""
        if name not in self._state:
            raise PerceptionError(f"{name!r} is not being tracked; tracking {list(self._state)}")
        s = self._state[name]
        s.carrier = T_world_carrier
        s.T_world_carrier = None if T_world_carrier is None else np.asarray(T_world_carrier(), dtype=float)

    def is_carried(self, name: str) -> bool:
        s = self._state.get(name)
        return s is not None and s.carrier is not None

    def _on_initialized(self, names: list[str]) -> None:
        """Hook for subclasses (e.g. to reset per-object caches)."""

    def _found_turned(self, name: str) -> bool:
        """Hook for subclasses: a carried object about to be lost for weak evidence (weak_below)
        may have been turned about its own axis faster than the tracker follows; True if the
        subclass found that turn on the newest frame and took it (the object is then kept)."""
        return False

    # --- running on the clock ------------------------------------------------------------
    def update(self) -> bool:
        """Process the newest camera frame if it is new; True if one was processed."""
        if not self._state:
            raise PerceptionError("tracker not initialised: call initialize() or reinitialize() first")
        frame = self._latest_frame()
        if self._last_frame_time_s is not None and frame.time_s <= self._last_frame_time_s:
            return False
        self._last_frame_time_s = frame.time_s
        self._process(frame)
        self.frames_processed += 1
        return True

    def _latest_frame(self) -> RGBDFrame:
        """The newest camera frame (a tracker that needs no image may skip rendering it)."""
        return self.camera.latest_frame()

    def spin(self, duration_s: float) -> None:
        """Let duration_s of clock time pass, tracking every camera frame on the way."""
        period = 1.0 / float(self.camera.frame_rate_hz)
        end = self.clock.now() + duration_s
        while self.clock.now() < end - 1e-9:
            t = self.clock.now()
            self.clock.sleep(min(period, end - t))
            if self.clock.now() <= t:
                # A clock that steps in ticks (the workcell's physics) cannot sleep a rounding
                # sliver: spin(5 / 30) used to loop there for ever.
                break
            self.update()

    def get_poses(self) -> dict[str, ObjectPose]:
        """World-frame poses of every tracked object for the newest frame."""
        self.update()
        return self.current_poses()

    def current_poses(self) -> dict[str, ObjectPose]:
        """The poses as they stand, without processing a new frame (for videos and logs: looking
        must not change what the tracker does)."""
        out = {}
        for name, s in self._state.items():
            out[name] = ObjectPose(name=name, T_world_obj=self.T_world_cam @ s.T_cam_obj,
                                   confidence=float(s.confidence), lost=bool(s.lost), time_s=s.time_s)
        return out

    def _process(self, frame: RGBDFrame) -> None:
        # Static objects are refined on every static_every-th frame only (their pose holds
        # between): it halves the work of a peg-and-hole tracker.
        refine_static = self.frames_processed % self.static_every == 0
        active = [n for n, s in self._state.items() if not s.lost and (refine_static or n not in self.static)]
        if not active:
            return
        carried = {}
        for n in active:
            s = self._state[n]
            if s.carrier is not None:
                F = np.asarray(s.carrier(), dtype=float)
                carried[n] = self._T_cam_world @ F @ inv(s.T_world_carrier) @ self.T_world_cam @ s.T_cam_obj
                s.T_world_carrier = F
        results = self._track(frame, {n: carried[n] if n in carried else self._predict(self._state[n], frame.time_s)
                                      for n in active})
        for name, (T_cam_obj, confidence, ok) in results.items():
            s = self._state[name]
            dt = frame.time_s - s.time_s
            s.time_s = frame.time_s
            s.confidence = confidence
            if ok and name in self.static:
                gain = self.static_gain
                if self.static_window is not None:
                    s.static_samples += 1
                    gain = max(1.0 / self.static_window, 1.0 / s.static_samples)
                T_cam_obj = _blend(s.T_cam_obj, T_cam_obj, gain)
            if ok:
                if 0.0 < dt < 0.2:  # consecutive good frames: update the motion estimate
                    s.velocity_m_s = (T_cam_obj[:3, 3] - s.T_cam_obj[:3, 3]) / dt
                else:
                    s.velocity_m_s = None
                s.T_cam_obj = T_cam_obj
                s.bad_frames = 0
                # A carried object is lost too where its evidence stays weak, though never bad,
                # for a while: a pose stuck behind or beside the real one still agrees with some
                # of its pixels. Only carried: closing fingers hide most of a peg on the table,
                # and the grasp looks for it afresh on the table anyway.
                weak = self.weak_below is not None and confidence < self.weak_below and s.carrier is not None
                s.weak_frames = s.weak_frames + 1 if weak else 0
                if s.weak_frames >= self.weak_lost_after_frames:
                    if self._found_turned(name):
                        s.weak_frames = 0
                    else:
                        s.lost = True
            else:
                # Keep the last trusted pose (a carried one moves with its carrier); a few bad
                # frames in a row (occlusion) mean lost.
                if name in carried:
                    s.T_cam_obj = carried[name]
                s.bad_frames += 1
                # A static object cannot have gone anywhere: bad evidence means it is hidden (the
                # hand over the hole), so it keeps its pose instead of being reported lost.
                if s.bad_frames >= self.lost_after_frames and name not in self.static:
                    s.lost = True

    static_gain = 0.15  # choice: a static object's pose averages its last ~7 refinements (1.2 s)
    # static_window=100 (the running mean, then of the last ~100 refinements, 17 s): a rectangle's
    # hole seen along its long side wanders +-0.6 mm along it from one refinement to the next, and
    # averaging the last ~7 left it 0.195 mm off on the mean, the window 0.060 (tracker benchmark
    # sequence). Off by default: in the insertion benchmark it cost trials (52/60 against 58/60;
    # docs/experiments/2026-12-20-static-window.md).
    static_every = 5  # choice: refine static objects at 6 Hz
    lost_after_frames = 3  # choice: 0.1 s of consecutive bad evidence
    # Off (None) in the base: a carried object (see carry) whose confidence stays under
    # weak_below for weak_lost_after_frames frames in a row is lost (LearnedTracker sets it).
    weak_below: float | None = None
    weak_lost_after_frames = 20  # choice: 0.67 s (see LearnedTracker.weak_below)
    # choice: fraction of the last frame-to-frame translation carried into the next frame's
    # starting pose (a damped constant-velocity prior): a carried peg moves up to ~2 mm a frame
    # and a tracker that starts each frame where the object was lags behind a fast lift.
    motion_prior = 0.7

    def _predict(self, s: _TrackState, time_s: float) -> NDArray[np.float64]:
        """The starting pose for this frame: the last one, moved on by the damped velocity."""
        if s.velocity_m_s is None or s.bad_frames or not 0.0 < time_s - s.time_s < 0.2:
            return s.T_cam_obj
        T = s.T_cam_obj.copy()
        T[:3, 3] += self.motion_prior * s.velocity_m_s * (time_s - s.time_s)
        return T

    @abstractmethod
    def _track(self, frame: RGBDFrame, T_cam_prev: dict[str, NDArray]) -> dict[str, tuple[NDArray, float, bool]]:
        """New camera-frame pose, confidence and "evidence is good" for each active object."""


def _blend(T_old: NDArray, T_new: NDArray, gain: float) -> NDArray[np.float64]:
    """T_old moved the fraction gain of the way to T_new (rotation along the geodesic)."""
    R = T_old[:3, :3] @ so3_exp(gain * so3_log(T_old[:3, :3].T @ T_new[:3, :3]))
    return make_T(R, T_old[:3, 3] + gain * (T_new[:3, 3] - T_old[:3, 3]))


def _occluded(rendered_depth: NDArray, observed_depth: NDArray, tol_m: float) -> NDArray[np.bool_]:
    """Model pixels with an observed surface more than tol_m in front of them (an occluder)."""
    return (rendered_depth > 0) & (observed_depth > 0) & (observed_depth - rendered_depth < -tol_m)


def depth_agreement(rendered_depth: NDArray, observed_depth: NDArray, tol_m: float = 0.006) -> tuple[float, float]:
    """(inlier fraction, coverage) of a rendered model crop against the observed depth crop.

    inlier fraction: of the model's pixels with an observed depth, how many lie within tol_m;
    observed surfaces in front of the model (occluders, e.g. fingers) are not counted against it.
    coverage: the fraction of model pixels that have any observed depth at all.
    """
    model = rendered_depth > 0
    n_model = int(model.sum())
    if n_model == 0:
        return 0.0, 0.0
    obs = model & (observed_depth > 0)
    diff = observed_depth - rendered_depth
    judged = obs & ~_occluded(rendered_depth, observed_depth, tol_m)
    n_judged = int(judged.sum())
    coverage = float(obs.sum()) / n_model
    if n_judged < max(10, 0.05 * n_model):
        return 0.0, coverage
    inliers = int((judged & (np.abs(diff) < tol_m)).sum())
    return inliers / n_judged, coverage
