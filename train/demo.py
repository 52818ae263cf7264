"""The main job, end to end: demonstrations -> dataset -> policy -> ONNX -> validation -> report.

    cyberpilot demo [--quick] [--out runs/demo]

1. record: the synthetic human-like pilot (sim.human.SyntheticHuman: 0.2 s reaction delay,
   2-3 Hz command bandwidth, tremor) flies the circle and hover missions in the sim, through
   the whole stack (receiver, SBUS, mid-level, FC model), each flight an MCAP file;
2. convert: the MCAP files -> a LeRobot v3 dataset through lerobot's own API;
3. train: the default behaviour-cloning recipe on CPU (train.trainer);
4. export: ONNX with the observation/action contract in its metadata; torch and onnxruntime
   compared on dataset samples;
5. validate: the ONNX policy flies the circle from randomized starts through the whole stack,
   beside the PID expert and the demonstrator on the same seeds (train.evaluate);
6. the paper's experiment: the PID expert on the paper's circle, repeated (sim.experiment);
7. report: report.md (the paper-style table, the policy-vs-expert-vs-demonstrator table, the
   goals) with PNG figures, in the run folder.

`--quick` is the CI smoke test (a few short flights, a few epochs, a few seeds): it checks
that every figure of the report is a real number within sane bounds, not that the goals are met.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from pathlib import Path

STAGES = 7


@dataclass(frozen=True)
class DemoConfig:
    out: str = "runs/demo"
    seed: int = 0
    # demonstrations: synthetic-human flights per mission (circle: the paper's, one lap each)
    circle_episodes: int = 30
    hover_episodes: int = 3
    hover_duration_s: float = 15.0
    circle_laps: float = 1.0
    # skill of the synthetic human (0..1)
    skill: float = 0.7
    # record the FPV camera and put it in the dataset as video
    video: bool = True
    # training: passes over the data at most (early stopping may end sooner)
    epochs: int | None = None
    # validation flights of each controller (paired seeds)
    eval_episodes: int = 50
    # runs of the paper's experiment (PID expert, the paper's circle)
    paper_repeat: int = 5
    # processes flying side by side (None: one per core)
    workers: int | None = None
    # the sim's realism profile for the demonstrations and the validation (sim.realism):
    # "clean" or "paper" (as rough as the paper's drone); the paper's table is flown in both.
    # "paper" by default: the synthetic human practised on that drone (sim.human.PAPER_HUMAN)
    profile: str = "paper"

    @classmethod
    def quick(cls, out: str = "runs/demo-quick", seed: int = 0) -> "DemoConfig":
        return cls(out=out, seed=seed, circle_episodes=3, hover_episodes=1, hover_duration_s=8.0, circle_laps=0.4,
                   video=False, epochs=8, eval_episodes=3, paper_repeat=1)


@dataclass
class DemoResult:
    out: Path
    stages: dict = field(default_factory=dict)  # name -> {"wall_s": ..., figures}
    problems: list = field(default_factory=list)  # sanity-check failures


def _say(msg: str) -> None:
    print(f"demo: {msg}", file=sys.stderr, flush=True)


def _record_flight(plan: list, cfg: DemoConfig, rec_dir: Path, k: int) -> dict:
    """Record demonstration k of the plan (a worker process runs it: module level, picklable)."""
    from sim.cli_record import record_episode
    from sim.human import SyntheticHuman, human_model_for

    name, mission, duration = plan[k]
    seed = cfg.seed * 1000 + k
    summary = record_episode(rec_dir / f"{name}_{k:03d}.mcap", SyntheticHuman(cfg.skill, human_model_for(cfg.profile)), mission, seed,
                             duration, cfg.video, extra_metadata={"task": f"fly the {name} mission"},
                             profile=cfg.profile)
    _say(f"  flight {k + 1}/{len(plan)} {name} seed {seed}: {summary['sim_s']:.0f} s"
         f"{' CRASHED' if summary['crashed'] else ''} ({summary['wall_s']:.1f} s)")
    return summary


def run_demo(cfg: DemoConfig) -> DemoResult:
    from pilot.highlevel.planner.missions import CircleMission, HoverMission
    from sim.parallel import process_map

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    res = DemoResult(out)
    t_all = time.perf_counter()

    # 1. demonstrations -------------------------------------------------------------------
    _say(f"[1/{STAGES}] recording {cfg.circle_episodes} circle and {cfg.hover_episodes} hover flights of the "
         f"synthetic human (skill {cfg.skill}) through the whole stack{', with the FPV camera' if cfg.video else ''}")
    t0 = time.perf_counter()
    rec_dir = out / "recordings"
    plan = [("circle", CircleMission(laps=cfg.circle_laps), None)] * cfg.circle_episodes + \
           [("hover", HoverMission(duration_s=cfg.hover_duration_s), cfg.hover_duration_s)] * cfg.hover_episodes
    fly = partial(_record_flight, plan, cfg, rec_dir)
    flights = process_map(fly, list(range(len(plan))), cfg.workers)  # one flight per core at a time
    flight_s = sum(f["sim_s"] for f in flights)
    res.stages["record"] = {"wall_s": time.perf_counter() - t0, "flights": len(flights), "flight_s": flight_s,
                            "crashed": sum(f["crashed"] for f in flights),
                            "bytes": sum(f["bytes"] for f in flights)}

    # 2. dataset ----------------------------------------------------------------------------
    from train import dataset_tools
    from train.convert import ConvertConfig, convert

    _say(f"[2/{STAGES}] converting {len(flights)} recordings ({flight_s / 60:.1f} min of flight) to a LeRobot dataset")
    t0 = time.perf_counter()
    ds_root = out / "dataset"
    # workers None: one per core once the recordings are big enough to pay for the workers
    report = convert([f["file"] for f in flights], ds_root, ConvertConfig(video=cfg.video, workers=cfg.workers),
                     overwrite=True, progress=lambda m: _say(f"  {m}"))
    t1 = time.perf_counter()
    problems = dataset_tools.check(ds_root)
    info = dataset_tools.info(ds_root)
    t2 = time.perf_counter()
    dataset_tools.plot(ds_root, 0, out / "figures" / "dataset_episode0.png")
    steps = {**report.wall_s, "check": t2 - t1, "plot": time.perf_counter() - t2}
    res.stages["dataset"] = {"wall_s": time.perf_counter() - t0, "episodes": info["episodes"], "frames": info["frames"],
                             "fps": info["fps"], "video": info["video"], "problems": problems,
                             "steps_s": steps, "workers": report.workers, "cpu_s": report.cpu_s,
                             "report": _plain(asdict(report)) if hasattr(report, "__dataclass_fields__") else str(report)}
    if problems:
        res.problems += [f"dataset check: {p}" for p in problems]

    # 3. training ---------------------------------------------------------------------------
    from train.trainer import TrainConfig, train

    tcfg = TrainConfig(seed=cfg.seed) if cfg.epochs is None else TrainConfig(seed=cfg.seed, epochs=cfg.epochs)
    _say(f"[3/{STAGES}] training the default policy ({tcfg.policy}, {tcfg.frames} frames) on CPU")
    t0 = time.perf_counter()
    tr = train(ds_root, out / "policy", tcfg, progress=True)
    res.stages["train"] = {"wall_s": time.perf_counter() - t0, "policy": tcfg.policy, "epochs": len(tr.epochs),
                           "best_val_loss": tr.best_val_loss, "samples_per_s": tr.samples_per_s,
                           "checkpoint": str(tr.checkpoint)}

    # 4. export -----------------------------------------------------------------------------

    from train.data import load_dataset
    from train.export import compare_with_torch, export_onnx, read_contract

    _say(f"[4/{STAGES}] exporting ONNX with its contract and checking it against torch")
    t0 = time.perf_counter()
    model = export_onnx(tr.checkpoint, out / "policy.onnx")
    contract = read_contract(model)
    data = load_dataset(ds_root)
    state, setpoint = _windows(data, contract.history, 1000, cfg.seed)
    max_diff = compare_with_torch(tr.checkpoint, model, state, setpoint)
    res.stages["export"] = {"wall_s": time.perf_counter() - t0, "model": str(model), "bytes": model.stat().st_size,
                            "max_abs_torch_vs_onnxruntime": max_diff, "samples": int(len(state)),
                            "contract": json.loads(contract.to_json())}
    if not max_diff <= 1e-5:
        res.problems.append(f"torch and onnxruntime differ by {max_diff:.2e} (> 1e-5)")

    # 5. validation -------------------------------------------------------------------------
    from train.evaluate import EvalConfig, evaluate

    _say(f"[5/{STAGES}] validating the ONNX policy on {cfg.eval_episodes} randomized circle flights beside the PID "
         "expert and the demonstrator")
    t0 = time.perf_counter()
    ecfg = EvalConfig(mission="circle", episodes=cfg.eval_episodes, seed=10_000 + cfg.seed, demonstrator_skill=cfg.skill,
                      workers=cfg.workers, profile=cfg.profile)
    ev = evaluate(model, ecfg, out_dir=out / "validation", dataset=ds_root, progress=True)
    res.stages["validate"] = {"wall_s": time.perf_counter() - t0, "rows": ev["rows"], "goals": ev.get("goals", {}),
                              "plots": ev.get("plots", [])}

    # 6. the paper's experiment -------------------------------------------------------------
    from sim.experiment import run_experiment
    from sim.stack import StackConfig

    from sim.realism import apply_profile

    _say(f"[6/{STAGES}] the paper's experiment: the PID expert on the paper's circle, {cfg.paper_repeat} runs, "
         "in the paper profile and in the clean one")
    t0 = time.perf_counter()
    laps = None if cfg.circle_laps >= 1.0 else cfg.circle_laps
    mission = CircleMission() if laps is None else CircleMission(laps=laps)
    paper = run_experiment(apply_profile(StackConfig(mission=mission, seed=cfg.seed), "paper"), cfg.paper_repeat,
                           out_dir=out / "paper", progress=lambda m: _say(f"  paper: {m}"))
    clean = run_experiment(StackConfig(mission=mission, seed=cfg.seed), cfg.paper_repeat, out_dir=out / "paper_clean",
                           progress=lambda m: _say(f"  clean: {m}"), plots=False)
    paper["clean_table"] = clean["table"]
    res.stages["paper"] = {"wall_s": time.perf_counter() - t0, "table": paper["table"], "clean_table": clean["table"],
                           "figures": paper.get("figures", [])}

    # 7. report ------------------------------------------------------------------------------
    _say(f"[7/{STAGES}] writing the report")
    res.stages["total_wall_s"] = time.perf_counter() - t_all
    res.stages["quick"] = cfg == replace(DemoConfig.quick(out=cfg.out, seed=cfg.seed), profile=cfg.profile)
    res.problems += sanity_problems(res)
    (out / "demo.json").write_text(json.dumps(_plain(res.stages), indent=1))
    (out / "report.md").write_text(report_markdown(res, ev, paper))
    _say(f"done in {res.stages['total_wall_s'] / 60:.1f} min: {out / 'report.md'}"
         + (f"; {len(res.problems)} problem(s): " + "; ".join(res.problems) if res.problems else ""))
    return res


def _windows(data, history: int, n: int, seed: int):
    """n random windows of `history` frames (state, setpoint), float32 [n, H, 8], within episodes."""
    import numpy as np

    rng = np.random.default_rng(seed)
    starts = []
    for ep in data.episodes:
        rows = np.flatnonzero(data.episode_index == ep)  # an episode's rows are contiguous
        if len(rows) >= history:
            starts.append(rows[: len(rows) - history + 1])
    idx = rng.choice(np.concatenate(starts), size=n, replace=True)
    win = idx[:, None] + np.arange(history)[None, :]
    return data.state[win].astype(np.float32), data.setpoint[win].astype(np.float32)


def _plain(o):
    """JSON-safe copy (numpy scalars, Paths, tuples)."""
    import numpy as np

    if isinstance(o, dict):
        return {str(k): _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_plain(v) for v in o]
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, Path):
        return str(o)
    return o


def _finite_in(v, lo: float, hi: float) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi


def sanity_problems(res: DemoResult) -> list[str]:
    """Every figure of the report is a real number within sane bounds."""
    p = []
    s = res.stages
    if s["record"]["flights"] < 1 or not _finite_in(s["record"]["flight_s"], 1.0, 1e5):
        p.append(f"recorded flight time {s['record']['flight_s']!r} s")
    if not s["dataset"]["frames"] > 0:
        p.append("the dataset has no frames")
    if not _finite_in(s["train"]["best_val_loss"], 0.0, 100.0):
        p.append(f"validation loss {s['train']['best_val_loss']!r}")
    if not _finite_in(s["train"]["samples_per_s"], 1.0, 1e9):
        p.append(f"training throughput {s['train']['samples_per_s']!r} samples/s")
    for name, row in s["validate"]["rows"].items():
        # the dataset's own row has tracking figures only (no flight to succeed or crash)
        for key in () if name == "demonstrations" else ("success_rate", "crash_rate"):
            if key in row and not _finite_in(row[key], 0.0, 1.0):
                p.append(f"validation {name} {key} = {row[key]!r}")
        if "rmse_3d_cm" in row and not _finite_in(row["rmse_3d_cm"], 0.0, 500.0):
            p.append(f"validation {name} RMSE {row['rmse_3d_cm']!r} cm")
    t = s["paper"]["table"]
    for ax, u in (("x", "cm"), ("y", "cm"), ("z", "cm"), ("yaw", "deg")):
        v = t.get(f"std_{ax}_estimate_{u}")
        if not _finite_in(v, 0.0, 20.0):
            p.append(f"paper table std {ax} = {v!r} {u}")
    return p


def _steps(stage: dict) -> str:
    """' (convert 80 s on 2 processes, merge 3 s, ...)': where a stage's wall time went."""
    steps = stage.get("steps_s") or {}
    if not steps:
        return ""
    n = stage.get("workers", 1)
    parts = [f"{k} {v:.0f} s" + (f" on {n} processes" if k == "convert" and n > 1 else "") for k, v in steps.items()]
    return " (" + ", ".join(parts) + ")"


