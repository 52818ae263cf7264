"""The lerobot adapter's command line: `time` flies a lerobot-train checkpoint on held-out
visual-task episodes and reports the adapter's wall time per tick; `export` writes ACT's chunk
inference as ONNX with its parity against torch and what our contract says of it.

    python -m train.cli_lerobot time runs/act --episodes 2 --json
    python -m train.cli_lerobot export runs/act --out runs/act/act_chunk.onnx --json

(Apart from train.lerobot_policy, which train.visual_task's eval imports: this module imports
the visual task and the exporter, so the adapter does not.)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from train.lerobot_policy import GuardedLerobot, LerobotCheckpointError, tick_stats


class _Keeping:
    """A GuardedLerobot factory that keeps what it built (for the timings after the flight)."""

    def __init__(self, path: str, n_action_steps: int | None = None):
        self.make, self.built = GuardedLerobot(path, n_action_steps=n_action_steps), []

    def __call__(self):
        ctrl = self.make()
        self.built.append(ctrl)
        return ctrl


def time_in_flight(path: str | Path, episodes: int = 2, seed: int = 0, n_action_steps: int | None = None) -> dict:
    """Fly the checkpoint on `episodes` held-out visual-task episodes (train.visual_task's
    fly_policy, as its eval does) and report the adapter's wall time per tick (ms)."""
    from dataclasses import asdict

    from train.visual_task import MarkerHoldTask, episode_setup, fly_policy

    task = MarkerHoldTask()
    make = _Keeping(str(path), n_action_steps)
    results = [asdict(fly_policy(task, episode_setup(task, seed + k, held_out=True), make)) for k in range(episodes)]
    ticks = np.concatenate([np.asarray(c.policy.tick_s) for c in make.built]) * 1e3
    chunk = np.concatenate([np.asarray(c.policy.chunk_ticks, bool) for c in make.built])
    info = make.built[0].policy.info
    return {"checkpoint": info.path, "policy_type": info.policy_type, "rate_hz": info.rate_hz,
            "chunk_size": info.chunk_size, "n_action_steps": info.n_action_steps, "parameters": info.parameters,
            "episodes": results, "tick_ms": tick_stats(ticks, chunk)}


def _say(msg: str) -> None:
    print(f"lerobot-policy: {msg}", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m train.cli_lerobot", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("time", help="fly held-out visual-task episodes and report the per-tick wall time")
    t.add_argument("checkpoint")
    t.add_argument("--episodes", type=int, default=2)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--n-action-steps", type=int, default=None,
                   help="steps flown from each chunk (default: the checkpoint's; 1: a new chunk every policy step)")
    t.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    x = sub.add_parser("export", help="ACT's chunk inference as ONNX, parity against torch, the contract's findings")
    x.add_argument("checkpoint")
    x.add_argument("--out", required=True, help="the .onnx file to write")
    x.add_argument("--samples", type=int, default=16, help="dataset rows for the parity check")
    x.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    args = p.parse_args(argv)
    try:
        if args.cmd == "time":
            if args.episodes < 1:
                p.error("--episodes must be >= 1")
            rep = time_in_flight(args.checkpoint, args.episodes, args.seed, args.n_action_steps)
            s = rep["tick_ms"]
            text = (f"{rep['policy_type']} ({rep['parameters']} parameters, chunk {rep['chunk_size']}, "
                    f"{rep['n_action_steps']} steps per chunk at {rep['rate_hz']:g} Hz), {s['all']['ticks']} ticks: "
                    f"mean {s['all']['mean_ms']:.2f} ms; chunk ticks ({s['chunk']['ticks']}) p50 {s['chunk']['p50_ms']:.1f} "
                    f"p99 {s['chunk']['p99_ms']:.1f} ms; other ticks p50 {s['other']['p50_ms']:.3f} p99 "
                    f"{s['other']['p99_ms']:.3f} ms")
        else:
            if args.samples < 1:
                p.error("--samples must be >= 1")
            from train.lerobot_export import export_act_chunk

            rep = export_act_chunk(args.checkpoint, args.out, args.samples)
            text = (f"wrote {rep['onnx']} ({rep['bytes']} bytes, action_chunk {rep['output']}); parity on "
                    f"{rep['samples']} dataset rows: max |torch - onnxruntime| {rep['parity_max_abs']:.2e}; chunk "
                    f"p50 torch {rep['torch_chunk_ms_p50']:.1f} ms, onnxruntime {rep['ort_chunk_ms_p50']:.1f} ms\n"
                    + "\n".join(f"as {f['as_policy_type']!r}: {f['contract_error'] or f['load_session_error'] or 'loads'}"
                                for f in rep["contract"]))
    except LerobotCheckpointError as e:
        _say(str(e))
        return 1
    print(json.dumps(rep) if args.json else text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
