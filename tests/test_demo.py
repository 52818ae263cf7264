"""`cyberpilot demo --quick`: the main job's smoke test, every stage for real (sim flights,
MCAP, LeRobot dataset, training, ONNX export, closed-loop validation, the paper's table)."""

import json
import math

from train.demo import DemoConfig, run_demo


def test_quick_demo_runs_every_stage_and_reports_real_numbers(tmp_path):
    res = run_demo(DemoConfig.quick(out=str(tmp_path / "run")))
    assert res.problems == []
    out = res.out
    s = json.loads((out / "demo.json").read_text())
    assert s["record"]["flights"] == 4 and s["dataset"]["frames"] > 1000
    assert s["export"]["max_abs_torch_vs_onnxruntime"] <= 1e-5
    rows = s["validate"]["rows"]
    assert set(rows) == {"policy", "pid_expert", "demonstrator", "demonstrations"}
    assert all(math.isfinite(r["rmse_3d_cm"]) for r in rows.values())
    assert rows["pid_expert"]["success_rate"] == 1.0  # the expert itself must fly the validation
    report = (out / "report.md").read_text()
    assert "| policy |" in report and "| x |" in report and "--quick" in report
    for line in report.splitlines():
        if line.startswith("!["):
            assert (out / line.split("](")[1].rstrip(")")).stat().st_size > 10_000  # the PNGs exist