def report_markdown(res: DemoResult, ev: dict, paper: dict) -> str:
    from sim.experiment import to_markdown as paper_md
    from train.evaluate import markdown_report

    s = res.stages
    out = res.out
    rel = lambda p: str(Path(p).resolve().relative_to(out.resolve())) if p else ""  # noqa: E731
    lines = ["# cyberpilot demo report", "",
             "From demonstrations to a validated ONNX cyber pilot, in one run of `cyberpilot demo`. Everything below "
             "was flown in the MuJoCo sim through the whole stack: the human's transmitter, SBUS frames, the real "
             "mid-level core switching on channel 8, the stabilize-mode flight-controller model, the high-level "
             "tasks.", "",
             "| stage | what | wall time |", "|---|---|---:|",
             f"| 1 record | {s['record']['flights']} synthetic-human flights, {s['record']['flight_s'] / 60:.1f} min, "
             f"{s['record']['crashed']} crashed, {s['record']['bytes'] / 1e6:.1f} MB of MCAP | {s['record']['wall_s']:.0f} s |",
             f"| 2 dataset | LeRobot v3, {s['dataset']['episodes']} episodes, {s['dataset']['frames']} frames at "
             f"{s['dataset']['fps']} fps{', FPV video' if s['dataset']['video'] else ''}; check: "
             f"{'ok' if not s['dataset']['problems'] else '; '.join(s['dataset']['problems'])}{_steps(s['dataset'])} "
             f"| {s['dataset']['wall_s']:.0f} s |",
             f"| 3 train | {s['train']['policy']} policy, {s['train']['epochs']} epochs, best validation loss "
             f"{s['train']['best_val_loss']:.3f}, {s['train']['samples_per_s']:.0f} samples/s | {s['train']['wall_s']:.0f} s |",
             f"| 4 export | `{rel(s['export']['model'])}` ({s['export']['bytes'] / 1e3:.0f} kB), torch vs onnxruntime max "
             f"difference {s['export']['max_abs_torch_vs_onnxruntime']:.1e} over {s['export']['samples']} samples "
             f"| {s['export']['wall_s']:.0f} s |",
             f"| 5 validate | {ev['config']['episodes']} randomized circle flights per controller | {s['validate']['wall_s']:.0f} s |",
             f"| 6 paper | the PID expert on the paper's circle, {paper['repeat']} runs | {s['paper']['wall_s']:.0f} s |",
             f"| total | | {s['total_wall_s'] / 60:.1f} min |", ""]
    if res.stages.get("quick"):
        lines += ["**This is the `--quick` smoke test**: a few short flights and epochs, to check that every stage "
                  "runs and every figure is a real number. The goals below need the full run (`cyberpilot demo`).", ""]
    lines += [
             "## The learned pilot against the PID expert and the demonstrator", "",
             markdown_report(ev).split("\n", 2)[2].strip(), "",
             "## The paper's table (the PID expert), realism profile \"paper\"", "",
             paper_md(paper).split("\n", 2)[2].strip(), "",
             "The same runs in the \"clean\" profile (no T265 latency or drift, weak turbulence, identical "
             "motors), for comparison: std x/y/z " + " / ".join(
                 f"{paper['clean_table'][f'std_{a}_estimate_cm']:.2f}" for a in ("x", "y", "z"))
             + f" cm, yaw {paper['clean_table']['std_yaw_estimate_deg']:.2f} deg.", "",
             "## Figures", ""]
    figs = [("who had control, sticks, pose and setpoint in a demonstration", out / "figures" / "dataset_episode0.png")]
    figs += [(f"validation: {Path(p).stem}", p) for p in s["validate"]["plots"]]
    figs += [(f"paper experiment: {Path(p).stem.split('_', 1)[-1]}", p) for p in s["paper"]["figures"]]
    for caption, p in figs:
        lines += [f"![{caption}]({rel(p)})", f"*{caption}*", ""]
    if res.problems:
        lines += ["## Problems", ""] + [f"- {p}" for p in res.problems] + [""]
    return "\n".join(lines)


