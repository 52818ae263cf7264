"""`cyberpilot record`, `convert` and `dataset`: each option changes what it says it changes,
or is refused (exit 2, named) where it does not apply. Short sim episodes and hand-made
recordings (tests/recording/synth.py)."""

from __future__ import annotations

import json

import pytest

from pilot.cli import main
from pilot.recorder import read_recording
from tests.recording.synth import write_flight


def run(capsys, *argv):
    rc = main(list(argv))
    out = capsys.readouterr()
    return rc, out


def test_record_options_shape_the_episodes(tmp_path, capsys):
    out = tmp_path / "runs"
    rc, o = run(capsys, "record", "--pilot", "synthetic", "--mission", "hover", "--episodes", "2", "--duration", "1.5",
                "--seed", "3", "--skill", "0.4", "--no-camera", "--out", str(out))
    assert rc == 0, o.err
    assert sorted(p.name for p in out.glob("*.mcap")) == ["episode_000.mcap", "episode_001.mcap"]  # --episodes, --out
    summary = json.loads((out / "record_summary.json").read_text())
    assert [s["sim_s"] for s in summary] == [pytest.approx(1.5, abs=0.02)] * 2  # --duration
    recs = [read_recording(out / f"episode_00{k}.mcap") for k in (0, 1)]
    assert [r.config["seed"] for r in recs] == [3, 4]  # --seed: episode k flies seed + k
    assert recs[0].config["skill"] == 0.4 and recs[0].config["mission"] == "hover"  # --skill, --mission
    assert recs[0].config["camera"] is None and not recs[0].topic("/camera/fpv")  # --no-camera
    assert recs[0].config["profile"] == "clean"  # the documented default
    rc, o = run(capsys, "record", "--mission", "hover", "--duration", "1.0", "--camera", "--out", str(tmp_path / "cam"))
    rec = read_recording(tmp_path / "cam" / "episode_000.mcap")
    assert rc == 0 and len(rec.topic("/camera/fpv")) >= 25  # --camera: 30 Hz FPV frames
    assert rec.config["skill"] == 0.7  # the documented default
    rc, o = run(capsys, "record", "--mission", "hover", "--duration", "1.5", "--no-camera", "--seed", "3",
                "--skill", "0.4", "--profile", "paper", "--out", str(tmp_path / "paper"))
    rough = read_recording(tmp_path / "paper" / "episode_000.mcap")
    assert rc == 0 and rough.config["profile"] == "paper"  # --profile
    assert rough.topic("/pose/state") != recs[0].topic("/pose/state")  # the same seed flies differently


def test_record_suite_cycles_through_the_suite_missions(tmp_path, capsys):
    from sim.suite import SUITE

    out = tmp_path / "suite"
    rc, o = run(capsys, "record", "--suite", "--episodes", "7", "--duration", "0.5", "--no-camera", "--out", str(out))
    assert rc == 0, o.err
    recs = [read_recording(out / f"episode_{k:03d}.mcap") for k in range(7)]
    names = [m.name for m in SUITE]
    assert [r.config["suite_mission"] for r in recs] == names + names[:1]  # --suite: episode k flies mission k mod 6
    assert [r.config["mission"] for r in recs] == [m.mission for m in SUITE] + ["circle"]
    assert recs[5].config["gusts"] == {"rate_hz": 0.2, "speed_m_s": 3.0, "duration_s": 1.5}  # hover_gusts' weather
    assert "gusts" not in recs[0].config
    summary = json.loads((out / "record_summary.json").read_text())
    assert [s["sim_s"] for s in summary] == [pytest.approx(0.5, abs=0.02)] * 7  # --duration wins over the suite's


