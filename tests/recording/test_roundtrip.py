"""A synthetic flight in the full SimStack, recorded and converted: the dataset's actions
are the sticks that were sent, episodes and control sources are right, lerobot loads it."""

from __future__ import annotations

import numpy as np
import pytest

from pilot.recorder import read_recording
from sim.human import SyntheticHuman

FPS = 50
DURATION = 9.0
ENGAGE, TAKEBACK = 3.0, 6.0


class TappedHuman(SyntheticHuman):
    """Keeps every stick command it gives the transmitter (t, roll, pitch, throttle, yaw)."""

    def reset(self, rng):
        super().reset(rng)
        self.sent = []

    def sticks(self, now, view):
        s = super().sticks(now, view)
        self.sent.append((now, s.roll, s.pitch, s.throttle, s.yaw))
        return s


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    from sim.cli_record import record_episode
    from train.convert import ConvertConfig, convert

    d = tmp_path_factory.mktemp("roundtrip")
    human = TappedHuman(skill=0.6)
    summary = record_episode(d / "ep.mcap", human, "circle", seed=4, duration_s=DURATION, camera=True,
                             engage_at_s=ENGAGE, takeback_at_s=TAKEBACK)
    report = convert([d / "ep.mcap"], d / "ds", ConvertConfig(fps=FPS, video=True), progress=lambda m: None)
    return d, human, summary, report


def test_recording_holds_every_stream_at_full_rate(flight):
    d, human, summary, _ = flight
    assert not summary["crashed"]
    rec = read_recording(d / "ep.mcap")
    n = {k: len(v) for k, v in rec.topics.items()}
    assert abs(n["/pose/state"] - 200 * DURATION) <= 2  # 200 Hz pose, none missed
    assert summary["missed"].get("pose", 0) == 0
    assert abs(n["/rc/rx"] - DURATION / 0.007) <= 3 and n["/rc/fc"] == n["/rc/rx"]
    assert abs(n["/camera/fpv"] - 30 * DURATION) <= 2
    kinds = [m["kind"] for _, m in rec.topic("/switch/events")]
    assert kinds == ["engage", "takeover"]
    assert rec.config["mission"] == "circle" and rec.clock == "sim"


def test_actions_match_the_sticks_sent(flight):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    d, human, _, report = flight
    ds = LeRobotDataset("local/ds", root=d / "ds")
    cols = ds.hf_dataset.with_format("numpy")
    act = np.asarray(cols["action"])
    src = np.asarray(cols["control_source"]).reshape(-1)
    t = np.asarray(cols["timestamp"]).reshape(-1)
    sent = np.array(human.sent)
    # the episode starts with the first sample of every stream (dataset timestamps count from it)
    (_, t0, _), = report.spans
    assert 0.0 <= t0 < 0.1
    human_frames = np.nonzero(src == 0)[0]
    assert len(human_frames) > 0.6 * len(t)
    # tolerance: the receiver samples the sticks every 7 ms and the frame takes 3 ms on the
    # wire; the action is the newest frame at the frame time, so it equals what the human
    # sent at some instant within the last 25 ms, up to SBUS's 11-bit quantization (1.2e-3)
    worst = 0.0
    for k in human_frames:
        tk = t0 + t[k]
        w = sent[(sent[:, 0] <= tk + 1e-9) & (sent[:, 0] >= tk - 0.025)]
        err = np.min(np.max(np.abs(w[:, 1:] - act[k]), axis=1))
        worst = max(worst, err)
    assert worst <= 2e-3, worst


def test_episode_boundaries_and_control_flags(flight):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    d, _, _, report = flight
    ds = LeRobotDataset("local/ds", root=d / "ds")
    assert ds.num_episodes == 1 == report.episodes
    (_, t0, t1), = report.spans
    assert abs(t1 - DURATION) <= 1.0 / FPS and ds.num_frames == round((t1 - t0) * FPS) + 1
    cols = ds.hf_dataset.with_format("numpy")
    src = np.asarray(cols["control_source"]).reshape(-1)
    take = np.asarray(cols["takeover"]).reshape(-1)
    t = t0 + np.asarray(cols["timestamp"]).reshape(-1)
    cyber = t[src == 1]
    # the PID flies from engage (ch8 high + 200 ms debounce, first frame after) to the takeback
    assert abs(cyber.min() - (ENGAGE + 0.2)) <= 0.03 and abs(cyber.max() - TAKEBACK) <= 0.03
    assert np.all(np.diff(np.nonzero(src == 1)[0]) == 1)  # one contiguous span
    assert take.sum() == 1 and abs(t[take == 1][0] - TAKEBACK) <= 1.0 / FPS + 0.01
    assert set(np.unique(src)) == {0, 1}


