"""Domain randomization of the sim's look, for policies that fly from the FPV camera.

A `Scenario` is one draw of everything the camera could see differently: lighting (the
ceiling light's and the headlight's intensity and tint), textures (tints of the wall and floor
materials), where marker 0 hangs on the east wall, the FPV camera's mounting (pitch and
position error against drone.xml), and the image's blur and sensor noise. `sample_scenario(
config, rng)` draws one; `apply_to_model(model, scenario)` changes a loaded MuJoCo model in
place (materials, lights, geoms, cameras: nothing the physics reads), and
`ImageCorruption(scenario, rng)` is the camera's per-frame post-process (sim.camera.FpvCamera
.postprocess).

Held-out evaluation: training draws its scenarios from seeds below `HELD_OUT_SEED`, evaluation
from seeds at or above it (sim.domain_randomization.scenario_seed), so no evaluated
randomization was ever seen in training. `DomainRandomization.held_out()` also widens every
range beyond the training one (`widen`) for an out-of-distribution check.

Units: intensities and tints are MuJoCo's 0..1 colour factors, positions m (world ENU),
angles deg, blur sigma in pixels of a 128 px wide image (scaled with the width), noise std in
uint8 grey levels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from sim.marker_room import QUAD330_SCENE_MARKERS, MapMarker, marker_geom_name

# seeds at or above this are evaluation scenarios (never drawn for training)
HELD_OUT_SEED = 100_000
# the FPV camera's nominal pitch, deg down (sim/assets/quad330/drone.xml camera "fpv")
FPV_PITCH_DOWN_DEG = 10.0
# the FPV camera's nominal position in the body frame, m (drone.xml)
FPV_POS_BODY = (0.08, 0.0, 0.02)


def _range(name: str, lo: float, hi: float) -> None:
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise ValueError(f"DomainRandomization.{name} must be a (low, high) pair with low <= high, got ({lo}, {hi})")


@dataclass(frozen=True)
class DomainRandomization:
    # turn it all off (the scene as drone.xml / scene.xml have it, no blur, no noise)
    enabled: bool = True
    # factor on the ceiling light's and the headlight's diffuse colour
    light_scale: tuple[float, float] = (0.55, 1.35)
    # per-channel tint factor of the lights (colour temperature)
    light_tint: tuple[float, float] = (0.85, 1.0)
    # per-channel factor on the wall and floor materials' colour (their textures' tint)
    texture_tint: tuple[float, float] = (0.6, 1.0)
    # m: marker 0's centre on the east wall, world y and z (its size stays 0.8 m: a printed
    # marker's size is known). y >= -0.15 keeps it clear of marker 4
    marker_y_m: tuple[float, float] = (-0.15, 0.45)
    marker_z_m: tuple[float, float] = (1.1, 1.5)
    # deg: error of the camera's pitch against its nominal 10 deg down; m: of its position
    camera_pitch_error_deg: tuple[float, float] = (-3.0, 3.0)
    camera_position_error_m: float = 0.005
    # px (of a 128 px wide image): Gaussian blur sigma (below 0.3: no blur; 0.5 = 1.25 px at
    # 320 px, about what ArUco detection still reads at 3 m)
    blur_sigma_px: tuple[float, float] = (0.0, 0.5)
    # grey levels: std of the per-pixel Gaussian noise, drawn per frame
    noise_std: tuple[float, float] = (0.0, 6.0)

    def __post_init__(self) -> None:
        for name in ("light_scale", "light_tint", "texture_tint", "marker_y_m", "marker_z_m",
                     "camera_pitch_error_deg", "blur_sigma_px", "noise_std"):  # fmt: skip
            lo, hi = (float(v) for v in getattr(self, name))
            _range(name, lo, hi)
            object.__setattr__(self, name, (lo, hi))
        if not self.camera_position_error_m >= 0:
            raise ValueError(f"DomainRandomization.camera_position_error_m must be >= 0 m, got {self.camera_position_error_m}")
        if self.blur_sigma_px[0] < 0 or self.noise_std[0] < 0 or self.light_scale[0] <= 0:
            raise ValueError("DomainRandomization: blur, noise must be >= 0 and light_scale > 0")

    def held_out(self, widen: float = 0.25) -> "DomainRandomization":
        """Every range widened by `widen` of its width on both sides (positive factors kept
        positive, the marker kept clear of marker 4): randomizations training never saw."""
        def w(r, lo_min=-math.inf, hi_max=math.inf):
            d = (r[1] - r[0]) * widen
            return (max(lo_min, r[0] - d), min(hi_max, r[1] + d))

        return replace(self, light_scale=w(self.light_scale, 0.2), light_tint=w(self.light_tint, 0.5, 1.0),
                       texture_tint=w(self.texture_tint, 0.3, 1.0), marker_y_m=w(self.marker_y_m, -0.15, 0.6),
                       marker_z_m=w(self.marker_z_m, 1.0, 1.6), camera_pitch_error_deg=w(self.camera_pitch_error_deg),
                       blur_sigma_px=w(self.blur_sigma_px, 0.0), noise_std=w(self.noise_std, 0.0))  # fmt: skip


NO_RANDOMIZATION = DomainRandomization(enabled=False)


@dataclass(frozen=True)
class Scenario:
    """One draw of the look of the room (see the module doc for units)."""

    light_scale: float = 1.0
    light_tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    wall_tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    floor_tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    # m, world: centre of marker 0's printed face
    marker_center_world: tuple[float, float, float] = QUAD330_SCENE_MARKERS[0].center_world
    camera_pitch_error_deg: float = 0.0
    camera_position_error_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    blur_sigma_px: float = 0.0
    noise_std: float = 0.0

    def marker(self) -> MapMarker:
        """Marker 0 where this scenario hangs it (size and facing as the scene's)."""
        m = QUAD330_SCENE_MARKERS[0]
        return replace(m, center_world=tuple(float(v) for v in self.marker_center_world))

    def as_dict(self) -> dict:
        from dataclasses import asdict

        return asdict(self)


def scenario_seed(seed: int, held_out: bool) -> int:
    """The scenario seed of an episode seed: training episodes below HELD_OUT_SEED, evaluation
    episodes at or above it (so the two sets never share a draw)."""
    if seed < 0 or seed >= HELD_OUT_SEED:
        raise ValueError(f"episode seed must be in 0..{HELD_OUT_SEED - 1}, got {seed}")
    return seed + HELD_OUT_SEED if held_out else seed


def sample_scenario(config: DomainRandomization, rng: np.random.Generator) -> Scenario:
    """One scenario (the scene's own look when config.enabled is False)."""
    if not config.enabled:
        return Scenario()
    c = config

    def u(r, n=None):
        return rng.uniform(r[0], r[1], n)

    x0 = QUAD330_SCENE_MARKERS[0].center_world[0]
    return Scenario(
        light_scale=float(u(c.light_scale)), light_tint=tuple(float(v) for v in u(c.light_tint, 3)),
        wall_tint=tuple(float(v) for v in u(c.texture_tint, 3)), floor_tint=tuple(float(v) for v in u(c.texture_tint, 3)),
        marker_center_world=(x0, float(u(c.marker_y_m)), float(u(c.marker_z_m))),
        camera_pitch_error_deg=float(u(c.camera_pitch_error_deg)),
        camera_position_error_m=tuple(float(v) for v in rng.uniform(-1, 1, 3) * c.camera_position_error_m),
        blur_sigma_px=float(u(c.blur_sigma_px)), noise_std=float(u(c.noise_std)))  # fmt: skip


def _fpv_quat(pitch_down_deg: float) -> np.ndarray:
    """MuJoCo quaternion (w, x, y, z) of the FPV camera in the body: looking forward (+x body),
    image right = -y body, pitched down by pitch_down_deg (MuJoCo cameras look along their -z)."""
    a = math.radians(pitch_down_deg)
    x_axis = np.array([0.0, -1.0, 0.0])  # image right
    y_axis = np.array([math.sin(a), 0.0, math.cos(a)])  # image up
    z_axis = np.cross(x_axis, y_axis)  # backwards out of the lens
    r = np.column_stack((x_axis, y_axis, z_axis))
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, r.ravel())
    return q


