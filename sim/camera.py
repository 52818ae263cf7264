"""Offscreen cameras: the FPV camera (30 Hz Task) and a renderer for any named camera.

MuJoCo renders offscreen through EGL (or OSMesa on machines without a GPU driver): set
MUJOCO_GL=egl (or osmesa) before mujoco is first imported. Frames are HxWx3 uint8 RGB.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np


@dataclass(frozen=True)
class CameraConfig:
    # Hz (the paper's camera frames: 30 Hz)
    rate_hz: float = 30.0
    # pixels
    width: int = 320
    height: int = 240
    # MJCF camera name: "fpv" (on the drone) or "chase"
    camera: str = "fpv"

    def __post_init__(self) -> None:
        if self.rate_hz <= 0:
            raise ValueError(f"CameraConfig.rate_hz must be positive, got {self.rate_hz}")
        if not (16 <= self.width <= 1280 and 16 <= self.height <= 960):
            raise ValueError(f"camera size must be 16..1280 x 16..960 (scene.xml's offscreen buffer), got {self.width}x{self.height}")


@dataclass(frozen=True)
class CameraFrame:
    """t: s; image: HxWx3 uint8 RGB."""

    t: float
    image: np.ndarray


class CameraRenderer:
    """Renders one named camera of a model; the GL context is made on first use."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int, camera: str):
        if camera not in [model.camera(i).name for i in range(model.ncam)]:
            raise ValueError(f"camera {camera!r} is not in the model; cameras: {[model.camera(i).name for i in range(model.ncam)]}")
        self.model, self.width, self.height, self.camera = model, width, height, camera
        self._renderer: mujoco.Renderer | None = None

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """A new H x W x 3 uint8 RGB array (mujoco.Renderer.render allocates one per call: the
        caller may keep it, no copy needed)."""
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.height, self.width)
        self._renderer.update_scene(data, camera=self.camera)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class FpvCamera:
    """Camera Task: renders at rate_hz into `.latest` (a CameraFrame). `postprocess`: None, or
    a function image -> image applied to each frame (sim.domain_randomization.ImageCorruption:
    blur and sensor noise)."""

    name = "camera"

    def __init__(self, physics, config: CameraConfig | None = None):
        self.config = c = config or CameraConfig()
        self.rate_hz = c.rate_hz
        self.physics = physics
        self.renderer = CameraRenderer(physics.model, c.width, c.height, c.camera)
        self.latest: CameraFrame | None = None
        self.frames = 0
        self.postprocess = None

    def reset(self) -> None:
        self.latest = None

    def step(self, now: float) -> None:
        # render() hands over a fresh array each frame: the recorder and the vision task keep it as is
        img = self.renderer.render(self.physics.data)
        self.latest = CameraFrame(now, img if self.postprocess is None else self.postprocess(img))
        self.frames += 1

    def close(self) -> None:
        self.renderer.close()
