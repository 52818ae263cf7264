"""The converter on bad recordings: clear errors naming the file, and counts for everything
it repairs or skips."""

from __future__ import annotations

import numpy as np
import pytest

from train.convert import ConversionError, ConvertConfig, convert, gap_segments, interp_pose, Stream
from tests.recording.synth import write_flight

NOVIDEO = ConvertConfig(video=False)


def _quiet(msg):
    pass


def _load(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(f"local/{root.name}", root=root)
    return ds, ds.hf_dataset.with_format("numpy")


def test_clean_flight_has_nothing_to_report(tmp_path):
    write_flight(tmp_path / "a.mcap", 3.0, engage=(1.0, 2.0))
    rep = convert([tmp_path / "a.mcap"], tmp_path / "ds", NOVIDEO, progress=_quiet)
    assert rep.episodes == 1 and not rep.duplicates and not rep.out_of_order and not rep.gaps and not rep.recovered
    ds, cols = _load(tmp_path / "ds")
    state, act = np.asarray(cols["observation.state"]), np.asarray(cols["action"])
    t = 0.0 + np.asarray(cols["timestamp"]).reshape(-1)
    src = np.asarray(cols["control_source"]).reshape(-1)
    # pose is linear in t in the synthetic flight: interpolation is exact (float32)
    assert np.allclose(state[:, 0], 0.1 * t, atol=1e-5)
    # yaw 3.0 + 0.5 t crosses pi: unwrapped interpolation, wrapped result (no jump through 0)
    want = np.arctan2(np.sin(3.0 + 0.5 * t), np.cos(3.0 + 0.5 * t))
    assert np.allclose(np.angle(np.exp(1j * (state[:, 6] - want))), 0.0, atol=1e-5)
    # actions while the PID flies are the FC-side sticks (the synthetic "cyber" command)
    assert np.allclose(act[src == 1], [-0.5, 0.5, 0.1, 0.0], atol=2e-3)
    assert rep.takeovers == 1 and int(np.asarray(cols["takeover"]).sum()) == 1


def test_truncated_recording_is_recovered_and_reported(tmp_path):
    write_flight(tmp_path / "full.mcap", 4.0, chunk_size=8 * 1024)
    data = (tmp_path / "full.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: int(len(data) * 0.6)])
    rep = convert([tmp_path / "cut.mcap"], tmp_path / "ds", NOVIDEO, progress=_quiet)
    assert len(rep.recovered) == 1 and "cut.mcap: unfinished at offset" in rep.recovered[0]
    assert 1.0 < rep.duration_s < 3.5
    with pytest.raises(ConversionError, match=r"cut\.mcap: recording was never finished.*offset \d+"):
        convert([tmp_path / "cut.mcap"], tmp_path / "ds2", ConvertConfig(video=False, allow_unfinished=False),
                progress=_quiet)
    assert not (tmp_path / "ds2").exists()  # refused before anything was written


def test_missing_channels_name_the_file(tmp_path):
    write_flight(tmp_path / "nopose.mcap", 2.0, skip_topics=("/pose/state",))
    with pytest.raises(ConversionError, match=r"nopose\.mcap: missing channel\(s\) \['/pose/state'\]"):
        convert([tmp_path / "nopose.mcap"], tmp_path / "ds", NOVIDEO, progress=_quiet)
    write_flight(tmp_path / "ok.mcap", 2.0)
    with pytest.raises(ConversionError, match=r"ok\.mcap: missing channel.*/camera/fpv.*--no-video"):
        convert([tmp_path / "ok.mcap"], tmp_path / "ds", ConvertConfig(video=True), progress=_quiet)


def test_duplicates_and_out_of_order_are_counted(tmp_path):
    write_flight(tmp_path / "dup.mcap", 3.0, duplicate_every=10, swap_every=50)
    rep = convert([tmp_path / "dup.mcap"], tmp_path / "ds", NOVIDEO, progress=_quiet)
    swaps = len([k for k in range(601) if k % 50 == 1])
    assert rep.duplicates["pose"] == 61 + swaps  # every 10th sample twice, plus the swapped-in copies
    assert rep.out_of_order["pose"] == swaps
    assert any("duplicate timestamps dropped" in line for line in rep.lines())


def test_clock_jump_splits_and_short_segments_are_skipped(tmp_path):
    # 0..1.5 s, nothing until 3.0 s, then 3.0..3.6 s (0.6 s: too short)
    write_flight(tmp_path / "jump.mcap", 3.6, gap=(1.5, 3.0))
    rep = convert([tmp_path / "jump.mcap"], tmp_path / "ds", NOVIDEO, progress=_quiet)
    assert rep.episodes == 1 and 1.3 < rep.duration_s < 1.6
    assert any("pose stream has no samples from 1.500 s to 3.000 s" in g for g in rep.gaps)
    assert len(rep.skipped_short) == 1 and "< 1.0 s minimum" in rep.skipped_short[0]


def test_disarm_ends_the_episode_and_nothing_armed_is_an_error(tmp_path):
    write_flight(tmp_path / "disarm.mcap", 3.0, armed_until=2.0)
    rep = convert([tmp_path / "disarm.mcap"], tmp_path / "ds", NOVIDEO, progress=_quiet)
    assert rep.episodes == 1 and 1.8 < rep.duration_s <= 2.0 + 1.5 / 50  # frames cover 0..2.0 s inclusive
    write_flight(tmp_path / "never.mcap", 2.0, armed_until=0.0)
    with pytest.raises(ConversionError, match="no episode came out.*never armed"):
        convert([tmp_path / "never.mcap"], tmp_path / "ds2", NOVIDEO, progress=_quiet)


def test_existing_output_and_bad_config(tmp_path):
    write_flight(tmp_path / "a.mcap", 1.5)
    (tmp_path / "ds").mkdir()
    with pytest.raises(ConversionError, match="already exists"):
        convert([tmp_path / "a.mcap"], tmp_path / "ds", NOVIDEO, progress=_quiet)
    with pytest.raises(ValueError, match="fps"):
        ConvertConfig(fps=0)
    with pytest.raises(ValueError, match="max_gap_s"):
        ConvertConfig(fps=50, max_gap_s=0.001)


def test_pure_helpers():
    assert gap_segments(np.array([0.0, 0.1, 0.2, 1.0, 1.1]), 0.15) == [(0.0, 0.2), (1.0, 1.1)]
    t = np.array([0.0, 1.0])
    pose = Stream(t, np.array([[0, 0, 0, 0, 0, 0, np.pi - 0.1, 0], [1, 0, 0, 0, 0, 0, -np.pi + 0.1, 0]], float))
    out = interp_pose(pose, np.array([0.5]))
    assert out[0, 0] == 0.5 and abs(abs(out[0, 6]) - np.pi) < 1e-9  # through pi, not through 0


def test_one_flight_from_two_recorders_on_one_clock(tmp_path):
    """On board the mid-level process records the RC frames and the high level the pose:
    "A.mcap+B.mcap" converts them as one flight."""
    from pilot.recorder import Recorder, read_recording

    write_flight(tmp_path / "all.mcap", 2.0, clock="monotonic")
    full = read_recording(tmp_path / "all.mcap")
    with Recorder(tmp_path / "rc.mcap", clock="monotonic") as a, Recorder(tmp_path / "hl.mcap", full.config,
                                                                          clock="monotonic") as b:
        for topic, msgs in full.topics.items():
            for t_ns, msg in msgs:
                (a if topic.startswith("/rc") else b).write(topic, t_ns / 1e9, msg)
    rep = convert([f"{tmp_path / 'hl.mcap'}+{tmp_path / 'rc.mcap'}"], tmp_path / "ds", NOVIDEO, progress=_quiet)
    ref = convert([tmp_path / "all.mcap"], tmp_path / "ref", NOVIDEO, progress=_quiet)
    assert rep.frames == ref.frames and rep.spans[0][1:] == ref.spans[0][1:]
    _, c1 = _load(tmp_path / "ds")
    _, c2 = _load(tmp_path / "ref")
    assert np.array_equal(np.asarray(c1["action"]), np.asarray(c2["action"]))
    with pytest.raises(ConversionError, match="no such recording"):
        convert([f"{tmp_path / 'hl.mcap'}+{tmp_path / 'nope.mcap'}"], tmp_path / "x", NOVIDEO, progress=_quiet)
    write_flight(tmp_path / "sim.mcap", 2.0)  # clock "sim"
    with pytest.raises(ConversionError, match="must share a clock"):
        convert([[tmp_path / "hl.mcap", tmp_path / "sim.mcap"]], tmp_path / "y", NOVIDEO, progress=_quiet)
