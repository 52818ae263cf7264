"""sim.domain_randomization: scenarios are seeded and held-out seeds never repeat a training
draw; applying one changes what the real MuJoCo FPV camera renders (lights, textures, camera
pitch) and moves marker 0 where the scenario says, as the ArUco detector confirms; the image
corruption blurs and adds noise."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from sim.domain_randomization import (HELD_OUT_SEED, NO_RANDOMIZATION, DomainRandomization, ImageCorruption,
                                      Scenario, apply_to_model, sample_scenario, scenario_seed)
from sim.marker_room import QUAD330_SCENE_MARKERS, marker_geom_name, scene_detector, scene_markers_with


def _draw(seed, cfg=DomainRandomization()):
    return sample_scenario(cfg, np.random.default_rng(seed))


def test_scenarios_are_seeded_within_their_ranges_and_held_out_ones_differ():
    cfg = DomainRandomization()
    assert _draw(3) == _draw(3) and _draw(3) != _draw(4)
    for s in (_draw(k) for k in range(50)):
        assert cfg.light_scale[0] <= s.light_scale <= cfg.light_scale[1]
        assert all(cfg.texture_tint[0] <= v <= cfg.texture_tint[1] for v in s.wall_tint)
        x, y, z = s.marker_center_world
        assert x == QUAD330_SCENE_MARKERS[0].center_world[0]
        assert cfg.marker_y_m[0] <= y <= cfg.marker_y_m[1] and cfg.marker_z_m[0] <= z <= cfg.marker_z_m[1]
    assert scenario_seed(7, held_out=False) == 7 and scenario_seed(7, held_out=True) == 7 + HELD_OUT_SEED
    with pytest.raises(ValueError, match="episode seed"):
        scenario_seed(HELD_OUT_SEED, held_out=False)
    assert sample_scenario(NO_RANDOMIZATION, np.random.default_rng(0)) == Scenario()
    wide = cfg.held_out()
    assert wide.light_scale[0] < cfg.light_scale[0] and wide.noise_std[1] > cfg.noise_std[1]
    assert wide.marker_y_m[0] >= -0.15  # still clear of marker 4
    with pytest.raises(ValueError, match="low <= high"):
        DomainRandomization(light_scale=(1.2, 0.5))


def _render(scenario: Scenario, size=(240, 320)):
    import mujoco

    from sim.camera import CameraRenderer
    from sim.simulator import load_model

    model = load_model()
    apply_to_model(model, scenario)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("hover").id)
    mujoco.mj_forward(model, data)
    r = CameraRenderer(model, size[1], size[0], "fpv")
    try:
        return r.render(data).copy(), model
    finally:
        r.close()


def test_the_scenario_changes_the_rendered_image_and_moves_the_marker():
    import mujoco

    base, _ = _render(Scenario())
    moved = replace(Scenario(), marker_center_world=(2.99, 0.4, 1.45))
    img, model = _render(moved)
    g = model.geom(marker_geom_name(0)).id
    assert np.allclose(model.geom_pos[g], (2.995, 0.4, 1.45))
    det = scene_detector(320, 240)
    m0 = {m.id: m for m in det.process(base)}[0]
    m1 = {m.id: m for m in det.process(img)}[0]
    # from the hover keyframe (0, 0, 1 m, facing east) the marker went left (+y world = image
    # left, camera x right) and up (camera y down) by the scenario's offsets, at ~2.9 m
    dx, dy = np.subtract(m1.position_cam, m0.position_cam)[:2]
    assert dx == pytest.approx(-0.4, abs=0.06) and dy == pytest.approx(-0.15 * math.cos(math.radians(10)), abs=0.06)
    dark, _ = _render(replace(Scenario(), light_scale=0.5))
    assert dark.mean() < 0.8 * base.mean()
    red, _ = _render(replace(Scenario(), wall_tint=(1.0, 0.6, 0.6)))
    assert red[..., 0].mean() - red[..., 1].mean() > base[..., 0].mean() - base[..., 1].mean() + 5
    tilted, _ = _render(replace(Scenario(), camera_pitch_error_deg=5.0))
    m2 = {m.id: m for m in det.process(tilted)}[0]
    assert m2.position_cam[1] < m0.position_cam[1] - 0.15  # pitched further down: the marker moves up
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "fpv") >= 0


def test_image_corruption_blurs_and_adds_noise():
    img = np.zeros((96, 128, 3), np.uint8)
    img[40:56, 56:72] = 255
    blur = ImageCorruption(replace(Scenario(), blur_sigma_px=1.0), np.random.default_rng(0))(img)
    assert blur[40, 55, 0] > 0 and blur[40, 56, 0] < 255 and blur.dtype == np.uint8  # the edge spreads
    noisy = ImageCorruption(replace(Scenario(), noise_std=5.0), np.random.default_rng(0))
    grey = np.full_like(img, 128)
    a, b = noisy(grey), noisy(grey)
    assert 4.5 < np.std(a.astype(float) - grey) < 5.5 and not np.array_equal(a, b)  # fresh noise per frame
    clean = ImageCorruption(Scenario(), np.random.default_rng(0))(img)
    assert np.array_equal(clean, img) and clean is not img


def test_scene_markers_with_a_moved_marker():
    moved = replace(QUAD330_SCENE_MARKERS[0], center_world=(2.99, 0.3, 1.2))
    table = scene_markers_with(moved)
    assert table[0] == moved and table[1] == QUAD330_SCENE_MARKERS[1]
    with pytest.raises(ValueError, match="not in the scene"):
        scene_markers_with(replace(moved, id=9))
