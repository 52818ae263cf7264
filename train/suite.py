"""The mission suite, flown: every mission of sim.suite.SUITE by every row (the PID expert, the
synthetic-human demonstrator, each policy), from randomized starts, the same seeds for every
row, the flights spread over every core (sim.parallel.process_map).

    from train.suite import SuiteConfig, default_rows, fly_suite
    rows = default_rows(["runs/a.onnx", "runs/b.onnx"])   # pid_expert, demonstrator, a, b
    report = fly_suite(rows, SuiteConfig(episodes=10))
    print(report.table())                                  # Markdown: per mission and row
    report.to_json()                                       # plain dict (json.dumps-able)
    report.write("runs/suite")                             # report.json, report.md, plots

`fly_suite(rows, cfg, progress=None) -> SuiteReport`:
    rows      {row name: what flies}: a controller factory (a picklable callable that returns
              a fresh controller per episode, e.g. train.evaluate.PolicyFactory), None (the
              PID expert, pilot.highlevel.control.CascadePid) or DEMONSTRATOR (the synthetic
              human flying the mission itself, sim.human.SyntheticHuman); row names are the
              table's (an improvement loop may pass {"candidate": factory, "pid_expert": None})
    cfg       SuiteConfig: which missions, episodes per mission and row, seed, profile, ...
    progress  a callable(str) told about each flight (it runs in the worker processes:
              picklable, e.g. train.evaluate.Progress), or None
Episode k of every mission and row uses seed cfg.seed + k: the rows are paired.

Per mission and row (SuiteReport.summary()): train.evaluate.summarize's row: success rate
(no crash, the 3-D error (truth) below the mission's bound throughout the window, no
fallback), crash rate, fallback events, per-axis std/RMSE, RMSE and max of the 3-D error
(cm). The error window starts cfg.skip_s after the take-over (the demonstrator: after the
start), as in train.evaluate.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Callable

from sim.suite import SUITE_BY_NAME, SuiteMission, suite_missions
from train.evaluate import EvalConfig, Episode, _ep_dict, _fmt, _json_default, summarize

DEMONSTRATOR = "demonstrator"  # a row value: the synthetic human flies the mission itself
PID_EXPERT = None  # a row value: the stack's PID expert


@dataclass(frozen=True)
class SuiteConfig:
    # suite missions to fly, by name (sim.suite.SUITE; empty: all of them, in the suite's order)
    missions: tuple[str, ...] = ()
    # episodes per mission and row; episode k uses seed + k
    episodes: int = 10
    seed: int = 0
    # s: when the human switches channel 8 high (the controller rows)
    engage_at_s: float = 2.0
    # s after the take-over (or the start) before errors count
    skip_s: float = 1.0
    # the sim's realism profile (sim.realism)
    profile: str = "paper"
    # s of sim time per episode for every mission (None: each mission's own, sim.suite)
    duration_s: float | None = None
    # m: the success bound for every mission (None: each mission's own, sim.suite)
    bound_m: float | None = None
    # skill of the synthetic-human demonstrator
    demonstrator_skill: float = 0.7
    # episodes per mission whose trajectories are plotted (their flight logs are kept)
    plot_episodes: int = 1
    # processes flying side by side (None: one per core; 1: in this process)
    workers: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "missions", tuple(self.missions))
        suite_missions(self.missions)  # names checked here, not after the first flights
        if not (isinstance(self.episodes, int) and self.episodes >= 1):
            raise ValueError(f"SuiteConfig.episodes must be an integer >= 1, got {self.episodes!r}")
        if not (isinstance(self.plot_episodes, int) and self.plot_episodes >= 0):
            raise ValueError(f"SuiteConfig.plot_episodes must be an integer >= 0, got {self.plot_episodes!r}")
        self.eval_config(suite_missions(self.missions)[0])  # the rest is EvalConfig's to check

    def selected(self) -> tuple[SuiteMission, ...]:
        return suite_missions(self.missions)

    def eval_config(self, m: SuiteMission) -> EvalConfig:
        """The single-mission evaluation config one mission of the suite flies with."""
        return EvalConfig(mission=m.mission, episodes=self.episodes, seed=self.seed, engage_at_s=self.engage_at_s,
                          skip_s=self.skip_s, bound_m=self.bound_m if self.bound_m is not None else m.bound_m,
                          duration_s=self.duration_s if self.duration_s is not None else m.duration_s,
                          demonstrator_skill=self.demonstrator_skill, profile=self.profile, gusts=m.gusts,
                          plot_episodes=self.plot_episodes, workers=self.workers)  # fmt: skip


def row_label(what) -> str:
    """What a row is, in words (the table's legend)."""
    if what is PID_EXPERT:
        return "PID expert (pilot.highlevel.control.CascadePid)"
    if isinstance(what, str) and what == DEMONSTRATOR:
        return "demonstrator (sim.human.SyntheticHuman)"
    path, label = getattr(what, "path", None), getattr(what, "label", type(what).__name__)
    return f"{label} {path}" if path else label


def default_rows(policies=(), trim: bool = True, with_pid: bool = True, with_demonstrator: bool = True) -> dict:
    """{row name: what flies}: each policy (checkpoint folder or .onnx; named after its file,
    made unique) as the drone flies it, under its guard with the PID as fallback (a breach is
    a fallback of that row), then the PID expert and the demonstrator. Every model is loaded
    here once, so a bad one is an error before any flight (train.evaluate.make_policy_factory)."""
    from train.evaluate import make_policy_factory

    rows: dict = {}
    for p in policies:
        factory, _ = make_policy_factory(p, trim, guarded=True)
        base = Path(p).stem if Path(p).suffix == ".onnx" else Path(p).name
        name, i = base, 2
        while name in rows or name in ("pid_expert", "demonstrator"):
            name, i = f"{base}_{i}", i + 1
        rows[name] = factory
    if with_pid:
        rows["pid_expert"] = PID_EXPERT
    if with_demonstrator:
        rows["demonstrator"] = DEMONSTRATOR
    return rows


def _fly_job(rows: dict, cfg: SuiteConfig, progress, job: tuple[str, str, int]) -> Episode:
    """One flight: (suite mission, row, episode k). Module level: it runs in worker processes."""
    from train.evaluate import fly_controller_episode, fly_demonstrator_episode

    mission, row, k = job
    ecfg = cfg.eval_config(SUITE_BY_NAME[mission])
    what, seed = rows[row], cfg.seed + k
    if isinstance(what, str) and what == DEMONSTRATOR:
        ep = fly_demonstrator_episode(ecfg, seed)
    else:
        ep = fly_controller_episode(what, ecfg, seed)
    if k >= cfg.plot_episodes:
        ep.log = None  # only plotted flights bring their log back across the process boundary
    if progress is not None:
        state = "CRASH" if ep.crashed else ("ok" if ep.success else "FAIL")
        progress(f"{mission} {row} {k + 1}/{cfg.episodes} seed {seed}: {state} rmse {ep.rmse_3d_cm:.1f} cm "
                 f"max {ep.max_error_3d_cm:.1f} cm fallbacks {ep.fallbacks}")
    return ep


def fly_suite(rows: dict, cfg: SuiteConfig | None = None, progress: Callable[[str], None] | None = None) -> "SuiteReport":
    """Fly every selected mission with every row, cfg.episodes each (see the module doc)."""
    from sim.parallel import process_map

    cfg = cfg or SuiteConfig()
    if not rows:
        raise ValueError("fly_suite needs at least one row (a controller factory, None for the PID expert, "
                         "or DEMONSTRATOR)")
    missions = cfg.selected()
    # every flight of the suite in one map: the longest missions do not leave cores idle
    jobs = [(m.name, row, k) for m in missions for row in rows for k in range(cfg.episodes)]
    flown = process_map(partial(_fly_job, rows, cfg, progress), jobs, cfg.workers)
    episodes: dict[str, dict[str, list[Episode]]] = {m.name: {row: [] for row in rows} for m in missions}
    for (mission, row, _), ep in zip(jobs, flown):
        episodes[mission][row].append(ep)
    return SuiteReport(cfg, missions, {row: row_label(what) for row, what in rows.items()}, episodes)


@dataclass
class SuiteReport:
    """What fly_suite flew. episodes[mission][row]: the Episodes (seed order); rows: row name
    -> what it is, in words."""

    config: SuiteConfig
    missions: tuple[SuiteMission, ...]
    rows: dict[str, str]
    episodes: dict[str, dict[str, list[Episode]]] = field(repr=False)

    def summary(self) -> dict[str, dict[str, dict]]:
        """{mission: {row: train.evaluate.summarize(...)}}."""
        return {m: {row: summarize(eps) for row, eps in by_row.items()} for m, by_row in self.episodes.items()}

    def overall(self) -> dict[str, dict]:
        """Per row, over every mission and episode: success and crash rates, fallback events,
        and the missions it succeeded in every episode of."""
        out = {}
        for row in self.rows:
            eps = [e for by_row in self.episodes.values() for e in by_row[row]]
            out[row] = {"episodes": len(eps), "success_rate": sum(e.success for e in eps) / len(eps),
                        "crash_rate": sum(e.crashed for e in eps) / len(eps),
                        "fallback_events": int(sum(e.fallbacks for e in eps)),
                        "missions_all_successful": [m for m, by_row in self.episodes.items()
                                                    if all(e.success for e in by_row[row])]}  # fmt: skip
        return out

    def bound_m(self, m: SuiteMission) -> float:
        return self.config.bound_m if self.config.bound_m is not None else m.bound_m

    def table(self) -> str:
        """Markdown: one line per mission and row, then the overall figures per row."""
        c, summary = self.config, self.summary()
        lines = [f"# Mission suite: {len(self.missions)} missions x {len(self.rows)} rows, {c.episodes} episodes "
                 f"each (seeds {c.seed}..{c.seed + c.episodes - 1}, randomized start/battery/turbulence), "
                 f"profile {c.profile}", "",
                 "| mission | row | episodes | success | crash | fallbacks | RMSE 3-D cm | max 3-D cm |",
                 "|---|---|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
        for m in self.missions:
            for row, r in summary[m.name].items():
                lines.append(f"| {m.name} | {row} | {r['episodes']} | {_fmt(r['success_rate'])} | "
                             f"{_fmt(r['crash_rate'])} | {r['fallback_events']} | {_fmt(r['rmse_3d_cm'])} | "
                             f"{_fmt(r['max_error_3d_cm'])} |")
        lines += ["", "| row | episodes | success | crash | fallbacks | missions with every episode successful |",
                  "|---|---:|---:|---:|---:|---|"]
        for row, o in self.overall().items():
            lines.append(f"| {row} | {o['episodes']} | {_fmt(o['success_rate'])} | {_fmt(o['crash_rate'])} | "
                         f"{o['fallback_events']} | {', '.join(o['missions_all_successful']) or '-'} |")
        lines += ["", "Rows: " + "; ".join(f"`{row}`: {what}" for row, what in self.rows.items()) + ".", "",
                  "Success: no crash, the 3-D error (truth) below the mission's bound throughout, no fallback; "
                  f"errors from {c.skip_s} s after the take-over (the demonstrator: after the start). RMSE and "
                  "max: the 3-D position error against the true pose, over the episodes that have a window.", "",
                  "| mission | planner mission | s per episode | bound cm | gusts | why |", "|---|---|---:|---:|---|---|"]
        for m in self.missions:
            ecfg = c.eval_config(m)
            dur = "default" if ecfg.duration_s is None else f"{ecfg.duration_s:g}"
            g = "-" if m.gusts is None else (f"{m.gusts.speed_m_s:g} m/s, {m.gusts.duration_s:g} s, "
                                             f"{m.gusts.rate_hz:g}/s")
            lines.append(f"| {m.name} | {m.mission} | {dur} | {100 * self.bound_m(m):.0f} | {g} | {m.why} |")
        return "\n".join(lines) + "\n"

    def to_json(self, per_episode: bool = True) -> dict:
        """A plain dict: config, missions, rows, results[mission][row], overall[row] and (with
        per_episode) every episode's figures."""
        d = {"config": asdict(self.config), "missions": [asdict(m) for m in self.missions], "rows": dict(self.rows),
             "results": self.summary(), "overall": self.overall()}  # fmt: skip
        if per_episode:
            d["per_episode"] = {m: {row: [_ep_dict(e) for e in eps] for row, eps in by_row.items()}
                                for m, by_row in self.episodes.items()}  # fmt: skip
        return json.loads(json.dumps(d, default=_json_default))

    def write(self, out_dir: str | Path) -> list[Path]:
        """report.json, report.md, suite.png (success and RMSE per mission and row) and, per
        mission, <mission>/episode_K.png (trajectories against the setpoint, errors). Returns
        the plot paths."""
        from train.evaluate import plot_episodes

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        plots = [self.plot_bars(out / "suite.png")]
        for m in self.missions:
            if self.config.plot_episodes:
                (out / m.name).mkdir(exist_ok=True)
                plots += plot_episodes(self.episodes[m.name], out / m.name, self.config.plot_episodes)
        d = self.to_json()
        d["plots"] = [str(p) for p in plots]
        (out / "report.json").write_text(json.dumps(d, indent=1))
        (out / "report.md").write_text(self.table() + "\n" + "\n".join(f"![{p.parent.name}/{p.name}]"
                                                                   f"({p.relative_to(out)})" for p in plots) + "\n")
        return plots

    def plot_bars(self, path: Path) -> Path:
        """Success rate and 3-D RMSE, grouped by mission, one bar per row."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import numpy as np

        summary = self.summary()
        names = [m.name for m in self.missions]
        rows = list(self.rows)
        x = np.arange(len(names))
        w = 0.8 / max(1, len(rows))
        path.parent.mkdir(parents=True, exist_ok=True)
        fig, (a_s, a_r) = plt.subplots(2, 1, figsize=(max(8, 1.6 * len(names)), 8), sharex=True)
        for i, row in enumerate(rows):
            succ = [summary[n][row]["success_rate"] for n in names]
            rmse = [summary[n][row]["rmse_3d_cm"] for n in names]
            rmse = [v if math.isfinite(v) else 0.0 for v in rmse]
            a_s.bar(x + (i - (len(rows) - 1) / 2) * w, succ, w, label=row)
            a_r.bar(x + (i - (len(rows) - 1) / 2) * w, rmse, w, label=row)
        a_s.set(ylabel="success rate", ylim=(0, 1.05), title=f"mission suite, {self.config.episodes} episodes per bar, "
                f"profile {self.config.profile}")
        a_r.set(ylabel="RMSE 3-D cm (truth)")
        a_r.set_xticks(x, names, rotation=20)
        a_s.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(path, dpi=100)
        plt.close(fig)
        return path