def apply_to_model(model, scenario: Scenario) -> None:
    """Change a loaded quad330 scene (mujoco.MjModel) to look like the scenario, in place.
    Touches only what is drawn (lights, materials, a visual-only geom, a camera)."""
    import mujoco

    s = scenario
    light = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_LIGHT, "ceiling")
    if light < 0:
        raise ValueError("the model has no light 'ceiling' (domain randomization needs sim/assets/quad330/scene.xml)")
    tint = np.asarray(s.light_tint)
    model.light_diffuse[light] = 0.6 * s.light_scale * tint
    model.vis.headlight.diffuse[:] = 0.5 * s.light_scale * tint
    model.vis.headlight.ambient[:] = 0.3 * s.light_scale * tint
    for name, t in (("wall", s.wall_tint), ("floor", s.floor_tint)):
        mat = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, name)
        model.mat_rgba[mat, :3] = t
    geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, marker_geom_name(0))
    m0 = QUAD330_SCENE_MARKERS[0]
    # the printed face is 5 mm in front of the panel's centre (a 1 cm panel)
    model.geom_pos[geom] = np.asarray(s.marker_center_world) - 0.005 * np.asarray(m0.normal_world)
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "fpv")
    model.cam_quat[cam] = _fpv_quat(FPV_PITCH_DOWN_DEG + s.camera_pitch_error_deg)
    model.cam_pos[cam] = np.asarray(FPV_POS_BODY) + np.asarray(s.camera_position_error_m)


class ImageCorruption:
    """The camera's per-frame post-process: Gaussian blur (fixed per scenario) and sensor
    noise (fresh per frame from rng). Returns a new H x W x 3 uint8 image."""

    def __init__(self, scenario: Scenario, rng: np.random.Generator):
        self.scenario, self.rng = scenario, rng

    def __call__(self, image: np.ndarray) -> np.ndarray:
        s = self.scenario
        out = image
        sigma = s.blur_sigma_px * image.shape[1] / 128.0
        if sigma >= 0.3:
            import cv2

            out = cv2.GaussianBlur(out, (0, 0), sigma)
        if s.noise_std > 0:
            noisy = out.astype(np.float32) + self.rng.normal(0.0, s.noise_std, out.shape).astype(np.float32)
            return np.clip(noisy, 0, 255).astype(np.uint8)
        return out.copy() if out is image else out
