"""A LeRobot policy checkpoint (ACT, diffusion, ... trained by `lerobot-train`) flying in the
sim through the same path as our policies.

    policy = LerobotPolicy("runs/act/checkpoints/last/pretrained_model")   # lerobot's from_pretrained
    ctrl = GuardedController(policy, CascadePid(), timing=InferenceTiming(clock="modelled"))

`LerobotPolicy` has deploy.runtime.OnnxPolicy's interface (attach, reset, engage, infer,
compute, terminate, last_infer_s), so deploy.guard.GuardedController runs it under the same
guard and watchdog: a non-finite or saturated output, a missing, stale or frozen camera image
(deploy.runtime.ImageInputError: "breach: image stale: ...") or an exception hands the sticks
to the PID. It lives in train/: pilot, deploy and sim never import torch.

What it feeds, from the on-board observations (the dataset's features, train.features):

- `observation.state` [8]: the T265 pose (deploy.contract.STATE_NAMES: x, y, z m, vx, vy, vz
  m/s, yaw rad, yaw rate rad/s; T265 frame, anchored at the start: x right, y up, z back);
- `observation.setpoint` [8] (SETPOINT_NAMES) only if the checkpoint reads it: the visual task
  refuses such a checkpoint (goal_blind=True), its policies never see the goal;
- `observation.images.fpv` [3, h, w]: the newest camera frame (shared "image", H x W x 3
  uint8 RGB), resized to the checkpoint's h x w with cv2.INTER_AREA (what train.convert did
  to the recorded frames), then lerobot's own `prepare_observation_for_inference` (/255, CHW,
  batch) and the checkpoint's preprocessor (its normalizer's dataset stats);
- out: `action` [4] (ACTION_NAMES: roll, pitch, throttle, yaw, normalized sticks) after the
  checkpoint's postprocessor (unnormalizer).

Rates and chunking: the policy learned one action per dataset frame (rate_hz = the dataset's
fps, 50 Hz); the control task ticks at 100 Hz. So, as lerobot's own rollout calls it once per
environment step, `select_action` runs once per 1 / rate_hz s of policy time (from the first
tick after reset), and its action is held for the ticks in between (the dataset held each
frame's sticks for 1 / fps too). ACT's `select_action` keeps its own queue: it infers a chunk
(chunk_size steps) when the queue is empty and pops one step per call (n_action_steps of them
before the next inference). `reset`/`engage` empty the queue (`policy.reset()`, the
processors' reset): a new engagement starts with a fresh chunk from what the camera sees now.

The camera image is read on every policy step (also those that only pop the queue) so the
stale and frozen rules are the runtime's (deploy.runtime.CameraInput: max_image_age_s behind
the newest pose, unchanged pixels for max_frozen_s). `tick_s` keeps the wall time of every
tick (s) and `chunk_ticks` which of them inferred a chunk.

Command line (train.cli_lerobot; the ACT row of the visual task's evaluation is `python -m train.visual_task eval
--lerobot DIR`):

    python -m train.cli_lerobot time  CHECKPOINT --episodes 2 --json   # per-tick inference time in flight
    python -m train.cli_lerobot export CHECKPOINT --out act_chunk.onnx --json   # ACT chunk -> ONNX, parity
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deploy.contract import (
    ACTION_NAMES,
    SETPOINT_NAMES,
    STATE_NAMES,
    action_is_finite,
    action_to_sticks,
    setpoint_vector,
    state_vector,
)
from pilot.highlevel.shared import Pose, Setpoint, SharedState, Sticks
from train.errors import TrainError
from train.features import IMAGE_KEY

STATE_KEY = "observation.state"
SETPOINT_KEY = "observation.setpoint"
ACTION_KEY = "action"
FEEDABLE = (STATE_KEY, SETPOINT_KEY, IMAGE_KEY)


class LerobotCheckpointError(TrainError, ValueError):
    """A folder that is not a loadable lerobot checkpoint, or one the drone cannot feed."""


def checkpoint_dir(path: str | Path) -> Path:
    """The pretrained_model folder of a lerobot-train checkpoint: path itself, or
    path/pretrained_model (a checkpoints/NNNNNN folder), or path/checkpoints/last/pretrained_model
    (lerobot-train's --output_dir)."""
    p = Path(path)
    for c in (p, p / "pretrained_model", p / "checkpoints" / "last" / "pretrained_model"):
        if (c / "config.json").is_file():
            return c
    if not p.exists():
        raise LerobotCheckpointError(f"lerobot checkpoint {str(p)!r} does not exist")
    raise LerobotCheckpointError(f"{str(p)!r} is not a lerobot checkpoint: no config.json in it, in pretrained_model/ or "
                                 "in checkpoints/last/pretrained_model/ (lerobot-train writes them)")


def dataset_fps(ckpt: Path) -> float:
    """Hz: the fps of the dataset the checkpoint learned from (train_config.json's dataset.root
    meta/info.json): one policy step per dataset frame."""
    tc = ckpt / "train_config.json"
    try:
        root = json.loads(tc.read_text())["dataset"]["root"]
        return float(json.loads((Path(root) / "meta" / "info.json").read_text())["fps"])
    except (OSError, KeyError, TypeError, ValueError) as e:
        raise LerobotCheckpointError(f"{ckpt}: cannot find the training dataset's fps through {tc.name} "
                                     f"(dataset.root -> meta/info.json: {e}); pass rate_hz") from None


@dataclass(frozen=True)
class CheckpointInfo:
    path: str
    # lerobot's policy type ("act", "diffusion", ...)
    policy_type: str
    # Hz: one policy step (select_action) per 1 / rate_hz s
    rate_hz: float
    # the input features it reads (FEEDABLE names) and its image (height, width), pixels
    inputs: tuple[str, ...]
    image_size: tuple[int, int] | None
    # steps per inferred chunk, steps popped before the next inference (1, 1: no chunking)
    chunk_size: int
    n_action_steps: int
    parameters: int


def load_lerobot(path: str | Path, rate_hz: float | None = None, goal_blind: bool = False,
                 n_action_steps: int | None = None):
    """(policy, preprocessor, postprocessor, CheckpointInfo) of a lerobot checkpoint, through
    lerobot's own loaders (PreTrainedConfig / policy class from_pretrained, strict; the saved
    processor pipelines). n_action_steps: steps flown from each chunk (an inference-time
    setting of lerobot's chunking policies; None: the checkpoint's). Raises
    LerobotCheckpointError with what was wrong."""
    ckpt = checkpoint_dir(path)
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies import get_policy_class, make_pre_post_processors

    # lerobot prints "Loading weights from local directory" on stdout (--json's) at every load
    with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
        try:
            cfg = PreTrainedConfig.from_pretrained(ckpt)
        except Exception as e:  # noqa: BLE001 - draccus/json/os errors all mean the same: not readable
            raise LerobotCheckpointError(f"{ckpt}/config.json is not a lerobot policy config: "
                                         f"{type(e).__name__}: {e}") from None
        cfg.device = "cpu"
        if n_action_steps is not None:
            if not hasattr(cfg, "n_action_steps"):
                raise LerobotCheckpointError(f"{ckpt}: a {cfg.type} policy has no n_action_steps to set")
            if not (isinstance(n_action_steps, int) and 1 <= n_action_steps <= getattr(cfg, "chunk_size", n_action_steps)):
                raise LerobotCheckpointError(f"{ckpt}: n_action_steps must be 1..chunk_size "
                                             f"({getattr(cfg, 'chunk_size', '?')}), got {n_action_steps!r}")
            cfg.n_action_steps = n_action_steps
        inputs = tuple(cfg.input_features)
        unknown = [k for k in inputs if k not in FEEDABLE]
        if unknown:
            raise LerobotCheckpointError(f"{ckpt}: the policy reads {unknown}, which the drone does not provide "
                                         f"(it feeds {list(FEEDABLE)})")
        if goal_blind and SETPOINT_KEY in inputs:
            raise LerobotCheckpointError(f"{ckpt}: the policy reads {SETPOINT_KEY} (the goal); the visual task's policies "
                                         "never see it (train with --policy.input_features without it)")
        act = cfg.output_features.get(ACTION_KEY)
        if act is None or tuple(act.shape) != (len(ACTION_NAMES),):
            raise LerobotCheckpointError(f"{ckpt}: the policy's output {ACTION_KEY!r} is "
                                         f"{None if act is None else list(act.shape)}, the sticks need [{len(ACTION_NAMES)}]")
        shapes = {STATE_KEY: (len(STATE_NAMES),), SETPOINT_KEY: (len(SETPOINT_NAMES),)}
        for k, want in shapes.items():
            if k in inputs and tuple(cfg.input_features[k].shape) != want:
                raise LerobotCheckpointError(f"{ckpt}: {k} is {list(cfg.input_features[k].shape)}, the drone's is {list(want)}")
        image_size = None
        if IMAGE_KEY in inputs:
            c, h, w = (int(v) for v in cfg.input_features[IMAGE_KEY].shape)
            if c != 3:
                raise LerobotCheckpointError(f"{ckpt}: {IMAGE_KEY} has {c} channels, the camera gives 3 (RGB)")
            image_size = (h, w)
        try:
            policy = get_policy_class(cfg.type).from_pretrained(ckpt, config=cfg, strict=True)
        except Exception as e:  # noqa: BLE001 - a missing, truncated or mismatched model.safetensors
            raise LerobotCheckpointError(f"{ckpt}: lerobot cannot load the {cfg.type} weights (model.safetensors): "
                                         f"{type(e).__name__}: {str(e).strip().splitlines()[0] if str(e).strip() else ''}") from None
        try:
            pre, post = make_pre_post_processors(cfg, pretrained_path=str(ckpt),
                                                 preprocessor_overrides={"device_processor": {"device": "cpu"}})
        except Exception as e:  # noqa: BLE001
            raise LerobotCheckpointError(f"{ckpt}: lerobot cannot load the processors (policy_preprocessor.json, "
                                         f"policy_postprocessor.json): {type(e).__name__}: {e}") from None
    policy.eval()
    rate = float(rate_hz) if rate_hz is not None else dataset_fps(ckpt)
    if not (math.isfinite(rate) and rate > 0):
        raise LerobotCheckpointError(f"{ckpt}: rate_hz must be > 0 Hz, got {rate!r}")
    chunk = int(getattr(cfg, "chunk_size", getattr(cfg, "horizon", 1)) or 1)
    steps = int(getattr(cfg, "n_action_steps", 1) or 1)
    info = CheckpointInfo(str(ckpt), cfg.type, rate, inputs, image_size, chunk, steps,
                          int(sum(p.numel() for p in policy.parameters())))
    return policy, pre, post, info


class LerobotPolicy:
    """A lerobot checkpoint behind deploy.runtime.OnnxPolicy's interface (the module doc).

    state: the SharedState to read "image" from (image policies); may be attached later.
    rate_hz: policy steps per second (None: the training dataset's fps).
    goal_blind: refuse a checkpoint that reads observation.setpoint.
    max_image_age_s, max_frozen_s: deploy.runtime.OnnxPolicy's image rules (s).
    """

    def __init__(self, path: str | Path, state: SharedState | None = None, rate_hz: float | None = None,
                 goal_blind: bool = False, threads: int | None = 1, max_image_age_s: float = 0.5,
                 max_frozen_s: float = 0.5, n_action_steps: int | None = None):
        import torch

        if threads is not None:
            torch.set_num_threads(threads)
        self._torch = torch
        self.policy, self.pre, self.post, self.info = load_lerobot(path, rate_hz, goal_blind, n_action_steps)
        self.state = state
        self.period_s = 1.0 / self.info.rate_hz
        self._camera = None
        if self.info.image_size is not None:
            from deploy.runtime import CameraInput

            self._camera = CameraInput("lerobot policy", *self.info.image_size, max_image_age_s, max_frozen_s)
        self._state_vec = np.zeros(len(STATE_NAMES), np.float32)
        self._setpoint_vec = np.zeros(len(SETPOINT_NAMES), np.float32)
        self.last_infer_s = math.nan  # s, wall time of the last tick
        self.tick_s: list[float] = []  # s of wall time per tick
        self.chunk_ticks: list[bool] = []  # the tick inferred a chunk (the queue was empty)
        self.reset()

    def attach(self, state: SharedState) -> None:
        self.state = state

    # -- Controller --

    def reset(self, pose: Pose | None = None) -> None:
        """A new episode: lerobot's policy.reset() (ACT: an empty queue) and the processors'."""
        self.policy.reset()
        self.pre.reset()
        self.post.reset()
        self._clock = 0.0  # s of policy time since reset
        self._next_step = 0.0  # s: when the next select_action is due
        self._started = False
        self._action = np.full(len(ACTION_NAMES), np.nan, np.float32)
        if self._camera is not None:
            self._camera.reset()

    def engage(self, human_sticks: Sticks, pose: Pose | None = None) -> None:
        self.reset(pose)

    def compute(self, pose: Pose, setpoint: Setpoint, dt: float) -> Sticks:
        a = self.infer(pose, setpoint, dt)
        if not action_is_finite(a):
            from deploy.runtime import PolicyOutputError

            raise PolicyOutputError(f"lerobot policy output {a.tolist()} is not finite")
        return action_to_sticks(a)

    def terminate(self) -> None:
        """torch cannot stop a forward pass from another thread: the watchdog's breach
        stands and the late run finishes on its own."""

    # -- the tick --

    def infer(self, pose: Pose, setpoint: Setpoint, dt: float) -> np.ndarray:
        """The raw action (4,) for this tick: a new policy step every 1 / rate_hz s of policy
        time (select_action: a chunk when ACT's queue is empty, else the queue's next step),
        the last step's action held in between."""
        t0 = time.perf_counter()
        if self._started:
            self._clock += dt
        self._started = True
        chunk = False
        if self._clock >= self._next_step - 1e-9:
            self._next_step += self.period_s
            chunk = self._queue_empty()
            self._action = self._step(pose, setpoint)
        self.last_infer_s = time.perf_counter() - t0
        self.tick_s.append(self.last_infer_s)
        self.chunk_ticks.append(chunk)
        return self._action

    def _queue_empty(self) -> bool:
        q = getattr(self.policy, "_action_queue", None)
        return q is None or len(q) == 0

    def _step(self, pose: Pose, setpoint: Setpoint) -> np.ndarray:
        from lerobot.policies.utils import prepare_observation_for_inference

        inputs = self.info.inputs
        obs: dict[str, np.ndarray] = {}
        if STATE_KEY in inputs:
            obs[STATE_KEY] = state_vector(pose, self._state_vec).copy()
        if SETPOINT_KEY in inputs:
            obs[SETPOINT_KEY] = setpoint_vector(setpoint, self._setpoint_vec).copy()
        if IMAGE_KEY in inputs:
            obs[IMAGE_KEY] = self._camera.read(self.state)[0]  # deploy.runtime's image rules
        torch = self._torch
        with torch.inference_mode():
            batch = prepare_observation_for_inference(obs, torch.device("cpu"))
            action = self.post(self.policy.select_action(self.pre(batch)))
        return np.asarray(action.reshape(-1).numpy(), np.float32)

    def timing(self) -> dict:
        """Wall time per tick (ms): every tick, the ticks that inferred a chunk, the others."""
        t = np.asarray(self.tick_s) * 1e3
        c = np.asarray(self.chunk_ticks, bool)
        return tick_stats(t, c)


def tick_stats(tick_ms: np.ndarray, chunk: np.ndarray) -> dict:
    """{"all"|"chunk"|"other": {ticks, mean_ms, p50_ms, p99_ms, max_ms}} of per-tick wall times."""
    def s(x):
        if len(x) == 0:
            return {"ticks": 0, "mean_ms": math.nan, "p50_ms": math.nan, "p99_ms": math.nan, "max_ms": math.nan}
        return {"ticks": len(x), "mean_ms": float(np.mean(x)), "p50_ms": float(np.percentile(x, 50)),
                "p99_ms": float(np.percentile(x, 99)), "max_ms": float(np.max(x))}

    return {"all": s(tick_ms), "chunk": s(tick_ms[chunk]), "other": s(tick_ms[~chunk])}


@dataclass(frozen=True)
class GuardedLerobot:
    """Picklable factory (train.visual_task's rows): the lerobot policy under the guard with
    the PID beside it, as GuardedOnnx builds the ONNX policies (deploy.guard; lockstep: the
    inference takes a modelled 1 ms of sim time, so the flight does not depend on this
    machine's load; `python -m train.cli_lerobot time` gives the wall times)."""

    path: str
    goal_blind: bool = True
    # steps flown from each chunk (None: the checkpoint's)
    n_action_steps: int | None = None

    def __call__(self):
        from deploy.guard import GuardedController
        from deploy.watchdog import InferenceTiming
        from pilot.highlevel.control import CascadePid

        policy = LerobotPolicy(self.path, goal_blind=self.goal_blind, n_action_steps=self.n_action_steps)
        return GuardedController(policy, CascadePid(), timing=InferenceTiming(clock="modelled"))


def row_name(path: str | Path) -> str:
    """The evaluation row's name of a checkpoint: lerobot_<type>_<run>, run = the folder that
    holds checkpoints/ (lerobot-train's --output_dir), else the folder given."""
    ckpt = checkpoint_dir(path)
    policy_type = json.loads((ckpt / "config.json").read_text()).get("type", "policy")
    parts = ckpt.resolve().parts
    run = parts[parts.index("checkpoints") - 1] if "checkpoints" in parts[1:] else Path(path).resolve().name
    return f"lerobot_{policy_type}_{run}"
