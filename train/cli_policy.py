"""`cyberpilot train`, `export`, `eval`: imitation-learning commands; `policy-synth`: small
synthetic ONNX policies with a contract (test models, built without torch; needs onnx).
Imports nothing heavy at module level (torch and lerobot load inside the commands)."""

from __future__ import annotations

import argparse
import json
import sys


SYNTH_KINDS = ("pilot", "mlp", "history", "cnn", "nan", "slow")
SEEDED_KINDS = ("mlp", "history", "cnn")  # the kinds with random weights


def configure_train(p: argparse.ArgumentParser) -> None:
    """The `train` parser (train/commands.py declares the command)."""
    p.add_argument("--dataset", required=True, help="dataset folder (LeRobot v3, e.g. from `cyberpilot convert`)")
    p.add_argument("--policy", choices=("mlp", "history", "cnn"), default="history")
    p.add_argument("--out", required=True, help="output folder for checkpoints")
    p.add_argument("--epochs", type=int, default=None, help="max epochs (default: the recipe's)")
    p.add_argument("--batch-size", type=int, default=None, help="global batch, samples")
    p.add_argument("--lr", type=float, default=None, help="peak learning rate")
    p.add_argument("--history", type=int, default=None,
                   help="--policy history: frames of history (default: train.policies.DEFAULT_HISTORY, 5)")
    p.add_argument("--hidden", type=str, default=None, help="hidden widths, e.g. 256,256")
    p.add_argument("--loss", choices=("mse", "huber"), default=None)
    p.add_argument("--patience", type=int, default=None, help="early-stopping patience, epochs (0: off)")
    p.add_argument("--val-fraction", type=float, default=None, help="share of episodes held out")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="torch threads per process")
    p.add_argument("--max-minutes", type=float, default=None, help="stop after this much wall time")
    p.add_argument("--command-history", type=int, default=None,
                   help="--policy cnn: its own past commands as an input, this many (default 0: none)")
    p.add_argument("--command-period", type=float, default=None,
                   help="--policy cnn: s between those past commands (default 0.5)")
    p.add_argument("--attitude", action="store_true",
                   help="--policy cnn: the T265's roll, pitch and their rates as an input (the dataset's "
                        "observation.attitude)")
    p.add_argument("--expert-labels", action="store_true",
                   help="DAgger: learn the privileged expert's sticks (complementary_info.expert_action) where it "
                        "labelled a frame, the recorded action elsewhere")
    p.add_argument("--resume", default=None, help="checkpoint folder to resume from (OUT/last)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_train)


def configure_export(e: argparse.ArgumentParser) -> None:
    """The `export` parser (train/commands.py declares the command)."""
    e.add_argument("checkpoint", help="checkpoint folder (model.safetensors + config.json)")
    e.add_argument("model", help="output .onnx path")
    e.add_argument("--opset", type=int, default=17)
    e.add_argument("--no-trim", action="store_true",
                   help="the drone flies the bare policy (no integral trim in the contract)")
    e.set_defaults(func=_cmd_export)


def configure_eval(v: argparse.ArgumentParser) -> None:
    """The `eval` parser (train/commands.py declares the command)."""
    v.add_argument("--policy", nargs="+", action="extend", default=None, metavar="MODEL",
                   help="checkpoint folder or MODEL.onnx (omit: baselines only); with --suite it may be repeated or "
                        "take several, one row each")
    v.add_argument("--suite", nargs="*", default=None, metavar="MISSION",
                   help="fly the mission suite (sim.suite: circle, circle_0.5, circle_1, figure_eight_0.5, "
                        "takeoff_circle_land, hover_gusts), or only the suite missions named")
    v.add_argument("--mission", default=None, help="the mission to fly (default circle; not with --suite)")
    v.add_argument("--episodes", type=int, default=10)
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--out", default=None, help="folder for report.json, report.md and plots")
    v.add_argument("--dataset", default=None, help="the demonstrations' dataset (adds their own tracking)")
    v.add_argument("--bound", type=float, default=None,
                   help="m: success bound on the 3-D position error (default 0.3; with --suite: each mission's own)")
    v.add_argument("--engage-at", type=float, default=2.0, help="s: when channel 8 goes high")
    v.add_argument("--duration", type=float, default=None,
                   help="s of sim time per episode (default: the mission's; with --suite: for every mission)")
    v.add_argument("--no-trim", action="store_true",
                   help="with --policy: fly the bare policy, without its integral trim (the one an .onnx contract "
                        "carries, else deploy.trim.IntegralTrim)")
    v.add_argument("--profile", choices=("paper", "clean"), default="paper",
                   help="the sim's realism profile (sim.realism; default paper: as rough as the paper's drone)")
    v.add_argument("--no-pid", action="store_true")
    v.add_argument("--no-demonstrator", action="store_true")
    v.add_argument("--json", action="store_true", help="print the report as JSON instead of Markdown")
    v.set_defaults(func=_cmd_eval)


def configure_synth(s: argparse.ArgumentParser) -> None:
    """The `policy-synth` parser (train/commands.py declares the command)."""
    s.add_argument("kind", choices=SYNTH_KINDS, help="pilot: a PD hover controller that flies; mlp/history/cnn: "
                   "random weights; nan: outputs NaN; slow: a MatMul chain slower than the deadline")
    s.add_argument("out", help="output .onnx path")
    s.add_argument("--seed", type=int, default=None, help="mlp, history, cnn: seed of the random weights (default 0)")
    s.set_defaults(func=_cmd_synth)


def _quiet_lerobot() -> None:
    import logging

    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)