RECORD_REFUSED = [
    (("--suite", "--mission", "hover"), "--mission: --suite flies the suite's missions in turn"),
    (("--replay", "a.mcap"), "--replay: only for --pilot playback"),
    (("--pilot", "playback", "--skill", "0.5", "--replay", "a.mcap"), "--skill: only for --pilot synthetic"),
    (("--pilot", "playback"), "--pilot playback needs --replay"),
    (("--calibrate",), "--calibrate: only for --pilot joystick"),
    (("--joystick-index", "0", "--axes", "0", "1", "2", "3"), "--joystick-index, --axes: only for --pilot joystick"),
    (("--invert",), "--invert: only for --pilot joystick"),
    (("--calibration", "c.json"), "--calibration: only for --pilot joystick"),
    (("--episodes", "0"), "--episodes must be >= 1"),
    (("--takeover-every", "-1"), "--takeover-every must be >= 0"),
]


@pytest.mark.parametrize("argv, words", RECORD_REFUSED, ids=[w.split(":")[0].split()[0] for _, w in RECORD_REFUSED])
def test_record_refuses_options_that_do_not_apply(argv, words, tmp_path, capsys):
    rc, o = run(capsys, "record", "--out", str(tmp_path / "x"), *argv)
    assert rc == 2 and words in o.err
    assert not (tmp_path / "x").exists()  # refused before anything is written


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    d = tmp_path_factory.mktemp("recordings")
    write_flight(d / "plain.mcap", 3.0)
    write_flight(d / "gap.mcap", 3.0, gap=(1.5, 1.9))  # 1.5 s + 1.1 s apart
    write_flight(d / "disarm.mcap", 3.0, armed_until=1.5)
    write_flight(d / "open.mcap", 3.0, close=False)  # never finished (a crash)
    return d


def convert(capsys, tmp_path, name, *argv):
    """convert -> (rc, stderr, dataset info or None)."""
    from train import dataset_tools

    to = tmp_path / "ds"
    rc, o = run(capsys, "convert", *argv, "--to", str(to))
    return rc, o.err, dataset_tools.info(to) if rc == 0 else None


def test_convert_options(recordings, tmp_path, capsys):
    from train.data import load_dataset

    plain = str(recordings / "plain.mcap")
    rc, err, base = convert(capsys, tmp_path / "base", "b", plain, "--no-video")
    assert rc == 0 and base["fps"] == 50 and base["episodes"] == 1 and not base["video"]
    _, _, info = convert(capsys, tmp_path / "fps", "f", plain, "--no-video", "--fps", "25")  # --fps
    assert info["fps"] == 25 and info["frames"] == pytest.approx(base["frames"] / 2, abs=2)
    rc, err, _ = convert(capsys, tmp_path / "min", "m", plain, "--no-video", "--min-episode", "5")  # --min-episode
    assert "skipped: " in err
    _, err, info = convert(capsys, tmp_path / "gap1", "g", str(recordings / "gap.mcap"), "--no-video")
    assert info["episodes"] == 2 and "gap: " in err  # the 0.4 s hole splits the flight
    _, _, info = convert(capsys, tmp_path / "gap2", "g", str(recordings / "gap.mcap"), "--no-video", "--max-gap", "0.5")
    assert info["episodes"] == 1  # --max-gap: 0.4 s is tolerated
    _, _, armed = convert(capsys, tmp_path / "armed", "a", str(recordings / "disarm.mcap"), "--no-video")
    _, _, whole = convert(capsys, tmp_path / "file", "a", str(recordings / "disarm.mcap"), "--no-video", "--split", "file")
    assert armed["frames"] < 0.6 * whole["frames"]  # --split file keeps the disarmed half
    _, err, info = convert(capsys, tmp_path / "rec", "r", str(recordings / "open.mcap"), "--no-video")
    assert info["episodes"] == 1 and "recovered: " in err
    rc, err, _ = convert(capsys, tmp_path / "norec", "r", str(recordings / "open.mcap"), "--no-video", "--no-recover")
    assert rc == 2 and "open.mcap" in err  # --no-recover
    convert(capsys, tmp_path / "repo", "r", plain, "--no-video", "--repo-id", "lab/circle")
    assert load_dataset(tmp_path / "repo" / "ds").repo_id == "lab/circle"  # --repo-id
    rc, err, _ = convert(capsys, tmp_path / "base", "b", plain, "--no-video")
    assert rc == 2 and "already exists" in err
    rc, err, info = convert(capsys, tmp_path / "base", "b", plain, "--no-video", "--fps", "10", "--overwrite")
    assert rc == 0 and info["fps"] == 10  # --overwrite
    rc, err, _ = convert(capsys, tmp_path / "video", "v", plain)  # --video (the default): needs the camera
    assert rc == 2 and "--no-video" in err
    rc, err, _ = convert(capsys, tmp_path / "size", "s", plain, "--no-video", "--image-size", "48x64")
    assert rc == 2 and "--image-size sizes the FPV video feature; --no-video writes none" in err
    # --attitude requires observation.attitude's source in every recording (these were made without it);
    # --no-attitude leaves it out of flights that have it
    rc, err, _ = convert(capsys, tmp_path / "att", "a", plain, "--no-video", "--attitude")
    assert rc == 2 and "no attitude in /pose/state (attitude was required)" in err
    tilted = tmp_path / "tilted.mcap"
    write_flight(tilted, 2.0, attitude=True)
    _, _, info = convert(capsys, tmp_path / "tilt", "t", str(tilted), "--no-video")
    assert "observation.attitude" in info["features"]  # the default: written when the recordings have it
    _, _, info = convert(capsys, tmp_path / "noatt", "n", str(tilted), "--no-video", "--no-attitude")
    assert "observation.attitude" not in info["features"]  # --no-attitude


