"""`cyberpilot policy check`: check an ONNX policy before it flies.

    cyberpilot policy check MODEL.onnx [--ticks 200] [--json]
        load the model (contract and graph checks), print its contract, fly the guard and the
        PID beside it on synthetic hover ticks; exit 0 if it would fly, 1 if the guard would
        hand over, 2 if it does not load (the message says why).

(Small synthetic test models come from `cyberpilot policy-synth`, a train command: building
them needs onnx, which the on-board install does not have.)

For `cyberpilot sim` and `cyberpilot fly`: add_policy_arguments(parser) and
cyber_pilot_from_args(args, pid, state, channel_map) -> deploy.cyber_pilot.CyberPilot.

Imports nothing heavy at module level (the on-board install has no torch, no sim).
"""

from __future__ import annotations

import argparse
import json
import sys

from deploy.cyber_pilot import CyberPilotConfig
from deploy.guard import GuardConfig
from deploy.watchdog import InferenceTiming


def configure(p: argparse.ArgumentParser) -> None:
    """The `policy` parser (deploy/commands.py declares the command)."""
    psub = p.add_subparsers(dest="policy_command", required=True)
    c = psub.add_parser("check", help="load MODEL.onnx, print its contract, run the guard on synthetic ticks")
    c.add_argument("model", help="ONNX policy exported with its contract (cyberpilot export)")
    c.add_argument("--ticks", type=int, default=200, help="synthetic control ticks (100 Hz) to run")
    c.add_argument("--seed", type=int, default=0, help="seed of the synthetic ticks")
    c.add_argument("--deadline-ms", type=float, default=None, help="inference deadline (default: the guard's, 5 ms)")
    c.add_argument("--channel-map", default="AETR", help="the drone's stick channel map")
    c.add_argument("--json", action="store_true", help="one JSON object instead of text")
    c.set_defaults(func=_cmd_check)


# The documented defaults of add_policy_arguments' options (the parser's defaults are None,
# so a command can tell an option given from one left out, and refuse it where it does not apply).
# The options' defaults are the configs' own (one owner for each limit): the aux channel
# (CyberPilotConfig), the guard's inference deadline in ms (GuardConfig), the on-board inference
# a lockstep run assumes, ms of sim time (InferenceTiming).
DEFAULT_AUX_CHANNEL = CyberPilotConfig().aux_channel
DEFAULT_DEADLINE_MS = GuardConfig().deadline_s * 1e3
DEFAULT_MODELLED_LATENCY_MS = InferenceTiming().modelled_latency_s * 1e3
POLICY_ONLY_OPTIONS = ("shadow", "interventions", "aux_channel", "deadline_ms", "modelled_latency_ms")


def add_policy_arguments(p: argparse.ArgumentParser, sim_clock: bool = True) -> None:
    """--policy, --shadow, --aux-channel, --deadline-ms for `cyberpilot sim` and `cyberpilot fly`;
    sim_clock: also --modelled-latency-ms (a command that can run on sim time: `sim`, not `fly`)."""
    g = p.add_argument_group("cyber pilot (deploy)")
    g.add_argument("--policy", metavar="MODEL.onnx", default=None,
                   help="fly this ONNX policy under its guard, the PID as fallback (a bad model: PID only)")
    g.add_argument("--shadow", action="store_true",
                   help="with --policy: the policy runs and is recorded (would-be sticks, difference) but never flies")
    g.add_argument("--interventions", action="store_true",
                   help="with --policy: the policy flies when selected and runs in shadow whenever it does not (channel "
                        "8 low: the pilot took over; or the PID), so --log records its would-be sticks on every tick "
                        "(for `cyberpilot improve --recordings`)")
    g.add_argument("--aux-channel", type=int, default=None, metavar="N",
                   help="with --policy: 1-based channel choosing policy (high) or PID (low) while channel 8 is high; "
                        f"0: always the policy (default: {DEFAULT_AUX_CHANNEL})")
    g.add_argument("--deadline-ms", type=float, default=None,
                   help=f"with --policy: inference deadline of the guard (default: {DEFAULT_DEADLINE_MS:g} ms)")
    if sim_clock:
        g.add_argument("--modelled-latency-ms", type=float, default=None,
                       help="with --policy, lockstep only: the on-board inference time the guard's deadline is checked "
                            "against (sim time, so a flight does not depend on this machine's load; default: "
                            f"{DEFAULT_MODELLED_LATENCY_MS:g} ms)")


