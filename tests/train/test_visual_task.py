"""train.visual_task, the marker-hold task: the demonstrator's truth mission, the seeded
episodes (marker in view at the start, the goal 1.5 m in front of wherever the scenario hangs
marker 0), the metrics, and its command line (each flag does what it says)."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from pilot.highlevel.shared import Pose, Setpoint
from train.visual_task import (EpisodeResult, MarkerHoldMission, MarkerHoldTask, episode_result, episode_setup,
                               main, make_stack)


def test_the_truth_mission_leads_the_drone_at_most_lead_m_and_then_holds_the_goal():
    seg = MarkerHoldMission(goal=(0.0, 0.0, -2.0), goal_yaw=0.0, lead_m=0.5, yaw_lead_rad=0.2).build(Setpoint.hold(Pose((0.0, 0.0, 0.0))))
    sp = seg.sample(0.0, Pose((0.0, 0.0, 0.0), yaw=1.0))
    assert sp.position == pytest.approx((0.0, 0.0, -0.5)) and sp.yaw == pytest.approx(0.8)
    # it depends on where the drone is, not on time: the same pose later gives the same setpoint
    assert seg.sample(30.0, Pose((0.0, 0.0, 0.0), yaw=1.0)) == sp
    near = seg.sample(1.0, Pose((0.1, 0.0, -1.8), yaw=0.05))
    assert near.position == pytest.approx((0.0, 0.0, -2.0)) and near.yaw == pytest.approx(0.0)
    with pytest.raises(ValueError, match="lead_m"):
        MarkerHoldMission(lead_m=0.0)


def test_episodes_are_seeded_and_start_with_the_marker_in_view():
    task = MarkerHoldTask()
    a, b = episode_setup(task, 3), episode_setup(task, 3)
    assert a == b and episode_setup(task, 3, held_out=True) != a
    for s in range(30):
        e = episode_setup(task, s, held_out=bool(s % 2))
        m = e.scenario.marker_center_world
        bearing = math.atan2(m[1] - e.start_xyz[1], m[0] - e.start_xyz[0])
        assert abs(e.start_yaw - bearing) <= task.start_yaw_error_rad + 1e-9  # in the 106 deg wide view
        assert e.goal_world == pytest.approx((m[0] - task.standoff_m, m[1], m[2]))
        assert e.goal_yaw_world == pytest.approx(0.0, abs=1e-9)  # facing the east wall
        assert 0.8 < e.goal_world[0] - e.start_xyz[0] < 2.2


def test_the_stack_starts_where_the_setup_says_and_knows_the_goal_in_the_t265_frame():
    task = MarkerHoldTask()
    setup = episode_setup(task, 5)
    stack = make_stack(task, setup, demonstrate=True)
    try:
        ref = stack.sim.t265.reference
        assert ref.position_to_world(stack.goal_t265) == pytest.approx(setup.goal_world, abs=1e-9)
        assert stack.goal_yaw == pytest.approx(setup.goal_yaw_world - setup.start_yaw, abs=1e-6)
        body = stack.sim.physics.data.qpos[:3]
        assert body == pytest.approx(setup.start_xyz, abs=1e-6)
        assert stack.planner.mission.goal == stack.goal_t265
        assert stack.sim.camera.postprocess is not None  # blur and noise on every frame
    finally:
        stack.close()


def _log(t, err_back, yaw=0.0, crashed=False):
    pos = np.zeros((len(t), 3))
    pos[:, 2] = err_back
    return SimpleNamespace(t=t, truth_position=pos, truth_yaw=np.full(len(t), yaw), crashed=crashed)


def test_metrics_final_error_settle_time_and_success():
    task = MarkerHoldTask(duration_s=10.0, hold_s=2.0, success_position_m=0.2)
    t = np.arange(0.0, 10.0 + 1e-9, 0.01)
    err = np.where(t < 6.0, 1.0, 0.05)  # reaches the goal at 6 s, holds 5 cm off
    r = episode_result(task, _log(t, err), (0.0, 0.0, 0.0), 0.0, seed=1, t0=1.0, fallbacks=0)
    assert isinstance(r, EpisodeResult) and r.success and r.final_error_cm == pytest.approx(5.0)
    assert r.settle_s == pytest.approx(5.0, abs=0.011) and r.start_error_cm == pytest.approx(100.0)
    assert not episode_result(task, _log(t, err), (0.0, 0.0, 0.0), 0.0, 1, 1.0, fallbacks=1).success
    assert not episode_result(task, _log(t, err, yaw=math.radians(15)), (0.0, 0.0, 0.0), 0.0, 1, 1.0, 0).success
    short = t < 7.0  # crashed (the log stops early)
    assert not episode_result(task, _log(t[short], err[short], crashed=True), (0.0, 0.0, 0.0), 0.0, 1, 1.0, 0).success
    never = episode_result(task, _log(t, np.full(len(t), 0.5)), (0.0, 0.0, 0.0), 0.0, 1, 1.0, 0)
    assert not never.success and math.isnan(never.settle_s)


@pytest.fixture(scope="module")
def synth_cnn(tmp_path_factory):
    from deploy.contract import ImageSpec
    from train import synthetic_models as syn

    p = tmp_path_factory.mktemp("vt") / "cnn.onnx"
    syn.cnn_model(p, contract=syn.contract_for("cnn", image=ImageSpec(height=48, width=64)))
    return p


def test_cli_eval_and_record_flags(synth_cnn, tmp_path, capsys):
    out = tmp_path / "eval"
    assert main(["eval", "--policy", str(synth_cnn), "--episodes", "1", "--seed", "2", "--no-baseline",
                 "--training-scenarios", "--demonstrator", "--wider", "--workers", "1", "--out", str(out),
                 "--json"]) == 0  # fmt: skip
    rep = json.loads(capsys.readouterr().out)
    # --policy, --episodes, --no-baseline, --demonstrator
    assert list(rep["rows"]) == ["cnn", "demonstrator"] and rep["rows"]["cnn"]["episodes"] == 1
    assert rep["task"]["dr"]["light_scale"] == list(MarkerHoldTask().dr.held_out().light_scale)  # --wider
    assert rep["seed"] == 2 and rep["held_out"] is False  # --seed, --training-scenarios
    assert rep["episodes"]["cnn"][0]["seed"] == 2
    assert json.loads((out / "marker_hold_eval.json").read_text())["rows"] == rep["rows"]  # --out
    assert "| cnn |" in (out / "marker_hold_eval.md").read_text()
    rec = tmp_path / "rec"
    assert main(["record", "--out", str(rec), "--episodes", "1", "--seed", "4", "--skill", "1.0", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["files"] == [str(rec / "episode_000.mcap")] and r["crashed"] == 0
    from pilot.recorder import read_recording

    meta = read_recording(rec / "episode_000.mcap").config
    assert meta["seed"] == 4 and meta["skill"] == 1.0 and meta["mission"] == "marker_hold"  # --seed, --skill
    with pytest.raises(SystemExit):
        main(["record", "--out", str(rec), "--episodes", "0"])


def test_cli_dagger_round_records_the_experts_labels_merges_them_and_train_learns_them(synth_cnn, tmp_path, capsys):
    """`dagger`: the policy flies a training scenario with the true-pose expert's sticks beside it,
    the flight is merged after the base; `cyberpilot train --expert-labels` takes the expert's
    sticks where it labelled, the demonstrator's elsewhere (and refuses a dataset without them)."""
    from pilot.cli import main as cli
    from pilot.recorder import read_recording
    from train.aggregate import read_columns
    from train.cli_policy import _expert_labelled
    from train.convert import ConvertConfig, convert
    from train.data import load_dataset
    from train.features import EXPERT_ACTION, EXPERT_ACTION_KNOWN

    rec = tmp_path / "rec"
    assert main(["record", "--out", str(rec), "--episodes", "1", "--json"]) == 0
    capsys.readouterr()
    base = tmp_path / "base"
    convert([str(rec / "episode_000.mcap")], base, ConvertConfig(image_size=(24, 32), interventions=True),
            progress=lambda m: None)  # fmt: skip
    out = tmp_path / "dg"
    assert main(["dagger", "--policy", str(synth_cnn), "--base", str(base), "--out", str(out), "--episodes", "1",
                 "--seed", "7", "--image-size", "24x32", "--workers", "1", "--json"]) == 0  # fmt: skip
    r = json.loads(capsys.readouterr().out)
    assert r["flights"] == 1 and r["dataset"] == str(out / "dataset")  # --episodes, --out
    meta = read_recording(out / "flights" / "flight_000.mcap").config
    assert meta["seed"] == 7 and meta["policy"] == str(synth_cnn) and meta["expert_labels"]  # --seed, --policy
    root = out / "dataset"
    data = load_dataset(root)
    cols = read_columns(root, [EXPERT_ACTION, EXPERT_ACTION_KNOWN])
    known = cols[EXPERT_ACTION_KNOWN].reshape(-1) > 0.5
    demo = data.episode_index == 0
    assert not known[demo].any() and known[~demo].mean() > 0.95  # the base first, the flight labelled
    assert json.loads((root / "meta" / "info.json").read_text())["features"]["observation.images.fpv"]["shape"][:2] == [24, 32]
    relabelled, weights = _expert_labelled(str(root))
    np.testing.assert_array_equal(relabelled.action[known], np.clip(cols[EXPERT_ACTION][known], -1, 1))
    assert not np.allclose(relabelled.action[known], data.action[known])  # the expert's are not what flew
    # the demonstrator's rows: its reaction delay undone (its action k frames later), the last k weighted 0
    k = int(np.sum(weights[demo] == 0))
    assert 0 < k <= 20 and weights[~demo].all()
    np.testing.assert_array_equal(relabelled.action[demo][:-k], data.action[demo][k:])
    ck = tmp_path / "ck"
    assert cli(["train", "--dataset", str(root), "--policy", "cnn", "--out", str(ck), "--epochs", "1", "--hidden", "8",
                "--val-fraction", "0", "--expert-labels", "--no-progress"]) == 0  # fmt: skip
    stats = json.loads((ck / "config.json").read_text())["stats"]["action"]["mean"]
    assert np.allclose(stats, relabelled.action.mean(axis=0), atol=0.02)  # it learned the relabelled actions
    capsys.readouterr()
    assert cli(["train", "--dataset", str(tmp_path / "rec_ds_missing"), "--policy", "cnn", "--out", str(ck),
                "--expert-labels"]) == 1
    with pytest.raises(SystemExit):
        main(["dagger", "--policy", str(synth_cnn), "--base", str(base), "--out", str(out), "--episodes", "0"])
