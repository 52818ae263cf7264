"""The cnn policy (train.policies.CnnPolicy), its frames (train.vision_data) and its export:

- the model: image + inertial signals in, sticks out; the setpoint is never read; the pixel
  normalization is in the model (buffers, in the checkpoint); augmentation only in training;
- the frames: decoded once per episode with lerobot's decoder equal lerobot's own per-sample
  loader (`LeRobotDataset[i]`) bit for bit, and come back from the cache;
- training from a real video dataset (written through lerobot's API) learns a stick that only
  the image shows; the ONNX export carries the image contract, declares the setpoint input
  and agrees with torch; deploy.runtime loads it.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from train.features import IMAGE_KEY, dataset_features
from train.policies import CNN_INERTIAL, FEATURE_NAMES, CnnPolicy, build_policy

H, W = 32, 40


def _image_for(roll: float, k: int) -> np.ndarray:
    """A frame whose only cue to the roll stick is where a bright square sits (column)."""
    img = np.full((H, W, 3), 50, np.uint8)
    img[:, :, 2] = 90
    c = int(round((W / 2 - 6) + roll * (W / 2 - 8)))
    r = 10 + (k % 3)
    img[r:r + 10, c:c + 12] = (230, 210, 60)
    return img


@pytest.fixture(scope="module")
def video_dataset(tmp_path_factory):
    """3 episodes x 160 frames at 50 fps with observation.images.fpv (AV1 through lerobot);
    the roll stick follows a slow sine that only the image shows."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("vid") / "ds"
    ds = LeRobotDataset.create("test/cnn", 50, dataset_features(with_video=True, image_shape=(H, W, 3)), root=root,
                               use_videos=True)
    rng = np.random.default_rng(0)
    try:
        for e in range(3):
            for k in range(160):
                roll = float(np.sin(0.05 * k + 2.0 * e))
                state = np.zeros(8, np.float32)
                state[3:6] = rng.normal(0, 0.05, 3)
                frame = {"observation.state": state, "observation.setpoint": rng.normal(0, 1, 8).astype(np.float32),
                         "action": np.array([roll, 0.0, -0.1, 0.0], np.float32), "control_source": np.array([0]),
                         "takeover": np.array([0]), "task": "cnn", IMAGE_KEY: _image_for(roll, k)}  # fmt: skip
                ds.add_frame(frame)
            ds.save_episode()
    finally:
        ds.finalize()
    return root


def test_the_setpoint_is_never_read_and_the_image_is():
    torch.manual_seed(0)
    p = build_policy("cnn", history=1, hidden=(32,), image_size=(H, W)).eval()
    state = torch.randn(4, 1, 8)
    img = torch.rand(4, 3, H, W)
    a = p(state, torch.randn(4, 1, 8), img)
    b = p(state, torch.randn(4, 1, 8) * 100, img)
    assert torch.equal(a, b)  # the goal is not an input of the image policy
    assert not torch.allclose(a, p(state, torch.zeros(4, 1, 8), torch.rand(4, 3, H, W)))
    # position, absolute yaw alone (rotating the velocity away) are not inputs either
    s2 = state.clone()
    s2[..., 0:3] += 5.0
    assert torch.equal(p(s2, torch.zeros(4, 1, 8), img), a)
    assert [FEATURE_NAMES[i] for i in CNN_INERTIAL] == ["vel_right_m_s", "vel_up_m_s", "vel_back_m_s", "yaw_rate_rad_s"]


def test_normalization_is_in_the_model_and_augmentation_only_in_training():
    torch.manual_seed(0)
    p = CnnPolicy(image_size=(H, W), hidden=(16,))
    assert {"pixel_norm.mean", "pixel_norm.std", "obs_norm.mean", "action_norm.std"} <= set(p.state_dict())
    state, sp, img = torch.zeros(2, 1, 8), torch.zeros(2, 1, 8), torch.rand(2, 3, H, W)
    p.eval()
    before = p(state, sp, img)
    p.pixel_norm.set_stats([0.2, 0.3, 0.4], [0.1, 0.1, 0.1])
    assert not torch.allclose(before, p(state, sp, img))  # the stats change what the network sees
    assert torch.equal(p(state, sp, img), p(state, sp, img))  # eval: deterministic
    p.train()
    torch.manual_seed(1)
    aug = p.augment(img)
    assert aug.shape == img.shape and not torch.allclose(aug, img) and aug.min() >= 0 and aug.max() <= 1
    p.eval()
    assert torch.equal(p.augment(img), img)
    with pytest.raises(ValueError, match="takes images"):
        p(state, sp, torch.rand(2, 3, H + 1, W))


