"""`cyberpilot convert` (MCAP -> LeRobot dataset) and `cyberpilot dataset info|check|plot`."""

from __future__ import annotations

import argparse
import json
import sys

DEFAULT_IMAGE_SIZE = "96x128"  # HxW, `convert --image-size`'s default
# `dataset` options and the actions they are for
DATASET_OPTIONS = {"episode": "plot", "out": "plot", "json": "info"}


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _cmd_convert(args) -> int:
    from train.convert import ConversionError, ConvertConfig, convert

    if args.image_size is not None and not args.video:
        _say("convert: error: --image-size sizes the FPV video feature; --no-video writes none")
        return 2
    try:
        h, w = (int(v) for v in (args.image_size or DEFAULT_IMAGE_SIZE).lower().split("x"))
        cfg = ConvertConfig(fps=args.fps, video=args.video, image_size=(h, w), min_episode_s=args.min_episode,
                            max_gap_s=args.max_gap, split=args.split, allow_unfinished=not args.no_recover,
                            attitude=args.attitude)
        report = convert(args.recordings, args.to, cfg, repo_id=args.repo_id, overwrite=args.overwrite)
    except (ConversionError, ValueError) as e:
        _say(f"convert: error: {e}")
        return 2
    for line in report.lines():
        _say(f"convert: {line}")
    return 0


def _cmd_dataset(args) -> int:
    from train import dataset_tools as dt

    wrong = [(f"--{name}", action) for name, action in DATASET_OPTIONS.items()
             if action != args.action and getattr(args, name) is not None and getattr(args, name) is not False]
    if wrong:
        _say(f"dataset {args.action}: error: " + "; ".join(f"{flag} is for `dataset {action}` only" for flag, action in wrong))
        return 2
    try:
        if args.action == "info":
            d = dt.info(args.path)
            print(json.dumps(d, indent=2) if args.json else dt.format_info(d))
            return 0
        if args.action == "check":
            problems = dt.check(args.path)
            for p in problems:
                print(f"problem: {p}")
            print(f"{args.path}: {'OK' if not problems else f'{len(problems)} problem(s)'}")
            return 0 if not problems else 1
        if args.out is None:
            _say("dataset plot: --out FILE.png is required")
            return 2
        print(dt.plot(args.path, 0 if args.episode is None else args.episode, args.out))
        return 0
    except (FileNotFoundError, ValueError) as e:
        _say(f"dataset {args.action}: error: {e}")
        return 2


def configure_convert(p: argparse.ArgumentParser) -> None:
    """The `convert` parser (train/commands.py declares the command)."""
    p.add_argument("recordings", nargs="+",
                   help="RUN.mcap files; A.mcap+B.mcap = one flight from several recorders on one clock")
    p.add_argument("--to", required=True, help="dataset folder (e.g. datasets/NAME); must not exist")
    p.add_argument("--fps", type=int, default=50)
    p.add_argument("--video", action=argparse.BooleanOptionalAction, default=True, help="FPV video feature")
    p.add_argument("--image-size", default=None,
                   help=f"HxW of the dataset's images (with the video feature; default {DEFAULT_IMAGE_SIZE})")
    p.add_argument("--attitude", action=argparse.BooleanOptionalAction, default=None,
                   help="observation.attitude (roll, pitch, their rates): --attitude requires it in every "
                        "recording, --no-attitude leaves it out; default: written when the recordings have it")
    p.add_argument("--min-episode", type=float, default=1.0, help="s; shorter segments are skipped (counted)")
    p.add_argument("--max-gap", type=float, default=0.1, help="s; clock-alignment tolerance; longer gaps split episodes")
    p.add_argument("--split", choices=("armed", "file"), default="armed")
    p.add_argument("--no-recover", action="store_true", help="refuse unfinished recordings instead of recovering them")
    p.add_argument("--repo-id", default=None, help="LeRobot repo id (default local/<folder name>)")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=_cmd_convert)


def configure_dataset(d: argparse.ArgumentParser) -> None:
    """The `dataset` parser (train/commands.py declares the command)."""
    d.add_argument("action", choices=("info", "check", "plot"))
    d.add_argument("path")
    d.add_argument("--episode", type=int, default=None, help="plot: which episode (default 0)")
    d.add_argument("--out", default=None, help="plot: PNG file (required)")
    d.add_argument("--json", action="store_true", help="info: JSON output")
    d.set_defaults(func=_cmd_dataset)
