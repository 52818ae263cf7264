"""MuJoCo drone simulator: the quadrotor, a stabilize-mode flight-controller model fed by SBUS
bytes, battery, disturbances, sensors, a receiver model with faults, and Gymnasium envs.

Offscreen rendering: MuJoCo picks its GL backend when first imported; unless MUJOCO_GL is
already set, importing `sim` selects EGL (headless, CPU or GPU). Set MUJOCO_GL=osmesa
before importing where EGL is missing.
"""

import os as _os

_os.environ.setdefault("MUJOCO_GL", "egl")


def _register() -> None:
    try:
        from sim.envs import register_envs
    except ImportError:  # gymnasium or mujoco missing: the [sim] extra is not installed
        return
    register_envs()


_register()
