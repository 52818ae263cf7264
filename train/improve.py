"""`cyberpilot improve`: learn from the pilot's takeovers (HG-DAgger, Kelly et al. 2019), or
from a privileged expert's labels on the states the policy visits (DAgger, Ross et al. 2011).

    report = improve(ImproveConfig(rounds=3), out="runs/improve", policy="runs/suite-clone/policy",
                     base="runs/suite-clone/dataset")

Round r = 1..N:
1. fly: the current policy (ONNX, under its guard: deploy.cyber_pilot with
   shadow_when_not_flying, so its would-be sticks are recorded while the human flies too)
   flies `flights` missions, the suite's (cfg.missions) in turn or, with schedule="by_rate",
   where its paired rate is highest (flight_schedule), with the synthetic supervisor
   on channel 8 (sim.supervisor: hands over once the drone is steady, the mission starting at
   that hand-over in hover as in the evaluation; takes over by its rule after a reaction delay,
   hands back once recovered), each an MCAP file in round_r/recordings/; or, from real
   flights, the MCAP files given for the round;
2. convert: train.convert with the intervention features -> round_r/dataset;
3. aggregate: the base demonstrations (given the intervention columns once, data/base) and
   every round's dataset so far, merged by lerobot's own tools (train.aggregate) -> round_r/aggregate;
4. retrain from scratch on the aggregate with per-frame weights (the rule below), keeping
   every `keep_every`-th epoch, and pick the checkpoint by flying the suite's missions on
   held-out seeds (train.select) -> round_r/policy;
5. evaluate the pick on the mission suite (evaluate_policy: train.suite.fly_suite, every
   mission of cfg.missions, the same seeds every round; round 0 also flies the PID expert and
   the demonstrator on them, the goals' yardsticks) and export it as the next round's ONNX;
6. probe: the pick flies cfg.probe_flights held-out supervised flights, the same seeds for
   every round's policy, round 0's too (probe_interventions -> round_r/probe/): the paired
   intervention rate, which the goal "the rate falls from round to round" is checked on; the
   PID expert flies them once too (probe_pid_expert/, report "probe_floor"): the rate the
   supervisor draws from a perfect policy.

Weights (labels="human", HG-DAgger): a frame the cyber pilot flew weighs 0 (its action is
the policy's own, no label); a frame of an intervention (complementary_info.is_intervention)
weighs `intervention_weight`; every other frame the human flew (the demonstrations, the
stretch before the first hand-over) weighs `human_weight`.
Labels="expert" (DAgger): the action of every frame becomes the sim's PID expert's on the
true pose (complementary_info.expert_action, train.relabel) and weighs 1 where it is known
and the frame is a state the policy visited (or a demonstration's), 0 elsewhere: the human's
frames of a supervised flight (its interventions, the hover before the hand-over) weigh 0; the base is DART demonstrations of the same expert (sim.human.NoisyExpert,
recorded here when no base is given).

Per round and suite mission, and overall (report.json, report.md, rounds.png): the policy's
success, crash rate, fallbacks, RMSE and max error after the round's retraining; the
intervention rate (share of the supervised time the human flew, after the first hand-over)
and the human's minutes of flying in that round's flights. Round 0 is the starting policy.
report.md ends with the issue's goals checked on the last round (goals()).
"""

from __future__ import annotations

import itertools
import json
import math
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from pathlib import Path

import numpy as np

from sim.supervisor import SupervisorConfig
from train.errors import TrainError
from train.relabel import ExpertLabelConfig
from train.report_json import jsonable
from train.select import SelectConfig
from train.trainer import TrainConfig

LABELS = ("human", "expert")
SCHEDULES = ("turns", "by_rate")
REFERENCE_ROWS = ("pid_expert", "demonstrator")


class ImproveError(TrainError, ValueError):
    """The intervention loop cannot run (a missing base, a policy that does not load, ...)."""


