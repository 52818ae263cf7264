"""`cyberpilot sim`: the whole stack against the MuJoCo drone.

    cyberpilot sim --mission circle --lockstep --repeat 10 --out runs/circle
    cyberpilot sim --mission hover                     # real time, mid-level as its own process

Lockstep runs as fast as the CPU allows on sim time (deterministic); the default runs on the
wall clock with the real `cyberpilot midlevel` process relaying SBUS over two pty pairs to
the simulated flight controller, and the high level on real threads sending UDP commands.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from sim.errors import SimError


def _profiles():
    from sim.realism import PROFILES  # noqa: PLC0415

    return PROFILES


def add_stack_arguments(p: argparse.ArgumentParser) -> None:
    """The flight options shared by `sim` (and the commands built on it)."""
    p.add_argument("--mission", default="hover", help="mission name (hover, circle, figure_eight, takeoff_circle_land, "
                                                      "...) or a .json/.toml mission file")
    p.add_argument("--mission-name", default=None, help="which mission of the file (default: the only/first one)")
    p.add_argument("--speed", type=float, default=None, help="m/s: override the mission's speed (circle)")
    p.add_argument("--radius", type=float, default=None, help="m: override the circle's radius")
    p.add_argument("--laps", type=float, default=None, help="override the mission's laps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--randomize", action="store_true", help="random start pose, battery charge and turbulence from the seed")
    p.add_argument("--duration", type=float, default=None, help="s of sim time (default: the mission's length + 2 s)")
    p.add_argument("--engage-at", type=float, default=1.0, help="s: the simulated human switches channel 8 high")
    p.add_argument("--takeback-at", type=float, default=None, help="s: the human switches channel 8 low again")
    p.add_argument("--no-turbulence", action="store_true", help="switch off propeller turbulence")
    p.add_argument("--profile", choices=sorted(_profiles()), default="clean",
                   help="realism profile (sim.realism): 'clean' (the default here), or 'paper' (as rough as the "
                        "paper's drone: T265 noise and latency, turbulence, motor spread; eval defaults to it)")


def mission_from_args(args):
    from dataclasses import replace  # noqa: PLC0415

    from pilot.highlevel.planner.mission_config import mission_from_spec  # noqa: PLC0415

    mission = mission_from_spec(args.mission, args.mission_name)
    over = {k: v for k, v in (("speed_m_s", args.speed), ("radius_m", args.radius), ("laps", args.laps)) if v is not None}
    bad = [k for k in over if not hasattr(mission, k)]
    if bad:
        raise ValueError(f"mission {args.mission!r} has no {', '.join(bad)} to override")
    return replace(mission, **over) if over else mission


def stack_config_from_args(args, **extra):
    from dataclasses import replace  # noqa: PLC0415

    from sim.disturbances import DisturbanceConfig  # noqa: PLC0415
    from sim.simulator import SimConfig  # noqa: PLC0415
    from sim.stack import StackConfig  # noqa: PLC0415

    from sim.realism import apply_profile  # noqa: PLC0415

    sim_cfg = apply_profile(extra.pop("sim", None) or SimConfig(), args.profile)  # the run's own options after it
    if args.no_turbulence:
        sim_cfg = replace(sim_cfg, disturbances=DisturbanceConfig.none())
    return StackConfig(mission=mission_from_args(args), seed=args.seed, randomize=args.randomize,
                       duration_s=args.duration, engage_at_s=args.engage_at, takeback_at_s=args.takeback_at,
                       sim=sim_cfg, **extra)


def configure(p: argparse.ArgumentParser) -> None:
    """The `sim` parser (sim/commands.py declares the command)."""
    add_stack_arguments(p)
    p.add_argument("--lockstep", action="store_true", help="run on sim time as fast as the CPU allows (deterministic)")
    p.add_argument("--repeat", type=int, default=None, metavar="N",
                   help="fly the mission N times (seeds seed..seed+N-1) and write the paper's table (lockstep; with "
                        "--policy the policy flies every run)")
    p.add_argument("--out", default=None, help="folder for results (JSON, Markdown, PNG)")
    p.add_argument("--no-plots", action="store_true", help="with --out: skip the PNG figures")
    add_view_arguments(p)
    from deploy.cli import add_policy_arguments  # noqa: PLC0415

    add_policy_arguments(p)
    p.set_defaults(func=cmd_sim)


def cyber_pilot_for_run(args, cfg, get_recorder, clock=None):
    """--policy / --shadow: (cfg with the simulated human holding the aux switch that selects
    the policy, the shared state, the CyberPilot whose controller and tasks join the stack).
    get_recorder() is the --log recorder (or None): guard events and shadow samples go to it.
    Raises ValueError for bad policy options (--aux-channel 2, --deadline-ms -1, ...)."""
    from dataclasses import replace  # noqa: PLC0415

    from deploy.cli import DEFAULT_AUX_CHANNEL, cyber_pilot_from_args, policy_recording  # noqa: PLC0415
    from pilot.highlevel.control import CascadePid  # noqa: PLC0415
    from pilot.highlevel.shared import high_level_state  # noqa: PLC0415

    aux = DEFAULT_AUX_CHANNEL if args.aux_channel is None else args.aux_channel
    if aux:
        cfg = replace(cfg, aux_channels_us={**cfg.aux_channels_us, aux: cfg.switch.switch_us(True)})  # the radio switch held high
    state = high_level_state(threaded=clock is not None)  # lockstep: one thread steps every task, no lock
    kw = {"clock": clock} if clock is not None else {"lockstep": True}  # no wall clock: lockstep
    cp = cyber_pilot_from_args(args, CascadePid(), state, **kw, **policy_recording(args, get_recorder))
    if cp.error:
        _progress(f"the policy did not load, flying the PID: {cp.error}")
    return cfg, state, cp


def policy_stack(args, cfg, get_recorder):
    """A lockstep SimStack with the --policy cyber pilot (cyber_pilot_for_run) flying it: the
    one way both a single lockstep run and each run of --repeat build it. Returns (stack, cp)."""
    from sim.stack import SimStack  # noqa: PLC0415

    cfg, state, cp = cyber_pilot_for_run(args, cfg, get_recorder)
    stack = SimStack(cfg, controller=cp.controller, state=state)
    for t in cp.tasks:
        stack.add_task(t)
    return stack, cp


def controller_label(args) -> str:
    """What flew, in words, for the summary and the experiment's table."""
    from sim.experiment import PID_EXPERT  # noqa: PLC0415

    if not args.policy:
        return PID_EXPERT
    if args.shadow:
        return f"{PID_EXPERT} (policy {args.policy} in shadow: run and recorded, never flying)"
    return f"policy {args.policy} (under its guard, the PID as fallback)"


