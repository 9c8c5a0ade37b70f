"""The robot interfaces the controller uses (Arm, Hand, Camera, Clock) and robot constants.

Nothing in this package imports MuJoCo: a real-robot binding implements the same interfaces.
"""
from tightfit.robot.interfaces import Arm, Camera, CameraIntrinsics, Clock, Hand, RGBDFrame

__all__ = ["Arm", "Camera", "CameraIntrinsics", "Clock", "Hand", "RGBDFrame"]
