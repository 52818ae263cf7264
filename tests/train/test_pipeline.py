"""The training side reads what the recording side writes: `cyberpilot record` (synthetic
human, MCAP) -> `cyberpilot convert` (LeRobot dataset) -> train.data / trainer / export."""

import numpy as np

from pilot.cli import main
from train.data import load_dataset
from train.export import export_onnx, read_contract
from train.trainer import TrainConfig, train


def test_record_convert_train_export(tmp_path):
    rec, ds = tmp_path / "rec", tmp_path / "ds"
    assert main(["record", "--pilot", "synthetic", "--mission", "hover", "--episodes", "2", "--duration", "4",
                 "--out", str(rec), "--no-camera"]) == 0
    assert main(["convert", *sorted(str(p) for p in rec.glob("*.mcap")), "--to", str(ds), "--no-video"]) == 0
    data = load_dataset(ds, expected_fps=50)
    assert list(data.episodes) == [0, 1] and len(data) > 300
    assert np.all(np.abs(data.action) <= 1.0)
    r = train(data, tmp_path / "ckpt", TrainConfig(epochs=2, hidden=(16,), batch_size=128), progress=False)
    c = read_contract(export_onnx(r.checkpoint, tmp_path / "p.onnx"))
    assert c.rate_hz == 50.0 and c.history == 5 and c.source_dataset == data.repo_id
