"""Relay latency over pty pairs: the real mid-level process between a simulated receiver and
a simulated flight-controller port, at a 7 ms frame period, with a competing CPU load.

The mid-level is measured twice: at normal priority, and with `--realtime` (SCHED_FIFO), as
it should run on board. Latency is from the write of an input frame's last byte into the
receiver pty to the read that brings the output frame's first byte from the flight-controller
pty (ptys have no wire
time; on a real UART the 3.0 ms of one SBUS frame on the wire comes on top, once, for any
store-and-forward relay). Baseline, same run and load: a byte-copy relay (read -> write, no
decoding, no decisions), the least any relay process can cost here.

Each mid-level run is repeated (--repeat): a loss that shows in one run of two is caught, and
a mid-level process that dies mid-run is reported as such (its stderr goes to a file, never
to an unread pipe that could block it).

    python -m bench.bench_relay [--duration 60] [--period 0.007] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import subprocess
import sys
import tempfile
import time

from bench.common import Row, write_result
from sim import relay_sitl as sitl


def _burn(stop_at: float) -> None:
    """Competing load: one busy process pinned to the last core."""
    try:
        os.sched_setaffinity(0, {os.cpu_count() - 1})
    except (AttributeError, OSError):
        pass
    x = 0
    while time.monotonic() < stop_at:
        x += 1


def _copy_relay(rx_path: str, fc_path: str) -> None:
    """The baseline: forward bytes as they come, through the same pyserial ports."""
    import selectors

    from pilot.serial_port import open_port

    rx, fc = open_port(rx_path, "sbus", "receiver"), open_port(fc_path, "sbus", "flight controller")
    sel = selectors.DefaultSelector()
    sel.register(rx.fileno(), selectors.EVENT_READ)
    print("copy relay: ready", file=sys.stderr, flush=True)
    while True:
        if sel.select(0.1):
            data = rx.read(4096)
            if data:
                fc.write(data)


def _wait_ready(log, proc: subprocess.Popen, timeout_s: float = 20.0) -> None:
    """Wait for the relay's first stderr line (it prints one once its ports are open)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        log.seek(0)
        if log.readline().endswith("\n"):
            return
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    log.seek(0)
    raise RuntimeError(f"relay did not start: {log.read()}")


def measure(kind: str, duration_s: float, period_s: float) -> dict:
    with sitl.PtyPair() as rx, sitl.PtyPair() as fc, tempfile.TemporaryFile("w+") as log:
        if kind.startswith("midlevel"):
            extra = ["--realtime"] if kind == "midlevel-realtime" else []
            # port 0: the relay binds a free port itself and names it in its ready line
            cmd = [sys.executable, "-m", "pilot.cli", "midlevel", "--rx", rx.slave_path, "--fc", fc.slave_path,
                   "--json", "--command-port", "0", *extra]  # fmt: skip
            relay = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, text=True)
            ready = relay.stdout.readline()  # once its ports are open
            if not ready:
                relay.wait()
                log.seek(0)
                raise RuntimeError(f"relay did not start: {log.read()}")
            high = sitl.start_highlevel(json.loads(ready)["command_port"])
        else:
            relay = subprocess.Popen([sys.executable, "-m", "bench.bench_relay", "--copy", rx.slave_path, fc.slave_path],
                                     stderr=log, text=True)
            high = None
            _wait_ready(log, relay)
        time.sleep(0.5)
        load = multiprocessing.Process(target=_burn, args=(time.monotonic() + duration_s + 2.0,), daemon=True)
        load.start()
        # Channel 8 high from 1 s: the measured path includes the engaged cyber pilot.
        human = sitl.ScriptedHuman(engage_windows=((1.0, 1e9),))
        t0 = time.monotonic()
        # The harness threads run under SCHED_FIFO (priority 60, above the relay's 50) where
        # allowed, so the figures are the relay's delays and not the measuring threads'.
        receiver = sitl.ReceiverSim(rx.master, human, period_s, t0, duration_s, realtime_priority=60)
        reader = sitl.FcPortSim(fc.master, receiver, realtime_priority=60)
        reader.start()
        receiver.start()
        last_report = t0
        while receiver.is_alive():
            receiver.join(timeout=1.0)
            if time.monotonic() - last_report >= 10.0:
                last_report = time.monotonic()
                print(f"  {kind}: {last_report - t0:4.0f} s / {duration_s:.0f} s, {len(reader.observed)} frames",
                      file=sys.stderr, flush=True)
        time.sleep(0.1)
        reader.stop.set()
        reader.join()
        load.terminate()
        exit_code = relay.poll()  # None: still running, as it should be
        for p in (relay, high):
            if p is not None:
                p.kill()
                p.wait()
        log.seek(0)
        died = "" if exit_code is None else log.read()[-2000:]
    lat = sorted(o.latency_s for o in reader.observed if o.latency_s is not None)
    cyber = sum(sitl.classify(o) == "cyber" for o in reader.observed)

    def pct(q: float) -> float:
        return lat[min(len(lat) - 1, int(q * len(lat)))] * 1e6

    return {
        "sent": receiver.count, "received": len(reader.observed), "lost": receiver.count - len(reader.observed),
        "malformed": reader.parser.stats.dropped, "cyber_frames": cyber, "relay_exit": exit_code, "relay_died": died,
        "p50_us": pct(0.5), "p99_us": pct(0.99), "max_us": lat[-1] * 1e6,
    }  # fmt: skip


