"""Training benchmark: from synthetic human-like demonstrations of the circle mission to a
policy flown closed loop through the whole stack, against the PID expert and the demonstrator.

1. demonstrations: `--demos` flights of sim.human.SyntheticHuman (skill 0.7) through
   sim.stack.SimStack with randomized start/battery/turbulence (seeds 1000..), written as a
   LeRobot dataset (bench/train_demos.py);
2. training throughput (samples/s) per policy type at 1 and 2 torch threads, over a fixed
   number of epochs; baseline in the same run: a numpy least-squares linear policy on the
   same features (fit time, validation loss);
3. the default recipe (train.trainer.TrainConfig, history policy) timed end to end;
4. closed loop (train.evaluate): `--episodes` seeds 0.. of the circle for the trained
   policies (with and without train.torch_controller.IntegralTrim), the PID expert, the
   demonstrator, and the dataset's own tracking.

5. with --dart (results in train_dart.*): the same recipe on DART-style demonstrations of the
   PID expert (sim.human.NoisyExpert: noise on the sticks flown, clean expert
   sticks as labels), flown beside the PID expert: what the learner reaches when the
   demonstrations are as good as the expert.

Run: .venv/bin/python -m bench.bench_train [--demos 30] [--episodes 50] [--out DIR] [--dart] [--no-human]
The machine's 2 cores are shared with other work while this runs: timings are upper bounds.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import RESULTS_DIR, Row, write_result


def _linear_baseline(data, cfg) -> dict:
    """Least-squares linear map features -> standardized action on the training frames."""
    import torch

    from train.data import rows_of, shifted_rows, split_episodes
    from train.policies import STD_FLOOR, observation_features
    from train.trainer import estimate_action_delay

    t0 = time.perf_counter()
    tr_eps, va_eps = split_episodes(data.episodes, cfg.val_fraction, cfg.seed)
    tr, va = rows_of(data, tr_eps), rows_of(data, va_eps)
    shift, _ = estimate_action_delay(data, tr, cfg.max_action_delay_s)
    tr, tr_l = shifted_rows(data.episode_index, tr, shift)
    va, va_l = shifted_rows(data.episode_index, va, shift)
    with torch.no_grad():
        f = observation_features(torch.from_numpy(data.state), torch.from_numpy(data.setpoint)).double().numpy()
    a_mean, a_std = data.action[tr_l].mean(0), data.action[tr_l].std(0)
    a_std = np.where(a_std < STD_FLOOR, 1.0, a_std)
    X = np.c_[f[tr], np.ones(len(tr))]
    Y = (data.action[tr_l] - a_mean) / a_std
    coef, *_ = np.linalg.lstsq(X, Y, rcond=None)
    fit_s = time.perf_counter() - t0
    Xv = np.c_[f[va], np.ones(len(va))]
    val = float(np.mean((Xv @ coef - (data.action[va_l] - a_mean) / a_std) ** 2))
    return {"fit_s": fit_s, "val_loss": val, "delay_frames": shift}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demos", type=int, default=30)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--out", default=None, help="keep the dataset, checkpoints and eval reports here")
    ap.add_argument("--throughput-epochs", type=int, default=3)
    ap.add_argument("--dart", action="store_true", help="also the DART-expert run (train_dart.*)")
    ap.add_argument("--no-human", action="store_true", help="skip the synthetic-human run (train.*)")
    args = ap.parse_args(argv)
    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)

    work = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_train_"))
    work.mkdir(parents=True, exist_ok=True)
    if not args.no_human:
        _human(args, work)
    if args.dart:
        _dart(args, work)
    if not args.out:
        shutil.rmtree(work, ignore_errors=True)
    return 0


def _dart(args, work: Path) -> None:
    from bench.train_demos import record_demonstrations
    from train.evaluate import EvalConfig, evaluate, markdown_report
    from train.trainer import TrainConfig, train

    ds_dir = work / "dart_demos"
    t0 = time.perf_counter()
    if not (ds_dir / "meta" / "info.json").is_file():
        record_demonstrations(ds_dir, args.demos, pilot="dart", repo_id="local/dart_demos")
    demo_s = time.perf_counter() - t0
    t = time.perf_counter()
    r = train(ds_dir, work / "run_dart", TrainConfig(), progress=True)
    wall = time.perf_counter() - t
    rep = evaluate(work / "run_dart", EvalConfig(episodes=args.episodes, with_demonstrator=False),
                   out_dir=work / "eval_dart", dataset=ds_dir)
    pol, pid = rep["rows"]["policy"], rep["rows"]["pid_expert"]
    rows = [Row("default recipe wall time (history, DART demos)", wall, "s", goal="<= 300 s", goal_met=wall <= 300.0,
                notes=f"{len(r.epochs)} epochs"),
            Row("success rate (DART demos)", pol["success_rate"], "fraction", baseline=pid["success_rate"],
                baseline_name="PID expert", goal=">= 0.95", goal_met=pol["success_rate"] >= 0.95),
            Row("tracking RMSE 3-D (DART demos)", pol["rmse_3d_cm"], "cm", baseline=pid["rmse_3d_cm"],
                baseline_name="PID expert", higher_is_better=False, goal="<= 1.2x PID",
                goal_met=pol["rmse_3d_cm"] <= 1.2 * pid["rmse_3d_cm"])]  # fmt: skip
    (RESULTS_DIR / "train_dart_eval.md").write_text(markdown_report(rep))
    print(markdown_report(rep))
    write_result("train_dart", rows, {"demos": args.demos, "episodes_eval": args.episodes, "demo_record_s": demo_s,
                                      "note": "2 shared CPU cores"})


def _human(args, work: Path) -> None:
    from bench.train_demos import record_demonstrations
    from train.data import load_dataset
    from train.evaluate import EvalConfig, evaluate
    from train.trainer import TrainConfig, train

    ds_dir = work / "demos"
    t0 = time.perf_counter()
    if not (ds_dir / "meta" / "info.json").is_file():
        record_demonstrations(ds_dir, args.demos)
    demo_s = time.perf_counter() - t0
    data = load_dataset(ds_dir)
    print(f"bench_train: {len(data)} frames, {len(data.episodes)} episodes ({demo_s:.0f} s to record)", file=sys.stderr)

    rows: list[Row] = []
    base_cfg = TrainConfig()
    lin = _linear_baseline(data, base_cfg)

    # throughput per policy type and thread count (fixed epochs, no early stop)
    tput: dict = {}
    for ptype in ("mlp", "history"):
        for threads in (1, 2):
            cfg = TrainConfig(policy=ptype, epochs=args.throughput_epochs, patience=0, threads=threads)
            r = train(data, work / f"tput_{ptype}_{threads}", cfg, progress=False)
            tput[(ptype, threads)] = r.samples_per_s
        rows.append(Row(f"train throughput {ptype} (1 thread)", tput[(ptype, 1)], "samples/s",
                        baseline=tput[(ptype, 2)], baseline_name="same, 2 threads",
                        notes="shared 2-core machine; 1 thread is the default"))

    # the default recipe, end to end, per policy type
    results = {}
    for ptype in ("history", "mlp"):
        t = time.perf_counter()
        r = train(data, work / f"run_{ptype}", TrainConfig(policy=ptype), progress=True)
        wall = time.perf_counter() - t
        results[ptype] = (r, wall)
        rows.append(Row(f"default recipe wall time ({ptype})", wall, "s", baseline=lin["fit_s"],
                        baseline_name="numpy least-squares linear fit", higher_is_better=False,
                        goal="<= 300 s", goal_met=wall <= 300.0,
                        notes=f"{len(r.epochs)} epochs (early stop {r.stopped_early}), {r.samples_per_s:.0f} samples/s"))
        rows.append(Row(f"best validation loss ({ptype})", r.best_val_loss, "std. action MSE",
                        baseline=lin["val_loss"], baseline_name="linear least squares", higher_is_better=False))

    # closed loop
    ev: dict = {}
    cfg = EvalConfig(episodes=args.episodes, trim=True, plot_episodes=1)
    ev["history+trim"] = evaluate(work / "run_history", cfg, out_dir=work / "eval_history_trim", dataset=ds_dir)
    rows_h = ev["history+trim"]["rows"]
    base = EvalConfig(episodes=args.episodes, with_pid=False, with_demonstrator=False, trim=False)
    ev["mlp+trim"] = evaluate(work / "run_mlp", EvalConfig(**{**base.__dict__, "trim": True}), out_dir=work / "eval_mlp_trim")
    ev["history"] = evaluate(work / "run_history", base, out_dir=work / "eval_history_raw")
    pid, demo = rows_h["pid_expert"], rows_h["demonstrator"]
    for name, rep in ev.items():
        pol = rep["rows"]["policy"]
        rows.append(Row(f"success rate {name}", pol["success_rate"], "fraction", baseline=pid["success_rate"],
                        baseline_name="PID expert", goal=">= 0.95", goal_met=pol["success_rate"] >= 0.95,
                        notes=f"{args.episodes} seeds; bound {cfg.bound_m} m"))
        rows.append(Row(f"tracking RMSE 3-D {name}", pol["rmse_3d_cm"], "cm", baseline=pid["rmse_3d_cm"],
                        baseline_name="PID expert", higher_is_better=False, goal="<= 1.2x PID",
                        goal_met=pol["rmse_3d_cm"] <= 1.2 * pid["rmse_3d_cm"]))
        rows.append(Row(f"tracking RMSE 3-D {name} vs demonstrator", pol["rmse_3d_cm"], "cm",
                        baseline=demo["rmse_3d_cm"], baseline_name="synthetic human (skill 0.7)",
                        higher_is_better=False, goal="< demonstrator", goal_met=pol["rmse_3d_cm"] < demo["rmse_3d_cm"]))
    table = {name: rep["rows"] for name, rep in ev.items()}
    (RESULTS_DIR / "train_eval.json").write_text(json.dumps(table, indent=1))
    md = ["### train: closed-loop table (circle, seeds 0..%d)" % (args.episodes - 1), ""]
    from train.evaluate import markdown_report

    md.append(markdown_report(ev["history+trim"]))
    for name in ("mlp+trim", "history"):
        md.append(f"#### {name}\n")
        md.append(markdown_report(ev[name]))
    (RESULTS_DIR / "train_eval.md").write_text("\n".join(md))
    print("\n".join(md))
    write_result("train", rows, {"demos": args.demos, "frames": len(data), "episodes_eval": args.episodes,
                                 "throughput_epochs": args.throughput_epochs, "linear_baseline": lin,
                                 "demo_record_s": demo_s, "work_dir": str(work),
                                 "note": "2 shared CPU cores; other sessions were running"})  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