def policy_report(cp, args, lockstep: bool) -> dict:
    """The "policy" entry of a run's summary: the model, whether it loaded, the guard's
    settings and events, and in shadow mode the mean |would-be - flown| stick difference."""
    from deploy.cli import DEFAULT_MODELLED_LATENCY_MS  # noqa: PLC0415

    guard = cp.controller.guard.config
    r = {"model": args.policy, "loaded": cp.error is None, "error": cp.error, "shadow": args.shadow,
         "aux_channel": cp.controller.selector.config.aux_channel, "deadline_ms": guard.deadline_s * 1e3,
         "inference_clock": "modelled" if lockstep else "wall",
         "modelled_latency_ms": (DEFAULT_MODELLED_LATENCY_MS if args.modelled_latency_ms is None
                                 else args.modelled_latency_ms) if lockstep else None,
         "guard_events": [(round(e.t, 3), e.from_, e.to, e.reason) for e in cp.events][:50]}
    if cp.shadow is not None and cp.shadow.shadow:
        d = np.array([x.diff for x in cp.shadow.shadow], dtype=float)
        r["shadow_mean_abs_difference"] = np.nanmean(np.abs(d), axis=0).tolist()
    return r


def add_view_arguments(p: argparse.ArgumentParser) -> None:
    """The paper's command-line keywords (camelCase as in the paper, kebab-case aliases)."""
    p.add_argument("--displaySampleTime", "--display-sample-time", dest="display_sample_time", action="store_true",
                   help="print the active threads with their expected and real rates")
    p.add_argument("--windows", action="store_true", help="show the vision images in a window")
    p.add_argument("--plot", action="store_true", help="live plots of pose, setpoint and sticks (needs --windows)")
    p.add_argument("--rec", default=None, metavar="FILE.mp4", help="record the processed video with telemetry overlaid")
    p.add_argument("--ssh", action="store_true",
                   help="windows rendered on a remote PC: no OpenGL-backed surface, lower redraw rate")
    p.add_argument("--camera", action="store_true", help="render the FPV camera and run the vision thread")
    p.add_argument("--log", default=None, metavar="FILE.mcap",
                   help="record all shared variables, RC frames in/out and switch events to an MCAP file")


def _progress(msg: str) -> None:
    print(f"sim: {msg}", file=sys.stderr, flush=True)


PER_RUN_VIEW_OPTIONS = (("--log", "log"), ("--windows", "windows"), ("--plot", "plot"), ("--rec", "rec"),
                        ("--ssh", "ssh"), ("--camera", "camera"), ("--displaySampleTime", "display_sample_time"))


def refused_option(args) -> str | None:
    """Why an option given to `sim` does not apply to this run, naming it (None: all apply).
    Options whose parser default is None or False are "given" when set."""
    from deploy.cli import given_policy_options  # noqa: PLC0415
    from pilot.highlevel.display import ViewFlags  # noqa: PLC0415

    if args.repeat is not None:
        if not args.lockstep:
            return "--repeat runs in lockstep; add --lockstep"
        if args.repeat < 1:
            return f"--repeat must be >= 1 run, got {args.repeat}"
        per_run = [flag for flag, name in PER_RUN_VIEW_OPTIONS if getattr(args, name)]
        if per_run:
            return (f"{', '.join(per_run)} not with --repeat: the experiment flies N runs and writes their table; "
                    "fly one run (without --repeat) to log, show or record it")
    if not args.policy:
        extra = given_policy_options(args)
        if extra:
            return f"{', '.join(extra)} appl{'y' if len(extra) > 1 else 'ies'} only with --policy MODEL.onnx"
    if not args.lockstep and args.modelled_latency_ms is not None:
        return ("--modelled-latency-ms is for lockstep runs (on sim time); in real time the guard's deadline is "
                "checked on the wall clock: add --lockstep or drop it")
    if args.no_plots and not args.out:
        return "--no-plots only applies with --out (without it no figures are written)"
    try:
        ViewFlags.from_args(args)
    except ValueError as e:
        return str(e)
    return None


def cmd_sim(args: argparse.Namespace) -> int:
    refused = refused_option(args)
    if refused:
        print(f"cyberpilot sim: {refused}", file=sys.stderr)
        return 2
    try:
        cfg = stack_config_from_args(args)
    except (KeyError, ValueError, OSError) as e:
        print(f"cyberpilot sim: {e}", file=sys.stderr)
        return 2
    try:
        if args.repeat is not None:
            return _run_repeat(cfg, args)
        if args.lockstep:
            return _run_lockstep(cfg, args)
        return _run_realtime(cfg, args)
    except _OptionError as e:
        print(f"cyberpilot sim: {e}", file=sys.stderr)
        return 2


class _OptionError(SimError, ValueError):
    """An option the run's parts refused while being built (the cyber pilot's --aux-channel 2,
    --deadline-ms -1, ...): a message and exit 2, not a traceback."""


def _checked(build):
    """build() -> its value; a ValueError from building the run becomes _OptionError."""
    try:
        return build()
    except ValueError as e:
        raise _OptionError(str(e)) from e


