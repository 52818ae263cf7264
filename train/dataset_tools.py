"""Describe, validate and plot a cyberpilot LeRobot dataset (loaded with lerobot's own
LeRobotDataset from a local root; no hub access)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from train.data import dataset_column
from train.features import CONTROL_SOURCES, REQUIRED_FEATURES, VIDEO_BACKEND, dataset_features


def load(root: str | os.PathLike):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    if not (root / "meta" / "info.json").exists():
        raise FileNotFoundError(f"{root} is not a LeRobot dataset (no meta/info.json)")
    return LeRobotDataset(f"local/{root.name}", root=root, video_backend=VIDEO_BACKEND)


def merge(roots: list[str | os.PathLike], out: str | os.PathLike, repo_id: str | None = None) -> Path:
    """Datasets (same fps, features and robot type) -> one new dataset at `out`, their episodes
    in the order given, through lerobot's own aggregate (videos remuxed, not re-encoded)."""
    from lerobot.datasets.aggregate import aggregate_datasets

    roots, out = [Path(r) for r in roots], Path(out)
    missing = [str(r) for r in roots if not (r / "meta" / "info.json").exists()]
    if missing:
        raise FileNotFoundError(f"not LeRobot datasets (no meta/info.json): {missing}")
    if out.exists():
        raise FileExistsError(f"{out} already exists; merge writes a new dataset")
    aggregate_datasets([f"local/{r.name}" for r in roots], repo_id or f"local/{out.name}", roots=roots, aggr_root=out)
    return out


def _columns(ds) -> dict[str, np.ndarray]:
    hf = ds.hf_dataset
    cols = {}
    for key in ("observation.state", "observation.setpoint", "action", "control_source", "takeover",
                "episode_index", "frame_index", "timestamp"):
        if key in hf.column_names:
            cols[key] = dataset_column(hf, key)
    return cols


def info(root: str | os.PathLike) -> dict:
    ds = load(root)
    c = _columns(ds)
    src = c["control_source"].reshape(-1)
    tasks = list(ds.meta.tasks.index) if hasattr(ds.meta.tasks, "index") else []
    return {
        "root": str(root), "fps": ds.fps, "episodes": ds.num_episodes, "frames": ds.num_frames,
        "duration_s": ds.num_frames / ds.fps, "features": {k: v.get("shape") for k, v in ds.features.items()},
        "tasks": tasks,
        "frames_by_source": {name: int(np.sum(src == i)) for i, name in enumerate(CONTROL_SOURCES)},
        "takeovers": int(c["takeover"].sum()),
        "stats": sorted(ds.meta.stats.keys()) if ds.meta.stats else [],
        "video": any(v.get("dtype") == "video" for v in ds.features.values()),
    }


def check(root: str | os.PathLike, min_episode_s: float = 1.0) -> list[str]:
    """Problems found (empty = the dataset is good to train on)."""
    problems = []
    try:
        ds = load(root)
    except Exception as e:  # noqa: BLE001 - any load failure is the finding
        return [f"{root}: does not load with LeRobotDataset: {type(e).__name__}: {e}"]
    want = dataset_features(with_video=False)
    for key in REQUIRED_FEATURES + ("control_source", "takeover"):
        if key not in ds.features:
            problems.append(f"feature {key} is missing")
        elif list(ds.features[key].get("names") or []) != list(want[key]["names"]):
            problems.append(f"feature {key} names {ds.features[key].get('names')} differ from {want[key]['names']}")
    if problems:
        return problems
    c = _columns(ds)
    stats = ds.meta.stats or {}
    for key in REQUIRED_FEATURES:
        if key not in stats or "mean" not in stats[key] or "std" not in stats[key]:
            problems.append(f"meta/stats.json lacks mean/std of {key}")
        v = c[key]
        if not np.isfinite(v).all():
            problems.append(f"{key} has {int((~np.isfinite(v)).sum())} non-finite values")
    a = c["action"]
    if (np.abs(a) > 1.0 + 1e-6).any():
        problems.append(f"action outside [-1, 1] in {int((np.abs(a) > 1 + 1e-6).any(axis=1).sum())} frames")
    src = c["control_source"].reshape(-1)
    if ((src < 0) | (src >= len(CONTROL_SOURCES))).any():
        problems.append(f"control_source outside 0..{len(CONTROL_SOURCES) - 1}")
    ep, ts = c["episode_index"], c["timestamp"]
    for e in np.unique(ep):
        t = ts[ep == e]
        dur = len(t) / ds.fps
        if dur < min_episode_s:
            problems.append(f"episode {int(e)} is {dur:.2f} s < {min_episode_s} s")
        if len(t) > 1 and np.max(np.abs(np.diff(t) - 1.0 / ds.fps)) > 1e-4:
            problems.append(f"episode {int(e)} timestamps are not 1/{ds.fps} s apart")
    return problems


