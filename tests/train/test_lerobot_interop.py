"""Our dataset format is lerobot's: lerobot's own training entry point (`lerobot-train`)
trains its ACT policy on a dataset written with train.features (with the FPV video, since ACT
needs an image or an environment state) for a few steps on CPU, offline."""

import json
import os
import subprocess
import sys
from pathlib import Path

from tests.train.flights import fly_circle, write_dataset


def test_lerobot_train_act_on_our_dataset(tmp_path):
    root = write_dataset(tmp_path / "fpv", [fly_circle(s, 1.0) for s in range(2)], repo_id="local/fpv", video=True)
    out = tmp_path / "act"
    cli = Path(sys.executable).with_name("lerobot-train")
    args = [str(cli), "--dataset.repo_id=local/fpv", f"--dataset.root={root}", "--policy.type=act",
            "--policy.device=cpu", "--policy.push_to_hub=false", "--policy.pretrained_backbone_weights=null",
            "--policy.chunk_size=5", "--policy.n_action_steps=5", "--policy.dim_model=32",
            "--policy.dim_feedforward=64", "--policy.n_heads=2", "--policy.n_encoder_layers=1",
            "--policy.n_decoder_layers=1", "--policy.latent_dim=8", "--steps=2", "--batch_size=2",
            "--num_workers=0", "--env_eval_freq=0", "--save_freq=2", "--log_freq=1", "--wandb.enable=false",
            f"--output_dir={out}"]  # fmt: skip
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(args, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    model = out / "checkpoints" / "000002" / "pretrained_model"
    assert (model / "model.safetensors").stat().st_size > 0
    cfg = json.loads((model / "config.json").read_text())
    assert set(cfg["input_features"]) == {"observation.state", "observation.setpoint", "observation.images.fpv"}
    assert cfg["input_features"]["observation.state"]["shape"] == [8]
    assert cfg["output_features"]["action"]["shape"] == [4]
    assert "step:2" in proc.stdout + proc.stderr
