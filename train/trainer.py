"""Behaviour cloning on CPU (or GPUs): a policy learns the demonstrator's sticks from a dataset.

    result = train("datasets/circle", "runs/mlp", TrainConfig(policy="mlp"))
    policy, meta = load_checkpoint(result.checkpoint)

Recipe (TrainConfig defaults): the history policy (5 frames), AdamW, cosine learning-rate
decay, MSE on standardized actions, global batch 512, up to 60 epochs, early stopping when the
validation loss (held-out episodes) has not improved for `patience` epochs; gradients clipped;
one torch thread per process (fastest on a shared 2-core machine: bench/bench_train.py).

Reaction delay: a human demonstrator moves the sticks ~0.2 s after seeing the drone, so the
sticks at t answer the state at t - 0.2 s. Pairing the state at t with the sticks at t + delay
teaches the policy what the pilot meant, without the pilot's lag; the delay is estimated from
the training episodes (`estimate_action_delay`: the shift at which a linear least-squares fit
of sticks on features is best; ~0 for the PID expert's own data) and kept in config.json. Seeded: the same seed, data and
thread count give the same weights (the initial weights come from torch.manual_seed(seed),
the batch order of epoch e from numpy's default_rng([seed, e])).

Checkpoints (a folder): `model.safetensors` (weights and normalization buffers) and
`config.json` (policy type and config, training config, feature stats, dataset, contract
fields, losses) for the best validation loss; `last/` holds the latest epoch plus
`training_state.pt` (optimizer, scheduler, counters) to resume from. With `keep_every` = k,
every k-th epoch's weights are also kept in `epochs/epoch_NNN/` (same format): candidates to
choose by flying (train.select), since the lowest validation loss is not always the policy
that flies best.

Row weights (`train(..., row_weights=w)`, w[i] >= 0 an integer per dataset frame): a state row
is trained on w[label row] times per epoch (its action row's weight; 0 leaves it out, as a
frame the policy flew itself, whose action is no label); validation counts rows the same way.
train.improve weights intervention frames this way.

Data parallel: under `torchrun --nproc_per_node=N` (env WORLD_SIZE > 1) each process trains
on its 1/N share of every global batch inside DistributedDataParallel (gloo on CPU, nccl on
GPUs); gradients are averaged, so N processes follow the same path as one with the same
global batch. Only rank 0 writes checkpoints and shows progress.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from deploy.contract import ACTION_NAMES, ATTITUDE_NAMES, SETPOINT_NAMES, STATE_NAMES
from deploy.history import pick_past_commands
from train.features import ATTITUDE_KEY, IMAGE_KEY
from train.data import DatasetError, PolicyData, load_dataset, rows_of, shifted_rows, split_episodes, window_indices
from train.policies import (DEFAULT_HISTORY, FEATURE_NAMES, POLICIES, PilotPolicy, build_policy,
                            observation_features)
from train.errors import TrainError

CHECKPOINT_FORMAT = "cyberpilot.checkpoint"
CHECKPOINT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
STATE_FILE = "training_state.pt"


class CheckpointError(TrainError, ValueError):
    """A checkpoint is missing, malformed, or of another policy type than asked for."""


@dataclass(frozen=True)
class TrainConfig:
    # policy type (train.policies.POLICIES); history flew best (bench/bench_train.py)
    policy: str = "history"
    # frames of history (None: the type's default, train.policies.DEFAULT_HISTORY)
    history: int | None = None
    # hidden layer widths
    hidden: tuple[int, ...] = (256, 256)
    # passes over the training episodes (at most; early stopping may end sooner)
    epochs: int = 60
    # samples per optimizer step, over all processes
    batch_size: int = 512
    # AdamW learning rate (peak), 1/step
    lr: float = 2e-3
    weight_decay: float = 1e-5
    # "cosine" (to lr_min_fraction * lr at the last epoch), "step" (x0.3 every third of the
    # epochs) or "constant"
    lr_schedule: str = "cosine"
    lr_min_fraction: float = 0.02
    # "mse" or "huber" on standardized actions
    loss: str = "mse"
    huber_delta: float = 1.0
    # gradient-norm clip (0: off)
    grad_clip: float = 1.0
    # share of episodes held out for validation (by episode, never by frame)
    val_fraction: float = 0.2
    # epochs without a better validation loss before stopping (0: never stop early)
    patience: int = 10
    # the validation loss must drop by this fraction to count as better
    min_improvement: float = 1e-3
    seed: int = 0
    # s: the demonstrator's reaction delay to undo: the state at t is paired with the action at
    # t + delay (a human acts ~0.2 s after seeing; the policy should act at once). None:
    # estimated from the training episodes (estimate_action_delay); 0: no shift
    action_delay_s: float | None = None
    # s: the longest delay the estimate considers
    max_action_delay_s: float = 0.4
    # torch intra-op threads per process (None: 1, the fastest on a shared 2-core machine)
    threads: int | None = None
    # minutes of wall time after which training stops at the end of an epoch (None: no limit)
    max_minutes: float | None = None
    # cnn: folder of the decoded camera frames (train.vision_data; None: ~/.cache/cyberpilot/frames,
    # "" = decode every run)
    frame_cache_dir: str | None = None
    # keep every k-th epoch's weights in epochs/epoch_NNN (0: only the best and the last)
    keep_every: int = 0
    # cnn: its own past commands as an input (deploy.contract command_history; 0: none) and s
    # between them; in training they are the dataset's actions that far before each label
    command_history: int = 0
    command_period_s: float = 0.5
    # cnn: the T265's roll, pitch and their rates as an input (the dataset's observation.attitude;
    # deploy.contract attitude_names)
    attitude: bool = False

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise ValueError(f"TrainConfig.policy must be one of {sorted(POLICIES)}, got {self.policy!r}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        for name in ("epochs", "batch_size"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"TrainConfig.{name} must be an integer >= 1, got {v!r}")
        if self.history is not None and not (isinstance(self.history, int) and self.history >= 1):
            raise ValueError(f"TrainConfig.history must be an integer >= 1 or None, got {self.history!r}")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f"TrainConfig.lr must be > 0, got {self.lr!r}")
        if self.lr_schedule not in ("cosine", "step", "constant"):
            raise ValueError(f"TrainConfig.lr_schedule must be cosine, step or constant, got {self.lr_schedule!r}")
        if self.loss not in ("mse", "huber"):
            raise ValueError(f"TrainConfig.loss must be 'mse' or 'huber', got {self.loss!r}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"TrainConfig.val_fraction must be in [0, 1), got {self.val_fraction!r}")
        if self.patience < 0:
            raise ValueError(f"TrainConfig.patience must be >= 0 epochs, got {self.patience!r}")
        if not (isinstance(self.keep_every, int) and self.keep_every >= 0):
            raise ValueError(f"TrainConfig.keep_every must be an integer >= 0 epochs, got {self.keep_every!r}")
        if not (isinstance(self.command_history, int) and self.command_history >= 0):
            raise ValueError(f"TrainConfig.command_history must be an integer >= 0, got {self.command_history!r}")
        if self.command_history and self.policy != "cnn":
            raise ValueError(f"TrainConfig.command_history is a cnn input; the {self.policy!r} policy has none")
        if self.attitude and self.policy != "cnn":
            raise ValueError(f"TrainConfig.attitude is a cnn input; the {self.policy!r} policy has none")
        if not (self.command_period_s > 0 and math.isfinite(self.command_period_s)):
            raise ValueError(f"TrainConfig.command_period_s must be > 0 s, got {self.command_period_s!r}")

    @property
    def frames(self) -> int:
        return self.history if self.history is not None else DEFAULT_HISTORY[self.policy]


@dataclass
class TrainResult:
    # folder of the best checkpoint (model.safetensors + config.json)
    checkpoint: Path
    # per epoch: {"epoch", "train_loss", "val_loss", "lr", "samples_per_s", "wall_s"}
    epochs: list[dict] = field(default_factory=list)
    # best validation loss (standardized action MSE/Huber), or the last training loss without validation
    best_val_loss: float = math.nan
    # samples per second over the whole run (all processes), s of wall time
    samples_per_s: float = math.nan
    wall_s: float = math.nan
    stopped_early: bool = False


# --- distributed -------------------------------------------------------------------------


@dataclass(frozen=True)
class _Dist:
    rank: int = 0
    world: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def main(self) -> bool:
        return self.rank == 0


def _init_distributed() -> _Dist:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return _Dist()
    import torch.distributed as dist

    use_cuda = torch.cuda.is_available()
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
    rank = dist.get_rank()
    device = torch.device("cpu")
    if use_cuda:
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        device = torch.device("cuda", local)
    return _Dist(rank, dist.get_world_size(), device)


# --- stats -------------------------------------------------------------------------------


def _stats(x: np.ndarray) -> dict:
    return {"mean": x.mean(axis=0).astype(float).tolist(), "std": x.std(axis=0).astype(float).tolist()}


def dataset_stats(data: PolicyData, rows: np.ndarray, label_rows: np.ndarray | None = None) -> dict:
    """Mean and std of the raw features, the policy's observation features (over `rows`, the
    training frames) and the actions (over label_rows, default rows)."""
    label_rows = rows if label_rows is None else label_rows
    with torch.no_grad():
        feats = observation_features(torch.from_numpy(data.state[rows]), torch.from_numpy(data.setpoint[rows])).numpy()
    extra = {}
    if data.attitude is not None:
        extra[ATTITUDE_KEY] = {**_stats(data.attitude[rows]), "names": list(ATTITUDE_NAMES)}
    return {**extra, "observation.state": {**_stats(data.state[rows]), "names": list(STATE_NAMES)},
            "observation.setpoint": {**_stats(data.setpoint[rows]), "names": list(SETPOINT_NAMES)},
            "action": {**_stats(data.action[label_rows]), "names": list(ACTION_NAMES)},
            "features": {**_stats(feats), "names": list(FEATURE_NAMES)}}  # fmt: skip


def estimate_action_delay(data: PolicyData, rows: np.ndarray, max_s: float = 0.4) -> tuple[int, dict]:
    """The demonstrator's reaction delay, in frames: the shift k (0 .. max_s * fps) for which a
    linear least-squares map from the observation features at t to the roll, pitch and
    throttle sticks at t + k fits best (mean R^2). Returns (k, {k: mean R^2})."""
    with torch.no_grad():
        feats = observation_features(torch.from_numpy(data.state), torch.from_numpy(data.setpoint)).double().numpy()
    fit: dict = {}
    for k in range(0, int(round(max_s * data.fps)) + 1, max(1, int(round(0.02 * data.fps)))):
        x_rows, y_rows = shifted_rows(data.episode_index, rows, k)
        if len(x_rows) < 50:
            break
        X = np.c_[feats[x_rows], np.ones(len(x_rows))]
        Y = data.action[y_rows][:, :3].astype(np.float64)
        coef, *_ = np.linalg.lstsq(X, Y, rcond=None)
        var = Y.var(axis=0)
        r2 = 1.0 - (Y - X @ coef).var(axis=0) / np.where(var > 0, var, 1.0)
        fit[k] = float(r2.mean())
    best = max(fit, key=fit.get) if fit else 0
    return int(best), {str(k): round(v, 4) for k, v in fit.items()}


def apply_stats(policy: PilotPolicy, stats: dict) -> None:
    policy.obs_norm.set_stats(stats["features"]["mean"], stats["features"]["std"])
    policy.action_norm.set_stats(stats["action"]["mean"], stats["action"]["std"])
    if hasattr(policy, "pixel_norm") and IMAGE_KEY in stats:  # cnn: the pixels' RGB 0..1 stats
        policy.pixel_norm.set_stats(stats[IMAGE_KEY]["mean"], stats[IMAGE_KEY]["std"])
    if getattr(policy, "attitude_enabled", False):  # cnn reading the attitude
        policy.attitude_norm.set_stats(stats[ATTITUDE_KEY]["mean"], stats[ATTITUDE_KEY]["std"])


# --- checkpoints -------------------------------------------------------------------------


def save_checkpoint(folder: Path, policy: PilotPolicy, meta: dict) -> Path:
    from safetensors.torch import save_file

    folder.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in policy.state_dict().items()}
    tmp = folder / (WEIGHTS_FILE + ".tmp")
    save_file(state, str(tmp), metadata={"format": CHECKPOINT_FORMAT, "policy_type": policy.policy_type})
    tmp.replace(folder / WEIGHTS_FILE)
    tmp = folder / (CONFIG_FILE + ".tmp")
    tmp.write_text(json.dumps(meta, indent=1, sort_keys=True))
    tmp.replace(folder / CONFIG_FILE)
    return folder


def read_checkpoint_config(path: str | Path) -> dict:
    """The config.json of a checkpoint folder (or of the folder holding model.safetensors)."""
    folder = Path(path)
    if folder.is_file():
        folder = folder.parent
    cfg_path = folder / CONFIG_FILE
    if not (folder / WEIGHTS_FILE).is_file() or not cfg_path.is_file():
        raise CheckpointError(f"{path}: not a cyberpilot checkpoint (needs {WEIGHTS_FILE} and {CONFIG_FILE}; "
                              "`cyberpilot train --out DIR` writes them)")
    try:
        meta = json.loads(cfg_path.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{cfg_path}: not valid JSON ({e})") from None
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{cfg_path}: format is {meta.get('format')!r}, not {CHECKPOINT_FORMAT!r}")
    if meta.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"{cfg_path}: checkpoint version {meta.get('version')!r} is not supported "
                              f"(this build reads {CHECKPOINT_VERSION})")
    return meta


def load_checkpoint(path: str | Path, expect_type: str | None = None) -> tuple[PilotPolicy, dict]:
    """(policy in eval mode, its config.json) from a checkpoint folder. expect_type: raise
    CheckpointError if the checkpoint holds another policy type."""
    from safetensors.torch import load_file

    folder = Path(path)
    if folder.is_file():
        folder = folder.parent
    meta = read_checkpoint_config(folder)
    ptype = meta.get("policy_type")
    if expect_type is not None and ptype != expect_type:
        raise CheckpointError(f"{folder}: checkpoint holds a {ptype!r} policy, not {expect_type!r}")
    try:
        policy = build_policy(ptype, **meta["policy_config"])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{folder}: cannot rebuild the policy from config.json ({e})") from None
    state = load_file(str(folder / WEIGHTS_FILE))
    try:
        policy.load_state_dict(state)
    except RuntimeError as e:
        raise CheckpointError(f"{folder}: weights do not fit a {ptype!r} policy with {meta['policy_config']} ({e})") from None
    policy.eval()
    return policy, meta


# --- training ----------------------------------------------------------------------------


def _lr_factor(cfg: TrainConfig, epoch: int) -> float:
    """Learning-rate multiplier for an epoch (0-based)."""
    if cfg.lr_schedule == "constant" or cfg.epochs == 1:
        return 1.0
    if cfg.lr_schedule == "step":
        return 0.3 ** (epoch // max(1, math.ceil(cfg.epochs / 3)))
    lo = cfg.lr_min_fraction
    return lo + (1.0 - lo) * 0.5 * (1.0 + math.cos(math.pi * epoch / (cfg.epochs - 1)))


def _loss_fn(cfg: TrainConfig) -> nn.Module:
    return nn.MSELoss() if cfg.loss == "mse" else nn.HuberLoss(delta=cfg.huber_delta)


def _batches(n: int, global_batch: int, seed: int, epoch: int) -> np.ndarray:
    """[steps, global_batch] positions into the training rows for one epoch (last partial
    batch dropped, so every step has the same global batch on any number of processes)."""
    perm = np.random.default_rng([seed, epoch]).permutation(n)
    steps = n // global_batch
    return perm[: steps * global_batch].reshape(steps, global_batch)


def train(dataset: str | Path | PolicyData, out_dir: str | Path, config: TrainConfig | None = None,
          resume: str | Path | None = None, progress: bool = True,
          row_weights: np.ndarray | None = None) -> TrainResult:
    """Train a policy on a dataset folder (or loaded PolicyData); checkpoints go to out_dir.
    resume: a checkpoint folder written by an earlier run (out_dir/last) to continue from.
    row_weights: [N] integer weights per frame (the module doc; None: every frame once)."""
    cfg = config or TrainConfig()
    dist = _init_distributed()
    torch.set_num_threads(cfg.threads or 1)
    data = dataset if isinstance(dataset, PolicyData) else load_dataset(dataset)
    out = Path(out_dir)
    if cfg.attitude and data.attitude is None:
        raise DatasetError(f"{data.root}: the policy reads the attitude but the dataset has no {ATTITUDE_KEY} (converted "
                           "from recordings made before the recorder logged roll and pitch): record again, or train "
                           "without --attitude")

    rows = _training_rows(data, cfg, row_weights)
    stats = dataset_stats(data, rows.train, rows.train_labels)
    frames = None
    if cfg.policy == "cnn":  # the camera frames, decoded once (train.vision_data)
        frames, stats[IMAGE_KEY] = _camera_frames(data, cfg, rows, progress and dist.main)
    policy = _new_policy(cfg, stats, frames)
    global_batch, local_batch = _batch_sizes(len(rows.train), cfg.batch_size, dist)
    tensors = _Tensors.on_device(data, rows, cfg.frames, dist.device, frames, cfg.command_history,
                                 cfg.command_period_s, cfg.attitude)
    policy.to(dist.device)
    model = _data_parallel(policy, dist)
    opt = torch.optim.AdamW(policy.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    loss_fn = _loss_fn(cfg)

    start_epoch, best, bad_epochs, log = 0, math.inf, 0, []
    if resume is not None:
        start_epoch, best, bad_epochs, log = _resume(Path(resume), cfg, policy, opt, dist.device)
    meta = _checkpoint_meta(cfg, policy, stats, data, rows)
    if frames is not None:
        meta["contract"]["image"] = _image_contract(policy, data)
    if row_weights is not None:
        w = np.asarray(row_weights)
        meta["row_weights"] = {"frames_by_weight": {str(int(k)): int(n) for k, n in zip(*np.unique(w, return_counts=True))},
                               "train_samples": len(rows.train), "val_samples": len(rows.val)}

    steps_per_epoch = len(rows.train) // global_batch
    bar = _progress_bar(cfg, steps_per_epoch * (cfg.epochs - start_epoch)) if progress and dist.main else None
    t0 = time.perf_counter()
    train_s, samples = 0.0, 0
    stopped_early = False
    policy.train()
    for epoch in range(start_epoch, cfg.epochs):
        lr = cfg.lr * _lr_factor(cfg, epoch)
        for g in opt.param_groups:
            g["lr"] = lr
        te = time.perf_counter()
        batches = _batches(len(rows.train), global_batch, cfg.seed, epoch)
        run_loss = _train_epoch(model, policy, opt, loss_fn, tensors, batches, local_batch, dist, cfg.grad_clip, bar)
        dt = time.perf_counter() - te
        train_s += dt
        samples += len(batches) * global_batch
        train_loss = _mean_over_ranks(run_loss / max(1, len(batches)), dist)
        val_loss = _validation_loss(policy, tensors, loss_fn)
        rec = {"epoch": epoch, "train_loss": train_loss, "val_loss": val_loss, "lr": lr,
               "samples_per_s": len(batches) * global_batch / dt if dt > 0 else math.nan,
               "wall_s": time.perf_counter() - t0}
        log.append(rec)
        score = val_loss if math.isfinite(val_loss) else train_loss
        improved = _improved(score, best, cfg.min_improvement)
        if improved:
            best, bad_epochs = score, 0
        else:
            bad_epochs += 1
        if dist.main:
            _checkpoint_epoch(out, policy, meta, opt, epoch, best, bad_epochs, log, improved,
                              keep=bool(cfg.keep_every) and (epoch + 1) % cfg.keep_every == 0)
        if bar is not None:
            bar.set_postfix(epoch=epoch, loss=f"{train_loss:.4f}", val=f"{val_loss:.4f}",
                            samples_s=f"{rec['samples_per_s']:.0f}", refresh=False)
        if (cfg.patience and bad_epochs >= cfg.patience) or (
                cfg.max_minutes is not None and (time.perf_counter() - t0) > 60.0 * cfg.max_minutes):
            stopped_early = True
            break
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t0
    if dist.world > 1:
        import torch.distributed as tdist

        tdist.barrier()
    return TrainResult(out, log, best, samples / train_s if train_s > 0 else math.nan, wall, stopped_early)


# --- the steps of train() ----------------------------------------------------------------


@dataclass(frozen=True)
class _Rows:
    """Which dataset frames train and validate: held-out episodes, and the action rows paired
    with each state row after undoing the demonstrator's reaction delay."""

    train_episodes: np.ndarray
    val_episodes: np.ndarray
    # frame indexes of the states, and of the actions they are paired with (shifted by `shift`)
    train: np.ndarray
    train_labels: np.ndarray
    val: np.ndarray
    val_labels: np.ndarray
    # frames: the reaction delay undone, and the fit it was estimated from ({} if given)
    shift: int
    delay_fit: dict


