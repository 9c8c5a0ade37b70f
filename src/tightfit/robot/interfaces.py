"""Abstract robot interfaces: what the controller may read and command, and nothing more.

The controller sees the world through these only: camera frames, arm encoders, the arm's own
(imperfect) nominal model, and open-loop tendon commands to a hand with no sensors. Simulated
implementations advance physics inside the blocking calls.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


class Clock(ABC):
    """Time as the robot experiences it (simulated seconds in the workcell)."""

    @abstractmethod
    def now(self) -> float:
        """Seconds since the start of the trial."""

    @abstractmethod
    def sleep(self, duration_s: float) -> None:
        """Let time pass (the workcell steps physics for this long)."""


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> NDArray[np.float64]:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class RGBDFrame:
    """One camera frame. depth_m is 0 where the sensor returned no depth."""

    rgb: NDArray[np.uint8]  # (H, W, 3)
    depth_m: NDArray[np.float32]  # (H, W)
    time_s: float


class Camera(ABC):
    """A calibrated, static RGB-D camera. Camera frame: x right, y down, z forward (OpenCV)."""

    @property
    @abstractmethod
    def intrinsics(self) -> CameraIntrinsics: ...

    @property
    @abstractmethod
    def T_world_cam(self) -> NDArray[np.float64]:
        """4x4 pose of the camera (OpenCV convention) in the world frame, from calibration."""

    @property
    @abstractmethod
    def frame_rate_hz(self) -> float: ...

    @abstractmethod
    def latest_frame(self) -> RGBDFrame:
        """The most recent frame at the camera's frame rate (does not advance time)."""


class Arm(ABC):
    """A joint-space arm: encoders in, joint targets out, plus its nominal kinematic model."""

    @property
    @abstractmethod
    def dof(self) -> int: ...

    @abstractmethod
    def joint_positions(self) -> NDArray[np.float64]:
        """Encoder readings (rad)."""

    @abstractmethod
    def nominal_model(self):
        """The arm's own kinematic model (tightfit.robot.wam.WamKinematics): known to be wrong."""

    @abstractmethod
    def command_joint_positions(self, q_target: NDArray[np.float64]) -> None:
        """Set the joint-space set-point of the low-impedance controller (returns at once)."""

    @abstractmethod
    def execute(self, trajectory: NDArray[np.float64], duration_s: float, settle_s: float = 0.3) -> None:
        """Follow a joint trajectory (N x dof way-points, evenly spaced in time); blocks until done."""


class Hand(ABC):
    """An underactuated tendon hand with no sensors: tendon (actuator) commands only."""

    @property
    @abstractmethod
    def n_actuators(self) -> int: ...

    @property
    @abstractmethod
    def actuator_range(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Lower and upper actuator positions (rad of the actuator pulley)."""

    @abstractmethod
    def commanded(self) -> NDArray[np.float64]:
        """The last actuator positions sent (the only hand state the controller knows)."""

    @abstractmethod
    def set_actuators(self, a: NDArray[np.float64], duration_s: float = 0.2) -> None:
        """Move the actuators to positions a (rad), linearly over duration_s; blocks."""

    def actuate(self, a_dot: NDArray[np.float64], duration_s: float = 0.1) -> None:
        """Apply an actuator velocity (rad/s) for duration_s: one hand action."""
        lo, hi = self.actuator_range
        target = np.clip(self.commanded() + np.asarray(a_dot, dtype=float) * duration_s, lo, hi)
        self.set_actuators(target, duration_s)


def sealed(impl: object, interface: type):
    """A view of impl with the public members of interface and nothing else: what a controller
    is handed, so that no path leads from it to a simulator's state (a simulated hand's MuJoCo
    model and data, the arm's true pose). A guard against use by mistake, not a sandbox."""
    members = {}
    for name in dir(interface):
        if name.startswith("_"):
            continue
        if isinstance(getattr(interface, name), property):
            members[name] = property(_getter(impl, name), doc=getattr(interface, name).__doc__)
        elif callable(getattr(interface, name)):
            members[name] = staticmethod(_forwarder(impl, name))
    members["__repr__"] = lambda self: f"<sealed {interface.__name__}>"
    members["__setattr__"] = _refuse_setattr
    return type(f"Sealed{interface.__name__}", (interface,), members)()


def _getter(impl: object, name: str):
    return lambda _self: getattr(impl, name)


def _forwarder(impl: object, name: str):
    def call(*args, **kwargs):
        return getattr(impl, name)(*args, **kwargs)  # looked up each call: a test's spy on impl is seen
    call.__doc__ = getattr(impl, name).__doc__
    return call


def _refuse_setattr(self, name: str, value) -> None:
    raise AttributeError(f"{self!r} takes no new attributes ({name!r})")
