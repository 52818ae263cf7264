"""The vector env (sim/vector_env.py) against Gymnasium's own SyncVectorEnv over gym.make'd
envs with the same seeds: the same observations, rewards, flags and infos, step by step,
through terminations, truncations and next-step autoresets."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode

import sim  # noqa: F401  (registers the ids)
from sim.envs import CIRCLE_ID, HOVER_ID
from sim.vector_env import CyberPilotVectorEnv


def _same_infos(a: dict, b: dict, where: str) -> None:
    assert list(a) == list(b), f"{where}: keys {list(a)} != {list(b)}"
    for key in a:
        if isinstance(a[key], dict):
            _same_infos(a[key], b[key], f"{where}.{key}")
            continue
        x, y = a[key], b[key]
        assert x.dtype == y.dtype and x.shape == y.shape, f"{where}.{key}: {x.dtype}{x.shape} != {y.dtype}{y.shape}"
        assert list(x) == list(y), f"{where}.{key}: {x} != {y}"


def _actions(k: int, n: int, hover: float) -> np.ndarray:
    a = np.zeros((n, 4), dtype=np.float32)
    a[:, 0] = 0.05 * np.sin(k / 5 + np.arange(n))
    a[:, 2] = hover
    if 5 <= k < 50:
        a[1, 2] = -1.0  # env 1 cuts the throttle: it falls, terminates and is reset
    return a


@pytest.mark.parametrize("env_id, steps, limit", [(HOVER_ID, 130, 60), (CIRCLE_ID, 40, 25)])
def test_same_as_gymnasiums_sync_vector_env(env_id, steps, limit):
    n = 3
    ours = gym.make_vec(env_id, num_envs=n, max_episode_steps=limit)
    assert isinstance(ours.unwrapped, CyberPilotVectorEnv)
    assert ours.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    theirs = gym.make_vec(env_id, num_envs=n, vectorization_mode="sync", max_episode_steps=limit)
    assert isinstance(theirs, gym.vector.SyncVectorEnv)
    assert ours.observation_space == theirs.observation_space and ours.action_space == theirs.action_space
    oa, ia = ours.reset(seed=11)
    ob, ib = theirs.reset(seed=11)
    assert oa.tobytes() == ob.tobytes()
    _same_infos(ia, ib, "reset")
    hover = 2 * ours.unwrapped.envs[0].sim.physics.params.hover_command(float(ia["battery_v"][0])) - 1
    seen = {"terminated": 0, "truncated": 0, "autoreset": 0}
    for k in range(steps):
        a = _actions(k, n, hover)
        ra, rb = ours.step(a), theirs.step(a)
        for name, x, y in zip(("obs", "reward", "terminated", "truncated"), ra[:4], rb[:4]):
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), f"step {k}: {name} {x} != {y}"
        _same_infos(ra[4], rb[4], f"step {k}")
        seen["terminated"] += int(ra[2].sum())
        seen["truncated"] += int(ra[3].sum())
        seen["autoreset"] += int((~ra[4]["_crashed"]).sum()) if "_crashed" in ra[4] else n
    assert seen["truncated"] >= n and seen["autoreset"] >= n  # every env truncated and was autoreset
    if env_id == HOVER_ID:
        assert seen["terminated"] >= 1  # the throttle cut ended an episode
    ours.close()
    theirs.close()


def test_autoreset_is_next_step_and_ignores_that_steps_action():
    """Gymnasium's next-step autoreset: the step after a truncation returns the reset
    observation, reward 0, no flags, and does not use its action."""
    envs = CyberPilotVectorEnv(num_envs=2, max_episode_steps=3)
    single = gym.make(HOVER_ID, max_episode_steps=3)
    obs, info = envs.reset(seed=[4, 5])
    hover = 2 * envs.envs[0].sim.physics.params.hover_command(float(info["battery_v"][0])) - 1
    a = np.tile(np.array([0.0, 0.0, hover, 0.0], dtype=np.float32), (2, 1))
    for _ in range(3):
        obs, rew, term, trunc, info = envs.step(a)
    assert trunc.all() and not term.any()
    wild = np.full((2, 4), 0.9, dtype=np.float32)  # would tilt the drone: ignored on the reset step
    obs, rew, term, trunc, info = envs.step(wild)
    assert (rew == 0).all() and not term.any() and not trunc.any()
    assert "crashed" not in info and info["_t"].all() and (info["t"] == 0.0).all()
    # the reset continued env 0's own seed stream, as a single env reset without a seed does
    single.reset(seed=4)
    for _ in range(3):
        single.step(a[0])
    o_single, _ = single.reset()
    assert obs[0].tobytes() == o_single.tobytes()
    envs.close()
    single.close()


def test_reset_mask_and_seed_forms():
    envs = CyberPilotVectorEnv(num_envs=3)
    o1, _ = envs.reset(seed=7)
    o2, _ = envs.reset(seed=[7, 8, 9])
    assert o1.tobytes() == o2.tobytes()
    before = o2.copy()
    o3, info = envs.reset(seed=[None, 42, None], options={"reset_mask": np.array([False, True, False])})
    assert o3[0].tobytes() == before[0].tobytes() and o3[2].tobytes() == before[2].tobytes()
    assert info["_t"].tolist() == [False, True, False]
    with pytest.raises(ValueError, match="reset_mask"):
        envs.reset(options={"reset_mask": [True, False, True]})
    with pytest.raises(ValueError, match="2 seeds for num_envs=3"):
        envs.reset(seed=[1, 2])
    with pytest.raises(ValueError, match=r"shape \(3, 4\)"):
        envs.step(np.zeros((2, 4), dtype=np.float32))
    envs.close()


def test_errors_say_what_was_wrong():
    with pytest.raises(ValueError, match="num_envs must be a positive integer"):
        CyberPilotVectorEnv(num_envs=0)
    with pytest.raises(ValueError, match="does not render"):
        CyberPilotVectorEnv(num_envs=1, render_mode="rgb_array")
    envs = CyberPilotVectorEnv(num_envs=1)
    with pytest.raises(ResetNeeded):
        envs.step(np.zeros((1, 4), dtype=np.float32))
    envs.close()