def _weighted(rows: np.ndarray, labels: np.ndarray, weights: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Each (state row, label row) pair repeated weights[label row] times (0: left out)."""
    if weights is None:
        return rows, labels
    k = np.rint(weights[labels]).astype(np.int64)
    return np.repeat(rows, k), np.repeat(labels, k)


def _training_rows(data: PolicyData, cfg: TrainConfig, row_weights: np.ndarray | None = None) -> _Rows:
    if row_weights is not None:
        row_weights = np.asarray(row_weights, np.float64).reshape(-1)
        if len(row_weights) != len(data):
            raise ValueError(f"row_weights has {len(row_weights)} values for {len(data)} frames")
        if not (np.isfinite(row_weights).all() and (row_weights >= 0).all()
                and np.array_equal(row_weights, np.rint(row_weights))):
            raise ValueError("row_weights must be integers >= 0 (times a frame counts per epoch)")
        if not row_weights.any():
            raise DatasetError(f"{data.root}: every frame has weight 0: nothing to train on")
    train_eps, val_eps = split_episodes(data.episodes, cfg.val_fraction, cfg.seed)
    train_rows, val_rows = rows_of(data, train_eps), rows_of(data, val_eps)
    if cfg.action_delay_s is None:
        shift, delay_fit = estimate_action_delay(data, train_rows, cfg.max_action_delay_s)
    else:
        shift, delay_fit = int(round(cfg.action_delay_s * data.fps)), {}
    train_rows, train_lbl = _weighted(*shifted_rows(data.episode_index, train_rows, shift), row_weights)
    val_rows, val_lbl = _weighted(*shifted_rows(data.episode_index, val_rows, shift), row_weights)
    return _Rows(train_eps, val_eps, train_rows, train_lbl, val_rows, val_lbl, shift, delay_fit)


def _new_policy(cfg: TrainConfig, stats: dict, frames: np.ndarray | None = None) -> PilotPolicy:
    """The untrained policy: initial weights from torch.manual_seed(cfg.seed), the dataset's
    normalization (cnn: its image size from the frames)."""
    torch.manual_seed(cfg.seed)
    extra = {} if frames is None else {"image_size": tuple(frames.shape[1:3]), "command_history": cfg.command_history,
                                       "command_period_s": cfg.command_period_s, "attitude": cfg.attitude}
    policy = build_policy(cfg.policy, history=cfg.frames, hidden=cfg.hidden, **extra)
    apply_stats(policy, stats)
    return policy


def _batch_sizes(n_train: int, batch_size: int, dist: _Dist) -> tuple[int, int]:
    """(global, per-process) batch: at most batch_size and the training frames, a multiple of
    the process count."""
    global_batch = min(batch_size, n_train)
    global_batch -= global_batch % dist.world
    if global_batch < dist.world:
        raise ValueError(f"{n_train} training frames cannot fill a batch on {dist.world} processes")
    return global_batch, global_batch // dist.world


@dataclass(frozen=True)
class _Tensors:
    """The dataset on the training device: whole columns, the history windows of the training
    and validation frames ([n, H] frame indexes) and the frames of their target actions."""

    state: torch.Tensor
    setpoint: torch.Tensor
    action: torch.Tensor
    train_windows: torch.Tensor
    val_windows: torch.Tensor
    train_targets: torch.Tensor
    val_targets: torch.Tensor
    # cnn: every row's camera frame [N, H, W, 3] uint8 (None: no image input)
    images: torch.Tensor | None = None
    # cnn with command_history K: [n, K] rows of the past commands paired with each training /
    # validation window (None: no such input)
    train_past: torch.Tensor | None = None
    val_past: torch.Tensor | None = None
    # cnn reading the attitude: every row's observation.attitude [N, 4] (None: not read)
    attitude: torch.Tensor | None = None

    @classmethod
    def on_device(cls, data: PolicyData, rows: _Rows, history: int, dev: torch.device,
                  frames: np.ndarray | None = None, command_history: int = 0,
                  command_period_s: float = 0.5, attitude: bool = False) -> "_Tensors":
        images = None if frames is None else torch.from_numpy(np.ascontiguousarray(frames)).to(dev)
        past = [None, None]
        if command_history:
            past = [torch.from_numpy(past_command_rows(data.episode_index, lbl, command_history,
                                                       command_period_s * data.fps)).to(dev)
                    for lbl in (rows.train_labels, rows.val_labels)]  # fmt: skip
        return cls(torch.from_numpy(data.state).to(dev), torch.from_numpy(data.setpoint).to(dev),
                   torch.from_numpy(data.action).to(dev),
                   torch.from_numpy(window_indices(data.episode_index, history, rows.train)).to(dev),
                   torch.from_numpy(window_indices(data.episode_index, history, rows.val)).to(dev),
                   torch.from_numpy(rows.train_labels).to(dev), torch.from_numpy(rows.val_labels).to(dev),
                   images, *past, torch.from_numpy(data.attitude).to(dev) if attitude else None)  # fmt: skip

    def inputs(self, w: torch.Tensor, past: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """The policy's inputs (its forward's keywords) for windows w [B, H]: state, setpoint,
        and for a cnn the newest frame's image [B, 3, H, W] RGB 0..1 (the contract's layout),
        given past ([B, K] rows) its past commands [B, K, 4], and the windows' attitude [B, H, 4]
        where it reads it."""
        out = {"state": self.state[w], "setpoint": self.setpoint[w]}
        if self.images is not None:
            out["image"] = self.images[w[:, -1]].permute(0, 3, 1, 2).float().mul_(1.0 / 255.0)
        if past is not None:
            out["past_action"] = self.action[past]
        if self.attitude is not None:
            out["attitude"] = self.attitude[w]
        return out


def past_command_rows(episode_index: np.ndarray, label_rows: np.ndarray, count: int, period_frames: float) -> np.ndarray:
    """[len(label_rows), count] rows of the commands a policy fed its own past commands sees
    when it gives the action of each label row: deploy.history.pick_past_commands on the frame
    grid (time = row number), clamped at the episode's first row (the runtime's seed: the
    human's sticks at engage)."""
    n = len(episode_index)
    rows = np.asarray(label_rows, dtype=np.int64)
    if n == 0 or rows.size == 0:
        return np.zeros((rows.size, count), np.int64)
    is_start = np.r_[True, episode_index[1:] != episode_index[:-1]]
    start_of = np.maximum.accumulate(np.where(is_start, np.arange(n), 0))
    idx = pick_past_commands(np.arange(n, dtype=np.float64), rows, count, period_frames)
    return np.maximum(idx, start_of[rows][:, None])


