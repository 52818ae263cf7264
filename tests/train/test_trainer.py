import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from train.trainer import CheckpointError, TrainConfig, load_checkpoint, train

REPO = Path(__file__).resolve().parents[2]
TINY = dict(hidden=(32, 32), batch_size=256, threads=1)
MLP = dict(policy="mlp", **TINY)


def _weights(folder):
    pol, _ = load_checkpoint(folder)
    return {k: v.clone() for k, v in pol.state_dict().items()}


def test_training_learns_the_experts_sticks(data, tmp_path):
    """Trained on the PID expert's (noisy) sticks, the policy explains most of the roll and
    throttle variance on held-out episodes, far better than an untrained one."""
    r = train(data, tmp_path, TrainConfig(epochs=15, **MLP), progress=False)
    assert r.best_val_loss < 0.7 * r.epochs[0]["val_loss"]
    assert r.samples_per_s > 0 and all(math.isfinite(e["train_loss"]) for e in r.epochs)
    pol, meta = load_checkpoint(r.checkpoint, expect_type="mlp")
    val = np.isin(data.episode_index, meta["dataset"]["val_episodes"])
    with torch.no_grad():
        pred = pol(torch.from_numpy(data.state[val])[:, None], torch.from_numpy(data.setpoint[val])[:, None]).numpy()
    a = data.action[val]
    r2 = 1 - ((pred - a) ** 2).mean(0) / a.var(0)
    assert r2[0] > 0.3 and r2[1] > 0.5 and r2[2] > 0.5, r2  # roll, pitch, throttle
    assert set(meta) >= {"policy_type", "policy_config", "train_config", "stats", "dataset", "contract"}
    assert meta["contract"]["rate_hz"] == 50 and meta["contract"]["history"] == 1
    assert not set(meta["dataset"]["train_episodes"]) & set(meta["dataset"]["val_episodes"])


def test_same_seed_same_weights_other_seed_differs(data, tmp_path):
    cfg = TrainConfig(epochs=2, **MLP)
    train(data, tmp_path / "a", cfg, progress=False)
    train(data, tmp_path / "b", cfg, progress=False)
    train(data, tmp_path / "c", TrainConfig(epochs=2, seed=1, **MLP), progress=False)
    wa, wb, wc = _weights(tmp_path / "a"), _weights(tmp_path / "b"), _weights(tmp_path / "c")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert not torch.equal(wa["net.0.weight"], wc["net.0.weight"])


def test_resume_continues_to_the_same_weights(data, tmp_path):
    cfg = TrainConfig(policy="history", history=3, epochs=4, patience=0, **TINY)
    train(data, tmp_path / "full", cfg, progress=False)
    short = TrainConfig(policy="history", history=3, epochs=4, patience=0, max_minutes=1e-9, **TINY)
    train(data, tmp_path / "part", short, progress=False)  # stops after its first epoch
    assert json.loads((tmp_path / "part" / "last" / "config.json").read_text())["epoch"] == 0
    r = train(data, tmp_path / "part", cfg, resume=tmp_path / "part" / "last", progress=False)
    assert [e["epoch"] for e in r.epochs] == [0, 1, 2, 3]
    wf, wp = _weights(tmp_path / "full" / "last"), _weights(tmp_path / "part" / "last")
    for k in wf:
        torch.testing.assert_close(wp[k], wf[k], atol=1e-6, rtol=1e-5)


def test_checkpoint_of_another_type_is_a_clear_error(checkpoints, data, tmp_path):
    with pytest.raises(CheckpointError, match="holds a 'mlp' policy, not 'history'"):
        load_checkpoint(checkpoints["mlp"], expect_type="history")
    with pytest.raises(CheckpointError, match="cannot resume a 'history' run from a 'mlp' checkpoint"):
        train(data, tmp_path, TrainConfig(policy="history", epochs=1, **TINY), resume=checkpoints["mlp"] / "last",
              progress=False)
    with pytest.raises(CheckpointError, match="not a cyberpilot checkpoint"):
        load_checkpoint(tmp_path)


def test_early_stopping(data, tmp_path):
    # lr 0 never improves: patience 2 stops after 3 epochs
    r = train(data, tmp_path, TrainConfig(epochs=20, patience=2, lr=1e-12, **MLP), progress=False)
    assert r.stopped_early and len(r.epochs) == 3


def test_ddp_two_processes_equal_one(dataset_dir, data, tmp_path):
    """torchrun --nproc_per_node=2 (gloo on CPU) with the same global batch ends at the same
    weights as one process."""
    args = ["--dataset", str(dataset_dir), "--policy", "mlp", "--epochs", "2", "--batch-size", "256",
            "--hidden", "32,32", "--threads", "1", "--no-progress", "--patience", "0"]
    train(data, tmp_path / "one", TrainConfig(epochs=2, patience=0, **MLP), progress=False)
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    torchrun = Path(sys.executable).with_name("torchrun")
    proc = subprocess.run([str(torchrun), "--standalone", "--nproc_per_node=2", "-m", "pilot.cli", "train", *args,
                           "--out", str(tmp_path / "two")], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=240)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    w1, w2 = _weights(tmp_path / "one" / "last"), _weights(tmp_path / "two" / "last")
    for k in w1:
        torch.testing.assert_close(w2[k], w1[k], atol=1e-5, rtol=1e-4)
    assert json.loads((tmp_path / "two" / "last" / "config.json").read_text())["epoch"] == 1
