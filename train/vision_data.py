"""The dataset's camera frames for training image policies: decoded once, cached as uint8.

    frames, report = load_frames(data)     # [N, H, W, 3] uint8 RGB, row i = data's row i

A cyberpilot dataset holds the FPV camera as video (`observation.images.fpv`, AV1 in MP4 files
shared by several episodes: LeRobot v3). LeRobotDataset decodes a frame per `ds[i]` (a seek
and a decode of the GOP up to it for every sample), far too slow for epochs of a CNN on CPU.
So the frames are decoded once per episode, sequentially, with lerobot's own decoder
(`lerobot.datasets.video_utils.decode_video_frames`, the call LeRobotDataset makes, at the
same timestamps: the episode's `from_timestamp` in its video file plus each frame's
timestamp, within the dataset's tolerance), and kept in memory; with a cache folder they are
also written there as one .npy (memory-mapped on the next run) with a key of the dataset's
info.json and episode metadata, so a changed dataset is decoded again.

`FrameReport` says what it cost: s of decoding, frames, and whether the cache answered;
`per_item_decode_s(ds, n)` measures LeRobotDataset's own per-sample path for comparison
(bench/bench_train.py-style figures in the README).
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from train.data import DatasetError, PolicyData, dataset_column
from train.features import IMAGE_KEY, VIDEO_BACKEND

CACHE_VERSION = 1


@dataclass(frozen=True)
class FrameReport:
    frames: int
    # (height, width)
    size: tuple[int, int]
    # s of wall time decoding (0 if the cache answered)
    decode_s: float
    # decoded frames per second
    frames_per_s: float
    from_cache: bool
    cache_path: str = ""


def _open(data: PolicyData):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
    return LeRobotDataset(data.repo_id, root=data.root, video_backend=VIDEO_BACKEND)


def _cache_key(root: Path, key: str) -> str:
    h = hashlib.sha256()
    h.update(f"{CACHE_VERSION}:{key}:".encode())
    h.update((root / "meta" / "info.json").read_bytes())
    for p in sorted((root / "meta" / "episodes").rglob("*.parquet")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def image_size_of(root: str | Path, key: str = IMAGE_KEY) -> tuple[int, int]:
    """(height, width) of a dataset's camera feature (meta/info.json)."""
    info = json.loads((Path(root) / "meta" / "info.json").read_text())
    f = info.get("features", {}).get(key)
    if f is None or f.get("dtype") != "video":
        raise DatasetError(f"{root}: no video feature {key!r} (convert the recordings with video; "
                           f"features: {sorted(info.get('features', {}))})")
    names = list(f.get("names") or ["height", "width", "channels"])
    shape = list(f["shape"])
    return int(shape[names.index("height")]), int(shape[names.index("width")])


def decode_episode_frames(ds, episode: int, timestamps: np.ndarray, key: str = IMAGE_KEY) -> np.ndarray:
    """The frames of one episode at its rows' timestamps (s from the episode's start), as
    LeRobotDataset would decode them: [n, H, W, 3] uint8."""
    from lerobot.datasets.video_utils import decode_video_frames

    ep = ds.meta.episodes[int(episode)]
    t0 = float(ep[f"videos/{key}/from_timestamp"])
    path = Path(ds.root) / ds.meta.get_video_file_path(int(episode), key)
    frames = decode_video_frames(path, [t0 + float(t) for t in timestamps], ds.tolerance_s, VIDEO_BACKEND,
                                 return_uint8=True)  # [n, 3, H, W] uint8
    return frames.permute(0, 2, 3, 1).contiguous().numpy()


def load_frames(data: PolicyData, key: str = IMAGE_KEY, cache_dir: str | Path | None = None,
                progress=None) -> tuple[np.ndarray, FrameReport]:
    """Every row's camera frame, [N, H, W, 3] uint8 RGB in data's row order. cache_dir: where
    to keep the decoded frames (None: decode every time)."""
    root = Path(data.root)
    h, w = image_size_of(root, key)
    cache_path = None
    if cache_dir is not None:
        cache_path = Path(cache_dir) / f"frames-{root.name}-{_cache_key(root, key)}.npy"
        if cache_path.is_file():
            arr = np.load(cache_path, mmap_mode="r")
            if arr.shape == (len(data), h, w, 3):
                return arr, FrameReport(len(data), (h, w), 0.0, float("nan"), True, str(cache_path))
    ds = _open(data)
    ts_all = dataset_column(ds.hf_dataset, "timestamp").astype(np.float64).reshape(-1)
    if len(ts_all) != len(data):
        raise DatasetError(f"{root}: {len(ts_all)} timestamps but {len(data)} rows")
    out = np.empty((len(data), h, w, 3), np.uint8)
    t0 = time.perf_counter()
    for e in data.episodes:
        rows = np.flatnonzero(data.episode_index == e)
        frames = decode_episode_frames(ds, int(e), ts_all[rows], key)
        if frames.shape != (len(rows), h, w, 3):
            raise DatasetError(f"{root}: episode {e} decoded to {frames.shape}, expected {(len(rows), h, w, 3)}")
        out[rows] = frames
        if progress is not None:
            progress(f"decoded episode {e}: {len(rows)} frames")
    dt = time.perf_counter() - t0
    if cache_path is not None:
        cache_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = cache_path.with_suffix(".tmp.npy")
        np.save(tmp, out)
        tmp.replace(cache_path)
    return out, FrameReport(len(data), (h, w), dt, len(data) / dt if dt > 0 else float("nan"), False,
                            str(cache_path or ""))


def per_item_decode_s(data: PolicyData, n: int = 20, key: str = IMAGE_KEY, seed: int = 0) -> float:
    """Mean s per sample of LeRobotDataset's own path (`ds[i][key]`, random rows): what an
    epoch would cost without the cache."""
    ds = _open(data)
    rows = np.random.default_rng(seed).choice(len(data), size=min(n, len(data)), replace=False)
    t0 = time.perf_counter()
    for i in rows:
        _ = ds[int(i)][key]
    return (time.perf_counter() - t0) / len(rows)


def pixel_stats(frames: np.ndarray, rows: np.ndarray, max_frames: int = 2000, seed: int = 0) -> dict:
    """Per-channel mean and std of the pixels (RGB, 0..1) over up to max_frames of `rows`."""
    rng = np.random.default_rng(seed)
    pick = rows if len(rows) <= max_frames else np.sort(rng.choice(rows, max_frames, replace=False))
    x = np.asarray(frames[pick], dtype=np.float32) / 255.0
    return {"mean": x.mean(axis=(0, 1, 2)).astype(float).tolist(), "std": x.std(axis=(0, 1, 2)).astype(float).tolist(),
            "names": ["r", "g", "b"]}
