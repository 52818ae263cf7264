"""lerobot's own ACT, trained by the real `lerobot-train` on a visual-task dataset made here
(one short synthetic-human demonstration recorded to MCAP and converted by train.convert at
24 x 32 pixels), loaded by train.lerobot_policy through lerobot's from_pretrained and flown
in the sim under the guard; broken checkpoints are refused with what is wrong; the
visual task's eval flies it as a row (--lerobot)."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pilot.highlevel.shared import Pose, Setpoint, Sticks, high_level_state

CHUNK, N_ACTION_STEPS = 6, 3


@pytest.fixture(scope="module")
def act_run(tmp_path_factory):
    """(lerobot-train --output_dir, the dataset root): 3 steps of a tiny ACT on one 2.5 s
    demonstration, through the real CLI as a subprocess."""
    from train.convert import ConvertConfig, convert
    from train.visual_task import MarkerHoldTask, episode_setup, record_demonstration

    tmp = tmp_path_factory.mktemp("act")
    task = replace(MarkerHoldTask(), duration_s=2.5)
    record_demonstration(task, episode_setup(task, 3), tmp / "demo.mcap")
    root = tmp / "ds"
    convert([tmp / "demo.mcap"], root, ConvertConfig(image_size=(24, 32)), repo_id="local/ds", progress=lambda m: None)
    out = tmp / "run"
    cli = Path(sys.executable).with_name("lerobot-train")
    feats = {"observation.state": {"type": "STATE", "shape": [8]},
             "observation.images.fpv": {"type": "VISUAL", "shape": [3, 24, 32]}}
    args = [str(cli), "--dataset.repo_id=local/ds", f"--dataset.root={root}", "--dataset.video_backend=pyav",
            "--policy.type=act", "--policy.device=cpu", "--policy.push_to_hub=false",
            "--policy.pretrained_backbone_weights=null", f"--policy.input_features={json.dumps(feats)}",
            f"--policy.chunk_size={CHUNK}", f"--policy.n_action_steps={N_ACTION_STEPS}", "--policy.dim_model=32",
            "--policy.dim_feedforward=64", "--policy.n_heads=2", "--policy.n_encoder_layers=1",
            "--policy.n_decoder_layers=1", "--policy.latent_dim=8", "--policy.n_vae_encoder_layers=1",
            "--steps=3", "--batch_size=2", "--num_workers=0", "--env_eval_freq=0", "--save_freq=3", "--log_freq=1",
            "--wandb.enable=false", f"--output_dir={out}"]  # fmt: skip
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(args, env=env, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, root


def test_the_checkpoint_loads_through_lerobot_with_what_it_reads(act_run):
    from train.lerobot_policy import checkpoint_dir, load_lerobot, row_name

    out, root = act_run
    _, _, _, info = load_lerobot(out, goal_blind=True)
    assert Path(info.path) == out / "checkpoints" / "last" / "pretrained_model"
    assert checkpoint_dir(out / "checkpoints" / "000003").resolve() == checkpoint_dir(out).resolve()  # the step's folder
    assert info.policy_type == "act" and info.inputs == ("observation.state", "observation.images.fpv")
    assert info.image_size == (24, 32) and (info.chunk_size, info.n_action_steps) == (CHUNK, N_ACTION_STEPS)
    assert info.rate_hz == json.loads((root / "meta" / "info.json").read_text())["fps"] == 50
    assert row_name(out) == "lerobot_act_run"


def _camera(state, t: float, seed: int) -> None:
    img = np.random.default_rng(seed).integers(0, 256, (96, 128, 3), dtype=np.uint8)
    state.write("image", img, t)


def test_one_policy_step_per_dataset_frame_and_a_chunk_when_the_queue_is_empty(act_run):
    """At 100 Hz ticks and a 50 fps dataset: select_action every other tick, a chunk inferred
    every n_action_steps of them, the step's action held in between; the first chunk's first
    action is lerobot's own predict_action_chunk on the same observation; reset starts anew."""
    import torch
    from lerobot.policies.utils import prepare_observation_for_inference

    from train.lerobot_policy import LerobotPolicy

    out, _ = act_run
    state = high_level_state(threaded=False)
    pol = LerobotPolicy(out, state=state)
    pose = Pose((0.1, 1.2, -0.3), (0.2, 0.0, -0.1), 0.05, 0.01)
    sp = Setpoint((0.0, 1.2, -1.5), 0.0)
    actions = []
    for k in range(14):
        t = 0.01 * k
        state.write("pose", pose, t)
        if k % 3 == 0:  # the camera at ~33 Hz
            _camera(state, t, k)
        actions.append(pol.infer(pose, sp, 0.01).copy())
    assert pol.chunk_ticks == [k % (2 * N_ACTION_STEPS) == 0 for k in range(14)]
    assert all(np.array_equal(actions[k], actions[k - 1]) for k in range(1, 14, 2))  # held between steps
    assert all(np.isfinite(a).all() and a.shape == (4,) for a in actions)
    assert len({a.tobytes() for a in actions[::2]}) > 1  # the queue's steps differ
    # lerobot's own path on the first tick's observation
    import cv2

    img = cv2.resize(np.random.default_rng(0).integers(0, 256, (96, 128, 3), dtype=np.uint8), (32, 24),
                     interpolation=cv2.INTER_AREA)
    obs = {"observation.state": np.array([0.1, 1.2, -0.3, 0.2, 0.0, -0.1, 0.05, 0.01], np.float32),
           "observation.images.fpv": img}
    with torch.inference_mode():
        chunk = pol.policy.predict_action_chunk(pol.pre(prepare_observation_for_inference(obs, torch.device("cpu"))))
        want = pol.post(chunk[:, 0]).reshape(-1).numpy()
    np.testing.assert_allclose(actions[0], want, rtol=1e-5, atol=1e-6)
    pol.reset()
    state.write("pose", pose, 1.0)
    _camera(state, 1.0, 0)
    pol.tick_s.clear()
    pol.chunk_ticks.clear()
    pol.infer(pose, sp, 0.01)
    assert pol.chunk_ticks == [True]  # an empty queue after reset