def _data_parallel(policy: PilotPolicy, dist: _Dist) -> nn.Module:
    """The module the training steps call: the policy, or its DistributedDataParallel wrapper."""
    if dist.world == 1:
        return policy
    from torch.nn.parallel import DistributedDataParallel

    dev = dist.device
    return DistributedDataParallel(policy, device_ids=[dev.index] if dev.type == "cuda" else None)


def _checkpoint_meta(cfg: TrainConfig, policy: PilotPolicy, stats: dict, data: PolicyData, rows: _Rows) -> dict:
    """config.json of the run's checkpoints (train() adds the epoch, best loss and log)."""
    return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "policy_type": cfg.policy,
            "policy_config": policy.config(), "train_config": _jsonable(dataclasses.asdict(cfg)),
            "stats": stats,
            "dataset": {"repo_id": data.repo_id, "root": data.root, "fps": data.fps, "frames": len(data),
                        "train_episodes": rows.train_episodes.tolist(), "val_episodes": rows.val_episodes.tolist()},
            "action_delay": {"frames": rows.shift, "s": rows.shift / data.fps, "fit_r2_by_frames": rows.delay_fit},
            "contract": {"policy_type": cfg.policy, "rate_hz": data.fps, "history": cfg.frames, "channel_map": "AETR",
                         "state_names": list(STATE_NAMES), "setpoint_names": list(SETPOINT_NAMES),
                         "action_names": list(ACTION_NAMES), "source_dataset": data.repo_id,
                         "command_history": cfg.command_history, "command_period_s": cfg.command_period_s,
                         **({"attitude_names": list(ATTITUDE_NAMES)} if cfg.attitude else {})}}  # fmt: skip


