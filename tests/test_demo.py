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
    steps = s["dataset"]["steps_s"]  # where the dataset stage's time went
    assert set(steps) == {"convert", "merge", "check", "plot"} and all(0.0 <= v < 600.0 for v in steps.values())
    assert s["dataset"]["workers"] == 1  # 4 small flights: not worth a worker's start
    rows = s["validate"]["rows"]
    assert set(rows) == {"policy", "pid_expert", "demonstrator", "demonstrations"}
    assert all(math.isfinite(r["rmse_3d_cm"]) for r in rows.values())
    assert rows["pid_expert"]["success_rate"] == 1.0  # the expert itself must fly the validation
    report = (out / "report.md").read_text()
    assert "| policy |" in report and "| x |" in report and "--quick" in report
    assert "(convert " in report and ", check " in report  # the dataset row says where its time went
    for line in report.splitlines():
        if line.startswith("!["):
            assert (out / line.split("](")[1].rstrip(")")).stat().st_size > 10_000  # the PNGs exist
