import os

# MuJoCo renders offscreen through EGL; must be set before mujoco is first imported
os.environ.setdefault("MUJOCO_GL", "egl")
