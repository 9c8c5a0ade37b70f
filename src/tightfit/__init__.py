"""tightfit: vision-driven, compliance-enabled precision insertion."""
import os

# Headless offscreen rendering by default; MuJoCo reads this when it is first imported.
# Set MUJOCO_GL=osmesa (or glfw with a display) before importing tightfit to choose another.
os.environ.setdefault("MUJOCO_GL", "egl")

# One OpenMP thread unless told otherwise (determinism of any OpenMP code; Open3D's own TBB
# threads are limited where it is first used, perception.pointcloud.open3d). Torch training
# sets its own thread count (TrainConfig.threads).
os.environ.setdefault("OMP_NUM_THREADS", "1")

__version__ = "0.1.0"
