import json
import math

import numpy as np
import pytest

from pilot.cli import main
from pilot.highlevel.shared import Pose, Setpoint, Sticks
from train.data import PolicyData
from train.evaluate import dataset_tracking
from train.export import export_onnx
from train.torch_controller import IntegralTrim
from train.trainer import estimate_action_delay


def _finite_row(row):
    for k in ("rmse_x_cm", "rmse_y_cm", "rmse_z_cm", "rmse_yaw_deg", "std_y_cm", "rmse_3d_cm"):
        assert math.isfinite(row[k]) and row[k] >= 0, (k, row[k])


def test_eval_cli_checkpoint_beside_the_pid_with_report_and_plots(checkpoints, dataset_dir, tmp_path, capsys):
    out = tmp_path / "eval"
    rc = main(["eval", "--policy", str(checkpoints["mlp"]), "--mission", "hover", "--episodes", "1",
               "--duration", "5", "--out", str(out), "--dataset", str(dataset_dir), "--no-demonstrator"])
    assert rc == 0
    report = json.loads((out / "report.json").read_text())
    assert set(report["rows"]) == {"policy", "pid_expert", "demonstrations"}
    for row in report["rows"].values():
        _finite_row(row)
    pid = report["rows"]["pid_expert"]
    assert pid["success_rate"] == 1.0 and pid["crash_rate"] == 0.0 and pid["rmse_3d_cm"] < 10.0
    assert report["policy_kind"] == "checkpoint+trim"
    assert (out / "episode_0.png").stat().st_size > 10_000
    md = (out / "report.md").read_text()
    assert "| pid_expert | 1 |" in md and "| policy | 1 |" in md
    assert "| policy |" in capsys.readouterr().out


def test_eval_cli_onnx_through_deploy_runtime(checkpoints, tmp_path, capsys):
    pytest.importorskip("deploy.runtime")
    model = export_onnx(checkpoints["history"], tmp_path / "h.onnx")
    rc = main(["eval", "--policy", str(model), "--mission", "hover", "--episodes", "1", "--duration", "4",
               "--no-pid", "--no-demonstrator", "--no-trim", "--json"])
    assert rc == 0
    rows = json.loads(capsys.readouterr().out)
    assert set(rows) == {"policy"}
    _finite_row(rows["policy"])


def test_eval_of_a_model_without_contract_is_a_clear_error(checkpoints, tmp_path, capsys):
    import onnx

    model = export_onnx(checkpoints["mlp"], tmp_path / "m.onnx")
    m = onnx.load(str(model))
    del m.metadata_props[:]
    onnx.save(m, str(tmp_path / "bare.onnx"))
    rc = main(["eval", "--policy", str(tmp_path / "bare.onnx"), "--episodes", "1", "--no-pid", "--no-demonstrator"])
    assert rc == 1
    assert "contract" in capsys.readouterr().err


def test_dataset_tracking_of_the_noisy_expert(dataset_dir):
    row = dataset_tracking(dataset_dir)
    _finite_row(row)
    assert row["episodes"] == 6 and row["rmse_3d_cm"] < 15.0


def test_train_cli(dataset_dir, tmp_path, capsys):
    rc = main(["train", "--dataset", str(dataset_dir), "--policy", "mlp", "--epochs", "1", "--hidden", "16",
               "--out", str(tmp_path / "o"), "--no-progress"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (tmp_path / "o" / "model.safetensors").is_file() and res["epochs"] == 1
    # a cnn needs the camera: a dataset without video is refused with what is missing
    assert main(["train", "--dataset", str(dataset_dir), "--policy", "cnn", "--out", str(tmp_path / "c")]) == 1
    assert "no video feature 'observation.images.fpv'" in capsys.readouterr().err
    assert main(["train", "--dataset", str(tmp_path), "--out", str(tmp_path / "x")]) == 1
    assert "not a LeRobot dataset" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "nothing"), str(tmp_path / "m.onnx")]) == 1


class _Fixed:
    """A controller that always gives the same sticks."""

    def __init__(self, sticks):
        self.sticks, self.engaged = sticks, 0

    def reset(self, pose=None):
        pass

    def engage(self, human_sticks, pose=None):
        self.engaged += 1

    def compute(self, pose, setpoint, dt):
        return self.sticks