def test_lerobot_loads_it_with_stats_and_video(flight):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    d, _, _, _ = flight
    ds = LeRobotDataset("local/ds", root=d / "ds")
    for key in ("observation.state", "observation.setpoint", "action", "observation.images.fpv"):
        assert key in ds.meta.stats and "mean" in ds.meta.stats[key]
    item = ds[10]
    assert tuple(item["observation.images.fpv"].shape) == (3, 96, 128)
    assert float(item["observation.images.fpv"].std()) > 0.01  # a rendered scene, not blank
    assert tuple(item["action"].shape) == (4,) and item["task"] == "fly the circle mission"



def test_dataset_cli_info_check_plot(flight, capsys):
    from pilot.cli import main

    d, _, _, _ = flight
    assert main(["dataset", "check", str(d / "ds")]) == 0
    assert "OK" in capsys.readouterr().out
    assert main(["dataset", "info", str(d / "ds")]) == 0
    out = capsys.readouterr().out
    assert "1 episodes" in out and "takeovers: 1" in out
    pid_frames = int(out.split("'pid': ")[1].split(",")[0])
    assert abs(pid_frames - (TAKEBACK - ENGAGE - 0.2) * FPS) <= 3
    png = d / "ep0.png"
    assert main(["dataset", "plot", str(d / "ds"), "--episode", "0", "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000
    assert main(["dataset", "plot", str(d / "ds"), "--episode", "5", "--out", str(png)]) == 2
    assert "no episode 5" in capsys.readouterr().err
    assert main(["dataset", "check", str(d)]) == 1  # not a dataset: reported as a problem


def test_high_level_recording_alone_converts_close_to_the_full_one(flight, tmp_path):
    """Without RC frames (on board the mid-level is another process) the actions come from
    the mid-level's status and the control task: the same flight within a frame."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from pilot.recorder import Recorder
    from train.convert import ConvertConfig, convert

    d, _, _, _ = flight
    full = read_recording(d / "ep.mcap")
    with Recorder(tmp_path / "hl.mcap", full.config) as rec:
        for topic, msgs in full.topics.items():
            if not topic.startswith("/rc/") and topic != "/camera/fpv":
                for t_ns, msg in msgs:
                    rec.write(topic, t_ns / 1e9, msg)
    rep = convert([tmp_path / "hl.mcap"], tmp_path / "ds", ConvertConfig(video=False), progress=lambda m: None)
    assert any("no RC frames" in w for w in rep.warnings) and rep.takeovers == 1
    a = LeRobotDataset("local/ds", root=tmp_path / "ds").hf_dataset.with_format("numpy")
    b = LeRobotDataset("local/ds", root=d / "ds").hf_dataset.with_format("numpy")
    n = min(len(a), len(b))
    src_a, src_b = (np.asarray(x["control_source"]).reshape(-1)[:n] for x in (a, b))
    assert np.mean(src_a == src_b) > 0.98  # the flags differ at most around the switch
    human = (src_a == 0) & (src_b == 0)
    diff = np.max(np.abs(np.asarray(a["action"])[:n] - np.asarray(b["action"])[:n]), axis=1)
    assert np.median(diff[human]) < 2e-3 and np.quantile(diff[human], 0.95) < 0.03


def test_the_dataset_opens_in_lerobots_visualizer(flight):
    """lerobot's own visualizer (`lerobot-dataset-viz`, rerun) reads the dataset, video included,
    and saves the episode as a .rrd recording (no viewer window needed)."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    d = flight[0]
    exe = Path(sys.executable).with_name("lerobot-dataset-viz")
    assert exe.exists() and shutil.which(str(exe))
    out = subprocess.run([str(exe), "--repo-id", "local/ds", "--root", str(d / "ds"), "--episode-index", "0",
                          "--save", "1", "--output-dir", str(d / "viz"), "--num-workers", "0"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    rrd = list((d / "viz").glob("*.rrd"))
    assert len(rrd) == 1 and rrd[0].stat().st_size > 10_000