def _worst(runs: list[dict]) -> dict:
    """The run with the most lost frames, plus totals over all runs."""
    worst = dict(max(runs, key=lambda r: (r["lost"], r["p99_us"])))
    worst["lost_total"] = sum(r["lost"] for r in runs)
    worst["sent_total"] = sum(r["sent"] for r in runs)
    worst["deaths"] = sum(r["relay_exit"] is not None for r in runs)
    worst["runs"] = [{k: v for k, v in r.items() if k != "relay_died"} for r in runs]
    worst["p99_us"] = max(r["p99_us"] for r in runs)
    return worst


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0, help="s per measured relay")
    ap.add_argument("--period", type=float, default=0.007, help="s between receiver frames")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each mid-level setting")
    ap.add_argument("--copy", nargs=2, metavar=("RX", "FC"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.copy:
        _copy_relay(*args.copy)
        return
    print(f"relay latency: {args.duration:.0f} s per relay at {args.period * 1e3:.0f} ms, one core loaded, "
          f"{args.repeat} runs per mid-level setting", file=sys.stderr, flush=True)
    base = measure("copy", args.duration, args.period)
    ours = _worst([measure("midlevel", args.duration, args.period) for _ in range(args.repeat)])
    rt = _worst([measure("midlevel-realtime", args.duration, args.period) for _ in range(args.repeat)])
    for name, r in (("midlevel", ours), ("midlevel --realtime", rt)):
        for run in r["runs"]:
            if run["relay_exit"] is not None:
                print(f"{name}: the relay process exited ({run['relay_exit']}) mid-run", file=sys.stderr)
    n = args.repeat
    rows = [
        Row("relay latency p50", ours["p50_us"], "us", base["p50_us"], "byte-copy relay", higher_is_better=False,
            notes=f"worst run of {n}"),
        Row("relay latency p99", ours["p99_us"], "us", base["p99_us"], "byte-copy relay", higher_is_better=False,
            goal="<= 1000 us", goal_met=ours["p99_us"] <= 1000.0, notes=f"worst of {n} runs"),
        Row("relay latency max", ours["max_us"], "us", base["max_us"], "byte-copy relay", higher_is_better=False),
        Row("frames lost, worst run", ours["lost"], "frames", base["lost"], "byte-copy relay", higher_is_better=False,
            goal="0", goal_met=ours["lost"] == 0, notes=f"of {ours['sent']} sent; {ours['lost_total']} of "
                                                          f"{ours['sent_total']} over {n} runs"),
        Row("frames lost, all runs", 100.0 * ours["lost_total"] / max(1, ours["sent_total"]), "%",
            goal="< 0.1 %", goal_met=ours["lost_total"] < 0.001 * ours["sent_total"],
            notes="false drops of good frames at normal priority on a loaded CPU"),
        Row("relay process deaths", ours["deaths"] + rt["deaths"], "runs", goal="0",
            goal_met=ours["deaths"] + rt["deaths"] == 0, notes=f"of {2 * n} mid-level runs"),
        Row("malformed frames at FC", ours["malformed"], "frames", goal="0", goal_met=ours["malformed"] == 0),
        Row("frames flown by the cyber pilot", ours["cyber_frames"], "frames", notes="channel 8 high from 1 s"),
        # On board the mid-level should run under SCHED_FIFO (the service files of the deploy issue
        # will set it): the same figures with it.
        Row("relay latency p50, --realtime", rt["p50_us"], "us", base["p50_us"], "byte-copy relay",
            higher_is_better=False),
        Row("relay latency p99, --realtime", rt["p99_us"], "us", base["p99_us"], "byte-copy relay",
            higher_is_better=False, goal="<= 1000 us", goal_met=rt["p99_us"] <= 1000.0, notes=f"worst of {n} runs"),
        Row("relay latency max, --realtime", rt["max_us"], "us", base["max_us"], "byte-copy relay",
            higher_is_better=False),
        Row("frames lost, --realtime, worst run", rt["lost"], "frames", base["lost"], "byte-copy relay",
            higher_is_better=False, goal="0", goal_met=rt["lost"] == 0, notes=f"of {rt['sent']} sent"),
        Row("malformed frames at FC, --realtime", rt["malformed"], "frames", goal="0", goal_met=rt["malformed"] == 0),
    ]  # fmt: skip
    write_result("relay", rows, {"duration_s": args.duration, "period_s": args.period, "repeat": n,
                                 "load": "1 busy process", "copy_relay": base, "midlevel": ours,
                                 "midlevel_realtime": rt, "wire_floor_us": 3000.0,
                                 "wire_floor_note": "25 bytes at 100 kbaud 8E2, not on ptys"})


if __name__ == "__main__":
    main()