def test_convert_image_size_sizes_the_video(tmp_path, capsys):
    from train import dataset_tools

    assert main(["record", "--mission", "hover", "--duration", "1.5", "--out", str(tmp_path / "cam")]) == 0
    rc, o = run(capsys, "convert", str(tmp_path / "cam" / "episode_000.mcap"), "--to", str(tmp_path / "ds"),
                "--image-size", "48x64", "--min-episode", "0.5")
    assert rc == 0, o.err
    info = dataset_tools.info(tmp_path / "ds")
    assert info["video"] and tuple(info["features"]["observation.images.fpv"][:2]) == (48, 64)


def test_dataset_options(recordings, tmp_path, capsys):
    ds = tmp_path / "ds"
    assert main(["convert", str(recordings / "gap.mcap"), "--to", str(ds), "--no-video"]) == 0  # two episodes
    capsys.readouterr()
    rc, o = run(capsys, "dataset", "info", str(ds), "--json")
    assert rc == 0 and json.loads(o.out)["episodes"] == 2
    rc, o = run(capsys, "dataset", "info", str(ds))
    assert rc == 0 and not o.out.lstrip().startswith("{")
    rc, o = run(capsys, "dataset", "check", str(ds))
    assert rc == 0 and "OK" in o.out
    assert main(["dataset", "plot", str(ds), "--out", str(tmp_path / "e0.png")]) == 0
    assert main(["dataset", "plot", str(ds), "--episode", "1", "--out", str(tmp_path / "e1.png")]) == 0
    assert (tmp_path / "e0.png").read_bytes() != (tmp_path / "e1.png").read_bytes()  # --episode
    capsys.readouterr()
    rc, o = run(capsys, "dataset", "plot", str(ds))
    assert rc == 2 and "--out FILE.png is required" in o.err
    for argv, words in ((("info", "--out", "x.png"), "--out is for `dataset plot` only"),
                        (("check", "--episode", "0"), "--episode is for `dataset plot` only"),
                        (("plot", "--json", "--out", "x.png"), "--json is for `dataset info` only")):
        rc, o = run(capsys, "dataset", argv[0], str(ds), *argv[1:])
        assert rc == 2 and words in o.err, argv