def configure(p) -> None:
    """The `demo` parser (train/commands.py declares the command)."""
    p.add_argument("--quick", action="store_true",
                   help="the smoke test (a few short flights and epochs, about 3 minutes): checks the report's figures")
    p.add_argument("--out", default=None, help="run folder (default runs/demo, or runs/demo-quick)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-episodes", type=int, default=None,
                   help="validation flights per controller (default 50, with --quick 3)")
    p.add_argument("--profile", choices=("clean", "paper"), default=DemoConfig.profile,
                   help="realism profile of the demonstrations and the validation (sim.realism; default paper: as "
                        "rough as the paper's drone)")
    p.set_defaults(func=_cmd_demo)


def demo_config_from_args(args) -> DemoConfig:
    """The DemoConfig the `demo` options ask for. Raises ValueError for a bad one."""
    if args.eval_episodes is not None and args.eval_episodes < 1:
        raise ValueError(f"--eval-episodes must be >= 1 flight, got {args.eval_episodes}")
    cfg = DemoConfig.quick(seed=args.seed) if args.quick else DemoConfig(seed=args.seed)
    if args.out:
        cfg = replace(cfg, out=args.out)
    if args.eval_episodes is not None:
        cfg = replace(cfg, eval_episodes=args.eval_episodes)
    return replace(cfg, profile=args.profile)


def _cmd_demo(args) -> int:
    try:
        cfg = demo_config_from_args(args)
    except ValueError as e:
        print(f"cyberpilot demo: {e}", file=sys.stderr)
        return 2
    res = run_demo(cfg)
    print(res.out / "report.md")
    return 1 if res.problems else 0
