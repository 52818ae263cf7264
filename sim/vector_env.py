"""A vector env: N CyberPilot envs stepped in one process through Gymnasium's vector API.

    envs = gym.make_vec("CyberPilot/Hover-v0", num_envs=8)  # this class: the ids' vector_entry_point
    obs, infos = envs.reset(seed=0)  # env i is seeded 0 + i, as gymnasium.vector.SyncVectorEnv does
    obs, rewards, terminations, truncations, infos = envs.step(actions)  # actions: (N, 4) sticks

`gym.make_vec(..., vectorization_mode="sync" | "async")` still gives Gymnasium's own vector
envs over gym.make'd copies (async: one process per env, for machines with cores to spare).

Each sub-env is a CyberPilotEnv (sim/envs.py) without gym.make's wrappers; the episode limit
(the id's max_episode_steps) is counted here as TimeLimit counts it. Autoreset is next-step,
Gymnasium's default (metadata["autoreset_mode"]): after an env terminates or truncates, the
next step() resets it instead of stepping it (its action is ignored) and returns its first
observation with reward 0 and terminated = truncated = False. Observations, rewards, flags
and infos are exactly SyncVectorEnv's over the registered envs with the same seeds
(tests/sim/test_vector_env.py compares them); what differs is the cost: observations are
written straight into the batch, and infos are batched once per key, not per env and key.

Observation: float32 (N, 17), action: float32 (N, 4), as the single env's (sim/envs.py).
"""

from __future__ import annotations

import numpy as np
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from sim.envs import OBS_SIZE, CyberPilotEnv

_STEP_ONLY = ("crashed", "left_room")  # info keys a step has and a reset has not


class CyberPilotVectorEnv(VectorEnv):
    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, task: str = "hover", max_episode_steps: int | None = None,
                 **env_kwargs):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if max_episode_steps is not None and (not isinstance(max_episode_steps, int) or max_episode_steps < 1):
            raise ValueError(f"max_episode_steps must be a positive integer or None, got {max_episode_steps!r}")
        if env_kwargs.get("render_mode") is not None:
            raise ValueError("the vector env does not render: leave render_mode None (render a single env)")
        self.envs = [CyberPilotEnv(task=task, **env_kwargs) for _ in range(num_envs)]
        self.num_envs = num_envs
        self.max_episode_steps = max_episode_steps
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._obs = np.zeros((num_envs, OBS_SIZE), dtype=np.float32)
        self._rows = list(self._obs)  # each env's row (a view), made once
        self._elapsed = [0] * num_envs  # steps since each env's reset (TimeLimit's count)
        self._autoreset = [False] * num_envs
        self._has_reset = False

    # --- the vector API ------------------------------------------------------------------

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        """seed: None, an int (env i gets seed + i) or one per env; options["reset_mask"]:
        a bool array (num_envs,) of the envs to reset (the others keep their episode)."""
        n = self.num_envs
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, int):
            seeds = [seed + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"reset(seed=...) got {len(seeds)} seeds for num_envs={n}")
        options = dict(options) if options else {}
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(n, dtype=np.bool_)
        elif not (isinstance(mask, np.ndarray) and mask.shape == (n,) and mask.dtype == np.bool_ and mask.any()):
            raise ValueError(f"options['reset_mask'] must be a bool array of shape ({n},) with a True value, got {mask!r}")
        infos: list[dict | None] = [None] * n
        for i in np.flatnonzero(mask).tolist():
            self._obs[i], infos[i] = self.envs[i].reset(seed=seeds[i], options=options or None)
            self._elapsed[i] = 0
            self._autoreset[i] = False
        self._has_reset = True
        return self._obs.copy(), self._batch_infos(infos)

    def step(self, actions):
        if not self._has_reset:
            raise ResetNeeded("Cannot call step() before calling reset()")
        n = self.num_envs
        acts = np.asarray(actions, dtype=np.float64)
        if acts.shape != (n, 4):
            raise ValueError(f"actions must have shape ({n}, 4), got {acts.shape}")
        acts = acts.tolist()
        obs = self._obs
        rows = self._rows
        rewards = [0.0] * n
        terms = [False] * n
        truncs = [False] * n
        infos: list[dict | None] = [None] * n
        limit = self.max_episode_steps
        elapsed, autoreset = self._elapsed, self._autoreset
        for i, env in enumerate(self.envs):
            if autoreset[i]:  # next-step autoreset: this step is the reset
                obs[i], infos[i] = env.reset()
                elapsed[i] = 0
                autoreset[i] = False
                continue
            rewards[i], term, infos[i] = env._step_into(acts[i], rows[i])
            elapsed[i] += 1
            trunc = limit is not None and elapsed[i] >= limit
            terms[i], truncs[i] = term, trunc
            autoreset[i] = term or trunc
        return (obs.copy(), np.array(rewards, dtype=np.float64), np.array(terms, dtype=np.bool_),
                np.array(truncs, dtype=np.bool_), self._batch_infos(infos))

    def _batch_infos(self, infos: list[dict | None]) -> dict:
        """The sub-envs' infos batched as VectorEnv._add_info batches them (arrays by key, a
        "_key" mask of the envs that have it, nested dicts batched the same way), one array
        per key instead of one update per env and key."""
        fast = _batch_step_infos(infos)
        if fast is not None:
            return fast
        have = [i for i, info in enumerate(infos) if info is not None]
        if not have:
            return {}
        out: dict = {}
        n = self.num_envs
        first = infos[have[0]]
        stepped = [i for i in have if "crashed" in infos[i]]
        keys = [k for k in first if k not in _STEP_ONLY] + (list(_STEP_ONLY) if stepped else [])
        for key in keys:
            holders = have if key not in _STEP_ONLY else stepped
            if key == "reward_terms":
                out[key] = self._batch_terms([infos[i][key] for i in holders], holders)
            else:
                out[key] = _batch_values([infos[i][key] for i in holders], holders, n)
            out[f"_{key}"] = _mask(holders, n)
        return out

    def _batch_terms(self, terms: list[dict], holders: list[int]) -> dict:
        with_terms = [(i, t) for i, t in zip(holders, terms) if t]
        if not with_terms:
            return {}
        n = self.num_envs
        idx = [i for i, _ in with_terms]
        ts = [t for _, t in with_terms]
        out: dict = {}
        for name in ts[0]:
            out[name] = _batch_values([t[name] for t in ts], idx, n)
            out[f"_{name}"] = _mask(idx, n)
        return out

    def render(self):
        raise NotImplementedError("the vector env does not render: render a single env (render_mode='rgb_array')")

    def close_extras(self, **kwargs) -> None:
        for env in self.envs:
            env.close()

    def __repr__(self) -> str:
        return f"CyberPilotVectorEnv({self.envs[0].task}, num_envs={self.num_envs})"


