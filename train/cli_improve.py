"""`cyberpilot improve`: rounds of (fly the policy with the supervisor -> convert -> aggregate ->
retrain with weighted interventions -> pick by flying -> evaluate), train.improve.

    cyberpilot improve --dataset runs/suite-clone/dataset --policy runs/suite-clone/policy --rounds 3 --out runs/improve
    cyberpilot improve --dataset D --policy P --suite-missions circle hover_gusts --out runs/two   # two missions
    cyberpilot improve --labels expert --rounds 3 --out runs/dagger          # DART base recorded, PID labels
    cyberpilot improve --dataset D --policy P --recordings r1/*.mcap --out runs/real   # a round from real flights

Every round is evaluated on the mission suite (train.suite.fly_suite; all six missions or
--suite-missions), the same seeds each round; the supervised flights go where the paired rate is
highest (--schedule by_rate, the default) or take the missions in turn (--schedule turns).
Prints the per-round table per mission (Markdown, or the report with --json); the run folder holds
report.json, report.md, rounds.png and each round's recordings, datasets and checkpoints.
Exit status 0 done, 1 the loop failed (the message says why), 2 an option that does not apply.
"""

from __future__ import annotations

import argparse
import json
import sys


def configure_improve(p: argparse.ArgumentParser) -> None:
    """The `improve` parser (train/commands.py declares the command)."""
    from sim.supervisor import SupervisorConfig
    from train.improve import LABELS, REFERENCE_ROWS, SCHEDULES, ImproveConfig
    from train.relabel import INTEGRALS

    d, s = ImproveConfig(), SupervisorConfig()
    p.add_argument("--out", required=True, help="run folder (must be new or empty, or give --overwrite)")
    p.add_argument("--dataset", default=None, help="the base demonstrations (LeRobot dataset); optional with "
                   "--labels expert (DART demonstrations are recorded)")
    p.add_argument("--policy", default=None, help="the starting policy: checkpoint folder or .onnx (default: "
                   "trained on the base)")
    p.add_argument("--labels", choices=LABELS, default=d.labels,
                   help="human: HG-DAgger on the supervisor's interventions; expert: DAgger, the sim's PID labels")
    p.add_argument("--label-integrals", choices=INTEGRALS, default=d.expert_labels.integrals,
                   help="--labels expert: the expert's integrators on the policy's frames (train.relabel."
                        "ExpertLabelConfig): held at the hand-over's trim, own (integrating on the policy's states), "
                        "leaky (own, pulled back to the trim), twin (the expert's own, flying a twin of the drone)")
    p.add_argument("--label-leak-tau", type=float, default=None, metavar="S",
                   help=f"s: --label-integrals leaky's time constant (default {d.expert_labels.leak_tau_s})")
    p.add_argument("--rounds", type=int, default=d.rounds)
    p.add_argument("--flights", type=int, default=d.flights, help="supervised flights per round")
    p.add_argument("--suite-missions", nargs="+", default=None, metavar="MISSION",
                   help="suite missions to fly and evaluate (sim.suite; default: all six); flight k flies the k-th "
                        "in turn")
    p.add_argument("--seed", type=int, default=d.seed, help="round r's flight k flies seed + 1000 r + k")
    p.add_argument("--skill", type=float, default=d.skill, help="the supervisor's flying skill (0..1)")
    p.add_argument("--engage-at", type=float, default=s.engage_at_s,
                   help="s: the earliest first hand-over to the policy (then once steady; the mission starts there)")
    p.add_argument("--engage-by", type=float, default=s.engage_by_s,
                   help="s: from then the first hand-over comes once the error and speed are under the hand-back bounds, held "
                        "or not (negative: at --engage-at, unconditional)")
    p.add_argument("--takeover-error", type=float, default=s.takeover_error_m,
                   help="m: the supervisor takes over above this 3-D error")
    p.add_argument("--handback-error", type=float, default=s.handback_error_m,
                   help="m: ... and hands back once below this for the hold time")
    p.add_argument("--handback-speed", type=float, default=s.handback_speed_m_s,
                   help="m/s: ... and the speed relative to the setpoint's below this (also the first hand-over's)")
    p.add_argument("--reaction", type=float, default=s.reaction_s, help="s: the supervisor's reaction time")
    p.add_argument("--intervention-weight", type=int, default=d.intervention_weight,
                   help="times an intervention frame counts in training (--labels human)")
    p.add_argument("--human-weight", type=int, default=d.human_weight,
                   help="times the human's other frames count (--labels human)")
    p.add_argument("--epochs", type=int, default=None, help="training epochs per round (default: the recipe's)")
    p.add_argument("--keep-every", type=int, default=d.train.keep_every,
                   help="keep every k-th epoch as a checkpoint candidate")
    p.add_argument("--select-episodes", type=int, default=d.select.episodes,
                   help="held-out flights per suite mission and candidate checkpoint (0: pick the lowest "
                        "validation loss)")
    p.add_argument("--probe-flights", type=int, default=d.probe_flights,
                   help="held-out supervised flights every round's policy flies on the same seeds: the paired "
                        "intervention rate (0: none; the rate is then the collection flights')")
    p.add_argument("--probe-seed", type=int, default=d.probe_seed, help="held-out flight k flies probe-seed + k")
    p.add_argument("--schedule", choices=SCHEDULES, default=d.schedule,
                   help="the missions of a round's flights: turns (in turn), by_rate (one each, the rest where the "
                        "flying policy's paired rate per mission is highest)")
    p.add_argument("--eval-episodes", type=int, default=d.eval_episodes, help="evaluation seeds per suite mission")
    p.add_argument("--eval-seed", type=int, default=d.eval_seed)
    p.add_argument("--references", nargs="*", choices=REFERENCE_ROWS, default=list(d.references), metavar="ROW",
                   help="rows flown beside round 0's policy on the same seeds, the goals' yardsticks "
                        f"({', '.join(REFERENCE_ROWS)}; none: give the flag alone)")
    p.add_argument("--profile", choices=("paper", "clean"), default=d.profile, help="the sim's realism profile")
    p.add_argument("--duration", type=float, default=None, help="s of sim time per flight (default: the mission's)")
    p.add_argument("--dart-demos", type=int, default=None,
                   help="--labels expert without --dataset: DART demonstrations to record (default 10)")
    p.add_argument("--recordings", nargs="+", action="append", default=None, metavar="MCAP",
                   help="real supervised flights for a round instead of the sim (repeat: round 1, round 2, ...)")
    p.add_argument("--reuse-round0", default=None, metavar="RUN",
                   help="take round 0's evaluation from the earlier run folder RUN (the same starting ONNX, suite, "
                        "seeds and references) instead of flying it again")
    p.add_argument("--workers", type=int, default=1, help="processes flying side by side")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=_cmd_improve)