def plot(root: str | os.PathLike, episode: int, out: str | os.PathLike) -> Path:
    """PNG of one episode: sticks, pose against setpoint (x, y, z, yaw), who had control."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ds = load(root)
    c = _columns(ds)
    sel = c["episode_index"] == episode
    if not sel.any():
        raise ValueError(f"{root} has no episode {episode} (episodes 0..{ds.num_episodes - 1})")
    t = c["timestamp"][sel]
    state, sp, act = c["observation.state"][sel], c["observation.setpoint"][sel], c["action"][sel]
    src, take = c["control_source"][sel].reshape(-1), c["takeover"][sel].reshape(-1)
    fig, axes = plt.subplots(4, 1, figsize=(10, 11), sharex=True)
    for i, name in enumerate(("roll", "pitch", "throttle", "yaw")):
        axes[0].plot(t, act[:, i], label=name, lw=0.8)
    axes[0].axhline(0.0, color="k", lw=0.5, ls=":")
    axes[0].set_ylabel("sticks (normalized)")
    axes[0].legend(loc="upper right", ncol=4, fontsize=8)
    for i, (name, col) in enumerate((("x", 0), ("y (up)", 1), ("z", 2))):
        line = axes[1].plot(t, state[:, col], label=f"{name}", lw=1.0)[0]
        axes[1].plot(t, sp[:, col], ls="--", color=line.get_color(), lw=0.8)
    axes[1].set_ylabel("position (m), -- setpoint")
    axes[1].legend(loc="upper right", ncol=3, fontsize=8)
    axes[2].plot(t, np.degrees(state[:, 6]), label="yaw")
    axes[2].plot(t, np.degrees(sp[:, 3]), ls="--", label="yaw setpoint")
    axes[2].set_ylabel("yaw (deg)")
    axes[2].legend(loc="upper right", fontsize=8)
    axes[3].step(t, src, where="post")
    axes[3].set_yticks(range(len(CONTROL_SOURCES)), CONTROL_SOURCES)
    for tt in t[take > 0]:
        for ax in axes:
            ax.axvline(tt, color="r", lw=0.8)
    axes[3].set_ylabel("control (red: takeover)")
    axes[3].set_xlabel("s")
    fig.suptitle(f"{Path(root).name} episode {episode}: {len(t)} frames at {ds.fps} fps")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def format_info(d: dict) -> str:
    lines = [f"{d['root']}: {d['episodes']} episodes, {d['frames']} frames at {d['fps']} fps "
             f"({d['duration_s']:.1f} s), video: {'yes' if d['video'] else 'no'}"]
    lines.append("features: " + ", ".join(f"{k} {v}" for k, v in d["features"].items()))
    lines.append(f"tasks: {d['tasks']}")
    lines.append(f"frames by control source: {d['frames_by_source']}; takeovers: {d['takeovers']}")
    lines.append(f"stats: {', '.join(d['stats']) or 'NONE'}")
    return "\n".join(lines)