def given_policy_options(args: argparse.Namespace) -> list[str]:
    """The options of add_policy_arguments that were given, other than --policy, as flags."""
    return [f"--{name.replace('_', '-')}" for name in POLICY_ONLY_OPTIONS
            if getattr(args, name, None) is not None and getattr(args, name) is not False]


def cyber_pilot_from_args(args: argparse.Namespace, pid, state, channel_map="AETR", lockstep: bool = False, **kw):
    """build_cyber_pilot from add_policy_arguments' options (None: the documented default).
    Raises ValueError for bad options (a bad model file is not an error here: it comes back
    in .error and the PID flies).
    lockstep: the run is on sim time, so the deadline is checked against the modelled latency."""
    from dataclasses import replace

    from deploy.cyber_pilot import CyberPilotConfig, build_cyber_pilot
    from deploy.guard import GuardConfig
    from deploy.watchdog import InferenceTiming

    aux = DEFAULT_AUX_CHANNEL if args.aux_channel is None else args.aux_channel
    deadline_ms = DEFAULT_DEADLINE_MS if args.deadline_ms is None else args.deadline_ms
    latency_ms = getattr(args, "modelled_latency_ms", None)
    latency_ms = DEFAULT_MODELLED_LATENCY_MS if latency_ms is None else latency_ms
    timing = InferenceTiming(clock="modelled" if lockstep else "wall", modelled_latency_s=latency_ms / 1e3)
    config = CyberPilotConfig(guard=replace(GuardConfig(), deadline_s=deadline_ms / 1e3), inference=timing,
                              aux_channel=aux or None, shadow=args.shadow,
                              shadow_when_not_flying=bool(getattr(args, "interventions", False)), channel_map=channel_map)
    return build_cyber_pilot(args.policy, pid, state, config, **kw)


def policy_recording(args, get_recorder) -> dict:
    """on_event / on_shadow callbacks writing the guard's events and the shadow samples to
    the --log recording (get_recorder() is None until the recorder exists)."""
    if not getattr(args, "log", None):
        return {}

    def on_event(e):
        rec = get_recorder()
        if rec is not None:
            rec.write("/guard/events", e.t, {"from": e.from_, "to": e.to, "reason": e.reason})

    def on_shadow(s):
        rec = get_recorder()
        if rec is not None:
            rec.write("/policy/shadow", s.t, {"flying": s.flying, "would_be": list(s.would_be), "actual": list(s.actual),
                                              "diff": list(s.diff), "infer_s": s.infer_s})

    return {"on_event": on_event, "on_shadow": on_shadow}


