"""Closed-loop evaluation in the sim, through the whole stack (sim.stack.SimStack: the human's
transmitter, SBUS, the real mid-level core, the FC model, the high-level tasks).

    report = evaluate("runs/mlp", EvalConfig(mission="circle", episodes=50), out_dir="runs/mlp/eval",
                      dataset="datasets/circle")

Each episode: StackConfig(mission, seed = seed + k, randomize=True: start position, heading,
battery charge 0.55..1.0 and turbulence from the seed); the human holds the drone until it
switches channel 8 high at `engage_at_s`; from then the controller under test flies. The same
seeds fly every controller, so the rows of the table are paired.

Rows of the report:
    policy          the checkpoint (train.torch_controller) or ONNX model (deploy.runtime.OnnxPolicy)
    pid_expert      pilot.highlevel.control.CascadePid (the stack's default controller)
    demonstrator    the synthetic human (sim.human.SyntheticHuman) flying the same mission
                    itself (planner from the first pose, channel 8 never high)
    demonstrations  the dataset's own tracking: observation.setpoint - observation.state per
                    episode (estimated pose, as recorded), when a dataset is given

Metrics (over the tracking window: from `skip_s` after the controller took over, or after
the start for the demonstrator, to the end), paper axes (x lateral, y altitude, z
longitudinal, yaw): std against the estimate (the paper's measure), RMSE and max |error|
against the truth, cm and deg.
    success   no crash, and the 3-D position error (truth) stays below `bound_m` (default
              0.3 m) over the whole window, and the controller kept authority throughout
    crash     tilt > 75 deg or height < 0.08 m (sim.flight_log's rule)
    fallback  events where authority left the cyber pilot (mid-level: stale commands,
              failsafe) and the guard's policy -> PID transitions (deploy.guard), counted
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Callable

import numpy as np

AXES = ("x", "y", "z", "yaw")
UNITS = ("cm", "cm", "cm", "deg")


@dataclass(frozen=True)
class EvalConfig:
    # mission name (pilot.highlevel.planner.mission_config.mission_by_name)
    mission: str = "circle"
    # episodes per controller; episode k uses seed + k
    episodes: int = 50
    seed: int = 0
    # s: when the human switches channel 8 high
    engage_at_s: float = 2.0
    # s after the take-over (or the start) before errors count
    skip_s: float = 1.0
    # m: the largest 3-D position error (truth) an episode may have and still succeed
    bound_m: float = 0.3
    # s of sim time per episode (None: the stack's default, the mission's length + settle)
    duration_s: float | None = None
    # rows besides the policy
    with_pid: bool = True
    with_demonstrator: bool = True
    # skill of the synthetic human demonstrator (sim.human.SyntheticHuman)
    demonstrator_skill: float = 0.7
    # episodes to plot (trajectory and error over time), per controller
    plot_episodes: int = 1
    # wrap the policy in train.torch_controller.IntegralTrim (throttle integral seeded from the
    # human's throttle at engage: holds altitude as the battery sags)
    trim: bool = True
    # processes flying episodes side by side (None: one per core; 1: in this process)
    workers: int | None = None
    # the sim's realism profile (sim.realism): "paper" (as rough as the paper's drone: T265
    # noise and latency, propeller turbulence, motor spread, a used battery) or "clean"
    profile: str = "paper"
    # 1-cosine gusts on top of the profile (sim.suite.Gusts; None: still air)
    gusts: object | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.episodes, int) and self.episodes >= 1):
            raise ValueError(f"EvalConfig.episodes must be an integer >= 1, got {self.episodes!r}")
        if not self.bound_m > 0:
            raise ValueError(f"EvalConfig.bound_m must be > 0 m, got {self.bound_m!r}")
        if self.engage_at_s < 0 or self.skip_s < 0:
            raise ValueError("EvalConfig.engage_at_s and skip_s must be >= 0 s")
        from sim.realism import PROFILES

        if self.profile not in PROFILES:
            raise ValueError(f"EvalConfig.profile must be one of {sorted(PROFILES)}, got {self.profile!r}")


@dataclass
class Episode:
    seed: int
    success: bool
    crashed: bool
    # 3-D position error (truth), cm
    rmse_3d_cm: float
    max_error_3d_cm: float
    # per axis (AXES): std vs estimate, RMSE and max |error| vs truth (cm / deg)
    std: list[float]
    rmse: list[float]
    max_abs: list[float]
    fallbacks: int
    # s of the tracking window
    window_s: float
    log: object = field(default=None, repr=False)


_LADDER = ("policy", "pid", "human")  # deploy.guard.Rung values, most trusted-by-default first


def _guard_events(controller) -> int:
    """The guard's fallbacks: events down the ladder (policy -> PID -> human); the engage
    (human -> policy) is none."""
    ev = getattr(controller, "events", None)
    if not isinstance(ev, list):
        return 0
    return sum(1 for e in ev if getattr(e, "from_", None) not in _LADDER or getattr(e, "to", None) not in _LADDER
               or _LADDER.index(e.to) > _LADDER.index(e.from_))


def _episode_metrics(log, seed: int, window: np.ndarray, bound_m: float, fallbacks: int) -> Episode:
    s = log.summary(mask=window)
    if not window.any():
        return Episode(seed, False, bool(log.crashed), math.nan, math.nan, [math.nan] * 4, [math.nan] * 4,
                       [math.nan] * 4, fallbacks, 0.0, log)
    std = [s[f"std_{a}_estimate_{u}"] for a, u in zip(AXES, UNITS)]
    rmse = [s[f"rmse_{a}_{u}"] for a, u in zip(AXES, UNITS)]
    mx = [s[f"max_abs_{a}_{u}"] for a, u in zip(AXES, UNITS)]
    ok = (not log.crashed) and s["max_error_3d_cm"] < 100.0 * bound_m and fallbacks == 0
    return Episode(seed, bool(ok), bool(log.crashed), s["rmse_3d_cm"], s["max_error_3d_cm"], std, rmse, mx,
                   fallbacks, s["duration_s"], log)


@dataclass(frozen=True)
class Progress:
    """Prints a labelled progress line to stderr (picklable: it travels to worker processes)."""

    prefix: str = "eval"
    enabled: bool = True

    def __call__(self, msg: str) -> None:
        if self.enabled:
            print(f"{self.prefix}: {msg}", file=sys.stderr, flush=True)


def _fly_controller_episode(make_controller, cfg: EvalConfig, progress, label: str, k: int) -> Episode:
    ep = fly_controller_episode(make_controller, cfg, cfg.seed + k)
    if progress is not None:
        progress(f"{label} {k + 1}/{cfg.episodes}: seed {ep.seed} {'ok' if ep.success else 'FAIL'} "
                 f"rmse {ep.rmse_3d_cm:.2f} cm max {ep.max_error_3d_cm:.2f} cm")
    return ep


def fly_controller(make_controller: Callable[[], object] | None, cfg: EvalConfig,
                   progress: Callable[[str], None] | None = None, label: str = "policy",
                   workers: int | None = 1) -> list[Episode]:
    """Fly cfg.episodes with a fresh controller from make_controller() each (None: the PID
    expert). workers: processes (sim.parallel.process_map; None = one per core); with more
    than one, make_controller and progress must be picklable (PolicyFactory, Progress)."""
    from sim.parallel import process_map

    one = partial(_fly_controller_episode, make_controller, cfg, progress, label)
    return process_map(one, list(range(cfg.episodes)), workers)


def _sim_config(cfg: EvalConfig):
    from sim.realism import apply_profile
    from sim.simulator import SimConfig

    sim = apply_profile(SimConfig(), cfg.profile)
    return sim if cfg.gusts is None else cfg.gusts.apply(sim)


def fly_controller_episode(make_controller, cfg: EvalConfig, seed: int) -> Episode:
    """One episode (seed) of cfg.mission with a fresh controller from make_controller() (None:
    the PID expert), engaged at cfg.engage_at_s."""
    from pilot.midlevel.command_link import Authority
    from sim.stack import SimStack, StackConfig

    ctrl = make_controller() if make_controller is not None else None
    stack = SimStack(StackConfig(mission=cfg.mission, seed=seed, randomize=True, engage_at_s=cfg.engage_at_s,
                                 duration_s=cfg.duration_s, sim=_sim_config(cfg)), controller=ctrl)
    if ctrl is not None and hasattr(ctrl, "attach"):
        ctrl.attach(stack.state)
    log = stack.run()
    stack.close()
    cyber = log.authority == int(Authority.CYBER)
    window = np.zeros(len(log.t), bool)
    if cyber.any():
        t0 = log.t[np.argmax(cyber)]
        window = log.t >= t0 + cfg.skip_s
        # authority lost after the take-over: every switch away from CYBER is a fallback
        after = log.t >= t0
        lost = int(np.sum(cyber[after][:-1] & ~cyber[after][1:]))
    else:
        lost = 1
    return _episode_metrics(log, seed, window, cfg.bound_m, lost + _guard_events(ctrl))


def fly_demonstrator_episode(cfg: EvalConfig, seed: int, human=None) -> Episode:
    """One episode (seed) of cfg.mission flown by the synthetic human itself (channel 8 low,
    the planner from the first pose), the pilot practised on cfg.profile's drone
    (sim.human.human_model_for). human: another sim.human.HumanPilot in its place (the same
    flight and metrics otherwise: scripts/teacher_ceiling.py)."""
    from sim.human import SyntheticHuman, human_model_for
    from sim.stack import SimStack, StackConfig

    if human is None:
        human = SyntheticHuman(cfg.demonstrator_skill, human_model_for(cfg.profile))
    stack = SimStack(StackConfig(mission=cfg.mission, seed=seed, randomize=True, engage_at_s=None,
                                 plan_from_start=True, duration_s=cfg.duration_s, sim=_sim_config(cfg)),
                     human=human)  # fmt: skip
    log = stack.run()
    stack.close()
    return _episode_metrics(log, seed, log.t >= cfg.skip_s, cfg.bound_m, 0)


def _fly_demonstrator_episode(cfg: EvalConfig, progress, k: int) -> Episode:
    seed = cfg.seed + k
    ep = fly_demonstrator_episode(cfg, seed)
    if progress is not None:
        progress(f"demonstrator {k + 1}/{cfg.episodes}: seed {seed} rmse {ep.rmse_3d_cm:.2f} cm")
    return ep


def fly_demonstrator(cfg: EvalConfig, progress: Callable[[str], None] | None = None,
                     workers: int | None = 1) -> list[Episode]:
    """The synthetic human flying the mission itself, same seeds."""
    from sim.parallel import process_map

    return process_map(partial(_fly_demonstrator_episode, cfg, progress), list(range(cfg.episodes)), workers)


def dataset_tracking(dataset: str | Path, skip_s: float = 1.0) -> dict:
    """The recorded demonstrations' own tracking (setpoint vs recorded estimated pose), per
    episode then aggregated like a row of the report (no crash / fallback information)."""
    from train.data import load_dataset

    data = load_dataset(dataset)
    eps = []
    for e in data.episodes:
        rows = np.flatnonzero(data.episode_index == e)
        rows = rows[data.frame_index[rows] >= round(skip_s * data.fps)]
        if rows.size == 0:
            continue
        err = np.empty((rows.size, 4))
        err[:, :3] = data.state[rows, 0:3] - data.setpoint[rows, 0:3]
        d = data.state[rows, 6] - data.setpoint[rows, 3]
        err[:, 3] = np.arctan2(np.sin(d), np.cos(d))
        err *= np.array([100.0, 100.0, 100.0, 180.0 / math.pi])
        e3 = np.linalg.norm(err[:, :3], axis=1)
        eps.append(Episode(int(e), True, False, float(np.sqrt(np.mean(e3**2))), float(e3.max()),
                           err.std(axis=0).tolist(), np.sqrt(np.mean(err**2, axis=0)).tolist(),
                           np.abs(err).max(axis=0).tolist(), 0, rows.size / data.fps))  # fmt: skip
    row = summarize(eps)
    row["success_rate"] = row["crash_rate"] = math.nan  # not known from a dataset
    return row


def summarize(eps: list[Episode]) -> dict:
    """One row of the table: rates over episodes, and per-axis figures as means over episodes."""
    n = len(eps)
    row: dict = {"episodes": n,
                 "success_rate": sum(e.success for e in eps) / n if n else math.nan,
                 "crash_rate": sum(e.crashed for e in eps) / n if n else math.nan,
                 "fallback_events": int(sum(e.fallbacks for e in eps))}  # fmt: skip
    ok = [e for e in eps if math.isfinite(e.rmse_3d_cm)]
    for i, (a, u) in enumerate(zip(AXES, UNITS)):
        row[f"std_{a}_{u}"] = float(np.mean([e.std[i] for e in ok])) if ok else math.nan
        row[f"rmse_{a}_{u}"] = float(np.sqrt(np.mean([e.rmse[i] ** 2 for e in ok]))) if ok else math.nan
    row["rmse_3d_cm"] = float(np.sqrt(np.mean([e.rmse_3d_cm**2 for e in ok]))) if ok else math.nan
    row["max_error_3d_cm"] = float(np.max([e.max_error_3d_cm for e in ok])) if ok else math.nan
    return row


@dataclass(frozen=True)
class PolicyFactory:
    """Makes a fresh controller for a checkpoint folder or an .onnx file on each call.
    Picklable, so evaluation workers load the model themselves (no model crosses a fork).

    kind: "onnx" (deploy.runtime.OnnxPolicy) or "checkpoint" (train.torch_controller);
    contract_trim: the integral trim the ONNX contract carries (the drone wraps the policy in
    exactly this); trim: wrap in deploy.trim.IntegralTrim with default gains otherwise;
    guarded: fly it as the drone does, under deploy.guard.GuardedController (default
    GuardConfig, the deadline on a modelled 1 ms latency: lockstep) with the PID expert as
    fallback, so a breach is a counted fallback instead of an error or a crash."""

    path: str
    kind: str
    trim: bool = False
    contract_trim: dict | None = None
    guarded: bool = False

    def __call__(self):
        ctrl = self._policy()
        if not self.guarded:
            return ctrl
        from deploy.guard import GuardedController
        from deploy.watchdog import InferenceTiming
        from pilot.highlevel.control import CascadePid

        return GuardedController(ctrl, CascadePid(), timing=InferenceTiming(clock="modelled"))

    def _policy(self):
        from deploy.trim import IntegralTrim, trim_from_contract

        if self.kind == "onnx":
            from deploy.runtime import OnnxPolicy

            if self.contract_trim is not None:
                return trim_from_contract(OnnxPolicy(self.path), self.contract_trim)
            ctrl = OnnxPolicy(self.path)
        else:
            from train.torch_controller import TorchPolicyController
            from train.trainer import load_checkpoint

            policy, meta = load_checkpoint(self.path)
            ctrl = TorchPolicyController(policy, float(meta["contract"]["rate_hz"]))
        return IntegralTrim(ctrl) if self.trim else ctrl

    @property
    def label(self) -> str:
        return self.kind + ("+trim" if self.trim or self.contract_trim is not None else "") + \
            ("+guard" if self.guarded else "")


def make_policy_factory(policy_path: str | Path, trim: bool = False, guarded: bool = False) -> tuple[PolicyFactory, str]:
    """A factory of fresh controllers for a checkpoint folder or an .onnx file, and its kind.
    The model is loaded once here, so a bad model is an error before any flight. guarded: see
    PolicyFactory."""
    p = Path(policy_path)
    if p.suffix == ".onnx":
        from deploy.runtime import OnnxPolicy

        contract = OnnxPolicy(p).contract
        if trim and contract.trim is not None:
            factory = PolicyFactory(str(p), "onnx", contract_trim=contract.trim, guarded=guarded)
        else:
            factory = PolicyFactory(str(p), "onnx", trim=trim, guarded=guarded)
    else:
        from train.trainer import load_checkpoint

        load_checkpoint(p)
        factory = PolicyFactory(str(p), "checkpoint", trim=trim, guarded=guarded)
    return factory, factory.label


def evaluate(policy_path: str | Path | None, cfg: EvalConfig | None = None, out_dir: str | Path | None = None,
             dataset: str | Path | None = None, progress: bool = True) -> dict:
    """Fly the policy (None: only the baselines), the PID expert and the demonstrator; return
    the report dict (also written as report.json, report.md and PNG plots when out_dir is given)."""
    cfg = cfg or EvalConfig()

    say = Progress("eval", progress)
    results: dict[str, list[Episode]] = {}
    kind = None
    if policy_path is not None:
        factory, kind = make_policy_factory(policy_path, cfg.trim)
        # every row in worker processes from a fork server (sim.parallel): each loads its own
        # model, so the parent's torch and ONNX Runtime threads never cross a fork
        results["policy"] = fly_controller(factory, cfg, say, "policy", workers=cfg.workers)
    if cfg.with_pid:
        results["pid_expert"] = fly_controller(None, cfg, say, "pid", workers=cfg.workers)
    if cfg.with_demonstrator:
        results["demonstrator"] = fly_demonstrator(cfg, say, workers=cfg.workers)
    rows = {name: summarize(eps) for name, eps in results.items()}
    if dataset is not None:
        rows["demonstrations"] = dataset_tracking(dataset, cfg.skip_s)
    report = {"config": asdict(cfg), "policy": str(policy_path) if policy_path else None, "policy_kind": kind,
              "dataset": str(dataset) if dataset else None, "rows": rows,
              "per_episode": {name: [_ep_dict(e) for e in eps] for name, eps in results.items()}}  # fmt: skip
    report["goals"] = _goals(rows)
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "report.json").write_text(json.dumps(report, indent=1, default=_json_default))
        (out / "report.md").write_text(markdown_report(report))
        report["plots"] = [str(p) for p in plot_episodes(results, out, cfg.plot_episodes)]
        (out / "report.json").write_text(json.dumps(report, indent=1, default=_json_default))
    return report


def _goals(rows: dict) -> dict:
    """Issue 6's goals, where the rows to judge them are present."""
    g: dict = {}
    pol = rows.get("policy")
    if pol is None:
        return g
    g["success_rate_ge_0.95"] = pol["success_rate"] >= 0.95
    pid = rows.get("pid_expert")
    if pid is not None:
        g["rmse_3d_vs_pid"] = pol["rmse_3d_cm"] / pid["rmse_3d_cm"]
        g["rmse_le_1.2x_pid"] = bool(pol["rmse_3d_cm"] <= 1.2 * pid["rmse_3d_cm"])
    demo = rows.get("demonstrator")
    if demo is not None:
        g["rmse_lt_demonstrator"] = bool(pol["rmse_3d_cm"] < demo["rmse_3d_cm"])
    return g


