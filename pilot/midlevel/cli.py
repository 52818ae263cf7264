"""`cyberpilot midlevel`: the relay between the receiver's UART and the flight controller's,
as its own process (a crash of the high level never stops it).

    cyberpilot midlevel --rx /dev/cyberpilot-rx --fc /dev/cyberpilot-fc --realtime --stats
    cyberpilot midlevel --rx ... --fc ... --stats --json     # one JSON object a second (stdout)

With --json, stdout carries one JSON object per line: first {"event": "ready", ...} once the
ports and the command socket are open, then {"event": "stats", ...} once a second with --stats,
and {"event": "stopped", ...} at the end; errors go to stderr with a non-zero exit status.

Telemetry (CRSF receivers): the FC's CRSF telemetry is passed back to the receiver byte for
byte, and the mid-level adds a flight-mode frame naming who flies (pilot.midlevel.telemetry).
With a CRSF FC it comes out of the FC port itself; an FC fed SBUS sends it on another UART
(`--fc-telemetry PORT`). SBUS receivers have no back channel: nothing to pass.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import sys
import threading
import time

from pilot.midlevel.command_link import DEFAULT_COMMAND_PORT, LINK_QUALITY_UNKNOWN, CommandGate, CommandListener
from pilot.midlevel.relay import MidLevel
from pilot.midlevel.serial_relay import SerialRelay
from pilot.midlevel.switch import MidLevelSwitch, SwitchConfig
from pilot.midlevel.telemetry import FlightModeConfig, TelemetryUplink
from pilot.serial_port import PortError


def configure(p: argparse.ArgumentParser) -> None:
    """The `midlevel` parser (pilot/commands.py declares the command)."""
    p.add_argument("--rx", required=True, help="receiver serial port (e.g. /dev/ttyTHS1)")
    p.add_argument("--fc", required=True, help="flight-controller serial port")
    p.add_argument("--rx-protocol", choices=("sbus", "crsf"), default="sbus")
    p.add_argument("--fc-protocol", choices=("sbus", "crsf"), default="sbus")
    p.add_argument("--replace", choices=("sticks", "all"), default="sticks",
                   help="channels the cyber pilot sets when engaged: 1-4, or all 16")
    switch = SwitchConfig()  # the engage rule's one owner: its defaults are the command's
    p.add_argument("--engage-channel", type=int, default=switch.engage_channel,
                   help=f"1-based channel of the engage switch (default {switch.engage_channel})")
    p.add_argument("--debounce", type=float, default=switch.debounce_s,
                   help=f"s the engage channel must stay high (default {switch.debounce_s})")
    p.add_argument("--stale-after", type=float, default=switch.stale_after_s,
                   help=f"s after which a command is stale (default {switch.stale_after_s})")
    p.add_argument("--command-port", type=int, default=None,
                   help=f"UDP port for high-level commands (loopback; default {DEFAULT_COMMAND_PORT}); 0: any free "
                        "port, named in the ready line (no race for a port picked beforehand)")
    p.add_argument("--stats", action="store_true", help="print live stats once a second (stderr; stdout with --json)")
    p.add_argument("--json", action="store_true",
                   help="machine-readable output on stdout: a ready line, stats objects (with --stats), a stopped line")
    p.add_argument("--fc-telemetry", default=None, metavar="PORT",
                   help="CRSF receiver, FC fed SBUS: the FC's CRSF telemetry port to pass back to the receiver")
    p.add_argument("--no-telemetry", action="store_true",
                   help="CRSF receiver: do not pass FC telemetry back nor show who flies on the transmitter")
    p.add_argument("--flight-mode-rate", type=float, default=None, metavar="HZ",
                   help="Hz of the who-flies flight-mode frame while it is shown (default 4)")
    p.add_argument("--min-link-quality", type=int, default=None, metavar="PCT",
                   help="CRSF receiver: refuse to engage the cyber pilot while its uplink link quality is below PCT %%")
    p.add_argument("--log", default=None, metavar="FILE.mcap",
                   help="record every frame in and out (raw and decoded), who had authority and the switch events")
    p.add_argument("--realtime", type=int, nargs="?", const=50, default=None, metavar="PRIORITY",
                   help="run under SCHED_FIFO at this priority (default 50; needs root or CAP_SYS_NICE)")
    p.set_defaults(func=run)


def _refusal(args: argparse.Namespace) -> str:
    """Why these options do not go together ("" when they do)."""
    crsf_rx = args.rx_protocol == "crsf"
    if args.fc_telemetry and not crsf_rx:
        return "--fc-telemetry needs a CRSF receiver (--rx-protocol crsf): SBUS has no back channel"
    if args.fc_telemetry and args.fc_protocol == "crsf":
        return "--fc-telemetry is for an FC fed SBUS; a CRSF FC sends its telemetry on the FC port itself"
    if args.fc_telemetry and args.no_telemetry:
        return "--fc-telemetry and --no-telemetry contradict each other"
    if args.flight_mode_rate is not None and (not crsf_rx or args.no_telemetry):
        return "--flight-mode-rate needs the telemetry path (a CRSF receiver, without --no-telemetry)"
    if args.flight_mode_rate is not None and args.fc_protocol != "crsf" and not args.fc_telemetry:
        return "--flight-mode-rate with an FC fed SBUS needs --fc-telemetry PORT (the telemetry path to the receiver)"
    if args.min_link_quality is not None and not crsf_rx:
        return "--min-link-quality needs a CRSF receiver (SBUS reports no link quality)"
    return ""


def _uplink(args: argparse.Namespace) -> TelemetryUplink | None:
    """The telemetry direction, when this wiring has one: a CRSF receiver and an FC whose
    telemetry reaches us (its own CRSF line, or --fc-telemetry)."""
    if args.rx_protocol != "crsf" or args.no_telemetry:
        return None
    if args.fc_protocol != "crsf" and not args.fc_telemetry:
        return None  # an FC fed SBUS whose telemetry port is not wired to us
    rate = FlightModeConfig().rate_hz if args.flight_mode_rate is None else args.flight_mode_rate
    return TelemetryUplink(FlightModeConfig(rate_hz=rate))


def run(args: argparse.Namespace) -> int:
    why = _refusal(args)
    if why:
        print(f"cyberpilot midlevel: {why}", file=sys.stderr)
        return 2
    try:
        config = SwitchConfig(engage_channel=args.engage_channel, replace=args.replace,
                              debounce_s=args.debounce, stale_after_s=args.stale_after,
                              min_link_quality_pct=args.min_link_quality)
        uplink = _uplink(args)
    except ValueError as e:
        print(f"cyberpilot midlevel: {e}", file=sys.stderr)
        return 2
    if args.realtime is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.realtime))
        except (PermissionError, OSError) as e:
            print(f"cyberpilot midlevel: cannot use SCHED_FIFO priority {args.realtime} ({e}); "
                  "running at normal priority", file=sys.stderr)
    recorder = None
    if args.log:
        from pilot.recorder import Recorder

        # background: encoding and writes off the relay's thread, so recording never delays a frame
        recorder = Recorder(args.log, metadata={"command": "cyberpilot midlevel", "rx": args.rx, "fc": args.fc,
                                                "rx_protocol": args.rx_protocol, "fc_protocol": args.fc_protocol,
                                                "replace": args.replace, "engage_channel": args.engage_channel},
                            clock="monotonic", background=True)
    core = MidLevel(MidLevelSwitch(config), args.rx_protocol, args.fc_protocol,
                    hook=recorder.relay_hook if recorder is not None else None, uplink=uplink)
    try:
        listener = CommandListener(CommandGate(max_age_s=config.stale_after_s),
                                   port=DEFAULT_COMMAND_PORT if args.command_port is None else args.command_port)
        relay = SerialRelay(core, args.rx, args.fc, listener, telemetry_path=args.fc_telemetry)
    except (PortError, OSError) as e:
        print(f"cyberpilot midlevel: {e}", file=sys.stderr)
        return 1
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    ready = {"event": "ready", "rx": args.rx, "rx_protocol": args.rx_protocol, "fc": args.fc,
             "fc_protocol": args.fc_protocol, "command_port": listener.port, "engage_channel": config.engage_channel,
             "telemetry": None if uplink is None else (args.fc_telemetry or args.fc), "pid": os.getpid()}
    if args.json:
        _emit(ready)
    else:
        print(f"midlevel: {args.rx} ({args.rx_protocol}) -> {args.fc} ({args.fc_protocol}), "
              f"commands on udp 127.0.0.1:{listener.port}, engage channel {config.engage_channel}"
              + (f", telemetry from {ready['telemetry']} back to the receiver" if uplink is not None else ""),
              file=sys.stderr, flush=True)
    last = [time.monotonic(), 0]

    def tick() -> None:
        now = time.monotonic()
        if args.stats and now - last[0] >= 1.0:
            snap = stats_snapshot(relay, now - last[0], last[1])
            if args.json:
                _emit(snap)
            else:
                print(stats_line(snap), file=sys.stderr, flush=True)
            last[0], last[1] = now, core.stats.frames_out

    try:
        relay.run(stop, tick)
    finally:
        relay.close()
        if recorder is not None:
            recorder.close()
        if args.json:
            _emit({"event": "stopped", "frames_in": core.stats.frames_in, "frames_out": core.stats.frames_out})
    return 0


def _emit(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def _percentiles_us(samples) -> dict:
    lat = sorted(samples)
    if not lat:
        return {"p50_us": None, "p99_us": None, "max_us": None}
    return {"p50_us": lat[len(lat) // 2] * 1e6, "p99_us": lat[min(len(lat) - 1, int(len(lat) * 0.99))] * 1e6,
            "max_us": lat[-1] * 1e6}


def stats_snapshot(relay: SerialRelay, dt_s: float, frames_out_before: int) -> dict:
    """The relay's figures now, as one JSON-ready dict (the --json stats line). dt_s: s since
    the last snapshot, frames_out_before: frames out at that time (for the rate)."""
    core, st = relay.core, relay.stats
    gate = relay.listener.gate.stats if relay.listener is not None else None
    now = relay.clock()
    snap = {
        "event": "stats",
        "frames_in": core.stats.frames_in, "frames_out": core.stats.frames_out,
        "frames_out_per_s": (core.stats.frames_out - frames_out_before) / dt_s if dt_s > 0 else None,
        "authority": core.switch.authority.name.lower(),
        "engaged": core.switch.authority.name == "CYBER",
        "parser": {"protocol": core.rx_protocol, **dataclasses.asdict(core.parser.stats)},
        "commands": None if gate is None else {**dataclasses.asdict(gate), "rejected": gate.rejected},
        "latency": _percentiles_us(st.latency_s),
        "ports": {"rx_errors": st.rx.errors, "fc_errors": st.fc.errors, "last_rx_error": st.rx.last_error,
                  "last_fc_error": st.fc.last_error, "fc_backlog_drops": st.fc_backlog_drops,
                  "fc_slow_writes": st.fc_slow_writes},
        "hook_errors": core.stats.hook_errors,
        "link_quality_pct": None if (lq := core.link_quality_pct(now)) == LINK_QUALITY_UNKNOWN else lq,
    }  # fmt: skip
    if core.uplink is not None:
        up = core.uplink
        snap["telemetry"] = {"fc_frames": up.stats.fc_frames, "injected": up.stats.injected,
                             "written_to_rx": core.stats.telemetry_to_rx, "rx_backlog_drops": st.rx_backlog_drops,
                             "showing": up.label.value if up.showing(now) else None,
                             "splitter": dataclasses.asdict(up.splitter.stats),
                             "latency": _percentiles_us(st.telemetry_latency_s)}  # fmt: skip
    return snap


def stats_line(snap: dict) -> str:
    """The stats snapshot for people (stderr, once a second)."""
    lat, ps, cmd = snap["latency"], snap["parser"], snap["commands"] or {"accepted": 0, "rejected": 0}
    ms = (lambda v: "-" if v is None else f"{v:.0f}")
    line = (f"midlevel: {snap['frames_out_per_s'] or 0:5.1f} frames/s out | {snap['authority'].upper():5s} | "
            f"in {snap['frames_in']} out {snap['frames_out']} | relay {ms(lat['p50_us'])}/{ms(lat['p99_us'])} us "
            f"p50/p99 | cmds ok {cmd['accepted']} rejected {cmd['rejected']} | rx port errors "
            f"{snap['ports']['rx_errors']} fc {snap['ports']['fc_errors']}"
            + (f" ({snap['ports']['last_rx_error']})" if snap["ports"]["rx_errors"] else "")
            + f" | parser frames {ps['frames']} dropped {ps['dropped']} splices rejected {ps['rejected_splices']}")
    if snap["link_quality_pct"] is not None:
        line += f" | LQ {snap['link_quality_pct']}%"
    if "telemetry" in snap:
        t = snap["telemetry"]
        line += f" | telemetry {t['fc_frames']} from FC, {t['injected']} ours, {t['splitter']['crc_errors']} bad CRC"
    return line
