"""tightfit: vision-driven, compliance-enabled precision insertion."""
import os

# Headless offscreen rendering by default; MuJoCo reads this when it is first imported.
# Set MUJOCO_GL=osmesa (or glfw with a display) before importing tightfit to choose another.
os.environ.setdefault("MUJOCO_GL", "egl")

# One OpenMP thread unless told otherwise: Open3D's parallel ICP and RANSAC sum in a different
# order from run to run, and a trial amplifies those last-bit differences into a different
# outcome for the same seed. Torch training sets its own thread count (TrainConfig.threads).
os.environ.setdefault("OMP_NUM_THREADS", "1")

__version__ = "0.1.0"