def _camera_frames(data: PolicyData, cfg: TrainConfig, rows: _Rows, progress: bool) -> tuple[np.ndarray, dict]:
    """cnn: every row's camera frame (decoded once through lerobot, cached) and the pixels'
    stats over the training rows."""
    from train.vision_data import load_frames, pixel_stats

    cache = cfg.frame_cache_dir
    if cache is None:
        cache = str(Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "cyberpilot" / "frames")
    frames, rep = load_frames(data, IMAGE_KEY, cache or None)
    if progress:
        how = f"from the cache {rep.cache_path}" if rep.from_cache else \
            f"decoded in {rep.decode_s:.1f} s ({rep.frames_per_s:.0f} frames/s)"
        print(f"train cnn: {rep.frames} camera frames {rep.size[0]}x{rep.size[1]} {how}", file=sys.stderr, flush=True)
    return frames, pixel_stats(frames, rows.train)


def _image_contract(policy: PilotPolicy, data: PolicyData) -> dict:
    """The contract's image input (deploy.contract.ImageSpec fields) of a cnn policy."""
    h, w = policy.image_size
    return {"key": IMAGE_KEY, "height": int(h), "width": int(w)}


def _progress_bar(cfg: TrainConfig, steps: int):
    from tqdm import tqdm

    return tqdm(total=steps, desc=f"train {cfg.policy}", unit="step", file=sys.stderr, dynamic_ncols=True,
                mininterval=0.5)