def _run_repeat(cfg, args) -> int:
    """The paper's experiment (sim.experiment): with --policy, each run flies a fresh guarded
    cyber pilot built as the single lockstep run builds it (policy_stack)."""
    from sim.experiment import run_experiment, to_markdown  # noqa: PLC0415

    factory = None
    if args.policy:
        from deploy.cli import cyber_pilot_from_args  # noqa: PLC0415
        from pilot.highlevel.control import CascadePid  # noqa: PLC0415
        from pilot.highlevel.shared import high_level_state  # noqa: PLC0415

        probe = _checked(lambda: cyber_pilot_from_args(args, CascadePid(), high_level_state(), lockstep=True))
        probe.controller.close()
        if probe.error:
            print(f"cyberpilot sim: the policy did not load: {probe.error} (the experiment would fly the PID expert "
                  "in every run; drop --policy for the PID expert's table)", file=sys.stderr)
            return 2

        def factory(run_cfg):
            stack, cp = _checked(lambda: policy_stack(args, run_cfg, lambda: None))

            def after() -> dict:  # the run has ended: stop its inference worker, report its guard
                cp.controller.close()
                return {"policy": policy_report(cp, args, lockstep=True)}

            return stack, after

    res = run_experiment(cfg, args.repeat, out_dir=args.out, stack_factory=factory, controller=controller_label(args),
                         progress=_progress, plots=not args.no_plots)
    print(to_markdown(res))
    return 1 if res["table"]["crashed"] else 0


def run_metadata(cfg, args) -> dict:
    """What a recording says about the run that made it (MCAP metadata)."""
    return {"command": "cyberpilot sim", "mission": repr(cfg.mission), "seed": cfg.seed, "randomize": cfg.randomize,
            "engage_at_s": cfg.engage_at_s, "takeback_at_s": cfg.takeback_at_s,
            "lockstep": bool(getattr(args, "lockstep", False))}


def needs_camera(args, mission) -> bool:
    """The FPV camera and the vision thread run only when something uses them."""
    return bool(args.camera or args.windows or args.rec or type(mission).__name__ == "MarkerApproachMission")


def with_camera(cfg):
    from dataclasses import replace  # noqa: PLC0415

    from sim.camera import CameraConfig  # noqa: PLC0415

    return cfg if cfg.sim.camera is not None else replace(cfg, sim=replace(cfg.sim, camera=CameraConfig()))


def view_tasks(state, args, camera: bool, report):
    """The display / window / plot / video / vision tasks the keywords ask for (no others)."""
    from pilot.highlevel.display import ViewFlags, build_view_tasks  # noqa: PLC0415
    from pilot.highlevel.vision.sources import SharedImageSource  # noqa: PLC0415
    from sim.marker_room import SceneMarkerDetector  # noqa: PLC0415

    flags = ViewFlags.from_args(args)
    if camera:
        from dataclasses import replace  # noqa: PLC0415

        flags = replace(flags, vision=True)
    return build_view_tasks(state, flags, camera_source=SharedImageSource(state) if camera else None,
                            scheduler_report=report, algorithm=SceneMarkerDetector())


def _run_lockstep(cfg, args) -> int:
    import time  # noqa: PLC0415

    from pilot.highlevel.display import close_view_tasks  # noqa: PLC0415
    from sim.stack import SimStack  # noqa: PLC0415

    camera = needs_camera(args, cfg.get_mission())
    if camera:
        cfg = with_camera(cfg)
    cp, recorder = None, None
    if args.policy:
        stack, cp = _checked(lambda: policy_stack(args, cfg, lambda: recorder))
    else:
        stack = SimStack(cfg)
    if not stack.armed:
        print("cyberpilot sim: the flight controller did not arm", file=sys.stderr)
        return 1
    try:
        views = view_tasks(stack.state, args, camera, stack)
    except (ValueError, RuntimeError) as e:
        print(f"cyberpilot sim: {e}", file=sys.stderr)
        return 2
    if args.log:
        from pilot.recorder import Recorder  # noqa: PLC0415

        recorder = Recorder(args.log, metadata=run_metadata(cfg, args), clock="sim")
        stack.hook = recorder.relay_hook
        stack.add_task(recorder.task(stack.state))
    for t in views:
        stack.add_task(t)
    w0 = time.perf_counter()
    try:
        log = stack.run(progress=lambda t, end: _progress(f"t = {t:5.1f} / {end:.1f} s") if int(t) % 5 == 0 else None)
    finally:
        close_view_tasks(views)
        if recorder is not None:
            recorder.close()
            _progress(f"recorded {args.log}")
    wall = time.perf_counter() - w0
    stack.close()
    s = log.summary(skip_s=2.0)
    s.update(sim_s=float(log.t[-1]), wall_s=wall, realtime_factor=float(log.t[-1]) / wall if wall > 0 else None,
             events=[(round(e.t, 3), e.kind.value) for e in log.events], threads=[t.name for t in stack.tasks])
    s["controller"] = controller_label(args)
    if cp is not None:
        s["policy"] = policy_report(cp, args, lockstep=True)
    _write_out(log, s, args)
    print(json.dumps(s, indent=2, default=float))
    return 1 if log.crashed else 0


