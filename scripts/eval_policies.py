"""Round policies of `cyberpilot improve` runs on more suite seeds (issue #16): each ONNX flown
as train.improve.evaluate_policy flies a round's policy (contract trim, guard, the suite's
missions, the "paper" profile), the PID expert beside the first on the same seeds.

    python scripts/eval_policies.py --episodes 12 --seed 10006 runs/a/round_3/policy.onnx runs/b/round_3/policy.onnx
    python scripts/eval_policies.py --episodes 30 --seed 10020 --pool runs/a --out runs/a-eval30.json \\
        runs/a/round_0/policy.onnx runs/a/round_3/policy.onnx

Prints (and with --out writes) JSON: per model and for "pid_expert", per mission and overall,
success, crash, fallbacks and RMSE, and under "episodes" each episode's seed, success, crash
and RMSE. --pool RUN adds "pooled": each model that is one of RUN's round policies pooled
with that round's own evaluation (RUN/report.json), the PID expert with RUN's references, and
the goals (train.improve.GOAL_SUCCESS, GOAL_RMSE) checked on the pooled seeds; a Markdown table
of them goes to stderr. Exit status 0 done, 2 a --pool run that does not match (the message
says what).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path


def pool(rows: list[dict]) -> dict:
    """One row from rows flown on disjoint seeds (each: episodes, success_rate, crash_rate,
    rmse_3d_cm): rates weighted by episodes, the RMSE as train.evaluate.summarize takes it
    (the root mean square over episodes), each row's mean square weighted by its episodes.
    (An episode with no tracking window, a crash within the first second, has no RMSE; the
    rows do not say how many, so the weights count it: rare, and it only shifts the weight.)"""
    n = sum(r["episodes"] for r in rows)
    if n == 0:
        raise ValueError("pool: no episodes")
    finite = [r for r in rows if math.isfinite(r["rmse_3d_cm"])]
    nf = sum(r["episodes"] for r in finite)
    return {"episodes": n,
            "success_rate": sum(r["success_rate"] * r["episodes"] for r in rows) / n,
            "crash_rate": sum(r["crash_rate"] * r["episodes"] for r in rows) / n,
            "rmse_3d_cm": math.sqrt(sum(r["rmse_3d_cm"] ** 2 * r["episodes"] for r in finite) / nf) if nf else math.nan}


def check_poolable(run_report: dict, seeds: tuple[int, int]) -> None:
    """ValueError unless flights on seeds (first, count) can be pooled with run_report's
    evaluation: disjoint seeds (else they count twice), and the run flew its goal's reference row."""
    from train.improve import GOAL_RMSE

    c = run_report["config"]
    lo, hi = c["eval_seed"], c["eval_seed"] + c["eval_episodes"]
    if seeds[0] < hi and lo < seeds[0] + seeds[1]:
        raise ValueError(f"seeds {seeds[0]}..{seeds[0] + seeds[1] - 1} overlap the run's evaluation seeds "
                         f"{lo}..{hi - 1}: pooled they would count twice")
    ref_row = GOAL_RMSE[c["labels"]][0]
    if ref_row not in run_report.get("references", {}):
        raise ValueError(f"the run flew no {ref_row} row, its goal's yardstick")


def pooled_goals(run_report: dict, new: dict, model_of_round: dict[int, str], seeds: tuple[int, int]) -> dict:
    """{model: {mission: pooled figures, the PID's pooled RMSE, the ratio and whether the goals
    are met}} for each round r in model_of_round (its model's figures in `new`, the rows
    main() prints) pooled with round r's evaluation in run_report; seeds: (first, count) of
    `new`'s flights, which must not overlap the run's evaluation seeds. ValueError when they
    do, or the missions differ."""
    from train.improve import GOAL_RMSE, GOAL_SUCCESS

    check_poolable(run_report, seeds)
    ref_row, factor = GOAL_RMSE[run_report["config"]["labels"]]
    refs = run_report["references"][ref_row]
    if ref_row not in new:
        raise ValueError(f"the run's goal needs the {ref_row} row on the new seeds too")
    out: dict = {}
    for r, model in model_of_round.items():
        old = run_report["rounds"][r]["eval"]["missions"]
        if set(old) != set(new[model]) - {"overall"}:
            raise ValueError(f"{model}: missions {sorted(set(new[model]) - {'overall'})}, but round {r} of the run "
                             f"flew {sorted(old)}")
        by_mission = {}
        for m in old:
            p, ref = pool([old[m], new[model][m]]), pool([refs[m], new[ref_row][m]])
            ratio = p["rmse_3d_cm"] / ref["rmse_3d_cm"]
            by_mission[m] = {**p, f"{ref_row}_success_rate": ref["success_rate"],
                             f"{ref_row}_rmse_3d_cm": ref["rmse_3d_cm"], "rmse_ratio": ratio,
                             "met": bool(p["success_rate"] >= GOAL_SUCCESS and ratio <= factor)}
        out[model] = {"round": r, "missions": by_mission}
    return out


