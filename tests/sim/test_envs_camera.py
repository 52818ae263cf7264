from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim  # noqa: F401  (registers the ids)
from sim.camera import CameraConfig, FpvCamera
from sim.drone import DronePhysics
from sim.envs import CIRCLE_ID, HOVER_ID
from sim.simulator import SimConfig


@pytest.mark.parametrize("env_id", [HOVER_ID, CIRCLE_ID])
def test_check_env(env_id):
    env = gym.make(env_id)
    assert env.spec.max_episode_steps is not None
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_env_step_info_and_truncation():
    env = gym.make(HOVER_ID, max_episode_steps=5)
    obs, info = env.reset(seed=1)
    assert obs.shape == (17,) and info["armed"]
    hover = obs[16] * 0 + 2 * env.unwrapped.sim.physics.params.hover_command(info["battery_v"]) - 1
    for k in range(5):
        obs, r, term, trunc, info = env.step(np.array([0, 0, hover, 0], dtype=np.float32))
        assert r == pytest.approx(sum(info["reward_terms"].values()))
    assert trunc and not term
    env.close()


def test_env_same_seed_same_observations():
    outs = []
    for _ in range(2):
        env = gym.make(CIRCLE_ID)
        obs, _ = env.reset(seed=5)
        for _ in range(20):
            obs, *_ = env.step(np.array([0.1, 0.0, -0.1, 0.0], dtype=np.float32))
        outs.append(obs)
        env.close()
    assert outs[0].tobytes() == outs[1].tobytes()


REFERENCE = Path(__file__).parent / "data" / "env_reference.npz"


def _reference_rollout(env_id, obs_source, seed=3, steps=40):
    """Observations and rewards of a short rollout with seeded, jittered hover-ish actions."""
    env = gym.make(env_id, obs_source=obs_source)
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    hover = 2 * env.unwrapped.sim.physics.params.hover_command(info["battery_v"]) - 1
    o, r = [obs], []
    for _ in range(steps):
        a = np.array([0.05, -0.05, hover, 0.02], dtype=np.float32) + rng.uniform(-0.05, 0.05, 4).astype(np.float32)
        obs, rew, *_ = env.step(a)
        o.append(obs)
        r.append(rew)
    env.close()
    return np.array(o, np.float32), np.array(r, np.float64)


@pytest.mark.parametrize("env_id, name", [(HOVER_ID, "hover"), (CIRCLE_ID, "circle")])
@pytest.mark.parametrize("obs_source", ["truth", "t265"])
def test_env_matches_the_reference_rollout_recorded_before_its_setpoints_came_from_the_planner(env_id, name,
                                                                                              obs_source):
    """tests/sim/data/env_reference.npz was recorded with the env's own setpoint formula;
    the planner's missions must give the same rollout bit for bit."""
    ref = np.load(REFERENCE)
    obs, rew = _reference_rollout(env_id, obs_source)
    assert obs.tobytes() == ref[f"{name}_{obs_source}_obs"].tobytes()
    assert rew.tobytes() == ref[f"{name}_{obs_source}_reward"].tobytes()


def test_env_setpoints_are_the_planners_over_a_whole_lap():
    ref = np.load(REFERENCE)
    env = gym.make(CIRCLE_ID).unwrapped
    got = np.array([[*env.setpoint(k * env.control_dt)[0], env.setpoint(k * env.control_dt)[1]] for k in range(1601)])
    assert got.tobytes() == ref["circle_setpoints"].tobytes()
    hover = gym.make(HOVER_ID).unwrapped
    got = np.array([[*hover.setpoint(k * hover.control_dt)[0], hover.setpoint(k * hover.control_dt)[1]]
                    for k in range(0, 1001, 50)])
    assert got.tobytes() == ref["hover_setpoints"].tobytes()
    # the circle: centre (0, 0, 1.2) m, radius 0.5 m, from the drone's left going up
    p0, p1 = env.setpoint(0.0)[0], env.setpoint(1.0)[0]
    assert p0 == (0.0, 0.5, 1.2) and p1[2] > 1.2 and p1[1] < 0.5
    env.close()
    hover.close()


def test_env_does_not_change_the_callers_sim_config():
    cfg = SimConfig(imu=None, barometer=None, t265=None)
    env = gym.make(HOVER_ID, sim_config=cfg, obs_source="t265")
    assert cfg.t265 is None and env.unwrapped.sim.config.t265 is not None
    env.close()


def _make():
    import sim  # noqa: F401, F811  (a spawned worker registers the ids itself)

    return gym.make(HOVER_ID)


@pytest.mark.parametrize("vec", ["sync", "async"])
def test_vector_envs(vec):
    cls = gym.vector.SyncVectorEnv if vec == "sync" else gym.vector.AsyncVectorEnv
    # async workers from a fork server: this test process already runs threads (no fork of it)
    envs = cls([_make, _make]) if vec == "sync" else cls([_make, _make], context="forkserver")
    obs, _ = envs.reset(seed=[0, 1])
    assert obs.shape == (2, 17)
    for _ in range(3):
        obs, rew, term, trunc, info = envs.step(np.tile(np.array([0, 0, -0.15, 0], dtype=np.float32), (2, 1)))
    assert obs.shape == (2, 17) and rew.shape == (2,)
    envs.close()


def _not_blank(img):
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.std() > 10  # texture and markers, not one flat colour
    assert len(np.unique(img.reshape(-1, 3)[::7], axis=0)) > 50


def test_fpv_camera_frame_shows_the_scene():
    ph = DronePhysics()
    ph.reset("hover")
    cam = FpvCamera(ph, CameraConfig(width=160, height=120))
    cam.step(0.0)
    _not_blank(cam.latest.image)
    assert cam.latest.image.shape == (120, 160, 3)
    cam.close()


def test_each_fpv_frame_is_its_own_array_a_later_render_leaves_alone():
    """FpvCamera keeps the renderer's array without a copy: a frame someone holds (the recorder's
    queue, the vision task) must not change when the next frame is rendered."""
    ph = DronePhysics()
    ph.reset("hover")
    cam = FpvCamera(ph, CameraConfig(width=128, height=96))
    cam.step(0.0)
    first = cam.latest.image
    kept = first.copy()
    ph.data.qpos[0] += 0.3  # move the drone: the next frame differs
    ph.data.qpos[2] -= 0.2
    import mujoco

    mujoco.mj_forward(ph.model, ph.data)
    cam.step(1 / 30)
    second = cam.latest.image
    assert not np.shares_memory(first, second) and first.flags.owndata
    assert np.array_equal(first, kept) and not np.array_equal(first, second)
    cam.close()


def test_env_rgb_array_render():
    env = gym.make(HOVER_ID, render_mode="rgb_array", render_size=(160, 120))
    env.reset(seed=0)
    _not_blank(env.render())
    env.close()