def _cmd_train(args: argparse.Namespace) -> int:
    _quiet_lerobot()
    from train.data import DatasetError
    from train.trainer import CheckpointError, TrainConfig, train

    if args.history is not None and args.policy != "history":
        print(f"cyberpilot train: --history is for --policy history (an {args.policy} policy sees one frame)",
              file=sys.stderr)
        return 2
    if (args.command_history is not None or args.command_period is not None) and args.policy != "cnn":
        print(f"cyberpilot train: --command-history/--command-period are for --policy cnn (an {args.policy} "
              "policy gets no past commands)", file=sys.stderr)
        return 2
    if args.attitude and args.policy != "cnn":
        print(f"cyberpilot train: --attitude is for --policy cnn (an {args.policy} policy reads no attitude)",
              file=sys.stderr)
        return 2
    kw = {"policy": args.policy, "seed": args.seed, "attitude": args.attitude}
    if args.command_period is not None:
        kw["command_period_s"] = args.command_period
    for name in ("epochs", "batch_size", "lr", "history", "loss", "patience", "val_fraction", "threads",
                 "max_minutes", "command_history"):  # fmt: skip
        if getattr(args, name) is not None:
            kw[name] = getattr(args, name)
    try:
        if args.hidden:
            kw["hidden"] = _widths(args.hidden)
        data, weights = args.dataset, None
        if args.expert_labels:  # the human's delay is undone in its own rows; the expert has none
            data, weights = _expert_labelled(args.dataset)
            kw["action_delay_s"] = 0.0
        cfg = TrainConfig(**kw)
        r = train(data, args.out, cfg, resume=args.resume, progress=not args.no_progress, row_weights=weights)
    except (DatasetError, CheckpointError, ValueError) as e:
        print(f"cyberpilot train: {e}", file=sys.stderr)
        return 1
    print(json.dumps({"checkpoint": str(r.checkpoint), "best_val_loss": r.best_val_loss, "epochs": len(r.epochs),
                      "samples_per_s": r.samples_per_s, "wall_s": r.wall_s, "stopped_early": r.stopped_early}))
    return 0


def _expert_labelled(root: str, max_delay_s: float = 0.4):
    """(data, row weights): the dataset with the expert's sticks as the action where it labelled
    a frame, and elsewhere the recorded (human) action with the human's reaction delay undone
    (estimated on those rows alone: train.trainer.estimate_action_delay; train.relabel)."""
    import json as _json
    from pathlib import Path

    import numpy as np

    from train.aggregate import read_columns
    from train.data import DatasetError, load_dataset
    from train.features import EXPERT_ACTION, EXPERT_ACTION_KNOWN
    from train.relabel import relabel, undo_human_delay
    from train.trainer import estimate_action_delay

    info = Path(root) / "meta" / "info.json"
    if not info.is_file():
        raise DatasetError(f"{root}: not a LeRobot dataset (no meta/info.json)")
    feats = _json.loads(info.read_text()).get("features", {})
    if EXPERT_ACTION not in feats:
        raise DatasetError(f"{root}: --expert-labels needs the {EXPERT_ACTION} column (flights recorded with the expert's "
                           "labels, converted with the intervention features: python -m train.visual_task dagger)")
    data = load_dataset(root)
    cols = read_columns(root, [EXPERT_ACTION, EXPERT_ACTION_KNOWN])
    labelled, known = relabel(data, cols[EXPERT_ACTION], cols[EXPERT_ACTION_KNOWN])
    human = np.flatnonzero(known < 0.5)
    shift = estimate_action_delay(data, human, max_delay_s)[0] if len(human) else 0
    return undo_human_delay(labelled, known, shift)


def _widths(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(h) for h in text.split(","))
    except ValueError:
        raise ValueError(f"--hidden takes comma-separated layer widths, e.g. 256,256; got {text!r}") from None


