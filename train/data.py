"""Training data: a cyberpilot LeRobot dataset read through lerobot's own loader, checked, held
in memory as arrays, split by episode, and cut into history windows.

    data = load_dataset("datasets/circle")            # LeRobotDataset(repo_id, root=...)
    train_eps, val_eps = split_episodes(data.episodes, val_fraction=0.2, seed=0)
    idx = window_indices(data.episode_index, history=10)   # [N, H] row indices

Vector features are deploy.contract's (observation.state, observation.setpoint: T265 frame,
SI units; action: normalized sticks [-1, 1]; observation.attitude where the dataset has it:
roll, pitch rad and their rates rad/s), one row per frame at the dataset's fps.

History windows: row i's window holds the H frames ending at i (oldest first, newest last,
1 / fps apart), repeating the episode's first frame where the window reaches before it;
this is what lerobot's `delta_timestamps` gives (its padding repeats the edge frame too),
built here with index arithmetic so a training epoch needs no per-sample Python.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deploy.contract import ACTION_NAMES, ATTITUDE_NAMES, SETPOINT_NAMES, STATE_NAMES
from deploy.history import pick_history
from train.features import ATTITUDE_KEY, REPO_ID_FILE, REQUIRED_FEATURES, VIDEO_BACKEND
from train.errors import TrainError

_EXPECTED = {"observation.state": STATE_NAMES, "observation.setpoint": SETPOINT_NAMES, "action": ACTION_NAMES,
             ATTITUDE_KEY: ATTITUDE_NAMES}


class DatasetError(TrainError, ValueError):
    """A dataset cannot be trained on: missing, empty, missing features, NaNs, wrong fps."""


@dataclass(frozen=True)
class PolicyData:
    """A whole dataset in memory (rows = frames, in the dataset's order)."""

    # [N, 8] float32: observation.state (STATE_NAMES; m, m/s, rad, rad/s; T265 frame)
    state: np.ndarray
    # [N, 8] float32: observation.setpoint (SETPOINT_NAMES; same frame and units)
    setpoint: np.ndarray
    # [N, 4] float32: action (ACTION_NAMES; normalized sticks, [-1, 1])
    action: np.ndarray
    # [N] int64: episode of each row
    episode_index: np.ndarray
    # [N] int64: frame within its episode (0, 1, ...)
    frame_index: np.ndarray
    # Hz: frames per second of the dataset
    fps: float
    # the dataset's repo id and its local folder
    repo_id: str
    root: str
    # [N, 4] float32: observation.attitude (ATTITUDE_NAMES; rad, rad/s), or None: the dataset has
    # none (converted from recordings made before the recorder logged it)
    attitude: np.ndarray | None = None

    @property
    def episodes(self) -> np.ndarray:
        """The episode ids, sorted."""
        return np.unique(self.episode_index)

    def __len__(self) -> int:
        return len(self.action)


def _repo_id_for(root: Path) -> str:
    """The repo id `convert --repo-id` gave the dataset, else local/<folder name>."""
    f = root / REPO_ID_FILE
    return json.loads(f.read_text())["repo_id"] if f.is_file() else f"local/{root.name}"


def load_dataset(path: str | Path, repo_id: str | None = None, expected_fps: float | None = None,
                 fps_tolerance_hz: float = 1e-6) -> PolicyData:
    """Read a LeRobot dataset from its local folder through `LeRobotDataset(repo_id, root=path)`
    and check what training needs. Never downloads: the folder must hold meta/info.json.

    expected_fps: Hz; when given, a dataset at another rate is an error (a policy is trained
    for one rate). Raises DatasetError naming what is wrong."""
    root = Path(path)
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise DatasetError(f"{root}: not a LeRobot dataset (no meta/info.json); give the folder that "
                           "`cyberpilot convert ... --to DIR` wrote")
    try:
        info = json.loads(info_path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{info_path}: not valid JSON ({e})") from None
    features = info.get("features") or {}
    _check_features(root, features)
    if int(info.get("total_frames", 0)) == 0 or int(info.get("total_episodes", 0)) == 0:
        raise DatasetError(f"{root}: the dataset is empty (total_frames {info.get('total_frames', 0)}, "
                           f"total_episodes {info.get('total_episodes', 0)})")
    fps = float(info.get("fps", 0))
    if not (math.isfinite(fps) and fps > 0):
        raise DatasetError(f"{root}: meta/info.json fps must be a positive number, got {info.get('fps')!r}")
    if expected_fps is not None and abs(fps - expected_fps) > fps_tolerance_hz:
        raise DatasetError(f"{root}: dataset fps is {fps:g} Hz but {expected_fps:g} Hz is expected "
                           "(a policy runs at its dataset's rate; resample with `cyberpilot convert --fps`)")

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    # lerobot warns at length when torchcodec cannot load (pyav is used instead): not ours to show
    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
    repo_id = repo_id or _repo_id_for(root)
    ds = LeRobotDataset(repo_id, root=root, video_backend=VIDEO_BACKEND)
    keys = (*REQUIRED_FEATURES, *((ATTITUDE_KEY,) if ATTITUDE_KEY in features else ()))
    cols = {k: dataset_column(ds.hf_dataset, k) for k in (*keys, "episode_index", "frame_index", "timestamp")}
    state = cols["observation.state"].astype(np.float32).reshape(-1, len(STATE_NAMES))
    setpoint = cols["observation.setpoint"].astype(np.float32).reshape(-1, len(SETPOINT_NAMES))
    action = cols["action"].astype(np.float32).reshape(-1, len(ACTION_NAMES))
    attitude = cols[ATTITUDE_KEY].astype(np.float32).reshape(-1, len(ATTITUDE_NAMES)) if ATTITUDE_KEY in cols else None
    episode = cols["episode_index"].astype(np.int64).reshape(-1)
    frame = cols["frame_index"].astype(np.int64).reshape(-1)
    timestamp = cols["timestamp"].astype(np.float64).reshape(-1)
    if len(action) == 0:
        raise DatasetError(f"{root}: the dataset has no frames")
    vectors = [("observation.state", state), ("observation.setpoint", setpoint), ("action", action)]
    for name, arr in vectors + ([(ATTITUDE_KEY, attitude)] if attitude is not None else []):
        bad = ~np.isfinite(arr)
        if bad.any():
            row = int(np.argmax(bad.any(axis=1)))
            cols_bad = [_EXPECTED[name][j] for j in np.flatnonzero(bad[row])]
            raise DatasetError(f"{root}: feature {name!r} has {int(bad.sum())} non-finite values (NaN/Inf); first "
                               f"at episode {episode[row]} frame {frame[row]} in {cols_bad}")
    _check_order_and_timing(root, episode, frame, timestamp, fps)
    return PolicyData(state, setpoint, action, episode, frame, fps, repo_id, str(root), attitude)


def dataset_column(hf, key: str) -> np.ndarray:
    """Column `key` of a LeRobotDataset's hf_dataset as numpy, as `np.asarray(hf.with_format("numpy")[key])`
    gives it, read from the Arrow table: datasets' numpy formatter takes ~6 s per column of 50k rows
    here, Arrow ~10 ms. A selection of rows (an index map) goes through the formatter, which knows it."""
    if getattr(hf, "_indices", None) is not None:
        return np.asarray(hf.with_format("numpy")[key])
    import pyarrow as pa

    col = hf.data.column(key).combine_chunks()
    if pa.types.is_list(col.type) or pa.types.is_fixed_size_list(col.type) or pa.types.is_large_list(col.type):
        return col.flatten().to_numpy(zero_copy_only=False).reshape(len(col), -1)
    return col.to_numpy(zero_copy_only=False)


def _check_features(root: Path, features: dict) -> None:
    missing = [k for k in REQUIRED_FEATURES if k not in features]
    if missing:
        raise DatasetError(f"{root}: dataset lacks features {missing} (has {sorted(features)}); a policy "
                           f"needs {list(REQUIRED_FEATURES)} (train.features.dataset_features)")
    for key, names in _EXPECTED.items():
        if key not in features:  # the optional ones (observation.attitude)
            continue
        f = features[key]
        shape = tuple(f.get("shape") or ())
        if shape != (len(names),):
            raise DatasetError(f"{root}: feature {key!r} has shape {shape}, expected ({len(names)},) = {list(names)}")
        got = f.get("names")
        if got is not None and list(got) != list(names):
            raise DatasetError(f"{root}: feature {key!r} names {list(got)} differ from the contract's {list(names)}")


def _check_order_and_timing(root: Path, episode, frame, timestamp, fps: float) -> None:
    """Rows of an episode are contiguous, in frame order, 1 / fps apart (windows rely on it)."""
    starts = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])
    if len(np.unique(episode[starts])) != len(starts):
        raise DatasetError(f"{root}: episodes are not stored contiguously")
    same = episode[1:] == episode[:-1]
    if np.any(frame[1:][same] != frame[:-1][same] + 1):
        raise DatasetError(f"{root}: frame_index is not consecutive within an episode")
    dt = np.diff(timestamp)[same]
    # lerobot's own default sync tolerance (1e-4 s), on float32 timestamps
    if dt.size and np.max(np.abs(dt - 1.0 / fps)) > 1e-4 + 1e-6 * np.max(np.abs(timestamp)):
        k = int(np.argmax(np.abs(dt - 1.0 / fps)))
        raise DatasetError(f"{root}: timestamps are not 1/fps = {1.0 / fps:.6f} s apart (a step of {dt[k]:.6f} s); "
                           "the fps in meta/info.json does not match the data")