def check_model(model: str, ticks: int = 200, seed: int = 0, deadline_s: float | None = None,
                channel_map: str = "AETR") -> dict:
    """Load and exercise a model as `policy check` does. Raises deploy.runtime.PolicyLoadError."""
    from dataclasses import asdict, replace

    import numpy as np

    from deploy.guard import GuardConfig, GuardedController, Rung
    from deploy.runtime import OnnxPolicy
    from pilot.highlevel.control import CascadeConfig, CascadePid
    from pilot.highlevel.shared import Pose, Setpoint, Sticks, high_level_state

    state = high_level_state()
    policy = OnnxPolicy(model, state=state, channel_map=channel_map)
    c = policy.contract
    rng = np.random.default_rng(seed)
    if c.image is not None:  # a synthetic camera frame
        state.write("image", rng.integers(0, 256, (c.image.height, c.image.width, 3), dtype=np.uint8), t=0.0)
    guard = GuardConfig() if deadline_s is None else replace(GuardConfig(), deadline_s=deadline_s)
    t = [0.0]
    ctrl = GuardedController(policy, CascadePid(), guard, state=state, clock=lambda: t[0])
    hover = Sticks(throttle=CascadeConfig().hover_throttle)
    start = Pose((0.0, 1.0, 0.0))
    ctrl.engage(hover, start)
    dt = 0.01
    infer_us, tick_us, actions = [], [], []
    for k in range(ticks):
        t[0] = k * dt
        # hover with small deterministic wobble: position +-5 cm, velocity +-0.1 m/s
        pose = Pose(tuple(start.position + rng.normal(0.0, 0.05, 3)), tuple(rng.normal(0.0, 0.1, 3)),
                    float(rng.normal(0.0, 0.05)), float(rng.normal(0.0, 0.05)))
        was_policy = ctrl.rung == Rung.POLICY
        ctrl.compute(pose, Setpoint(start.position), dt)
        if was_policy:
            infer_us.append(policy.last_infer_s * 1e6)
            tick_us.append(ctrl.last_tick_s * 1e6)
            actions.append(ctrl.last_policy_action.tolist())
    a = np.array(actions, float).reshape(-1, 4)
    pct = (lambda v, q: float(np.percentile(v, q)) if len(v) else float("nan"))
    breach = next((e.reason.removeprefix("breach: ") for e in ctrl.events if e.reason.startswith("breach")), "")
    return {
        "model": str(model), "size_bytes": policy.info.size_bytes, "producer": policy.info.producer,
        "contract": json.loads(c.to_json()), "inputs": policy.info.inputs, "outputs": policy.info.outputs,
        "ticks": ticks, "policy_ticks": len(actions), "breach": breach,
        "events": [e.as_dict() for e in ctrl.events],
        "action_min": a.min(axis=0).tolist() if len(a) else [], "action_max": a.max(axis=0).tolist() if len(a) else [],
        "infer_p50_us": pct(infer_us, 50), "infer_p99_us": pct(infer_us, 99), "infer_max_us": max(infer_us, default=float("nan")),
        "tick_p50_us": pct(tick_us, 50), "tick_p99_us": pct(tick_us, 99),
        "guard": asdict(ctrl.guard.config),
    }  # fmt: skip


def _cmd_check(args: argparse.Namespace) -> int:
    from deploy.runtime import PolicyLoadError

    if args.ticks < 1:
        print("cyberpilot policy check: --ticks must be >= 1", file=sys.stderr)
        return 2
    try:
        r = check_model(args.model, args.ticks, args.seed, None if args.deadline_ms is None else args.deadline_ms / 1e3,
                        args.channel_map)
    except PolicyLoadError as e:
        if args.json:
            print(json.dumps({"model": args.model, "error": str(e)}))
        print(f"cyberpilot policy check: {e}", file=sys.stderr)
        print("the drone would fly the PID only", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(r))
    else:
        c = r["contract"]
        out = sys.stdout
        out.write(f"model: {r['model']} ({r['size_bytes']} bytes{', ' + r['producer'] if r['producer'] else ''})\n")
        out.write(f"contract: {c['policy_type']} policy, {c['rate_hz']:g} Hz, history {c['history']} frame(s), "
                  f"channel map {c['channel_map']}, dataset {c['source_dataset'] or '-'}\n")
        out.write(f"  state    {', '.join(c['state_names'])}\n  setpoint {', '.join(c['setpoint_names'])}\n"
                  f"  action   {', '.join(c['action_names'])}\n")
        if c.get("image"):
            out.write(f"  image    {c['image']['key']} {c['image']['height']} x {c['image']['width']} RGB\n")
        out.write("graph: " + ", ".join(f"{k} {v}" for k, v in r["inputs"].items()) + " -> "
                  + ", ".join(f"{k} {v}" for k, v in r["outputs"].items()) + "\n")
        out.write(f"guard on {r['ticks']} synthetic hover ticks: policy flew {r['policy_ticks']}; inference "
                  f"p50 {r['infer_p50_us']:.0f} us, p99 {r['infer_p99_us']:.0f} us, max {r['infer_max_us']:.0f} us "
                  f"(deadline {r['guard']['deadline_s'] * 1e3:g} ms); whole tick p99 {r['tick_p99_us']:.0f} us\n")
        if r["action_min"]:
            out.write("  action range: " + ", ".join(f"{n} [{lo:+.3f}, {hi:+.3f}]" for n, lo, hi in
                      zip(c["action_names"], r["action_min"], r["action_max"])) + "\n")  # fmt: skip
        out.write(f"result: {'GUARD WOULD HAND OVER: ' + r['breach'] if r['breach'] else 'ok, the guard let it fly'}\n")
    if r["breach"]:
        print(f"cyberpilot policy check: the guard handed over to the PID: {r['breach']}", file=sys.stderr)
        return 1
    return 0