def _ep_dict(e: Episode) -> dict:
    d = asdict(e)
    d.pop("log")
    return d


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(type(o).__name__)


def _fmt(v, nd: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{nd}f}"


def markdown_report(report: dict) -> str:
    c = report["config"]
    lines = [f"# Closed-loop evaluation: {c['mission']}, {c['episodes']} episodes (seeds {c['seed']}.."
             f"{c['seed'] + c['episodes'] - 1}, randomized start/battery/turbulence)", "",
             f"Policy: `{report['policy']}` ({report['policy_kind']}). Success: no crash, 3-D error < "
             f"{100 * c['bound_m']:.0f} cm throughout, no fallback; errors from {c['skip_s']} s after the take-over.", "",
             "| row | episodes | success | crash | fallbacks | std x cm | std y cm | std z cm | std yaw deg | "
             "RMSE x cm | RMSE y cm | RMSE z cm | RMSE yaw deg | RMSE 3-D cm | max 3-D cm |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for name, r in report["rows"].items():
        lines.append(f"| {name} | {r['episodes']} | {_fmt(r['success_rate'])} | {_fmt(r['crash_rate'])} | "
                     f"{r['fallback_events']} | " + " | ".join(_fmt(r[f'std_{a}_{u}']) for a, u in zip(AXES, UNITS))
                     + " | " + " | ".join(_fmt(r[f'rmse_{a}_{u}']) for a, u in zip(AXES, UNITS))
                     + f" | {_fmt(r['rmse_3d_cm'])} | {_fmt(r['max_error_3d_cm'])} |")
    lines += ["", "std: against the estimated pose (the paper's measure); RMSE and max: against the true pose. "
              "`demonstrations` is the dataset's recorded tracking (estimated pose).", ""]
    if report.get("goals"):
        lines += ["Goals: " + ", ".join(f"{k} = {v if not isinstance(v, float) else round(v, 3)}"
                                        for k, v in report["goals"].items()), ""]
    return "\n".join(lines)


def plot_episodes(results: dict[str, list[Episode]], out: Path, n: int = 1) -> list[Path]:
    """PNG per flown episode index < n: lateral-altitude trajectory vs setpoint for every row,
    and the 3-D error over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for k in range(n):
        fig, (ax_traj, ax_err) = plt.subplots(1, 2, figsize=(12, 5))
        for name, eps in results.items():
            if k >= len(eps) or eps[k].log is None:
                continue
            log = eps[k].log
            ax_traj.plot(log.truth_position[:, 0], log.truth_position[:, 1], label=name, lw=1)
            err = 100.0 * np.linalg.norm(log.truth_position - log.setpoint_position, axis=1)
            ax_err.plot(log.t, err, label=name, lw=1)
        first = next(iter(results.values()))
        if k < len(first) and first[k].log is not None:
            sp = first[k].log.setpoint_position
            ax_traj.plot(sp[:, 0], sp[:, 1], "k--", lw=1, label="setpoint")
        ax_traj.set(xlabel="x (lateral, T265) m", ylabel="y (altitude) m", title=f"trajectory, seed {first[k].seed}")
        ax_traj.axis("equal")
        ax_traj.legend()
        ax_err.set(xlabel="t s", ylabel="|position error| cm (truth)", title="tracking error")
        ax_err.set_yscale("log")
        ax_err.legend()
        fig.tight_layout()
        p = out / f"episode_{k}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths
