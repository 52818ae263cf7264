"""`cyberpilot record`: manual flights in the sim, one MCAP per episode.

    cyberpilot record --pilot synthetic --mission circle --episodes 5 --out datasets/runs/circle
    cyberpilot record --pilot joystick --calibrate --mission hover --episodes 1 --out runs/
    cyberpilot record --pilot playback --replay runs/circle/episode_000.mcap --mission circle ...

Each episode is one SimStack run (sim.stack) with the human flying (channel 8 low); with
`--takeover-every K`, every K-th episode the human hands over to the PID cyber pilot at a
third of the flight and takes the sticks back at two thirds, so the recording holds both
control sources and a takeover. The recorder gets every RC frame (in and out) and switch
event from the mid-level's hook and the shared variables from a 200 Hz log task.
Progress on stderr, one line per episode.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def record_episode(out: Path, human, mission: str, seed: int, duration_s: float | None, camera: bool,
                   engage_at_s: float | None = None, takeback_at_s: float | None = None,
                   extra_metadata: dict | None = None, recorder_kwargs: dict | None = None,
                   live: bool = False, profile: str = "clean", gusts=None) -> dict:
    """Fly one episode with `human` (a sim.human.HumanPilot) and record it to `out`.
    live: a person flies: the sim keeps to the wall clock and shows the FPV camera
    (sim.joystick.LiveView; needs camera=True). profile: the sim's realism profile
    (sim.realism: "clean" or "paper"). gusts: a sim.suite.Gusts, set after the profile (None:
    still air). Returns a summary (duration, crash,
    messages per topic, file size). A JoystickError mid-flight propagates after the file is
    finished (it holds the flight up to that moment)."""
    from pilot.recorder import Recorder
    from sim.camera import CameraConfig
    from sim.simulator import SimConfig
    from sim.stack import SimStack, StackConfig

    from sim.realism import apply_profile

    sim_cfg = apply_profile(SimConfig(camera=CameraConfig(width=128, height=96, rate_hz=30.0) if camera else None),
                            profile)
    if gusts is not None:
        sim_cfg = gusts.apply(sim_cfg)
    cfg = StackConfig(mission=mission, seed=seed, duration_s=duration_s, engage_at_s=engage_at_s,
                      takeback_at_s=takeback_at_s, sim=sim_cfg, randomize=True, plan_from_start=True)
    fcc = sim_cfg.flight_controller
    metadata = {
        "source": "sim", "mission": mission, "seed": seed, "pilot": type(human).__name__,
        "skill": getattr(human, "skill", None), "duration_s": duration_s, "engage_at_s": engage_at_s,
        "takeback_at_s": takeback_at_s, "controller": "pid", "channel_map": fcc.channel_map.name,
        "arm_channel": fcc.arm_channel + 1, "engage_channel": cfg.switch.engage_channel,
        "camera": {"width": 128, "height": 96, "rate_hz": 30.0} if camera else None,
        "task": f"fly the {mission} mission", "profile": profile,
        **({} if gusts is None else {"gusts": vars(gusts)}), **(extra_metadata or {}),
    }
    t0 = time.perf_counter()
    with Recorder(out, metadata, clock="sim", **(recorder_kwargs or {})) as rec:
        stack = SimStack(cfg, human=human)
        stack.hook = rec.relay_hook  # after arming (at t < 0, physics paused): the flight starts at t = 0
        try:
            stack.add_task(rec.task(stack.state, rate_hz=cfg.pose_hz))
            if live:
                from sim.joystick import LiveView

                stack.add_task(LiveView(stack.state))
            log = stack.run()
        finally:
            stack.close()
    ml = stack.midlevel.stats
    if ml.hook_errors:  # the relay swallows recorder errors (it must keep flying): say so here
        raise RuntimeError(f"{out}: the recorder failed on {ml.hook_errors} mid-level record(s); last: "
                           f"{ml.last_hook_error}")
    return {"file": str(out), "sim_s": float(log.t[-1]) if len(log.t) else 0.0, "crashed": log.crashed,
            "wall_s": time.perf_counter() - t0, "bytes": out.stat().st_size,
            "messages": dict(rec.stats.messages), "missed": dict(rec.stats.missed),
            "summary": log.summary(mask=log.t > 2.0)}


DEFAULT_SKILL = 0.7
DEFAULT_CALIBRATION = Path.home() / ".config" / "cyberpilot" / "joystick.json"
DEFAULT_AXES = (0, 1, 2, 3)  # joystick axis index of roll, pitch, throttle, yaw
DEFAULT_INVERT = ("pitch",)
# the options of one kind of pilot (parser default None: given or not), as flags
PILOT_OPTIONS = {"synthetic": ("skill",), "playback": ("replay",),
                 "joystick": ("calibration", "calibrate", "joystick_index", "axes", "invert")}


def _given(value) -> bool:
    return value is not None and value is not False


def refused_option(args) -> str | None:
    """Why an option given to `record` does not apply (None: all apply), naming it."""
    for pilot, names in PILOT_OPTIONS.items():
        given = [f"--{n.replace('_', '-')}" for n in names if _given(getattr(args, n))]
        if given and args.pilot != pilot:
            return f"{', '.join(given)}: only for --pilot {pilot} (this is --pilot {args.pilot})"
    if args.pilot == "playback" and not args.replay:
        return "--pilot playback needs --replay RUN.mcap (the recorded flight whose sticks to replay)"
    if args.episodes < 1:
        return f"--episodes must be >= 1, got {args.episodes}"
    if args.suite and args.mission is not None:
        return "--mission: --suite flies the suite's missions in turn (sim.suite)"
    if args.takeover_every < 0:
        return f"--takeover-every must be >= 0 (0: never), got {args.takeover_every}"
    return None


def _make_human(args, episode: int):
    if args.pilot == "synthetic":
        from sim.human import SyntheticHuman, human_model_for
        return SyntheticHuman(DEFAULT_SKILL if args.skill is None else args.skill, human_model_for(args.profile))
    if args.pilot == "playback":
        from sim.playback import PlaybackPilot
        return PlaybackPilot(args.replay[episode % len(args.replay)])
    from sim.joystick import Calibration, JoystickPilot
    return JoystickPilot(Calibration.load(args.calibration), args._device)


def _cmd_record(args) -> int:
    from sim.joystick import JoystickError

    def say(msg: str) -> None:
        print(f"record: {msg}", file=sys.stderr, flush=True)

    refused = refused_option(args)
    if refused:
        say(f"error: {refused}")
        return 2
    if args.pilot == "joystick":  # the documented defaults, now that none was refused
        args.calibration = str(DEFAULT_CALIBRATION) if args.calibration is None else args.calibration
        args.joystick_index = 0 if args.joystick_index is None else args.joystick_index
        args.axes = list(DEFAULT_AXES) if args.axes is None else args.axes
        args.invert = list(DEFAULT_INVERT) if args.invert is None else args.invert
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    args._device = None
    try:
        if args.pilot == "joystick":
            from sim.joystick import ChannelMap, JoystickDevice, calibrate
            args._device = JoystickDevice(args.joystick_index)
            if args.calibrate or not Path(args.calibration).exists():
                cmap = ChannelMap(*args.axes, invert=tuple(args.invert))
                cal = calibrate(args._device, cmap, say)
                cal.save(args.calibration)
                say(f"calibration saved to {args.calibration}")
        results = []
        from sim.suite import SUITE

        for k in range(args.episodes):
            seed = args.seed + k
            engage = takeback = None
            # --suite: episode k flies suite mission k mod 6, with its duration and gusts
            suite = SUITE[k % len(SUITE)] if args.suite else None
            mission = suite.mission if suite else (args.mission or "circle")
            duration = args.duration if args.duration is not None or suite is None else suite.duration_s
            if args.takeover_every and (k + 1) % args.takeover_every == 0:
                d = duration or 30.0
                duration, engage, takeback = d, d / 3.0, 2.0 * d / 3.0
            path = out / f"episode_{k:03d}.mcap"
            human = _make_human(args, k)
            if args.pilot == "playback" and duration is None:
                duration = human.duration_s
            live = args.pilot == "joystick"
            if live and not args.camera:
                say("--no-camera: flying blind (no FPV window); the sim still runs at real time")
            r = record_episode(path, human, mission, seed, duration, args.camera, engage, takeback,
                               extra_metadata={"episode": k, **({"suite_mission": suite.name} if suite else {})},
                               live=live, profile=args.profile, gusts=suite.gusts if suite else None)
            results.append(r)
            say(f"episode {k + 1}/{args.episodes} {suite.name if suite else mission} seed {seed}: {r['sim_s']:.1f} s flown "
                f"({'CRASHED' if r['crashed'] else 'ok'}) in {r['wall_s']:.1f} s, "
                f"{sum(r['messages'].values())} messages, {r['bytes'] / 1e6:.2f} MB -> {path}")
        (out / "record_summary.json").write_text(json.dumps(results, indent=2, default=str))
        crashed = sum(r["crashed"] for r in results)
        say(f"done: {len(results)} episodes in {out}" + (f", {crashed} crashed" if crashed else ""))
        return 0
    except JoystickError as e:
        say(f"error: {e}" + (" (the episode's file holds the flight up to here)" if args._device else ""))
        return 2
    finally:
        if args._device is not None:
            args._device.close()


def configure(p: argparse.ArgumentParser) -> None:
    """The `record` parser (sim/commands.py declares the command)."""
    p.add_argument("--pilot", choices=("joystick", "synthetic", "playback"), default="synthetic")
    p.add_argument("--mission", default=None, help="pilot.highlevel.planner mission name (hover, circle, ...; "
                   "default circle)")
    p.add_argument("--suite", action="store_true", help="episode k flies mission k mod 6 of the mission suite "
                   "(sim.suite), with its duration and gusts")
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument("--out", required=True, help="folder for episode_NNN.mcap")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode (episode k uses seed + k)")
    p.add_argument("--duration", type=float, default=None, help="s of sim time per episode (default: the mission's)")
    p.add_argument("--profile", choices=("clean", "paper"), default="clean",
                   help="the sim's realism profile (sim.realism): clean, or as rough as the paper's drone")
    p.add_argument("--camera", action=argparse.BooleanOptionalAction, default=True, help="record FPV frames (128x96, 30 Hz)")
    p.add_argument("--skill", type=float, default=None,
                   help=f"--pilot synthetic: the pilot's skill in [0, 1] (default {DEFAULT_SKILL})")
    p.add_argument("--takeover-every", type=int, default=0, metavar="K",
                   help="every K-th episode: engage the PID at 1/3 and take back at 2/3 (0: never)")
    p.add_argument("--replay", nargs="+", default=None, metavar="RUN.mcap",
                   help="--pilot playback: recorded MCAP(s) whose rx sticks to replay (episode k: file k mod n)")
    p.add_argument("--calibration", default=None, help="--pilot joystick: calibration JSON (made on first use or with "
                   f"--calibrate; default {DEFAULT_CALIBRATION})")
    p.add_argument("--calibrate", action="store_true", help="--pilot joystick: run the calibration step first")
    p.add_argument("--joystick-index", type=int, default=None, help="--pilot joystick: which joystick (default 0)")
    p.add_argument("--axes", type=int, nargs=4, default=None, metavar=("ROLL", "PITCH", "THROTTLE", "YAW"),
                   help="--pilot joystick: axis index of each stick (default 0 1 2 3)")
    p.add_argument("--invert", nargs="*", default=None,
                   help="--pilot joystick: sticks whose axis is inverted (default: pitch; none: give --invert alone)")
    p.set_defaults(func=_cmd_record)