def test_integral_trim_is_bumpless_and_integrates_the_altitude_error():
    inner = _Fixed(Sticks(0.1, -0.1, -0.3, 0.05))
    trim = IntegralTrim(inner, throttle_ki=0.5)
    trim.engage(Sticks(throttle=-0.1), Pose((0.0, 1.0, 0.0)))
    pose, sp = Pose((0.0, 1.0, 0.0)), Setpoint((0.0, 1.2, 0.0))  # 0.2 m below the setpoint
    first = trim.compute(pose, sp, 0.01)
    assert first.throttle == pytest.approx(-0.1, abs=1e-3) and first.roll == 0.1 and first.yaw == 0.05
    for _ in range(100):  # 1 s at 0.2 m: + 0.5 * 0.2 * 1 = 0.1 stick
        last = trim.compute(pose, sp, 0.01)
    assert last.throttle == pytest.approx(-0.1 + 0.1, abs=2e-3)
    assert inner.engaged == 1
    with pytest.raises(ValueError, match="throttle_ki"):
        IntegralTrim(inner, throttle_ki=-1.0)


def test_action_delay_estimate_finds_the_demonstrators_lag():
    """Sticks that answer the state 6 frames late: the estimate says 6."""
    rng = np.random.default_rng(0)
    n, eps = 3000, 3
    state = np.zeros((n, 8), np.float32)
    state[:, 0:6] = np.cumsum(rng.normal(0, 0.02, (n, 6)), axis=0)
    setpoint = np.zeros((n, 8), np.float32)
    episode = np.repeat(np.arange(eps), n // eps)
    action = np.zeros((n, 4), np.float32)
    lag = 6
    action[lag:, 0] = -0.5 * state[:-lag, 0] - 0.2 * state[:-lag, 3]
    action[lag:, 1] = 0.3 * state[:-lag, 2]
    action[lag:, 2] = -0.4 * state[:-lag, 1] - 0.1 * state[:-lag, 4]
    action += rng.normal(0, 0.01, action.shape).astype(np.float32)
    frame = np.concatenate([np.arange(n // eps)] * eps)
    data = PolicyData(state, setpoint, action, episode, frame, 50.0, "t", "t")
    k, fit = estimate_action_delay(data, np.arange(n), 0.3)
    assert k == lag, fit


def test_integral_trim_raw_action_path_matches_compute(checkpoints):
    """deploy.guard calls infer(); the trim adds the same throttle there as in compute()."""
    from train.torch_controller import TorchPolicyController

    a = IntegralTrim(TorchPolicyController.from_checkpoint(checkpoints["mlp"]))
    b = IntegralTrim(TorchPolicyController.from_checkpoint(checkpoints["mlp"]))
    for c in (a, b):
        c.engage(Sticks(throttle=-0.05), None)
    for k in range(20):
        pose, sp = Pose((0.01 * k, 1.0, 0.0)), Setpoint((0.0, 1.1, 0.0))
        s = a.compute(pose, sp, 0.01)
        r = b.infer(pose, sp, 0.01)
        assert (s.roll, s.pitch, s.throttle, s.yaw) == pytest.approx(tuple(np.clip(r, -1, 1)), abs=1e-6)
    assert a.throttle_trim == pytest.approx(b.throttle_trim)


def test_integral_trim_moves_the_setpoint_horizontally_and_keeps_its_feed_forward():
    seen = []

    class _Spy(_Fixed):
        def compute(self, pose, setpoint, dt):
            seen.append(setpoint)
            return self.sticks

    trim = IntegralTrim(_Spy(Sticks(throttle=0.0)), throttle_ki=0.0, setpoint_ki=(1.0, 0.0))
    trim.engage(Sticks(), None)
    sp = Setpoint((0.5, 1.0, 0.0), 0.1, (0.2, 0.0, 0.0), 0.3)
    for _ in range(10):
        trim.compute(Pose((0.0, 1.0, 0.0)), sp, 0.01)
    assert seen[-1].position[0] == pytest.approx(0.5 + 1.0 * 0.5 * 0.1)  # 0.1 s at 0.5 m
    assert seen[-1].position[1:] == (1.0, 0.0)
    assert (seen[-1].yaw, seen[-1].velocity, seen[-1].yaw_rate) == (0.1, (0.2, 0.0, 0.0), 0.3)


def test_demonstrator_episode_flies_the_human_it_is_given():
    """fly_demonstrator_episode(human=...) flies that pilot on the demonstrator's flight: the same
    seed and start, and the synthetic human's default when none is given."""
    from sim.human import ExpertHuman
    from train.evaluate import EvalConfig, fly_demonstrator_episode

    cfg = EvalConfig(mission="circle", duration_s=8.0, profile="clean", episodes=1)
    default = fly_demonstrator_episode(cfg, 3)
    again = fly_demonstrator_episode(cfg, 3, human=None)
    expert = fly_demonstrator_episode(cfg, 3, human=ExpertHuman())
    assert again.rmse_3d_cm == default.rmse_3d_cm  # the default is the synthetic human, bit for bit
    assert expert.rmse_3d_cm < 0.5 * default.rmse_3d_cm  # the PID expert, no delay: far closer
    assert expert.success and expert.window_s == default.window_s
