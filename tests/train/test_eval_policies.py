"""scripts/eval_policies.py's pooling (issue #16): more seeds pooled with an improve run's own
evaluation give what one evaluation over all of them would, and bad pools are refused."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from train.evaluate import Episode, summarize

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "eval_policies.py"


def _script():
    spec = importlib.util.spec_from_file_location("eval_policies", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _episodes(rng, n: int, seed0: int) -> list[Episode]:
    out = []
    for k in range(n):
        crashed = bool(rng.random() < 0.2)
        rmse = float(rng.uniform(2.0, 9.0))
        out.append(Episode(seed0 + k, not crashed and rmse < 8.0, crashed, rmse, rmse * 3, [0.0] * 4, [0.0] * 4,
                           [0.0] * 4, 0, 10.0))
    return out


def test_pool_equals_one_summary_over_all_seeds():
    ev, rng = _script(), np.random.default_rng(0)
    a, b = _episodes(rng, 20, 10000), _episodes(rng, 30, 10020)
    whole = summarize(a + b)
    p = ev.pool([summarize(a), summarize(b)])
    assert p["episodes"] == 50
    for k in ("success_rate", "crash_rate", "rmse_3d_cm"):
        assert p[k] == pytest.approx(whole[k], rel=1e-12), k
    # not the mean of the two RMSEs when the counts differ
    assert p["rmse_3d_cm"] != pytest.approx((summarize(a)["rmse_3d_cm"] + summarize(b)["rmse_3d_cm"]) / 2, rel=1e-6)


def _report(eval_seed=10000, episodes=20, refs=True):
    row = lambda s, r: {"episodes": episodes, "success_rate": s, "crash_rate": 1 - s, "rmse_3d_cm": r}
    rounds = [{"round": 0, "policy": "x/round_0/policy.onnx", "eval": {"missions": {"circle": row(1.0, 3.0)}}},
              {"round": 1, "policy": "x/round_1/policy.onnx", "eval": {"missions": {"circle": row(0.9, 3.3)}}}]
    return {"config": {"labels": "expert", "eval_seed": eval_seed, "eval_episodes": episodes, "missions": [],
                       "profile": "paper", "duration_s": None},
            "rounds": rounds, "references": {"pid_expert": {"circle": row(1.0, 3.0)}} if refs else {}}


def test_pooled_goals_check_the_goals_on_all_seeds():
    ev = _script()
    new = {"m1": {"circle": {"episodes": 30, "success_rate": 1.0, "crash_rate": 0.0, "rmse_3d_cm": 3.3},
                  "overall": {}},
           "pid_expert": {"circle": {"episodes": 30, "success_rate": 1.0, "crash_rate": 0.0, "rmse_3d_cm": 3.0}}}
    g = ev.pooled_goals(_report(), new, {1: "m1"}, (10020, 30))["m1"]
    x = g["missions"]["circle"]
    assert g["round"] == 1 and x["episodes"] == 50
    assert x["success_rate"] == pytest.approx((0.9 * 20 + 30) / 50)  # 0.96
    assert x["rmse_ratio"] == pytest.approx(1.1) and x["met"]
    new["m1"]["circle"]["success_rate"] = 0.9  # 0.90 pooled: under 0.95
    assert not ev.pooled_goals(_report(), new, {1: "m1"}, (10020, 30))["m1"]["missions"]["circle"]["met"]


def test_bad_pools_are_refused():
    ev = _script()
    with pytest.raises(ValueError, match="overlap"):
        ev.check_poolable(_report(), (10019, 30))
    ev.check_poolable(_report(), (10020, 30))
    with pytest.raises(ValueError, match="no pid_expert row"):
        ev.check_poolable(_report(refs=False), (10020, 30))


def test_cli_refuses_a_pool_before_flying(tmp_path):
    run = tmp_path / "run"
    (run / "round_1").mkdir(parents=True)
    (run / "report.json").write_text(json.dumps(_report()))
    model = run / "round_1" / "policy.onnx"
    model.write_bytes(b"")  # never loaded: the refusal comes first
    cmd = [sys.executable, str(SCRIPT), "--pool", str(run), "--episodes", "1"]
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}
    r = subprocess.run([*cmd, "--seed", "10019", str(model)], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 2 and "overlap" in r.stderr, r.stderr
    r = subprocess.run([*cmd, "--seed", "10020", str(tmp_path / "other.onnx")], capture_output=True, text=True,
                       env=env, timeout=120)
    assert r.returncode == 2 and "none of the models is a round policy" in r.stderr, r.stderr
