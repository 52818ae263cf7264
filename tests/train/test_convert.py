"""train.convert's writers: the streaming H.264 path and the parallel shards give the dataset one
process writes (same rows, episodes, video frames), the video decodes through lerobot's own
loader and through PyAV at a sane PSNR against the recorded frames, and the shard planning and
report merging hold their invariants."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from train.convert import (
    ConversionReport,
    ConvertConfig,
    ShardJob,
    conversion_workers,
    convert,
    merge_reports,
    shard_groups,
)
from train.features import IMAGE_KEY


@pytest.fixture(scope="module")
def camera_flights(tmp_path_factory):
    """Three short sim flights with the FPV camera (the demo's recorder path), of unequal length."""
    from sim.cli_record import record_episode
    from sim.human import SyntheticHuman

    d = tmp_path_factory.mktemp("camera_flights")
    out = []
    for k, dur in enumerate((2.5, 1.6, 2.0)):
        p = d / f"hover_{k:03d}.mcap"
        record_episode(p, SyntheticHuman(skill=0.7), "hover", k, dur, True)
        out.append(str(p))
    return out


@pytest.fixture(scope="module")
def serial_and_parallel(camera_flights, tmp_path_factory):
    d = tmp_path_factory.mktemp("datasets")
    cfg = ConvertConfig(min_episode_s=0.5)
    serial = convert(camera_flights, d / "serial", cfg, progress=lambda m: None)
    parallel = convert(camera_flights, d / "parallel", ConvertConfig(min_episode_s=0.5, workers=2),
                       progress=lambda m: None)
    return d / "serial", serial, d / "parallel", parallel


def _table(root: Path):
    import pandas as pd

    return pd.concat([pd.read_parquet(p) for p in sorted((root / "data").rglob("*.parquet"))], ignore_index=True)


def _episodes(root: Path):
    import pandas as pd

    return pd.concat([pd.read_parquet(p) for p in sorted((root / "meta" / "episodes").rglob("*.parquet"))],
                     ignore_index=True)


def _video_frames(root: Path) -> np.ndarray:
    import av

    (path,) = sorted((root / "videos").rglob("*.mp4"))
    with av.open(str(path)) as c:
        return np.stack([f.to_ndarray(format="rgb24") for f in c.decode(video=0)])


def test_parallel_shards_write_the_dataset_one_process_writes(serial_and_parallel):
    s_root, s_rep, p_root, p_rep = serial_and_parallel
    assert p_rep.workers == 2 and s_rep.workers == 1
    assert (p_rep.episodes, p_rep.frames, p_rep.spans, p_rep.frames_by_source) == \
           (s_rep.episodes, s_rep.frames, s_rep.spans, s_rep.frames_by_source) and s_rep.episodes == 3
    a, b = _table(s_root), _table(p_root)
    assert list(a.columns) == list(b.columns) and len(a) == s_rep.frames
    for col in a.columns:  # every row, every column: values, episode/frame/global indices, timestamps, tasks
        assert np.array_equal(np.stack(a[col].to_numpy()), np.stack(b[col].to_numpy())), col
    ea, eb = _episodes(s_root), _episodes(p_root)
    for col in ("episode_index", "length", "dataset_from_index", "dataset_to_index", "tasks",
                f"videos/{IMAGE_KEY}/from_timestamp", f"videos/{IMAGE_KEY}/to_timestamp"):
        assert [str(v) for v in ea[col]] == [str(v) for v in eb[col]], col
    ia, ib = (json.loads((r / "meta" / "info.json").read_text()) for r in (s_root, p_root))
    for key in ("total_episodes", "total_frames", "total_tasks", "fps", "robot_type", "features"):
        assert ia[key] == ib[key], key
    assert np.array_equal(_video_frames(s_root), _video_frames(p_root))  # the same packets, remuxed
    sa, sb = (json.loads((r / "meta" / "stats.json").read_text()) for r in (s_root, p_root))
    for key in ("observation.state", "action"):
        for stat in ("min", "max", "mean", "std"):
            assert np.allclose(sa[key][stat], sb[key][stat], rtol=1e-6, atol=1e-9), (key, stat)
    assert not any(p.name.startswith(".") for p in p_root.parent.iterdir())  # the shards' scratch is gone


def test_video_decodes_in_lerobot_and_pyav_near_the_recorded_frames(serial_and_parallel, camera_flights):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from pilot.recorder import read_recording
    from pilot.recorder.messages import decode_image
    from train.features import VIDEO_BACKEND

    root, rep = serial_and_parallel[0], serial_and_parallel[1]
    frames = _video_frames(root)
    assert frames.shape == (rep.frames, 96, 128, 3)  # no frame dropped by the streaming encoder
    ds = LeRobotDataset("local/serial", root=root, video_backend=VIDEO_BACKEND)
    for i in (0, rep.frames // 2, rep.frames - 1):
        img = ds[i][IMAGE_KEY]  # C x H x W float in [0, 1]
        assert tuple(img.shape) == (3, 96, 128)
        assert np.abs(img.numpy().transpose(1, 2, 0) * 255.0 - frames[i]).max() <= 1.0
    # episode 0's first frame is the recording's newest FPV frame at or before the episode start
    rec = read_recording(camera_flights[0], topics=("/camera/fpv",))
    t_img = np.array([t for t, _ in rec.topic("/camera/fpv")]) / 1e9
    start = rep.spans[0][1]
    recorded = decode_image(rec.topic("/camera/fpv")[int(np.searchsorted(t_img, start, side="right")) - 1][1])
    mse = np.mean((recorded.astype(np.float64) - frames[0].astype(np.float64)) ** 2)
    assert 10 * np.log10(255.0 ** 2 / mse) > 32.0  # dB; H.264 crf 18 here is ~37-38 dB


def test_lerobot_default_png_path_still_writes_the_same_rows(camera_flights, serial_and_parallel, tmp_path):
    """video_streaming=False, AV1: lerobot's own default writer, the before-figure of the bench."""
    cfg = ConvertConfig(min_episode_s=0.5, video_codec="libsvtav1", video_crf=30, video_preset=None,
                        video_streaming=False)
    rep = convert(camera_flights[:1], tmp_path / "png", cfg, progress=lambda m: None)
    a, b = _table(tmp_path / "png"), _table(serial_and_parallel[0])
    n = rep.frames
    assert n == len(a) == int(_episodes(serial_and_parallel[0])["length"][0])
    assert np.array_equal(np.stack(a["action"].to_numpy()), np.stack(b["action"].to_numpy()[:n]))
    assert _video_frames(tmp_path / "png").shape[0] == n


def test_a_bad_flight_in_a_shard_fails_and_leaves_nothing(camera_flights, tmp_path):
    from train.convert import ConversionError

    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    with pytest.raises(ConversionError, match="bad.mcap"):
        convert([*camera_flights, str(bad)], tmp_path / "ds", ConvertConfig(min_episode_s=0.5, workers=2),
                progress=lambda m: None)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap"]


def test_shard_groups_are_contiguous_balanced_and_never_empty():
    sizes = [10, 10, 10, 10, 1, 1, 1, 1]
    groups = shard_groups(sizes, 4)
    assert [i for g in groups for i in g] == list(range(8)) and all(len(g) for g in groups)
    assert [sum(sizes[i] for i in g) for g in groups] == [10, 10, 10, 14]
    assert shard_groups([5, 5], 8) == [range(1), range(1, 2)]  # no more shards than flights
    assert shard_groups([1, 1, 100], 3) == [range(1), range(1, 2), range(2, 3)]


def test_workers_none_goes_parallel_only_for_big_recordings(tmp_path):
    small = tmp_path / "a.mcap"
    small.write_bytes(b"x" * 1000)
    assert conversion_workers(ConvertConfig(workers=None), [(str(small),), (str(small),)]) == 1
    assert conversion_workers(ConvertConfig(workers=3), [(str(small),), (str(small),)]) == 2  # <= flights
    assert conversion_workers(ConvertConfig(workers=1), [(str(small),)] * 4) == 1


def test_merge_reports_adds_counts_and_keeps_order():
    a = ConversionReport(files=1, episodes=1, frames=10, duration_s=0.2, frames_by_source={"human": 10},
                         spans=[("a", 0.0, 0.18)], duplicates={"pose": 1}, gaps=["g1"], cpu_s=1.0)
    b = ConversionReport(files=2, episodes=2, frames=5, duration_s=0.1, frames_by_source={"human": 3, "pid": 2},
                         spans=[("b", 0.0, 0.04), ("c", 1.0, 1.02)], duplicates={"pose": 2, "sticks": 1},
                         gaps=["g2"], cpu_s=2.0)
    m = merge_reports([a, b])
    assert (m.files, m.episodes, m.frames, m.cpu_s) == (3, 3, 15, 3.0)
    assert m.frames_by_source == {"human": 13, "pid": 2} and m.duplicates == {"pose": 3, "sticks": 1}
    assert [s[0] for s in m.spans] == ["a", "b", "c"] and m.gaps == ["g1", "g2"]


@pytest.mark.parametrize("bad, words", [({"video_codec": "vp9"}, "video_codec"), ({"video_crf": 99}, "video_crf"),
                                        ({"video_gop": 0}, "video_gop"), ({"workers": 0}, "workers")])
def test_bad_encoder_and_worker_settings_are_refused_by_name(bad, words):
    with pytest.raises(ValueError, match=words):
        ConvertConfig(**bad)


def test_a_shard_job_pickles_for_the_workers():
    import pickle

    job = ShardJob((("a.mcap",), ("b.mcap", "c.mcap")), "/tmp/x", ConvertConfig(workers=2), "local/x")
    assert pickle.loads(pickle.dumps(job)) == job


def test_the_attitude_is_its_own_feature_where_the_recordings_have_it(tmp_path):
    """observation.attitude: interpolated from /pose/state (roll = 0.02 t, pitch = 0.01 - 0.03 t
    in the synthetic flights), read back by lerobot's own loader; observation.state is the same
    with or without it; recordings made before it was logged convert without it; mixed ones are
    refused, in one process and in shards."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from deploy.contract import ATTITUDE_NAMES
    from tests.recording.synth import write_flight
    from train.convert import ConversionError
    from train.data import load_dataset
    from train.features import ATTITUDE_KEY

    new, old = tmp_path / "new.mcap", tmp_path / "old.mcap"
    write_flight(new, 3.0, attitude=True)
    write_flight(old, 3.0)
    cfg = ConvertConfig(video=False)
    quiet = {"progress": lambda m: None}
    t0 = convert([str(new)], tmp_path / "with", cfg, **quiet).spans[0][1]  # s: the episode's first frame
    info = json.loads((tmp_path / "with" / "meta" / "info.json").read_text())
    assert info["features"][ATTITUDE_KEY]["names"] == list(ATTITUDE_NAMES)
    ds = LeRobotDataset("local/with", root=tmp_path / "with")
    for i in (0, 37, len(ds) - 1):
        row = ds[i]
        t = float(row["timestamp"]) + t0
        np.testing.assert_allclose(row[ATTITUDE_KEY].numpy(), [0.02 * t, 0.01 - 0.03 * t, 0.02, -0.03], atol=1e-5)
    data = load_dataset(tmp_path / "with")
    assert data.attitude.shape == (len(data), 4)
    convert([str(new)], tmp_path / "without", ConvertConfig(video=False, attitude=False), **quiet)
    plain = load_dataset(tmp_path / "without")
    assert plain.attitude is None and np.array_equal(plain.state, data.state)  # the state's layout is untouched
    convert([str(old)], tmp_path / "old", cfg, **quiet)  # recorded before the attitude was logged
    assert load_dataset(tmp_path / "old").attitude is None
    with pytest.raises(ConversionError, match="no attitude"):
        convert([str(old)], tmp_path / "req", ConvertConfig(video=False, attitude=True), **quiet)
    with pytest.raises(ConversionError, match="no attitude in /pose/state .*other recordings have it"):
        convert([str(new), str(old)], tmp_path / "mixed", cfg, **quiet)
    with pytest.raises(ConversionError, match="others not"):  # each shard alone is consistent
        convert([str(new), str(old)], tmp_path / "mixed2", ConvertConfig(video=False, workers=2), **quiet)

