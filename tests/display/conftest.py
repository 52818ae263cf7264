import os

# headless: pygame windows on SDL's dummy driver, MuJoCo through EGL
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MUJOCO_GL", "egl")