_STEP_INFO_TYPES = (("t", float), ("armed", bool), ("failsafe", bool), ("battery_v", float),
                    ("motor_commands", tuple), ("crashed", bool), ("left_room", bool))


def _batch_step_infos(infos: list[dict | None]) -> dict | None:
    """_batch_infos when every env stepped and the first env's info has the step's keys, in
    order, with the types CyberPilotEnv gives them (None otherwise: the general path). The
    floats, the bools and the masks are each the rows of one block."""
    first = infos[0]
    if first is None or any(info is None or "crashed" not in info for info in infos):
        return None
    keys = list(first)
    if keys[0] != "reward_terms" or keys[1:] != [k for k, _ in _STEP_INFO_TYPES]:
        return None
    names = list(first["reward_terms"])
    if not names or any(type(first[k]) is not t for k, t in _STEP_INFO_TYPES) \
            or any(type(v) is not float for v in first["reward_terms"].values()):
        return None
    n = len(infos)
    floats = np.array([[info["t"], info["battery_v"], *[info["reward_terms"][k] for k in names]] for info in infos],
                      dtype=np.float64).T.copy()
    bools = np.array([[info["armed"], info["failsafe"], info["crashed"], info["left_room"]] for info in infos],
                     dtype=np.bool_).T.copy()
    motors = np.full(n, fill_value=None, dtype=object)
    for i, info in enumerate(infos):
        motors[i] = info["motor_commands"]
    masks = np.ones((len(names) + len(_STEP_INFO_TYPES) + 1, n), dtype=np.bool_)
    terms: dict = {}
    for j, name in enumerate(names):
        terms[name], terms[f"_{name}"] = floats[2 + j], masks[1 + len(_STEP_INFO_TYPES) + j]
    values = {"t": floats[0], "battery_v": floats[1], "armed": bools[0], "failsafe": bools[1], "crashed": bools[2],
              "left_room": bools[3], "motor_commands": motors}
    out: dict = {"reward_terms": terms, "_reward_terms": masks[0]}
    for j, (key, _) in enumerate(_STEP_INFO_TYPES):
        out[key], out[f"_{key}"] = values[key], masks[1 + j]
    return out


def _mask(idx: list[int], n: int) -> np.ndarray:
    if len(idx) == n:  # every env (the usual case)
        return np.ones(n, dtype=np.bool_)
    mask = np.zeros(n, dtype=np.bool_)
    mask[idx] = True
    return mask


def _batch_values(values: list, idx: list[int], n: int) -> np.ndarray:
    """One info key's values at rows idx of an (n,) array typed as _add_info types it: by the
    first value (int, float, bool or a numpy number: that dtype; anything else: objects)."""
    v0 = values[0]
    if type(v0) in (int, float, bool) or issubclass(type(v0), np.number):
        if len(idx) == n:
            return np.array(values, dtype=type(v0))
        arr = np.zeros(n, dtype=type(v0))
        arr[idx] = values
        return arr
    arr = np.full(n, fill_value=None, dtype=object)
    for i, v in zip(idx, values):
        arr[i] = v
    return arr


def hover_vector_env(num_envs: int = 1, **kwargs) -> CyberPilotVectorEnv:
    return CyberPilotVectorEnv(num_envs=num_envs, task="hover", **kwargs)


def circle_vector_env(num_envs: int = 1, **kwargs) -> CyberPilotVectorEnv:
    return CyberPilotVectorEnv(num_envs=num_envs, task="circle", **kwargs)