def split_episodes(episodes, val_fraction: float = 0.2, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Episode ids -> (train, validation), disjoint, by a seeded shuffle. At least one episode
    trains; validation gets round(val_fraction * n) episodes (none with a single episode)."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction!r}")
    eps = np.array(sorted(int(e) for e in episodes), dtype=np.int64)
    if eps.size == 0:
        raise DatasetError("no episodes to split")
    n_val = min(int(round(val_fraction * eps.size)), eps.size - 1)
    if val_fraction > 0 and n_val == 0 and eps.size > 1:
        n_val = 1
    perm = np.random.default_rng(seed).permutation(eps)
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def window_indices(episode_index: np.ndarray, history: int, rows: np.ndarray | None = None) -> np.ndarray:
    """[len(rows), history] row indices: for each row, the `history` rows ending at it (oldest
    first), clamped at its episode's first row. rows: which rows (default all).

    The one history rule (deploy.history.pick_history) on the frame grid: time = row number,
    one frame per period, so each slot is the row exactly that many frames back."""
    if history < 1:
        raise ValueError(f"history must be >= 1 frame, got {history}")
    n = len(episode_index)
    is_start = np.r_[True, episode_index[1:] != episode_index[:-1]]
    start_of = np.maximum.accumulate(np.where(is_start, np.arange(n), 0))
    rows = np.arange(n) if rows is None else np.asarray(rows, dtype=np.int64)
    if n == 0 or rows.size == 0:
        return np.zeros((rows.size, history), np.int64)
    idx = pick_history(np.arange(n, dtype=np.float64), rows, history, 1.0)
    return np.maximum(idx, start_of[rows][:, None])


def rows_of(data: PolicyData, episodes) -> np.ndarray:
    """Row indices of the given episodes."""
    return np.flatnonzero(np.isin(data.episode_index, np.asarray(list(episodes), dtype=np.int64)))


def shifted_rows(episode_index: np.ndarray, rows: np.ndarray, shift: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows kept, label rows): each row paired with the row `shift` frames later in the same
    episode; rows whose partner would fall past their episode's end are dropped."""
    rows = np.asarray(rows, dtype=np.int64)
    if shift == 0:
        return rows, rows
    if shift < 0:
        raise ValueError(f"shift must be >= 0 frames, got {shift}")
    later = rows + shift
    ok = later < len(episode_index)
    ok[ok] = episode_index[later[ok]] == episode_index[rows[ok]]
    return rows[ok], later[ok]
