"""`cyberpilot record` end to end: synthetic episodes (one with a takeover), then playback of
one of them, then `cyberpilot convert` of both."""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from pilot.cli import main
from pilot.recorder import read_recording
from pilot.rc.channels import AETR
from pilot.highlevel.shared import Sticks


def _rx_sticks(path):
    rec = read_recording(path)
    return np.array([list(dataclasses.astuple(Sticks.from_channels_us(m["channels_us"], AETR)))
                     for _, m in rec.topic("/rc/rx")])


def test_record_synthetic_then_playback_then_convert(tmp_path, capsys):
    out = tmp_path / "runs"
    assert main(["record", "--pilot", "synthetic", "--mission", "hover", "--episodes", "2", "--duration", "3",
                 "--no-camera", "--takeover-every", "2", "--seed", "5", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "episode 1/2 hover seed 5" in err and "episode 2/2 hover seed 6" in err and "done: 2 episodes" in err
    summary = json.loads((out / "record_summary.json").read_text())
    assert [s["crashed"] for s in summary] == [False, False]
    ep1 = read_recording(out / "episode_001.mcap")
    assert [m["kind"] for _, m in ep1.topic("/switch/events")] == ["engage", "takeover"]
    assert ep1.config["engage_at_s"] == 1.0 and ep1.config["pilot"] == "SyntheticHuman"
    assert not read_recording(out / "episode_000.mcap").topic("/switch/events")  # the human flew throughout

    # playback of episode 0 with the same seed: the receiver sends the same sticks, at most
    # two frames late (the player is sampled at 100 Hz, the receiver every 7 ms)
    replay = tmp_path / "replay"
    assert main(["record", "--pilot", "playback", "--replay", str(out / "episode_000.mcap"), "--mission", "hover",
                 "--episodes", "1", "--no-camera", "--seed", "5", "--out", str(replay)]) == 0
    a, b = _rx_sticks(out / "episode_000.mcap"), _rx_sticks(replay / "episode_000.mcap")
    n = min(len(a), len(b))
    assert n > 400
    lag_err = np.min([np.max(np.abs(b[2:n] - a[2 - j: n - j]), axis=1) for j in (0, 1, 2)], axis=0)
    assert np.max(lag_err) < 2e-3

    ds = tmp_path / "ds"
    assert main(["convert", str(out / "episode_000.mcap"), str(out / "episode_001.mcap"), "--to", str(ds),
                 "--no-video"]) == 0
    err = capsys.readouterr().err
    assert "2 file(s) -> 2 episode(s)" in err and "1 takeover(s)" in err
    assert main(["convert", str(out / "episode_000.mcap"), "--to", str(ds), "--no-video"]) == 2
    assert "already exists" in capsys.readouterr().err