def _cmd_export(args: argparse.Namespace) -> int:
    from deploy.trim import DEFAULT_TRIM
    from train.export import export_onnx
    from train.trainer import CheckpointError

    try:
        out = export_onnx(args.checkpoint, args.model, opset=args.opset, trim=None if args.no_trim else DEFAULT_TRIM)
    except CheckpointError as e:
        print(f"cyberpilot export: {e}", file=sys.stderr)
        return 1
    print(out)
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    _quiet_lerobot()
    from train.evaluate import EvalConfig, evaluate, markdown_report

    if args.no_trim and args.policy is None:
        print("cyberpilot eval: --no-trim is about the policy's trim; give --policy (without it only the baselines fly)",
              file=sys.stderr)
        return 2
    if args.suite is not None:
        return _cmd_suite(args)
    if args.policy is not None and len(args.policy) > 1:
        print(f"cyberpilot eval: {len(args.policy)} policies given; one mission evaluates one --policy (several "
              f"fly side by side with --suite)", file=sys.stderr)
        return 2
    def fly():
        cfg = EvalConfig(mission=args.mission or EvalConfig.mission, episodes=args.episodes, seed=args.seed,
                         bound_m=EvalConfig.bound_m if args.bound is None else args.bound, profile=args.profile,
                         engage_at_s=args.engage_at, duration_s=args.duration, with_pid=not args.no_pid,
                         with_demonstrator=not args.no_demonstrator, trim=not args.no_trim)  # fmt: skip
        return evaluate(args.policy[0] if args.policy else None, cfg, out_dir=args.out, dataset=args.dataset)

    ok, report = _flown_or_reported(fly)
    if not ok:
        return 1
    print(json.dumps(report["rows"], indent=1) if args.json else markdown_report(report))
    return 0


def _flown_or_reported(fly) -> tuple[bool, object]:
    """(True, fly()), or (False, None) after printing what was wrong with the inputs (a bad
    checkpoint, contract, dataset, value or file, or a policy onnxruntime cannot load)."""
    from deploy.contract import ContractError
    from deploy.runtime import PolicyLoadError  # (onnxruntime is imported only when a model loads)
    from train.data import DatasetError
    from train.trainer import CheckpointError

    try:
        return True, fly()
    except (CheckpointError, ContractError, DatasetError, PolicyLoadError, ValueError, OSError) as e:
        print(f"cyberpilot eval: {e}", file=sys.stderr)
        return False, None


def _cmd_suite(args: argparse.Namespace) -> int:
    """`eval --suite [MISSION ...]`: train.suite.fly_suite over every row."""
    from train.evaluate import Progress
    from train.suite import SuiteConfig, default_rows, fly_suite

    for flag, given in (("--mission", args.mission is not None), ("--dataset", args.dataset is not None)):
        if given:
            print(f"cyberpilot eval: {flag} is for one mission; --suite flies the suite's own missions "
                  f"(name them after --suite to fly fewer)", file=sys.stderr)
            return 2
    if args.no_pid and args.no_demonstrator and not args.policy:
        print("cyberpilot eval: --suite with --no-pid and --no-demonstrator and no --policy has nothing to fly",
              file=sys.stderr)
        return 2
    def fly():
        cfg = SuiteConfig(missions=tuple(args.suite), episodes=args.episodes, seed=args.seed,
                          engage_at_s=args.engage_at, profile=args.profile, duration_s=args.duration,
                          bound_m=args.bound)  # fmt: skip
        rows = default_rows(args.policy or (), trim=not args.no_trim, with_pid=not args.no_pid,
                            with_demonstrator=not args.no_demonstrator)  # fmt: skip
        report = fly_suite(rows, cfg, Progress("eval --suite"))
        if args.out is not None:
            report.write(args.out)
        return report

    ok, report = _flown_or_reported(fly)
    if not ok:
        return 1
    print(json.dumps(report.to_json(per_episode=False), indent=1) if args.json else report.table())
    return 0


def _cmd_synth(args: argparse.Namespace) -> int:
    import numpy as np

    if args.seed is not None and args.kind not in SEEDED_KINDS:
        print(f"cyberpilot policy-synth: --seed draws random weights ({', '.join(SEEDED_KINDS)}); "
              f"a {args.kind} model has none", file=sys.stderr)
        return 2
    try:
        from train import synthetic_models as syn

        rng = np.random.default_rng(0 if args.seed is None else args.seed)
        build = {
            "pilot": lambda: syn.linear_pilot_model(args.out),
            "mlp": lambda: syn.mlp_model(args.out, rng=rng),
            "history": lambda: syn.mlp_model(args.out, syn.contract_for("history", history=4), rng=rng),
            "cnn": lambda: syn.cnn_model(args.out, rng=rng),
            "nan": lambda: syn.constant_model(np.nan, args.out),
            "slow": lambda: syn.slow_model(args.out),
        }[args.kind]
        build()
    except ImportError as e:
        print(f"cyberpilot policy-synth: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"cyberpilot policy-synth: cannot write {args.out!r}: {e}", file=sys.stderr)
        return 1
    print(f"wrote {args.out} ({args.kind})", file=sys.stderr)
    return 0