@dataclass(frozen=True)
class ImproveConfig:
    rounds: int = 3
    # supervised flights per round; flight k flies missions[k mod len(missions)]
    flights: int = 6
    # suite missions (sim.suite.SUITE names) flown and evaluated (empty: all six)
    missions: tuple[str, ...] = ()
    # flight k of round r flies seed + 1000 * r + k (the evaluation flies eval_seed.., selection its own)
    seed: int = 20_000
    # the supervisor's flying skill (sim.human.SyntheticHuman)
    skill: float = 0.7
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    # "human": HG-DAgger on the supervisor's interventions; "expert": DAgger with the sim's PID labels
    labels: str = "human"
    # labels="expert": what the expert's integrators are on the policy's frames (train.relabel):
    # the twin's (the only rule whose rounds met the 1.2x-PID RMSE goal, README #16)
    expert_labels: ExpertLabelConfig = field(default_factory=lambda: ExpertLabelConfig(integrals="twin"))
    # integer weights (times a frame counts per epoch): the module doc's rule
    intervention_weight: int = 3
    human_weight: int = 1
    train: TrainConfig = field(default_factory=lambda: TrainConfig(keep_every=10))
    # checkpoint choice by flying the suite's missions (None: the lowest validation loss)
    select: SelectConfig | None = field(default_factory=SelectConfig)
    # evaluation of each round's policy on the suite: episodes per mission from eval_seed
    eval_episodes: int = 20
    eval_seed: int = 10_000
    # rows flown beside round 0's policy on the same seeds: the goals' yardsticks (GOAL_RMSE)
    references: tuple[str, ...] = ("pid_expert", "demonstrator")
    # the sim's realism profile of the flights and the evaluation (sim.realism)
    profile: str = "paper"
    # s of sim time per flight and evaluation episode (None: each suite mission's own)
    duration_s: float | None = None
    # DART demonstrations recorded when labels="expert" and no base dataset is given
    dart_demos: int = 10
    # processes flying side by side (None: one per core)
    workers: int | None = 1
    # held-out supervised flights that every round's policy (round 0's too) flies on the same
    # seeds, probe_seed + k, the missions in turn: the intervention rate measured paired, not
    # trained on (0: none; the rate is then the collection flights', of the round before's policy)
    probe_flights: int = 24
    probe_seed: int = 30_000
    # which mission each supervised flight flies: "turns" (flight k: missions[k mod n]) or
    # "by_rate" (flight_schedule: one flight per mission, the rest where the flying policy's
    # paired rate per mission is highest; needs probe_flights > 0, else turns). by_rate: from the
    # pure-cloning start its rounds met the goals after round 2, turns' did not (README #16)
    schedule: str = "by_rate"

    def __post_init__(self) -> None:
        from sim.suite import suite_missions

        object.__setattr__(self, "missions", tuple(self.missions))
        object.__setattr__(self, "references", tuple(self.references))
        suite_missions(self.missions)  # names checked here, not after the first round
        bad = [r for r in self.references if r not in REFERENCE_ROWS]
        if bad:
            raise ValueError(f"ImproveConfig.references: no row {', '.join(map(repr, bad))}; the rows are "
                             f"{', '.join(REFERENCE_ROWS)}")
        for name in ("rounds", "flights", "eval_episodes", "dart_demos"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"ImproveConfig.{name} must be an integer >= 1, got {v!r}")
        if not (isinstance(self.probe_flights, int) and self.probe_flights >= 0):
            raise ValueError(f"ImproveConfig.probe_flights must be an integer >= 0, got {self.probe_flights!r}")
        for name in ("intervention_weight", "human_weight"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 0):
                raise ValueError(f"ImproveConfig.{name} must be an integer >= 0, got {v!r}")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"ImproveConfig.schedule must be one of {SCHEDULES}, got {self.schedule!r}")
        if self.labels not in LABELS:
            raise ValueError(f"ImproveConfig.labels must be one of {LABELS}, got {self.labels!r}")
        if not 0.0 <= self.skill <= 1.0:
            raise ValueError(f"ImproveConfig.skill must be in [0, 1], got {self.skill!r}")

    def mission_names(self) -> tuple[str, ...]:
        """The suite missions flown and evaluated, in the suite's order."""
        from sim.suite import suite_missions

        return tuple(m.name for m in suite_missions(self.missions))

    def suite(self, episodes: int, seed: int):
        """The train.suite.SuiteConfig the rounds' evaluations (and the selection) fly."""
        from train.suite import SuiteConfig

        return SuiteConfig(missions=self.mission_names(), episodes=episodes, seed=seed, profile=self.profile,
                           duration_s=self.duration_s, plot_episodes=0,
                           workers=self.workers)


def _say(msg: str) -> None:
    print(f"improve: {msg}", file=sys.stderr, flush=True)


# --- flying -----------------------------------------------------------------------------------


def mission_setup(mission: str, cfg: ImproveConfig) -> tuple[str, object, float | None]:
    """(planner mission name, sim.simulator.SimConfig, s of sim time or None) of `mission`: a
    suite mission (sim.suite: its planner mission, gusts and sim time) or any planner mission
    (still air, the stack's default length), under cfg.profile; cfg.duration_s overrides."""
    from sim.realism import apply_profile
    from sim.simulator import SimConfig
    from sim.suite import SUITE_BY_NAME

    sm = SUITE_BY_NAME.get(mission)
    sim = apply_profile(SimConfig(), cfg.profile)
    if sm is None:
        return mission, sim, cfg.duration_s
    return sm.mission, (sim if sm.gusts is None else sm.gusts.apply(sim)), cfg.duration_s or sm.duration_s


def supervised_stack_config(mission: str, seed: int, cfg: ImproveConfig, sup, aux: dict):
    """The sim.stack.StackConfig of one supervised flight (mission_setup's mission), started at
    the supervisor's first hand-over (sim.supervisor.MissionAtHandover), the planner running
    from the first pose; the flight is as long as the mission's evaluation plus the longest
    wait for that hand-over (SupervisorConfig.engage_by_s)."""
    from pilot.highlevel.planner.mission_config import mission_by_name
    from sim.stack import SimStack, StackConfig
    from sim.supervisor import MissionAtHandover

    planner, sim, duration = mission_setup(mission, cfg)
    sc = sup.config
    if duration is None:
        duration = SimStack.default_duration_for(StackConfig(mission=planner, engage_at_s=sc.engage_at_s))
    if cfg.duration_s is None and sc.engage_by_s is not None:
        duration += sc.engage_by_s - sc.engage_at_s  # the mission starts up to that much later
    return StackConfig(mission=MissionAtHandover(mission_by_name(planner), sup), seed=seed, randomize=True,
                       engage_at_s=sc.engage_at_s, plan_from_start=True, duration_s=duration, sim=sim,
                       aux_channels_us=aux)


