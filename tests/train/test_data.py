import json

import numpy as np
import pytest

from tests.train.flights import write_dataset
from train.data import DatasetError, load_dataset, rows_of, split_episodes, window_indices
from train.features import dataset_features


def test_loads_through_lerobot_with_the_flights_values(data, flights):
    assert len(data) == sum(len(f[0]) for f in flights)
    assert data.fps == 50
    assert list(data.episodes) == list(range(len(flights)))
    s, p, a = flights[2]
    rows = rows_of(data, [2])
    np.testing.assert_array_equal(data.state[rows], s)
    np.testing.assert_array_equal(data.setpoint[rows], p)
    np.testing.assert_array_equal(data.action[rows], a)


def test_history_windows_equal_lerobots_delta_timestamps(dataset_dir, data):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    H = 4
    deltas = [-(H - 1 - j) / data.fps for j in range(H)]
    ds = LeRobotDataset("local/circle", root=dataset_dir, delta_timestamps={"observation.state": deltas})
    idx = window_indices(data.episode_index, H)
    for i in (0, 1, 2, 3, 399, 400, 401, 402, 403, 1234):
        item = ds[i]
        np.testing.assert_array_equal(item["observation.state"].numpy(), data.state[idx[i]])


def test_window_indices_clamp_at_episode_start():
    ep = np.array([0, 0, 0, 1, 1])
    np.testing.assert_array_equal(window_indices(ep, 3), [[0, 0, 0], [0, 0, 1], [0, 1, 2], [3, 3, 3], [3, 3, 4]])


def test_split_is_by_episode_disjoint_and_seeded():
    tr, va = split_episodes(range(10), 0.2, seed=1)
    assert len(va) == 2 and len(tr) == 8 and not set(tr) & set(va)
    assert np.array_equal(split_episodes(range(10), 0.2, seed=1)[1], va)
    tr1, va1 = split_episodes([5], 0.2)
    assert list(tr1) == [5] and len(va1) == 0


def test_not_a_dataset(tmp_path):
    with pytest.raises(DatasetError, match="not a LeRobot dataset"):
        load_dataset(tmp_path)


def test_missing_feature_is_named(tmp_path, flights):
    feats = dataset_features(with_video=False)
    del feats["observation.setpoint"]
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset.create("t/x", 50, feats, root=tmp_path / "d", use_videos=False)
    s, p, a = flights[0]
    for k in range(60):
        ds.add_frame({"observation.state": s[k], "action": a[k], "control_source": np.array([0]),
                      "takeover": np.array([0]), "task": "t"})
    ds.save_episode()
    ds.finalize()
    with pytest.raises(DatasetError, match="observation.setpoint"):
        load_dataset(tmp_path / "d")


def test_nan_is_named_with_episode_and_frame(tmp_path, flights):
    s, p, a = (x[:60].copy() for x in flights[0])
    s[17, 4] = np.nan
    write_dataset(tmp_path / "d", [(s, p, a)])
    with pytest.raises(DatasetError, match=r"observation.state.*episode 0 frame 17.*vy_m_s"):
        load_dataset(tmp_path / "d")


def test_fps_mismatch(tmp_path, flights):
    s, p, a = (x[:60] for x in flights[0])
    write_dataset(tmp_path / "d", [(s, p, a)], fps=30)
    with pytest.raises(DatasetError, match="30 Hz but 50 Hz"):
        load_dataset(tmp_path / "d", expected_fps=50)
    # fps in meta/info.json that does not match the timestamps
    info_path = tmp_path / "d" / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["fps"] = 50
    info_path.write_text(json.dumps(info))
    with pytest.raises(DatasetError, match="timestamps are not 1/fps"):
        load_dataset(tmp_path / "d")


def test_empty_dataset(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset.create("t/empty", 50, dataset_features(with_video=False), root=tmp_path / "e", use_videos=False)
    ds.finalize()
    with pytest.raises(DatasetError, match="empty"):
        load_dataset(tmp_path / "e")


def test_dataset_column_reads_what_the_numpy_formatter_reads(dataset_dir):
    """The Arrow fast path gives datasets' own numpy view bit for bit (dtype, shape, values),
    for vector and scalar columns, and for a selection of rows (an index map)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from train.data import _repo_id_for, dataset_column

    hf = LeRobotDataset(_repo_id_for(dataset_dir), root=dataset_dir).hf_dataset
    for view in (hf, hf.select(range(3, 40, 2))):
        for key in ("observation.state", "action", "control_source", "episode_index", "timestamp"):
            want = np.asarray(view.with_format("numpy")[key])
            got = dataset_column(view, key)
            assert got.dtype == want.dtype and got.shape == want.shape and np.array_equal(got, want), key