def test_act_flies_a_short_episode_under_the_guard_with_finite_sticks(act_run):
    from deploy.guard import Rung
    from train.lerobot_policy import GuardedLerobot
    from train.visual_task import MarkerHoldTask, episode_setup, make_stack

    out, _ = act_run
    task = replace(MarkerHoldTask(), duration_s=2.5)
    ctrl = GuardedLerobot(str(out))()
    stack = make_stack(task, episode_setup(task, 0, held_out=True), controller=ctrl)
    ctrl.attach(stack.state)
    try:
        log = stack.run()
    finally:
        stack.close()
        ctrl.close()
    assert not log.crashed
    assert [(e.from_, e.to) for e in ctrl.events] == [("human", "policy")]  # engaged, never a breach
    assert ctrl.ticks[Rung.POLICY] >= 100  # 100 Hz ticks from the engagement (~1.2 s) on
    assert np.isfinite(log.sticks_fc).all()
    pol = ctrl.policy
    assert sum(pol.chunk_ticks) == math.ceil(math.ceil(len(pol.chunk_ticks) / 2) / N_ACTION_STEPS)
    t = pol.timing()
    assert t["chunk"]["ticks"] == sum(pol.chunk_ticks) and t["all"]["ticks"] == len(pol.tick_s)


def test_a_stale_camera_is_a_guard_breach_and_the_pid_flies(act_run):
    from deploy.guard import GuardedController
    from deploy.watchdog import InferenceTiming
    from pilot.highlevel.control import CascadePid
    from train.lerobot_policy import LerobotPolicy

    out, _ = act_run
    state = high_level_state(threaded=False)
    ctrl = GuardedController(LerobotPolicy(out), CascadePid(), state=state, timing=InferenceTiming(clock="modelled"))
    ctrl.attach(state)
    pose, sp = Pose((0.0, 1.2, 0.0)), Setpoint((0.0, 1.2, -1.0), 0.0)
    try:
        _camera(state, 0.0, 1)
        state.write("pose", pose, 0.0)
        ctrl.engage(Sticks(throttle=-0.1), pose)
        assert ctrl.compute(pose, sp, 0.01) is not None and ctrl.rung.value == "policy"
        state.write("pose", pose, 0.8)  # the camera stopped 0.8 s ago
        for _ in range(2):  # the next policy step reads the image
            assert ctrl.compute(pose, sp, 0.01) is not None
        assert ctrl.rung.value == "pid" and ctrl.events[-1].reason.startswith("breach: image stale")
    finally:
        ctrl.close()