def fly_supervised(out: str | Path, model: str | Path, mission: str, seed: int, cfg: ImproveConfig,
                   expert_labels: bool = False, metadata: dict | None = None) -> dict:
    """One mission (a suite mission or a planner mission: supervised_stack_config) flown by
    the ONNX policy at `model` (None: the PID expert in its seat, a perfect policy) under its
    guard, the synthetic supervisor on channel 8, recorded to `out` (MCAP: the RC frames, the
    shared variables, the policy's would-be sticks on /policy/shadow, the guard's events, the
    supervisor's on /intervention/events and, with expert_labels, the PID expert's on
    /expert/sticks). Returns the flight's summary (the supervisor's figures, crash, sim s)."""
    from deploy.cyber_pilot import CyberPilotConfig, build_cyber_pilot
    from deploy.watchdog import InferenceTiming
    from pilot.highlevel.control import CascadePid
    from pilot.highlevel.shared import high_level_state
    from pilot.recorder import Recorder
    from sim.human import SyntheticHuman, human_model_for
    from sim.stack import SimStack, StackConfig
    from sim.supervisor import Supervisor
    from train.relabel import ExpertLabelTask

    sup_cfg = cfg.supervisor
    cp_cfg = CyberPilotConfig(inference=InferenceTiming(clock="modelled"), shadow_when_not_flying=True)
    base = StackConfig()
    aux = {cp_cfg.aux_channel: base.switch.switch_us(True)} if cp_cfg.aux_channel else {}  # the policy selected
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    # the pilot practised on cfg.profile's drone, as the demonstrations' (sim.human.human_model_for)
    sup = Supervisor(SyntheticHuman(cfg.skill, human_model_for(cfg.profile)), sup_cfg)
    scfg = supervised_stack_config(mission, seed, cfg, sup, aux)
    fcc = scfg.sim.flight_controller
    meta = {"source": "sim", "mission": mission, "seed": seed, "pilot": "Supervisor(SyntheticHuman)", "skill": cfg.skill,
            "controller": "pid" if model is None else "policy", "policy": str(model), "channel_map": fcc.channel_map.name,
            "arm_channel": fcc.arm_channel + 1, "engage_channel": scfg.switch.engage_channel, "camera": None,
            "task": f"fly the {mission} mission", "profile": cfg.profile, "supervisor": asdict(sup_cfg),
            "mission_starts": "at the first hand-over", "expert_labels": expert_labels,
            "label_rule": asdict(cfg.expert_labels) if expert_labels else None,
            **(metadata or {})}  # fmt: skip
    with Recorder(out, meta, clock="sim") as rec:
        state = high_level_state()
        sup.on_event = lambda e: rec.write("/intervention/events", e.t, {"kind": e.kind, "reason": e.reason,
                                                                          "noticed_t": e.noticed_t})

        def on_event(e):
            rec.write("/guard/events", e.t, {"from": e.from_, "to": e.to, "reason": e.reason})

        def on_shadow(s):
            rec.write("/policy/shadow", s.t, {"flying": s.flying, "would_be": list(s.would_be),
                                              "actual": list(s.actual), "diff": list(s.diff), "infer_s": s.infer_s})

        cp = build_cyber_pilot(None if model is None else str(model), CascadePid(), state, cp_cfg, on_event=on_event,
                               on_shadow=on_shadow)
        if cp.error:
            raise ImproveError(f"the policy {model} does not load: {cp.error}")
        stack = SimStack(scfg, controller=cp.controller, human=sup, state=state)
        stack.hook = rec.relay_hook  # after arming (t < 0): the flight starts at t = 0
        labels = None
        try:
            for t in cp.tasks:
                stack.add_task(t)
            stack.add_task(rec.task(state, rate_hz=scfg.pose_hz))
            labels = ExpertLabelTask(stack, rec, config=cfg.expert_labels) if expert_labels else None
            if labels is not None:
                stack.add_task(labels)
            log = stack.run()
        finally:
            stack.close()
            if labels is not None:
                labels.close()
    return {"file": str(out), "mission": mission, "seed": seed, "sim_s": float(log.t[-1]) if len(log.t) else 0.0,
            "crashed": bool(log.crashed), "guard_events": len(cp.events), **sup.summary()}


def record_dart(out: str | Path, mission: str, seed: int, cfg: ImproveConfig) -> dict:
    """One DART demonstration of `mission` (mission_setup; sim.human.NoisyExpert flies, channel 8
    low) recorded with the
    expert's clean labels on /expert/sticks (train.relabel.ExpertLabelTask)."""
    from pilot.recorder import Recorder
    from sim.human import NoisyExpert
    from sim.stack import SimStack, StackConfig
    from train.relabel import ExpertLabelTask

    planner, sim, duration = mission_setup(mission, cfg)
    scfg = StackConfig(mission=planner, seed=seed, randomize=True, engage_at_s=None, plan_from_start=True,
                       duration_s=duration, sim=sim)
    fcc = scfg.sim.flight_controller
    meta = {"source": "sim", "mission": mission, "seed": seed, "pilot": "NoisyExpert", "controller": "pid",
            "channel_map": fcc.channel_map.name, "arm_channel": fcc.arm_channel + 1,
            "engage_channel": scfg.switch.engage_channel, "camera": None, "task": f"fly the {mission} mission",
            "profile": cfg.profile, "expert_labels": True}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with Recorder(out, meta, clock="sim") as rec:
        stack = SimStack(scfg, human=NoisyExpert())
        stack.hook = rec.relay_hook
        try:
            stack.add_task(rec.task(stack.state, rate_hz=scfg.pose_hz))
            # its clean twin flies, never handed over: the integrals rule does not apply
            stack.add_task(ExpertLabelTask(stack, rec, config=ExpertLabelConfig(integrals="own")))
            log = stack.run()
        finally:
            stack.close()
    return {"file": str(out), "seed": seed, "sim_s": float(log.t[-1]) if len(log.t) else 0.0,
            "crashed": bool(log.crashed)}


def _flight_mission(cfg: ImproveConfig, k: int) -> str:
    """Flight (or DART demonstration) k's suite mission: the missions in turn."""
    names = cfg.mission_names()
    return names[k % len(names)]