def _train_epoch(model: nn.Module, policy: PilotPolicy, opt, loss_fn: nn.Module, t: _Tensors, batches: np.ndarray,
                 local_batch: int, dist: _Dist, grad_clip: float, bar) -> float:
    """One pass over the epoch's batches (this process's share of each); the summed batch loss."""
    run_loss = 0.0
    for b in batches:
        mine = torch.from_numpy(b[dist.rank * local_batch:(dist.rank + 1) * local_batch]).to(dist.device)
        w = t.train_windows[mine]
        pred = model(**t.inputs(w, None if t.train_past is None else t.train_past[mine]), normalized=True)
        loss = loss_fn(pred, policy.action_norm(t.action[t.train_targets[mine]]))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if grad_clip > 0:
            nn.utils.clip_grad_norm_(policy.parameters(), grad_clip)
        opt.step()
        run_loss += float(loss.detach())
        if bar is not None:
            bar.update(1)
    return run_loss


def _validation_loss(policy: PilotPolicy, t: _Tensors, loss_fn: nn.Module) -> float:
    """Mean loss over the validation frames (standardized actions), NaN without any."""
    n = len(t.val_windows)
    if n == 0:
        return math.nan
    policy.eval()
    total = 0.0
    with torch.no_grad():
        for i in range(0, n, 4096):
            w = t.val_windows[i:i + 4096]
            pred = policy.forward_normalized(**t.inputs(w, None if t.val_past is None else t.val_past[i:i + 4096]))
            tgt = policy.action_norm(t.action[t.val_targets[i:i + 4096]])
            total += float(loss_fn(pred, tgt)) * len(w)
    policy.train()
    return total / n