def pooled_markdown(pooled: dict, ref_row: str) -> str:
    lines = [f"| model | mission | seeds | success | crash | RMSE cm | {ref_row} success | {ref_row} RMSE cm | ratio "
             "| goal met |", "|---|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for model, p in pooled.items():
        for m, x in p["missions"].items():
            lines.append(f"| round {p['round']} | {m} | {x['episodes']} | {x['success_rate']:.2f} | "
                         f"{x['crash_rate']:.2f} | {x['rmse_3d_cm']:.2f} | {x[f'{ref_row}_success_rate']:.2f} | "
                         f"{x[f'{ref_row}_rmse_3d_cm']:.2f} | {x['rmse_ratio']:.2f} | {'yes' if x['met'] else 'no'} |")
    return "\n".join(lines)


def _rounds_of(run: Path, report: dict, models: list[str]) -> dict[int, str]:
    """{round: model} for the models that are `run`'s round policies (RUN/round_r/policy.onnx,
    train.improve's layout)."""
    by_path = {(run / f"round_{r['round']}" / "policy.onnx").resolve(): r["round"] for r in report["rounds"]}
    found = {by_path[Path(m).resolve()]: m for m in models if Path(m).resolve() in by_path}
    if not found:
        raise ValueError(f"none of the models is a round policy of it (round_0..round_{len(by_path) - 1}/policy.onnx)")
    return found


def main() -> int:
    from train.improve import GOAL_RMSE, ImproveConfig, evaluate_policy

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("models", nargs="+")
    p.add_argument("--episodes", type=int, default=12)
    p.add_argument("--seed", type=int, default=10006, help="the first seed (improve's evaluation: 10000..)")
    p.add_argument("--out", default=None, metavar="FILE", help="write the JSON there too")
    p.add_argument("--pool", default=None, metavar="RUN",
                   help="an improve run folder: pool its round policies among the models with its evaluation")
    a = p.parse_args()
    run_report = rounds = None
    if a.pool is not None:
        try:
            run_report = json.loads((Path(a.pool) / "report.json").read_text())
            rounds = _rounds_of(Path(a.pool), run_report, a.models)
            check_poolable(run_report, (a.seed, a.episodes))
        except (OSError, ValueError) as e:
            print(f"eval_policies: --pool {a.pool}: {e}", file=sys.stderr)
            return 2
        c = run_report["config"]
        cfg = ImproveConfig(eval_episodes=a.episodes, eval_seed=a.seed, missions=tuple(c["missions"]),
                            profile=c["profile"], duration_s=c["duration_s"])
    else:
        cfg = ImproveConfig(eval_episodes=a.episodes, eval_seed=a.seed)
    out: dict = {"seeds": {"first": a.seed, "episodes": a.episodes}, "episodes": {}}
    for i, model in enumerate(a.models):
        ev = evaluate_policy(model, cfg, references=("pid_expert",) if i == 0 else (), per_episode=True)
        out[model] = {m: {k: r[k] for k in ("episodes", "success_rate", "crash_rate", "fallback_events", "rmse_3d_cm")}
                      for m, r in [*ev["missions"].items(), ("overall", ev["overall"])]}
        out["episodes"][model] = ev["episodes"]["policy"]
        if i == 0:
            out["pid_expert"] = {m: {k: r[k] for k in ("episodes", "success_rate", "crash_rate", "rmse_3d_cm")}
                                 for m, r in ev["references"]["pid_expert"].items()}
            out["episodes"]["pid_expert"] = ev["episodes"]["pid_expert"]
        print(f"{model}: success {ev['overall']['success_rate']:.2f}, RMSE {ev['overall']['rmse_3d_cm']:.2f} cm",
              file=sys.stderr, flush=True)
    if run_report is not None:
        try:
            out["pooled"] = pooled_goals(run_report, out, rounds, (a.seed, a.episodes))
        except ValueError as e:
            print(f"eval_policies: --pool {a.pool}: {e}", file=sys.stderr)
            return 2
        print(pooled_markdown(out["pooled"], GOAL_RMSE[run_report["config"]["labels"]][0]), file=sys.stderr)
    text = json.dumps(out, indent=1)
    if a.out is not None:
        Path(a.out).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
