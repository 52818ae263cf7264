"""Round policies of `cyberpilot improve` runs on more suite seeds (issue #16): each ONNX flown
as train.improve.evaluate_policy flies a round's policy (contract trim, guard, the suite's
missions, the "paper" profile), the PID expert beside the first on the same seeds.

    python scripts/eval_policies.py --episodes 12 --seed 10006 runs/a/round_3/policy.onnx runs/b/round_3/policy.onnx
"""

from __future__ import annotations

import argparse
import json
import sys


def main() -> int:
    from train.improve import ImproveConfig, evaluate_policy

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("models", nargs="+")
    p.add_argument("--episodes", type=int, default=12)
    p.add_argument("--seed", type=int, default=10006, help="the first seed (improve's evaluation: 10000..)")
    a = p.parse_args()
    cfg = ImproveConfig(eval_episodes=a.episodes, eval_seed=a.seed)
    out = {}
    for i, model in enumerate(a.models):
        ev = evaluate_policy(model, cfg, references=("pid_expert",) if i == 0 else ())
        out[model] = {m: {k: r[k] for k in ("success_rate", "crash_rate", "fallback_events", "rmse_3d_cm")}
                      for m, r in [*ev["missions"].items(), ("overall", ev["overall"])]}
        if i == 0:
            out["pid_expert"] = {m: {k: r[k] for k in ("success_rate", "crash_rate", "rmse_3d_cm")}
                                 for m, r in ev["references"]["pid_expert"].items()}
        print(f"{model}: success {ev['overall']['success_rate']:.2f}, RMSE {ev['overall']['rmse_3d_cm']:.2f} cm",
              file=sys.stderr, flush=True)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