def _checkpoint_epoch(out: Path, policy: PilotPolicy, meta: dict, opt, epoch: int, best: float, bad_epochs: int,
                      log: list, improved: bool, keep: bool = False) -> None:
    """After an epoch (rank 0): out/ gets the weights if they are the best so far, out/last
    always (with the optimizer state to resume from), out/epochs/epoch_NNN when keep."""
    meta.update(epoch=epoch, best_val_loss=best, epochs_log=log)
    if improved:
        save_checkpoint(out, policy, meta)
    if keep:
        save_checkpoint(out / "epochs" / f"epoch_{epoch:03d}", policy, meta)
    _save_last(out / "last", policy, meta, opt, epoch, best, bad_epochs, log)


def _improved(score: float, best: float, min_improvement: float) -> bool:
    """Whether an epoch's score beats the best so far by the fraction min_improvement."""
    return score < best * (1.0 - min_improvement) if math.isfinite(best) else True


def _mean_over_ranks(x: float, dist: _Dist) -> float:
    if dist.world == 1:
        return x
    import torch.distributed as tdist

    t = torch.tensor([x], dtype=torch.float64, device=dist.device)
    tdist.all_reduce(t)
    return float(t.item()) / dist.world


def _jsonable(d):
    if isinstance(d, dict):
        return {k: _jsonable(v) for k, v in d.items()}
    if isinstance(d, (tuple, list)):
        return [_jsonable(v) for v in d]
    return d