def test_broken_checkpoints_are_refused_with_what_is_wrong(act_run, tmp_path):
    from train.lerobot_policy import LerobotCheckpointError, load_lerobot

    out, _ = act_run
    good = out / "checkpoints" / "last" / "pretrained_model"
    with pytest.raises(LerobotCheckpointError, match="does not exist"):
        load_lerobot(tmp_path / "nowhere")
    with pytest.raises(LerobotCheckpointError, match="no config.json"):
        load_lerobot(tmp_path)
    bad = tmp_path / "truncated"
    shutil.copytree(good, bad)
    data = (bad / "model.safetensors").read_bytes()
    (bad / "model.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(LerobotCheckpointError, match="cannot load the act weights"):
        load_lerobot(bad)
    (bad / "model.safetensors").unlink()
    with pytest.raises(LerobotCheckpointError, match="cannot load the act weights"):
        load_lerobot(bad)
    garbled = tmp_path / "garbled"
    shutil.copytree(good, garbled)
    (garbled / "config.json").write_text("{not json")
    with pytest.raises(LerobotCheckpointError, match="not a lerobot policy config"):
        load_lerobot(garbled)
    sees_goal = tmp_path / "sees_goal"
    shutil.copytree(good, sees_goal)
    cfg = json.loads((good / "config.json").read_text())
    cfg["input_features"]["observation.setpoint"] = {"type": "STATE", "shape": [8]}
    (sees_goal / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(LerobotCheckpointError, match="never see it"):
        load_lerobot(sees_goal, goal_blind=True)
    cfg["input_features"]["observation.lidar"] = {"type": "STATE", "shape": [3]}
    (sees_goal / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(LerobotCheckpointError, match=r"reads \['observation.lidar'\], which the drone does not provide"):
        load_lerobot(sees_goal)


def test_visual_task_eval_flies_a_lerobot_row(act_run, tmp_path, capsys):
    """--lerobot (repeatable) adds a row per checkpoint, flown on the same seeds as the others."""
    from train.visual_task import main

    out, _ = act_run
    assert main(["eval", "--lerobot", str(out), "--episodes", "1", "--seed", "1", "--no-baseline",
                 "--out", str(tmp_path / "eval"), "--json"]) == 0  # fmt: skip
    rep = json.loads(capsys.readouterr().out)
    assert list(rep["rows"]) == ["lerobot_act_run"] and rep["rows"]["lerobot_act_run"]["episodes"] == 1
    ep = rep["episodes"]["lerobot_act_run"][0]
    assert ep["seed"] == 1 and not ep["crashed"]
    assert "| lerobot_act_run |" in (tmp_path / "eval" / "marker_hold_eval.md").read_text()


def test_act_chunk_exports_to_onnx_with_parity_and_the_contract_says_why_it_cannot_fly_it(act_run, tmp_path, capsys):
    """`python -m train.cli_lerobot export`: onnxruntime matches lerobot's torch path on
    dataset rows; our loader refuses the graph for its type and for its chunk output."""
    import onnxruntime as ort

    from train.cli_lerobot import main

    out, _ = act_run
    onnx_path = tmp_path / "x" / "act_chunk.onnx"
    assert main(["export", str(out), "--out", str(onnx_path), "--samples", "3", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["onnx"] == str(onnx_path) and rep["samples"] == 3  # --out, --samples
    assert rep["output"] == ["batch", CHUNK, 4] and rep["parity_max_abs"] < 1e-4
    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    assert [(i.name, i.shape[1:]) for i in sess.get_inputs()] == [("state", [1, 8]), ("setpoint", [1, 8]),
                                                                 ("image", [3, 24, 32])]  # the contract's inputs
    act, cnn = rep["contract"]
    assert "policy_type must be one of" in act["contract_error"] and "'act'" in act["load_session_error"]
    assert cnn["contract_error"] == "" and "outputs ['action_chunk'], the contract needs ['action']" in cnn["load_session_error"]
    assert any("queue" in n for n in rep["contract_needs"])
    assert main(["export", str(tmp_path / "nowhere"), "--out", str(onnx_path)]) == 1
    assert "does not exist" in capsys.readouterr().err


def test_time_flies_held_out_episodes_and_reports_per_tick_wall_time(act_run, capsys):
    from train.cli_lerobot import main

    out, _ = act_run
    assert main(["time", str(out), "--episodes", "1", "--seed", "2", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert [e["seed"] for e in rep["episodes"]] == [2]  # --episodes, --seed
    t = rep["tick_ms"]
    # the ticks the policy flew (3 steps of training: the guard may hand the PID the sticks early)
    assert t["all"]["ticks"] == t["chunk"]["ticks"] + t["other"]["ticks"] > 50
    assert t["chunk"]["ticks"] == math.ceil(math.ceil(t["all"]["ticks"] / 2) / N_ACTION_STEPS)
    assert t["chunk"]["p50_ms"] > t["other"]["p50_ms"]  # a chunk costs a forward pass, a pop does not
    # --n-action-steps 1: a new chunk on every policy step
    assert main(["time", str(out), "--episodes", "1", "--seed", "2", "--n-action-steps", "1", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    t = rep["tick_ms"]
    assert rep["n_action_steps"] == 1 and t["chunk"]["ticks"] == math.ceil(t["all"]["ticks"] / 2)
    assert main(["time", str(out), "--n-action-steps", str(CHUNK + 1)]) == 1
    assert "n_action_steps must be 1..chunk_size" in capsys.readouterr().err