def _write_out(log, summary: dict, args) -> None:
    """--out: summary.json, flight.npz and (unless --no-plots) the PNG figures of one run."""
    if not args.out:
        return
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
    log.to_npz(out / "flight.npz")
    if not args.no_plots:
        from sim.plots import plot_flight  # noqa: PLC0415

        plot_flight(log, out)


def _run_realtime(cfg, args) -> int:
    """`cyberpilot sim` without --lockstep: sim.sitl_stack.RealtimeStack, the mid-level as its own process."""
    import math  # noqa: PLC0415
    import time  # noqa: PLC0415

    from pilot.highlevel.display import close_view_tasks  # noqa: PLC0415
    from pilot.midlevel.command_link import Authority  # noqa: PLC0415
    from sim.sitl_stack import RealtimeStack  # noqa: PLC0415
    from sim.stack import SimStack  # noqa: PLC0415

    duration = cfg.duration_s or min(SimStack.default_duration_for(cfg), 60.0)
    camera = needs_camera(args, cfg.get_mission())
    if camera:
        cfg = with_camera(cfg)
    views: list = []
    controller, state, cp = None, None, None
    if args.policy:
        cfg, state, cp = _checked(lambda: cyber_pilot_for_run(args, cfg, lambda: recorder, clock=time.monotonic))
        controller = cp.controller
        views.extend(cp.tasks)

    recorder = None
    if args.log:
        from pilot.recorder import Recorder  # noqa: PLC0415

        # the high level's variables; the mid-level process records the RC frames itself
        recorder = Recorder(args.log, metadata=run_metadata(cfg, args), clock="monotonic", background=True)

    def make_views(stack):
        views.extend(view_tasks(stack.state, args, camera, lambda: rt.scheduler.report()))
        return views + ([recorder.task(stack.state)] if recorder is not None else [])

    midlevel_args = ["--log", str(args.log).removesuffix(".mcap") + ".midlevel.mcap"] if recorder is not None else []
    try:
        rt = RealtimeStack(cfg, controller=controller, high_level_tasks=make_views, midlevel_args=midlevel_args,
                           state=state)
    except (ValueError, RuntimeError) as e:
        if recorder is not None:
            recorder.close()
        print(f"cyberpilot sim: {e}", file=sys.stderr)
        return 2
    try:
        rt.start_midlevel()
        print(f"sim: real time, mid-level pid {rt.proc.pid} relaying {rt.rx_pty.slave_path} -> {rt.fc_pty.slave_path}, "
              f"commands on udp {rt.proc.command_port}", file=sys.stderr)

        def progress(t):
            st = rt.stack
            truth = st.truth_pose()
            sp = st.state.value("setpoint")
            err = math.dist(truth.position, sp.position) if sp is not None else math.nan
            who = "cyber" if st.state.value("authority", 0) == int(Authority.CYBER) else "human"
            print(f"sim: t = {t:5.1f} s  flying: {who:5s}  error {100 * err:5.1f} cm", file=sys.stderr, flush=True)

        rt.run(duration, progress)
        log = rt.stack.log_task.flight_log(rt.stack.events, rt.stack.planner.done)
        s = log.summary(skip_s=2.0)
        s["sim_s"] = float(log.t[-1]) if len(log.t) else 0.0
        s["overruns"] = rt.overruns
        s["scheduler"] = rt.scheduler.report().format()
        s["controller"] = controller_label(args)
        if cp is not None:
            s["policy"] = policy_report(cp, args, lockstep=False)
        _write_out(log, s, args)
        print(json.dumps(s, indent=2, default=float))
        return 1 if log.crashed else 0
    except RuntimeError as e:
        print(f"cyberpilot sim: {e}", file=sys.stderr)
        return 1
    finally:
        close_view_tasks(views)
        rt.close()
        if recorder is not None:
            recorder.close()