def _save_last(folder: Path, policy, meta, opt, epoch, best, bad_epochs, log) -> None:
    save_checkpoint(folder, policy, meta)
    tmp = folder / (STATE_FILE + ".tmp")
    torch.save({"optimizer": opt.state_dict(), "epoch": epoch, "best": best, "bad_epochs": bad_epochs,
                "log": log, "policy_type": policy.policy_type}, tmp)
    tmp.replace(folder / STATE_FILE)


def _resume(folder: Path, cfg: TrainConfig, policy: PilotPolicy, opt, dev) -> tuple[int, float, int, list]:
    if (folder / "last" / STATE_FILE).is_file() and not (folder / STATE_FILE).is_file():
        folder = folder / "last"
    meta = read_checkpoint_config(folder)
    if meta.get("policy_type") != cfg.policy:
        raise CheckpointError(f"{folder}: cannot resume a {cfg.policy!r} run from a {meta.get('policy_type')!r} checkpoint")
    if not (folder / STATE_FILE).is_file():
        raise CheckpointError(f"{folder}: no {STATE_FILE} to resume from (resume from the run's last/ folder)")
    loaded, _ = load_checkpoint(folder, expect_type=cfg.policy)
    if loaded.config() != policy.config():
        raise CheckpointError(f"{folder}: checkpoint policy config {loaded.config()} differs from this run's {policy.config()}")
    policy.load_state_dict(loaded.state_dict())
    st = torch.load(folder / STATE_FILE, map_location=dev, weights_only=True)
    opt.load_state_dict(st["optimizer"])
    return int(st["epoch"]) + 1, float(st["best"]), int(st["bad_epochs"]), list(st["log"])