def refused_option(args) -> str | None:
    """Why an option does not apply (None: all apply), naming it."""
    from train.improve import ImproveConfig

    if args.labels == "expert" and (args.intervention_weight != 3 or args.human_weight != 1):
        return "--intervention-weight/--human-weight: only for --labels human (expert labels weigh every frame 1)"
    if args.dart_demos is not None and (args.labels != "expert" or args.dataset is not None):
        return "--dart-demos: only for --labels expert without --dataset (the DART base it records)"
    if args.labels != "expert" and args.label_integrals != ImproveConfig().expert_labels.integrals:
        return "--label-integrals: only for --labels expert"
    if args.label_leak_tau is not None and (args.labels != "expert" or args.label_integrals != "leaky"):
        return "--label-leak-tau: only for --labels expert --label-integrals leaky"
    if args.labels == "human" and args.dataset is None:
        return "--labels human needs --dataset (the base demonstrations)"
    if args.recordings and len(args.recordings) > args.rounds:
        return f"--recordings given for {len(args.recordings)} rounds, but --rounds is {args.rounds}"
    return None


def _cmd_improve(args) -> int:
    from sim.supervisor import SupervisorConfig
    from train.errors import TrainError
    from train.improve import ImproveConfig, ImproveError, improve, markdown
    from train.relabel import ExpertLabelConfig
    from train.select import SelectConfig
    from train.trainer import TrainConfig

    def say(msg: str) -> None:
        print(f"improve: {msg}", file=sys.stderr, flush=True)

    refused = refused_option(args)
    if refused:
        say(f"error: {refused}")
        return 2
    try:
        if args.select_episodes < 0:
            raise ValueError(f"--select-episodes must be >= 0, got {args.select_episodes}")
        sup = SupervisorConfig(engage_at_s=args.engage_at, engage_by_s=args.engage_by if args.engage_by >= 0 else None,
                               takeover_error_m=args.takeover_error,
                               handback_error_m=args.handback_error, handback_speed_m_s=args.handback_speed,
                               reaction_s=args.reaction)
        tc = TrainConfig(keep_every=args.keep_every, **({"epochs": args.epochs} if args.epochs is not None else {}))
        sel = SelectConfig(episodes=args.select_episodes) if args.select_episodes > 0 else None
        cfg = ImproveConfig(rounds=args.rounds, flights=args.flights, missions=tuple(args.suite_missions or ()),
                            seed=args.seed,
                            skill=args.skill, supervisor=sup, labels=args.labels,
                            expert_labels=ExpertLabelConfig(
                                integrals=args.label_integrals,
                                **({"leak_tau_s": args.label_leak_tau} if args.label_leak_tau is not None else {})),
                            intervention_weight=args.intervention_weight, human_weight=args.human_weight, train=tc,
                            select=sel, eval_episodes=args.eval_episodes, eval_seed=args.eval_seed,
                            probe_flights=args.probe_flights, probe_seed=args.probe_seed, schedule=args.schedule,
                            references=tuple(args.references),
                            profile=args.profile, duration_s=args.duration, workers=args.workers,
                            **({"dart_demos": args.dart_demos} if args.dart_demos is not None else {}))
    except (ValueError, TrainError) as e:
        say(f"error: {e}")
        return 1
    try:
        report = improve(cfg, args.out, policy=args.policy, base=args.dataset, recordings=args.recordings,
                         overwrite=args.overwrite, round0_from=args.reuse_round0)
    except (ImproveError, FileNotFoundError) as e:
        say(f"error: {e}")
        return 1
    if args.json:
        from train.report_json import jsonable

        print(json.dumps(jsonable(report), default=str))
    else:
        print(markdown(report))
    return 0