def test_frames_match_lerobots_own_loader_and_come_back_from_the_cache(video_dataset, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from train.data import load_dataset
    from train.vision_data import load_frames

    data = load_dataset(video_dataset)
    frames, rep = load_frames(data, cache_dir=tmp_path)
    assert frames.shape == (480, H, W, 3) and frames.dtype == np.uint8 and not rep.from_cache and rep.decode_s > 0
    ds = LeRobotDataset(data.repo_id, root=video_dataset, video_backend="pyav")
    for i in (0, 1, 159, 160, 300, 479):
        ref = (ds[i][IMAGE_KEY].permute(1, 2, 0).numpy() * 255.0).round().astype(np.uint8)
        assert np.array_equal(ref, frames[i]), i
    again, rep2 = load_frames(data, cache_dir=tmp_path)
    assert rep2.from_cache and np.array_equal(np.asarray(again), frames)


def test_training_learns_what_only_the_image_shows_and_exports_it(video_dataset, tmp_path):
    import onnxruntime as ort

    from deploy.runtime import OnnxPolicy
    from train.data import load_dataset
    from train.export import compare_with_torch, export_onnx, read_contract
    from train.trainer import TrainConfig, load_checkpoint, train
    from train.vision_data import load_frames

    data = load_dataset(video_dataset)
    r = train(data, tmp_path / "ck", TrainConfig(policy="cnn", epochs=12, batch_size=64, hidden=(64,), lr=2e-3,
                                                 val_fraction=0.34, action_delay_s=0.0, patience=0, threads=1,
                                                 frame_cache_dir=str(tmp_path / "cache")), progress=False)  # fmt: skip
    # the held-out episode's roll is predicted far better than its mean (standardized MSE 1)
    assert r.best_val_loss < 0.5, r.epochs
    policy, meta = load_checkpoint(r.checkpoint, expect_type="cnn")
    assert meta["contract"]["image"] == {"key": IMAGE_KEY, "height": H, "width": W}
    assert meta["stats"][IMAGE_KEY]["mean"][0] > 0.1  # the pixel stats came from the frames
    onnx_path = export_onnx(r.checkpoint, tmp_path / "cnn.onnx")
    c = read_contract(onnx_path)
    assert c.policy_type == "cnn" and (c.image.height, c.image.width, c.image.channels) == (H, W, "RGB")
    assert c.trim is None  # the trim would integrate the setpoint error: not for an image policy
    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["state", "setpoint", "image"]
    frames, _ = load_frames(data, cache_dir=tmp_path / "cache")
    rows = np.arange(0, len(data), 7)
    img = (np.asarray(frames[rows]).transpose(0, 3, 1, 2) / 255.0).astype(np.float32)
    diff = compare_with_torch(r.checkpoint, onnx_path, data.state[rows][:, None], data.setpoint[rows][:, None], img)
    assert diff < 1e-5
    assert OnnxPolicy(onnx_path).contract.image.width == W  # the drone's loader accepts it
    with torch.no_grad():
        pred = policy(torch.from_numpy(data.state[rows][:, None]), torch.from_numpy(data.setpoint[rows][:, None]),
                      torch.from_numpy(img)).numpy()  # fmt: skip
    assert np.corrcoef(pred[:, 0], data.action[rows, 0])[0, 1] > 0.8


def _cnn_dataset(root, repo_id: str, episodes: int, seed: int, frame_of, attitude: bool = False):
    """A LeRobot video dataset of `episodes` x 150 frames at 50 fps, H x W random images:
    frame_of(episode, k, rng) -> (action (4,), other features of the frame), drawn before
    the frame's image."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset.create(repo_id, 50, dataset_features(with_video=True, image_shape=(H, W, 3),
                                                             attitude=attitude), root=root, use_videos=True)
    rng = np.random.default_rng(seed)
    try:
        for e in range(episodes):
            for k in range(150):
                action, other = frame_of(e, k, rng)
                frame = {"observation.state": np.zeros(8, np.float32), "observation.setpoint": np.zeros(8, np.float32),
                         "action": action, "control_source": np.array([0]), "takeover": np.array([0]),
                         "task": "cnn", **other, IMAGE_KEY: rng.integers(40, 200, (H, W, 3), dtype=np.uint8)}
                ds.add_frame(frame)
            ds.save_episode()
    finally:
        ds.finalize()
    return root


@pytest.fixture(scope="module")
def battery_dataset(tmp_path_factory):
    """5 episodes x 150 frames at 50 fps: each episode's throttle sits at its own level (a
    battery's charge) that no image shows; its own earlier throttle does."""
    levels = (-0.3, 0.2, -0.05, 0.35, 0.05)

    def frame_of(e, k, rng):
        return np.array([0.0, 0.0, levels[e] + 0.03 * np.sin(0.1 * k), 0.0], np.float32), {}

    return _cnn_dataset(tmp_path_factory.mktemp("bat") / "ds", "test/cnn_battery", len(levels), 1, frame_of)


def test_past_commands_are_an_input_from_the_cli_to_the_onnx_and_carry_what_the_image_cannot(battery_dataset,
                                                                                              tmp_path, capsys):
    import json

    from deploy.runtime import OnnxPolicy
    from pilot.cli import main
    from train.data import load_dataset
    from train.export import compare_with_torch, read_contract
    from train.trainer import load_checkpoint, past_command_rows

    ck = tmp_path / "ck"
    rc = main(["train", "--dataset", str(battery_dataset), "--policy", "cnn", "--out", str(ck), "--epochs", "25",
               "--batch-size", "64", "--lr", "0.002", "--hidden", "32", "--patience", "0", "--val-fraction", "0.2",
               "--threads", "1", "--command-history", "2", "--command-period", "0.2", "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    policy, meta = load_checkpoint(ck, expect_type="cnn")
    assert (meta["policy_config"]["command_history"], meta["policy_config"]["command_period_s"]) == (2, 0.2)
    assert (meta["contract"]["command_history"], meta["contract"]["command_period_s"]) == (2, 0.2)
    data = load_dataset(battery_dataset)
    val = np.flatnonzero(np.isin(data.episode_index, meta["dataset"]["val_episodes"]))
    past = data.action[past_command_rows(data.episode_index, val, 2, 0.2 * 50)]  # [n, 2, 4]
    assert main(["export", str(ck), str(tmp_path / "p.onnx")]) == 0
    c = read_contract(tmp_path / "p.onnx")
    assert (c.command_history, c.command_period_s) == (2, 0.2)
    assert OnnxPolicy(tmp_path / "p.onnx").info.inputs["past_action"][1:] == [2, 4]
    from train.vision_data import load_frames

    frames, _ = load_frames(data, cache_dir=tmp_path / "cache")
    img = (np.asarray(frames[val]).transpose(0, 3, 1, 2) / 255.0).astype(np.float32)
    s, sp = data.state[val][:, None], data.setpoint[val][:, None]
    assert compare_with_torch(ck, tmp_path / "p.onnx", s, sp, img, past.astype(np.float32)) < 1e-5
    with torch.no_grad():
        pred = policy(torch.from_numpy(s), torch.from_numpy(sp), torch.from_numpy(img),
                      torch.from_numpy(past.astype(np.float32))).numpy()  # fmt: skip
    # the held-out episode's throttle level comes from its own past commands: within 0.05 of it
    assert np.abs(pred[:, 2] - data.action[val, 2]).mean() < 0.05, json.dumps(meta["epochs_log"][-3:])
    # only their throttle is read: roll, pitch, yaw of the past commands change nothing
    other = past.copy()
    other[..., [0, 1, 3]] = 0.7
    with torch.no_grad():
        again = policy(torch.from_numpy(s), torch.from_numpy(sp), torch.from_numpy(img),
                       torch.from_numpy(other.astype(np.float32))).numpy()  # fmt: skip
    assert np.array_equal(pred, again)


@pytest.fixture(scope="module")
def tilt_dataset(tmp_path_factory):
    """4 episodes x 150 frames at 50 fps with observation.attitude: the roll stick answers the
    tilt (roll and pitch, their rates), which no image shows."""

    def frame_of(e, k, rng):
        att = np.array([0.05 * np.sin(0.07 * k + e), 0.04 * np.cos(0.05 * k + 2 * e), 0.0, 0.0], np.float32)
        att[2:] = rng.normal(0, 0.1, 2)
        roll = float(np.clip(8.0 * att[0] - 5.0 * att[1] + 0.5 * att[2], -1, 1))
        return np.array([roll, 0.0, -0.1, 0.0], np.float32), {"observation.attitude": att}

    return _cnn_dataset(tmp_path_factory.mktemp("tilt") / "ds", "test/cnn_tilt", 4, 2, frame_of, attitude=True)


def test_the_attitude_is_an_input_from_the_cli_to_the_onnx_and_the_drone(tilt_dataset, battery_dataset, tmp_path,
                                                                          capsys):
    from deploy.contract import ATTITUDE_NAMES
    from deploy.runtime import OnnxPolicy, PolicyInputError
    from pilot.cli import main
    from pilot.highlevel.shared import Attitude, Pose, SharedState, Setpoint, Sticks
    from train.data import load_dataset, shifted_rows
    from train.export import compare_with_torch, onnx_session, read_contract
    from train.trainer import load_checkpoint
    from train.vision_data import load_frames

    ck = tmp_path / "ck"
    rc = main(["train", "--dataset", str(tilt_dataset), "--policy", "cnn", "--out", str(ck), "--epochs", "25",
               "--batch-size", "64", "--lr", "0.002", "--hidden", "32", "--patience", "0", "--val-fraction", "0.25",
               "--threads", "1", "--attitude", "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    policy, meta = load_checkpoint(ck, expect_type="cnn")
    assert meta["policy_config"]["attitude"] is True
    assert meta["contract"]["attitude_names"] == list(ATTITUDE_NAMES)
    assert {"attitude_norm.mean", "attitude_norm.std"} <= set(policy.state_dict())  # normalization in the model
    data = load_dataset(tilt_dataset)
    assert data.attitude is not None and data.attitude.shape == (len(data), 4)
    val = np.flatnonzero(np.isin(data.episode_index, meta["dataset"]["val_episodes"]))
    frames, _ = load_frames(data, cache_dir=tmp_path / "cache")
    img = (np.asarray(frames[val]).transpose(0, 3, 1, 2) / 255.0).astype(np.float32)
    s, sp, att = data.state[val][:, None], data.setpoint[val][:, None], data.attitude[val][:, None]
    with torch.no_grad():
        pred = policy(torch.from_numpy(s), torch.from_numpy(sp), torch.from_numpy(img),
                      attitude=torch.from_numpy(att)).numpy()
    # the held-out episode's roll stick comes from the tilt alone (the images are noise); each
    # state row learned the action the delay estimate paired it with
    rows, labels = shifted_rows(data.episode_index, val, meta["action_delay"]["frames"])
    assert np.corrcoef(pred[np.searchsorted(val, rows), 0], data.action[labels, 0])[0, 1] > 0.8
    assert main(["export", str(ck), str(tmp_path / "p.onnx")]) == 0
    assert read_contract(tmp_path / "p.onnx").attitude_names == ATTITUDE_NAMES
    assert [i.name for i in onnx_session(tmp_path / "p.onnx").get_inputs()] == ["state", "setpoint", "image", "attitude"]
    assert compare_with_torch(ck, tmp_path / "p.onnx", s, sp, img, attitude=att) < 1e-5
    # on board: the runtime feeds the shared Pose's attitude, in ATTITUDE_NAMES order
    state = SharedState({"pose": Pose, "image": np.ndarray})
    onboard = OnnxPolicy(tmp_path / "p.onnx", state)
    i = 5
    pose = Pose((0.0, 1.0, 0.0), attitude=Attitude(*(float(v) for v in data.attitude[val[i]])))
    state.write("image", frames[val[i]], 0.0)
    state.write("pose", pose, 0.0)
    onboard.engage(Sticks())
    got = onboard.infer(pose, Setpoint((0.0, 1.0, 0.0)), 0.01)
    np.testing.assert_allclose(got, pred[i], atol=1e-5)
    with pytest.raises(PolicyInputError, match="attitude"):  # a pose source without orientation
        onboard.infer(Pose((0.0, 1.0, 0.0)), Setpoint((0.0, 1.0, 0.0)), 0.01)
    # a dataset without the feature (recorded before the recorder logged it) is refused, named
    capsys.readouterr()
    rc = main(["train", "--dataset", str(battery_dataset), "--policy", "cnn", "--out", str(tmp_path / "no"),
               "--epochs", "1", "--attitude", "--no-progress"])
    assert rc == 1 and "observation.attitude" in capsys.readouterr().err


def test_attitude_shapes_and_older_checkpoints():
    torch.manual_seed(0)
    p = build_policy("cnn", history=2, hidden=(16,), image_size=(H, W), attitude=True).eval()
    state, sp, img = torch.zeros(3, 2, 8), torch.zeros(3, 2, 8), torch.rand(3, 3, H, W)
    a = p(state, sp, img, attitude=torch.zeros(3, 2, 4))
    assert not torch.allclose(a, p(state, sp, img, attitude=torch.full((3, 2, 4), 0.3)))  # it is read
    with pytest.raises(ValueError, match=r"attitude \[B, 2, 4\]"):
        p(state, sp, img)
    with pytest.raises(ValueError, match=r"attitude \[B, 2, 4\]"):
        p(state, sp, img, attitude=torch.zeros(3, 1, 4))
    q = build_policy("cnn", **p.config())
    q.load_state_dict(p.state_dict())  # config round trip
    # a policy without it keeps the checkpoint layout and config of the older ones
    old = build_policy("cnn", history=1, hidden=(16,), image_size=(H, W))
    assert "attitude" not in old.config() and not any(k.startswith("attitude") for k in old.state_dict())
