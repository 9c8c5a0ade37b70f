"""tightfit: vision-driven, compliance-enabled precision insertion."""
import os

# Headless offscreen rendering by default; MuJoCo reads this when it is first imported.
# Set MUJOCO_GL=osmesa (or glfw with a display) before importing tightfit to choose another.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
