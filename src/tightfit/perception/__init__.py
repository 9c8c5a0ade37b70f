"""RGB-D 6D pose tracking: object models, prior-frame renderer, se(3)-TrackNet-style network,
synthetic training data, initial pose estimation, ICP baseline and tracker wrappers.

Never imports the simulator (tests/test_boundaries.py): objects arrive as meshes in metres,
frames through tightfit.robot.interfaces.Camera, time through its Clock.
"""
from tightfit.perception.models import MeshUnitsError, ObjectModel, PerceptionError
from tightfit.perception.tracker import ObjectPose, Tracker

__all__ = ["MeshUnitsError", "ObjectModel", "ObjectPose", "PerceptionError", "Tracker"]
