"""Datasets of the intervention loop, through lerobot's own dataset tools
(lerobot.datasets.dataset_tools: modify_features, merge_datasets -> aggregate_datasets):

    base = with_intervention_features("datasets/circle", "runs/improve/data/base")
    merged = aggregate(["runs/improve/data/base", "runs/improve/data/round_1"], "runs/improve/data/agg_1")
    cols = read_columns(merged, [INTERVENTION, TELEOP_ACTION])   # numpy, in load_dataset's row order

`with_intervention_features` gives a demonstration dataset (no policy flew: every frame the
human's or an expert's) the intervention columns so that it aggregates with the converted
supervised flights (lerobot aggregates datasets with equal features only): is_intervention 0,
teleop_action = action on the human's frames, policy_action unknown, expert_action = action
when the demonstrations are an expert's (DART: the clean label) and unknown otherwise. The
video feature is dropped (the loop's policies read vectors; the supervised flights record no
camera). lerobot.datasets.dataset_tools.recompute_stats then rewrites meta/stats.json from the
data, so the merged dataset's statistics are those of all its frames.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from train.data import dataset_column
from train.features import (
    CONTROL_SOURCES,
    EXPERT_ACTION,
    EXPERT_ACTION_KNOWN,
    HANDBACK,
    IMAGE_KEY,
    INTERVENTION,
    POLICY_ACTION,
    POLICY_ACTION_KNOWN,
    TELEOP_ACTION,
    VIDEO_BACKEND,
    intervention_features,  # fmt: skip
)
from train.quiet import library_output_hidden


def open_dataset(root: str | os.PathLike, repo_id: str | None = None):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from train.data import _repo_id_for

    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
    root = Path(root)
    return LeRobotDataset(repo_id or _repo_id_for(root), root=root, video_backend=VIDEO_BACKEND)


def read_columns(root: str | os.PathLike, keys) -> dict[str, np.ndarray]:
    """Columns of a dataset as numpy arrays, rows in the dataset's order (train.data.load_dataset's)."""
    h = open_dataset(root).hf_dataset
    out = {}
    for k in keys:
        a = dataset_column(h, k)
        out[k] = a.reshape(len(a), -1) if a.ndim == 1 or a.shape[-1:] != (1,) else a
    return out


def with_intervention_features(src: str | os.PathLike, out: str | os.PathLike, expert: bool = False,
                               repo_id: str | None = None) -> Path:
    """A copy of the demonstration dataset at src with the intervention columns (module doc)
    and without video. expert: the demonstrations' actions are an expert's labels (DART)."""
    from lerobot.datasets.dataset_tools import modify_features, recompute_stats

    ds = open_dataset(src)
    n = ds.num_frames
    action = dataset_column(ds.hf_dataset, "action").astype(np.float32).reshape(n, -1)
    source = dataset_column(ds.hf_dataset, "control_source").reshape(n)
    human = (source == CONTROL_SOURCES.index("human")).astype(np.float32)
    zeros4, zero1 = np.zeros((n, action.shape[1]), np.float32), np.zeros((n, 1), np.float32)
    known = np.full((n, 1), 1.0 if expert else 0.0, np.float32)
    values = {INTERVENTION: zero1, TELEOP_ACTION: action * human[:, None], POLICY_ACTION: zeros4,
              POLICY_ACTION_KNOWN: zero1, HANDBACK: np.zeros((n, 1), np.int64),
              EXPERT_ACTION: action if expert else zeros4, EXPERT_ACTION_KNOWN: known}
    spec = intervention_features()
    add = {k: (values[k], {**spec[k], "shape": list(spec[k]["shape"])}) for k in spec}
    remove = [IMAGE_KEY] if IMAGE_KEY in ds.meta.features else None
    with library_output_hidden():  # lerobot's tqdm bars
        new = modify_features(ds, add_features=add, remove_features=remove, output_dir=Path(out),
                              repo_id=repo_id or f"local/{Path(out).name}")
        recompute_stats(new)
    return Path(out)


def aggregate(roots: list[str | os.PathLike], out: str | os.PathLike, repo_id: str | None = None) -> Path:
    """The datasets at roots merged into one at out (lerobot's merge_datasets: episodes
    renumbered in order, indices continued, tasks unified), its stats recomputed from the data."""
    from lerobot.datasets.dataset_tools import merge_datasets, recompute_stats

    if not roots:
        raise ValueError("aggregate: no datasets given")
    with library_output_hidden():  # lerobot's tqdm bars
        merged = merge_datasets([open_dataset(r) for r in roots], repo_id or f"local/{Path(out).name}", Path(out))
        recompute_stats(merged)
    return Path(out)