def flight_schedule(cfg: ImproveConfig, probe: dict | None) -> list[str]:
    """The mission of each of a round's cfg.flights supervised flights. "turns", or no paired
    rates: the missions in turn. "by_rate": one flight per mission (while flights last), the
    rest shared out in proportion to the flying policy's paired rate per mission (its probe's
    per_mission; largest remainders first, ties in the suite's order), so that the data goes
    where the takeovers are; with every rate 0, in turn."""
    names = cfg.mission_names()
    turns = [_flight_mission(cfg, k) for k in range(cfg.flights)]
    if cfg.schedule == "turns" or not probe:
        return turns
    rate = {m: float(probe["per_mission"].get(m, {}).get("intervention_rate", 0.0)) for m in names}
    base = min(1, cfg.flights // len(names))
    count = {m: base for m in names}
    left = cfg.flights - base * len(names)
    total = sum(rate.values())
    if total <= 0:
        return turns
    share = {m: left * rate[m] / total for m in names}
    for m in names:
        count[m] += int(math.floor(share[m]))
    rest = cfg.flights - sum(count.values())
    for m in sorted(names, key=lambda m: (-(share[m] - math.floor(share[m])), names.index(m)))[:rest]:
        count[m] += 1
    out: list[str] = []
    while len(out) < cfg.flights:  # interleaved, so a partial round still covers the missions
        for m in names:
            if count[m] > 0:
                out.append(m)
                count[m] -= 1
    return out


def _fly_one(model: str, folder: Path, cfg: ImproveConfig, r: int, plan: list[str], k: int) -> dict:
    seed, mission = cfg.seed + 1000 * r + k, plan[k]
    s = fly_supervised(folder / f"{k:03d}_{mission}.mcap", model, mission, seed, cfg,
                       expert_labels=cfg.labels == "expert", metadata={"round": r})
    engaged = s["events"][0]["t"] if s["events"] else math.nan
    _say(f"  round {r} flight {k + 1}/{cfg.flights} {mission} seed {seed}: handed over at {engaged:.1f} s, "
         f"{s['takeovers']} takeover(s), human {s['human_s']:.1f} s of {s['human_s'] + s['cyber_s']:.1f} s"
         f"{' CRASHED' if s['crashed'] else ''}")
    return s


def _probe_one(model: str | None, folder: Path, cfg: ImproveConfig, k: int) -> dict:
    seed, mission = cfg.probe_seed + k, _flight_mission(cfg, k)
    return fly_supervised(folder / f"{k:03d}_{mission}.mcap", model, mission, seed, cfg, metadata={"probe": True})


PROBE_FLIGHT_KEYS = ("mission", "seed", "crashed", "takeovers", "handbacks", "human_s", "cyber_s", "file")


def probe_interventions(model: str | Path | None, folder: Path, cfg: ImproveConfig) -> dict | None:
    """The intervention rate of one policy measured paired: cfg.probe_flights supervised flights
    (fly_supervised, recorded to `folder`, never trained on) on the same held-out seeds
    probe_seed + k and missions (in turn) for every round's policy, so that two rounds' rates
    differ by the policy alone. The collection flights cannot show that: round r's are flown by
    round r - 1's policy on seeds of their own, and 1-3 takeovers per mission decide them (README
    #16). model None: the PID expert in the seat, the floor the supervisor alone draws. Returns
    None when cfg.probe_flights is 0, else {intervention_rate (the human's share of
    the time after the first hand-over), human_minutes, takeovers, takeovers_per_cyber_min,
    crashes, per_mission (per_mission_flights), flights}."""
    from sim.parallel import process_map

    if cfg.probe_flights == 0:
        return None
    model = None if model is None else str(model)  # None: the PID expert in the seat (the supervisor's floor)
    flights = process_map(partial(_probe_one, model, Path(folder), cfg), list(range(cfg.probe_flights)),
                          cfg.workers)
    rate, human_minutes = _intervention_figures(Path(folder), flights)
    cyber = sum(f["cyber_s"] for f in flights)
    takeovers = sum(f["takeovers"] for f in flights)
    return {"seeds": [cfg.probe_seed, cfg.probe_seed + cfg.probe_flights - 1],
            "intervention_rate": rate, "human_minutes": human_minutes, "takeovers": takeovers,
            "takeovers_per_cyber_min": takeovers / (cyber / 60.0) if cyber > 0 else math.nan,
            "crashes": sum(int(f["crashed"]) for f in flights), "per_mission": per_mission_flights(flights),
            "flights": [{k: f[k] for k in PROBE_FLIGHT_KEYS} for f in flights]}


def _say_probe(r: int, probe: dict | None) -> None:
    if probe is not None:
        _say(f"round {r}: paired intervention rate {probe['intervention_rate']:.3f} ({probe['takeovers']} "
             f"takeover(s) in {len(probe['flights'])} held-out flights)")


# --- data ---------------------------------------------------------------------------------------


def _convert(recordings: list[Path], root: Path, **like_base) -> dict:
    """The recordings as a dataset with the intervention features, no video; like_base:
    robot_type=... and attitude=..., the base's (lerobot aggregates only datasets of one robot
    type and the same features; robot type None is one)."""
    from train.convert import ConvertConfig, convert

    cfg = ConvertConfig(video=False, interventions=True, **like_base)
    rep = convert([str(p) for p in recordings], root, cfg, repo_id=f"local/{root.name}", overwrite=True,
                  progress=lambda msg: None)
    return {"episodes": rep.episodes, "frames": rep.frames, "frames_by_source": rep.frames_by_source,
            "takeovers": rep.takeovers, "warnings": rep.warnings[:5]}


def frame_weights(cols: dict, cfg: ImproveConfig) -> np.ndarray:
    """The module doc's rule, per frame: cols holds control_source, is_intervention and
    expert_action_known (train.features names), and for labels="expert" episode_index."""
    from train.features import CONTROL_SOURCES, EXPERT_ACTION_KNOWN, INTERVENTION

    if cfg.labels == "expert":
        known = cols[EXPERT_ACTION_KNOWN].reshape(-1) > 0.5
        # a supervised flight's human frames are no DAgger labels: while the human flies the
        # expert runs open loop (train.relabel seeds the labels' integrators at the hand-over)
        # (with the earlier labels, re-seeded from what flew, they were mostly the human's own
        # sticks: retrained on round 1 of a DAgger run with them, circle_1 and figure_eight_0.5
        # flew 0.00 success; on the same aggregate without them 0.33-0.67 and 1.00)
        src, ep = cols["control_source"].reshape(-1), cols["episode_index"].reshape(-1)
        human = src == CONTROL_SOURCES.index("human")
        flown_by_policy = np.isin(ep, np.unique(ep[~human]))  # episodes with a cyber frame
        return (known & ~(human & flown_by_policy)).astype(np.float64)
    human = cols["control_source"].reshape(-1) == CONTROL_SOURCES.index("human")
    inter = cols[INTERVENTION].reshape(-1) > 0.5
    return np.where(human & inter, cfg.intervention_weight, np.where(human, cfg.human_weight, 0)).astype(np.float64)


def training_data(root: Path, cfg: ImproveConfig):
    """(PolicyData, row weights) of an aggregate: relabelled by the expert for labels="expert"."""
    from train.aggregate import read_columns
    from train.data import load_dataset
    from train.features import EXPERT_ACTION, EXPERT_ACTION_KNOWN, INTERVENTION
    from train.relabel import relabel

    data = load_dataset(root)
    cols = read_columns(root, ["control_source", "episode_index", INTERVENTION, EXPERT_ACTION, EXPERT_ACTION_KNOWN])
    w = frame_weights(cols, cfg)
    if cfg.labels == "expert":
        data, _ = relabel(data, cols[EXPERT_ACTION], cols[EXPERT_ACTION_KNOWN])
    return data, w


# --- evaluation -----------------------------------------------------------------------------


EVAL_KEYS = ("episodes", "success_rate", "crash_rate", "fallback_events", "rmse_3d_cm", "max_error_3d_cm")


def _eval_row(row: dict) -> dict:
    return {k: row[k] for k in EVAL_KEYS}


EPISODE_KEYS = ("seed", "success", "crashed", "rmse_3d_cm", "max_error_3d_cm", "fallbacks")


def evaluate_policy(model: str | Path, cfg: ImproveConfig, references: tuple[str, ...] = (),
                    per_episode: bool = False) -> dict:
    """A round's policy (ONNX with its contract's trim, under its guard with the PID as
    fallback: as it flies on the drone) on the mission suite (train.suite.fly_suite): every
    mission of cfg.missions from cfg.eval_episodes randomized starts, seeds eval_seed.., the
    same seeds every round. references: rows of REFERENCE_ROWS (the PID expert, the
    demonstrator) flown on the same seeds too (the goals' yardsticks; round 0). Returns {"missions": {name: figures}, "overall":
    figures over every episode, "references": {row: {name: figures}}} (figures: EVAL_KEYS);
    per_episode adds "episodes": {row ("policy" and each reference): {name: [EPISODE_KEYS of
    each episode, seed order]}} (which seeds failed, and pooling with other seeds)."""
    from train.evaluate import make_policy_factory, summarize
    from train.suite import DEMONSTRATOR, PID_EXPERT, fly_suite

    factory, _ = make_policy_factory(model, trim=True, guarded=True)
    what = {"pid_expert": PID_EXPERT, "demonstrator": DEMONSTRATOR}
    rows = {"policy": factory, **{r: what[r] for r in references}}
    rep = fly_suite(rows, cfg.suite(cfg.eval_episodes, cfg.eval_seed))
    summ = rep.summary()
    out = {"missions": {m: _eval_row(summ[m]["policy"]) for m in summ},
           "overall": _eval_row(summarize([e for by_row in rep.episodes.values() for e in by_row["policy"]]))}
    out["references"] = {row: {m: _eval_row(summ[m][row]) for m in summ} for row in references}
    if per_episode:
        out["episodes"] = {row: {m: [{k: getattr(e, k) for k in EPISODE_KEYS} for e in by_row[row]]
                                 for m, by_row in rep.episodes.items()} for row in rows}
    return out


# --- the loop -------------------------------------------------------------------------------------


def _train_round(data, weights, folder: Path, cfg: ImproveConfig) -> tuple[Path, dict]:
    """Train on the round's aggregate; pick a checkpoint (by flying when cfg.select)."""
    from train.select import select_checkpoint
    from train.trainer import train

    res = train(data, folder, cfg.train, progress=False, row_weights=weights)
    info = {"epochs": len(res.epochs), "best_val_loss": res.best_val_loss, "wall_s": res.wall_s}
    if cfg.select is None:
        return res.checkpoint, {**info, "picked": str(res.checkpoint), "picked_name": "best",
                                "why": "lowest validation loss"}
    sel = select_checkpoint(folder, replace(cfg.select, missions=cfg.mission_names(), profile=cfg.profile,
                                            duration_s=cfg.duration_s, workers=cfg.workers))
    return Path(sel["picked"]), {**info, "picked": sel["picked"], "picked_name": sel["picked_name"], "why": sel["why"]}


def _human_minutes_of(root: Path) -> float:
    from train.aggregate import read_columns
    from train.data import load_dataset
    from train.features import CONTROL_SOURCES

    data = load_dataset(root)
    src = read_columns(root, ["control_source"])["control_source"].reshape(-1)
    return float(np.sum(src == CONTROL_SOURCES.index("human")) / data.fps / 60.0)


def improve(cfg: ImproveConfig, out: str | Path, policy: str | Path | None = None, base: str | Path | None = None,
            recordings: list[list[str]] | None = None, overwrite: bool = False,
            round0_from: str | Path | None = None) -> dict:
    """Run the loop (module doc) into the folder `out`. policy: the starting checkpoint folder
    or .onnx (None: trained here on the base); base: the demonstration dataset (None with
    labels="expert": DART demonstrations are recorded); recordings: per round, MCAP files of
    real supervised flights to use instead of flying the sim (a round without: flown);
    round0_from: an earlier run folder whose round-0 evaluation (and reference rows) to take
    instead of flying it again, when its starting ONNX is this one byte for byte and it was
    evaluated the same way (reused_round0)."""
    from sim.parallel import process_map
    from train.aggregate import aggregate, open_dataset, with_intervention_features
    from train.features import ATTITUDE_KEY
    from train.export import export_onnx

    out = Path(out)
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise ImproveError(f"{out} exists and is not empty; choose a new folder or pass overwrite")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    data_dir = out / "data"
    report: dict = {"config": jsonable(asdict(cfg)), "policy": str(policy) if policy else None,
                    "base": str(base) if base else None, "rounds": []}

    # the base: demonstrations with the intervention columns
    if base is None:
        if cfg.labels != "expert":
            raise ImproveError("labels='human' needs the base demonstrations (a LeRobot dataset)")
        _say(f"recording {cfg.dart_demos} DART demonstrations of the PID expert")
        fly = partial(_dart_one, data_dir / "dart_recordings", cfg)
        process_map(fly, list(range(cfg.dart_demos)), cfg.workers)
        _convert(sorted((data_dir / "dart_recordings").glob("*.mcap")), data_dir / "base")
    else:
        if not (Path(base) / "meta" / "info.json").is_file():
            raise ImproveError(f"{base}: not a LeRobot dataset (no meta/info.json)")
        with_intervention_features(base, data_dir / "base", expert=False)
    base_meta = open_dataset(data_dir / "base").meta
    robot_type = base_meta.robot_type
    attitude = ATTITUDE_KEY in base_meta.features  # a base made before the attitude was logged has none
    base_minutes = _human_minutes_of(data_dir / "base")
    report["base_human_minutes"] = base_minutes

    # round 0: the starting policy
    if policy is None:
        _say("training the starting policy on the base")
        d, w = training_data(data_dir / "base", cfg)
        ckpt, info0 = _train_round(d, w, out / "round_0" / "policy", cfg)
        policy = ckpt
    else:
        info0 = {"picked": str(policy), "picked_name": "given", "why": "given"}
    model = _as_onnx(Path(policy), out / "round_0" / "policy.onnx", export_onnx)
    if round0_from is not None:
        ev = reused_round0(Path(round0_from), model, cfg)
        report["round0_from"] = str(round0_from)
        _say(f"round 0: the evaluation of {round0_from} (the same policy, seeds and suite)")
    else:
        _say(f"round 0: evaluating {model} on the suite ({', '.join(cfg.mission_names())}), with "
             f"{', '.join(cfg.references) or 'no reference row'} on the same seeds")
        ev = evaluate_policy(model, cfg, references=cfg.references)
    report["references"] = ev.pop("references")
    probe = probe_interventions(model, out / "round_0" / "probe", cfg)
    # the PID expert in the seat on the same held-out flights: the rate the supervisor draws alone
    report["probe_floor"] = probe_interventions(None, out / "probe_pid_expert", cfg)
    if report["probe_floor"] is not None:
        _say(f"the PID expert on the held-out flights: rate {report['probe_floor']['intervention_rate']:.3f} "
             f"({report['probe_floor']['takeovers']} takeover(s)), the supervisor's floor")
    report["rounds"].append({"round": 0, "policy": str(model), "train": info0, "eval": ev, "flights": [],
                             "intervention_rate": math.nan, "human_minutes": 0.0, "human_minutes_total": 0.0,
                             "per_mission": {}, "probe": probe})
    _say_probe(0, probe)
    _say(f"round 0: success {ev['overall']['success_rate']:.2f}, RMSE {ev['overall']['rmse_3d_cm']:.2f} cm")
    _write(out, report)
    rounds_data = [data_dir / "base"]
    human_total = 0.0
    for r in range(1, cfg.rounds + 1):
        rd = out / f"round_{r}"
        clock = [time.monotonic()]
        stage_s: dict = {}

        def lap(name: str) -> None:  # wall s of each stage (load-dependent; the main job's budget)
            clock.append(time.monotonic())
            stage_s[name] = clock[-1] - clock[-2]

        given = recordings[r - 1] if recordings and r - 1 < len(recordings) and recordings[r - 1] else None
        if given is None:
            plan = flight_schedule(cfg, report["rounds"][-1].get("probe"))
            _say(f"round {r}: flying {cfg.flights} supervised flights with {model} ("
                 + ", ".join(f"{m} x{plan.count(m)}" for m in cfg.mission_names() if plan.count(m)) + ")")
            flights = process_map(partial(_fly_one, str(model), rd / "recordings", cfg, r, plan),
                                  list(range(cfg.flights)), cfg.workers)
            files = [Path(f["file"]) for f in flights]
        else:
            flights, files = [], [Path(p) for p in given]
        lap("fly")
        conv = _convert(files, rd / "dataset", robot_type=robot_type, attitude=attitude)
        rounds_data.append(rd / "dataset")
        aggregate(rounds_data, rd / "aggregate")
        d, w = training_data(rd / "aggregate", cfg)
        lap("convert_aggregate")
        rate, minutes = _intervention_figures(rd / "dataset", flights)
        human_frames_min = _human_minutes_of(rd / "dataset")  # interventions and the stretch before the hand-over
        human_total += minutes
        ckpt, info = _train_round(d, w, rd / "policy", cfg)
        model = export_onnx(ckpt, rd / "policy.onnx")
        lap("train_select_export")
        ev = evaluate_policy(model, cfg)
        lap("evaluate")
        probe = probe_interventions(model, rd / "probe", cfg)
        lap("probe")
        report["rounds"].append({"round": r, "policy": str(model), "flown_by": report["rounds"][-1]["policy"],
                                 "convert": conv, "train": info, "eval": ev, "flights": flights,
                                 "intervention_rate": rate, "human_minutes": minutes,
                                 "human_minutes_total": human_total,
                                 "added_human_fraction": human_total / base_minutes if base_minutes > 0 else math.nan,
                                 "human_frames_minutes": human_frames_min,
                                 "aggregate_frames": len(d), "weighted_frames": int(np.sum(w > 0)),
                                 "per_mission": per_mission_flights(flights), "stage_s": stage_s,
                                 "probe": probe})
        _say(f"round {r}: intervention rate {rate:.3f}, human {minutes:.2f} min; retrained: success "
             f"{ev['overall']['success_rate']:.2f}, RMSE {ev['overall']['rmse_3d_cm']:.2f} cm")
        _say_probe(r, probe)
        _write(out, report)
    _write(out, report)
    return report


def reused_round0(run: Path, model: Path, cfg: ImproveConfig) -> dict:
    """The round-0 evaluation (with its "references") of the earlier run folder `run`: the
    flights are deterministic, so it is what flying it again would give, when the starting
    ONNX is the same file byte for byte and the evaluation the same (missions, episodes,
    seeds, profile, sim time, reference rows). Anything else is an ImproveError naming it."""
    try:
        old = json.loads((run / "report.json").read_text())
        old_model = run / "round_0" / "policy.onnx"
        same_model = old_model.read_bytes() == Path(model).read_bytes()
    except (OSError, ValueError) as e:
        raise ImproveError(f"{run}: no earlier improve run to take round 0 from ({e})") from e
    c, r0 = old["config"], old["rounds"][0]
    want = {"missions": list(cfg.mission_names()), "eval_episodes": cfg.eval_episodes, "eval_seed": cfg.eval_seed,
            "profile": cfg.profile, "duration_s": cfg.duration_s, "references": sorted(cfg.references)}
    had = {"missions": list(r0["eval"]["missions"]), "eval_episodes": c["eval_episodes"], "eval_seed": c["eval_seed"],
           "profile": c["profile"], "duration_s": c["duration_s"], "references": sorted(old.get("references", {}))}
    differ = [f"{k} {had[k]!r} (wanted {want[k]!r})" for k in want if had[k] != want[k]]
    if not same_model:
        differ.insert(0, f"its starting policy {old_model} is another model")
    if differ:
        raise ImproveError(f"{run}: round 0 cannot be reused: " + "; ".join(differ))
    return {**r0["eval"], "references": old.get("references", {})}


def _dart_one(folder: Path, cfg: ImproveConfig, k: int) -> dict:
    seed, mission = cfg.seed + k, _flight_mission(cfg, k)
    s = record_dart(folder / f"{k:03d}_{mission}.mcap", mission, seed, cfg)
    _say(f"  DART demonstration {k + 1}/{cfg.dart_demos} {mission} seed {seed}{' CRASHED' if s['crashed'] else ''}")
    return s


def _as_onnx(policy: Path, out: Path, export_onnx) -> Path:
    if policy.suffix == ".onnx":
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(policy, out)
        return out
    return export_onnx(policy, out)


def per_mission_flights(flights: list[dict]) -> dict:
    """{mission: intervention rate, the human's minutes after the first hand-over, takeovers,
    flights, crashes} of a round's sim-flown supervised flights."""
    out: dict = {}
    for f in flights:
        o = out.setdefault(f["mission"], {"flights": 0, "takeovers": 0, "crashes": 0, "human_s": 0.0, "cyber_s": 0.0})
        o["flights"] += 1
        o["takeovers"] += f["takeovers"]
        o["crashes"] += int(f["crashed"])
        o["human_s"] += f["human_s"]
        o["cyber_s"] += f["cyber_s"]
    for o in out.values():
        total = o["human_s"] + o["cyber_s"]
        o["intervention_rate"] = o["human_s"] / total if total > 0 else 0.0
        o["human_minutes"] = o["human_s"] / 60.0
    return out


def _intervention_figures(root: Path, flights: list[dict]) -> tuple[float, float]:
    """(intervention rate, minutes the human flew) of a round's supervised flights: from the
    supervisor's own clock when the sim flew them, else from the converted frames (after the
    first hand-over: the frames from the first cyber frame on)."""
    if flights:
        human = sum(f["human_s"] for f in flights)
        total = human + sum(f["cyber_s"] for f in flights)
        return (human / total if total > 0 else 0.0), human / 60.0
    from train.aggregate import read_columns
    from train.data import load_dataset

    data = load_dataset(root)
    src = read_columns(root, ["control_source"])["control_source"].reshape(-1)
    human = total = 0
    for e in data.episodes:
        s = src[data.episode_index == e]
        cyber = np.flatnonzero(s != 0)
        if cyber.size:
            after = s[cyber[0]:]
            human += int(np.sum(after == 0))
            total += after.size
    return (human / total if total else 0.0), human / data.fps / 60.0


def _write(out: Path, report: dict) -> None:
    (out / "report.json").write_text(json.dumps(jsonable(report), indent=1, default=str))
    (out / "report.md").write_text(markdown(report))
    plot_rounds(report, out / "rounds.png")


def _f(v, nd: int = 2) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


# the goals after the rounds: success on every mission, and RMSE against a reference row
GOAL_SUCCESS = 0.95
GOAL_RMSE = {"human": ("demonstrator", 0.8), "expert": ("pid_expert", 1.2)}


def goals(report: dict) -> dict:
    """{mission: {success, rmse_3d_cm, reference row, its RMSE, the ratio, met}} of the last
    round's policy against the issue's goals (GOAL_SUCCESS; GOAL_RMSE by labels), plus
    "intervention_rate_falling": each round's rate below the one before."""
    c, last = report["config"], report["rounds"][-1]
    ref_row, factor = GOAL_RMSE[c["labels"]]
    refs = report.get("references", {}).get(ref_row, {})
    out: dict = {"rule": f"success >= {GOAL_SUCCESS:g} and RMSE <= {factor:g} x the {ref_row}'s, every mission",
                 "missions": {}}
    for m, e in last["eval"]["missions"].items():
        ref = refs.get(m, {}).get("rmse_3d_cm", math.nan)
        ratio = e["rmse_3d_cm"] / ref if ref and math.isfinite(ref) and math.isfinite(e["rmse_3d_cm"]) else math.nan
        out["missions"][m] = {"success_rate": e["success_rate"], "rmse_3d_cm": e["rmse_3d_cm"], "reference": ref_row,
                              "reference_rmse_3d_cm": ref, "rmse_ratio": ratio,
                              "met": bool(e["success_rate"] >= GOAL_SUCCESS and ratio <= factor)}
    probes = [r.get("probe") for r in report["rounds"]]
    if all(probes):  # paired: every round's policy (round 0's too) on the same held-out flights
        rates, out["intervention_rates_of"] = [p["intervention_rate"] for p in probes], "probe"
    else:  # the collection flights: round r's are round r - 1's policy's, on seeds of their own
        rates, out["intervention_rates_of"] = [r["intervention_rate"] for r in report["rounds"][1:]], "flights"
    out["intervention_rates"] = rates
    out["intervention_rate_falling"] = bool(len(rates) >= 2 and all(b < a for a, b in itertools.pairwise(rates)))
    return out


def markdown(report: dict) -> str:
    c = report["config"]
    if c["labels"] == "human":
        base = (f"Base: `{report['base']}` ({_f(report.get('base_human_minutes'))} min of human flying); start: "
                f"`{report['policy']}`. Weights: intervention frames x{c['intervention_weight']}, the human's other "
                f"frames x{c['human_weight']}, the cyber pilot's own frames x0.")
    else:
        base = (f"Base: `{report['base'] or 'DART demonstrations'}`; every frame labelled by the PID expert on the "
                "true pose (DAgger).")
    missions = list(report["rounds"][0]["eval"]["missions"])
    title = (f"# Intervention rounds ({c['labels']} labels) on the suite: {c['flights']} supervised flights per "
             f"round over {', '.join(missions)}; evaluation {c['eval_episodes']} seeds per mission from "
             f"{c['eval_seed']}, profile {c['profile']}")
    head = ("| round | mission | success | crash | fallbacks | RMSE 3-D cm | max 3-D cm | paired rate (takeovers) | "
            "collection rate | human min (after hand-over) | added human min (total) | added / base | "
            "checkpoint picked |")
    lines = [title, "", base, "", head, "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]

    def paired(p: dict | None) -> str:
        return "-" if not p else f"{_f(p['intervention_rate'], 3)} ({p['takeovers']})"

    for r in report["rounds"]:
        e, t, pm, probe = r["eval"], r["train"], r.get("per_mission", {}), r.get("probe")
        for m in missions:
            x, f = e["missions"][m], pm.get(m, {})
            lines.append(f"| {r['round']} | {m} | {_f(x['success_rate'])} | {_f(x['crash_rate'])} | "
                         f"{x['fallback_events']} | {_f(x['rmse_3d_cm'])} | {_f(x['max_error_3d_cm'])} | "
                         f"{paired((probe or {}).get('per_mission', {}).get(m))} | "
                         f"{_f(f.get('intervention_rate'), 3)} | {_f(f.get('human_minutes'))} | | | |")
        o = e["overall"]
        lines.append(f"| {r['round']} | **overall** | {_f(o['success_rate'])} | {_f(o['crash_rate'])} | "
                     f"{o['fallback_events']} | {_f(o['rmse_3d_cm'])} | {_f(o['max_error_3d_cm'])} | {paired(probe)} | "
                     f"{_f(r['intervention_rate'], 3)} | {_f(r['human_minutes'])} | {_f(r['human_minutes_total'])} | "
                     f"{_f(r.get('added_human_fraction'), 3)} | {t.get('picked_name', t.get('why', '-'))} |")
    refs = report.get("references", {})
    if refs:
        lines += ["", "References on the same seeds (round 0's evaluation):", "",
                  "| mission | " + " | ".join(f"{r} success | {r} RMSE 3-D cm | {r} max 3-D cm" for r in refs) + " |",
                  "|---|" + "---:|---:|---:|" * len(refs)]
        for m in missions:
            lines.append(f"| {m} | " + " | ".join(f"{_f(x[m]['success_rate'])} | {_f(x[m]['rmse_3d_cm'])} | "
                                                  f"{_f(x[m]['max_error_3d_cm'])}" for x in refs.values()) + " |")
        g = goals(report)
        lines += ["", f"Goals after round {report['rounds'][-1]['round']} ({g['rule']}):", "",
                  "| mission | success | RMSE 3-D cm | reference RMSE cm | ratio | met |", "|---|---:|---:|---:|---:|---|"]
        for m, x in g["missions"].items():
            lines.append(f"| {m} | {_f(x['success_rate'])} | {_f(x['rmse_3d_cm'])} | "
                         f"{_f(x['reference_rmse_3d_cm'])} | {_f(x['rmse_ratio'])} | {'yes' if x['met'] else 'no'} |")
        which = ("the paired rate, rounds 0 on" if g["intervention_rates_of"] == "probe" else
                 "the collection rate, rounds 1 on")
        floor = report.get("probe_floor")
        lines += ["", f"Intervention rate by round ({which}): " + ", ".join(_f(v, 3) for v in g["intervention_rates"])
                  + f" ({'falling' if g['intervention_rate_falling'] else 'not falling'})" +
                  (f"; the PID expert in the seat on the same held-out flights: {_f(floor['intervention_rate'], 3)} "
                   f"({floor['takeovers']} takeover(s)), the supervisor's floor." if floor else ".")]
    probe0 = report["rounds"][0].get("probe")
    note = ("Intervention rate: the share of the supervised time after the first hand-over in which the human flew. "
            "The paired rate is round r's own policy's on held-out supervised flights, the same seeds every round"
            + (f" ({len(probe0['flights'])} flights, seeds {probe0['seeds'][0]}-{probe0['seeds'][1]}; not trained on, "
               "not counted as added human flying)" if probe0 else "") +
            "; the collection rate is that of round r's training flights, flown by round r - 1's policy. Success and "
            "RMSE are of the policy retrained after round r's flights, on the same suite seeds every round. Each "
            "flight's mission starts at its first hand-over, in hover (sim.supervisor). Human minutes: flown after "
            "the first hand-over.")
    lines += ["", note, ""]
    timed = [r for r in report["rounds"] if r.get("stage_s")]
    if timed:
        lines += ["Wall s per round's stage (on this machine, under its load): " + "; ".join(
            f"round {r['round']}: " + ", ".join(f"{k} {v:.0f}" for k, v in r["stage_s"].items()) for r in timed), ""]
    return "\n".join(lines)


def plot_rounds(report: dict, path: Path) -> Path:
    """Per round: success and RMSE per mission (and overall), the intervention rate per mission
    (and overall, of the collection flights and, paired, of the held-out ones), the human's
    added minutes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rs = report["rounds"]
    x = [r["round"] for r in rs]
    missions = list(rs[0]["eval"]["missions"])
    nan = lambda v: math.nan if v is None else v
    fig, ax = plt.subplots(1, 4, figsize=(17, 4))
    for m in missions:
        ax[0].plot(x, [r["eval"]["missions"][m]["success_rate"] for r in rs], "o-", label=m)
        ax[1].plot(x, [r["eval"]["missions"][m]["rmse_3d_cm"] for r in rs], "o-", label=m)
        ax[2].plot(x, [nan(r.get("per_mission", {}).get(m, {}).get("intervention_rate")) for r in rs], "o-", label=m)
    ax[0].plot(x, [r["eval"]["overall"]["success_rate"] for r in rs], "ks--", label="overall")
    ax[1].plot(x, [r["eval"]["overall"]["rmse_3d_cm"] for r in rs], "ks--", label="overall")
    ax[2].plot(x, [nan(r["intervention_rate"]) for r in rs], "ks--", label="overall (collection)")
    if all(r.get("probe") for r in rs):
        ax[2].plot(x, [r["probe"]["intervention_rate"] for r in rs], "r^-", lw=2, label="overall (paired, held out)")
        ax[2].legend(fontsize=7)
    ax[3].plot(x, [r["human_minutes_total"] for r in rs], "ko-")
    for a, (name, unit) in zip(ax, [("success", "fraction"), ("RMSE 3-D", "cm"), ("intervention rate", "fraction"),
                                    ("human flying (added)", "min")]):
        a.set(title=name, xlabel="round", ylabel=unit)
        a.set_xticks(x)
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
