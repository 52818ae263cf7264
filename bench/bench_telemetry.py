"""Telemetry both ways through the real mid-level process (CRSF receiver, CRSF FC, pty pairs):
the added latency of the FC -> receiver direction, and of the RC direction with telemetry
flowing, beside the RC direction alone (the baseline, measured in the same run).

    python -m bench.bench_telemetry [--seconds 10] [--realtime]

RC frames go in at 250 Hz (a 250 Hz ExpressLRS link), FC telemetry at 50 frames/s (battery,
attitude, an MSP reply and the FC's flight mode in turn) and the mid-level adds its own
flight mode at 4 Hz while the engage switch is high. Latency: from the write on one pty
master to the read of the same frame on the other (the relay's scheduling included), by
matching frames byte for byte; a lost or corrupted frame counts as lost.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np

from bench.common import Row, write_result
from pilot.rc import crsf
from pilot.rc import crsf_telemetry as ct
from pilot.rc.frame import RcFrame
from sim import relay_sitl as sitl

RC_PERIOD_S = 0.004
TLM_PERIOD_S = 0.02


def _fc_frames(k: int) -> bytes:
    """The FC's k-th telemetry frame; each is unique (the counter sits in its payload)."""
    kind = k % 4
    if kind == 0:
        return ct.encode_battery(15.0 + (k % 50) / 10, 3.0, k % 5000, 80)
    if kind == 1:
        return ct.encode_attitude((k % 1000) / 1e4, 0.0, 0.5)
    if kind == 2:
        return ct.encode_packet(ct.TYPE_MSP_RESP, bytes((0xEA, 0xC8)) + (k).to_bytes(4, "little") + bytes(16))
    return ct.encode_flight_mode(f"ANGL{k % 1000:03d}")


def _rc_frame(k: int) -> bytes:
    # channels 10 and 11 carry the counter so every frame is unique (up to 10^6); channel 8 high
    return crsf.encode_frame(RcFrame.centered(throttle_index=2).with_channels(
        {7: 2012.0, 9: 988.0 + (k % 1000), 10: 988.0 + (k // 1000 % 1000)}))


class _Reader(threading.Thread):
    """Reads a pty master, splitting CRSF frames and stamping each on arrival."""

    def __init__(self, fd: int):
        super().__init__(daemon=True)
        self.fd, self.stop = fd, threading.Event()
        self.splitter = ct.CrsfSplitter()
        self.seen: dict[bytes, float] = {}
        self.ours = 0

    def run(self) -> None:
        import select

        while not self.stop.is_set():
            r, _, _ = select.select([self.fd], [], [], 0.01)
            if not r:
                continue
            try:
                data = os.read(self.fd, 4096)
            except (BlockingIOError, OSError):
                continue
            t = time.perf_counter()
            for p in self.splitter.feed(data, t):
                if p.raw.startswith(bytes((0xC8,))) and p.frame_type == ct.TYPE_FLIGHT_MODE and b"ANGL" not in p.raw:
                    self.ours += 1
                self.seen.setdefault(p.raw, t)


def _run(seconds: float, telemetry: bool, realtime: bool) -> dict:
    with sitl.PtyPair() as rx, sitl.PtyPair() as fc:
        cmd = [sys.executable, "-m", "pilot.cli", "midlevel", "--rx", rx.slave_path, "--fc", fc.slave_path,
               "--rx-protocol", "crsf", "--fc-protocol", "crsf", "--json",
               "--command-port", "0"] + (["--realtime"] if realtime else []) \
            + ([] if telemetry else ["--no-telemetry"])  # fmt: skip
        mid = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        assert json.loads(mid.stdout.readline())["event"] == "ready"
        to_fc, to_rx = _Reader(fc.master), _Reader(rx.master)
        to_fc.start()
        to_rx.start()
        sent_rc: dict[bytes, float] = {}
        sent_tlm: dict[bytes, float] = {}
        t0 = time.perf_counter()
        k_rc = k_tlm = 0
        while time.perf_counter() - t0 < seconds:
            now = time.perf_counter()
            if now >= t0 + k_rc * RC_PERIOD_S:
                f = _rc_frame(k_rc)
                sent_rc[f] = time.perf_counter()
                os.write(rx.master, f)
                k_rc += 1
            if telemetry and now >= t0 + k_tlm * TLM_PERIOD_S:
                f = _fc_frames(k_tlm)
                sent_tlm[f] = time.perf_counter()
                os.write(fc.master, f)
                k_tlm += 1
            time.sleep(0.0005)
        time.sleep(0.3)
        to_fc.stop.set()
        to_rx.stop.set()
        to_fc.join()
        to_rx.join()
        mid.terminate()
        mid.wait(10)

    def lat(sent: dict, seen: dict) -> tuple[np.ndarray, int]:
        got = [seen[f] - t for f, t in sent.items() if f in seen]
        return np.array(got) * 1e3, len(sent) - len(got)

    rc_ms, rc_lost = lat(sent_rc, to_fc.seen)
    tlm_ms, tlm_lost = lat(sent_tlm, to_rx.seen)
    return {"rc_ms": rc_ms, "rc_lost": rc_lost, "rc_sent": len(sent_rc), "tlm_ms": tlm_ms, "tlm_lost": tlm_lost,
            "tlm_sent": len(sent_tlm), "ours": to_rx.ours}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="s per run")
    ap.add_argument("--realtime", action="store_true", help="run the mid-level under SCHED_FIFO (needs root)")
    args = ap.parse_args(argv)
    alone = _run(args.seconds, telemetry=False, realtime=args.realtime)
    both = _run(args.seconds, telemetry=True, realtime=args.realtime)

    def p(a: np.ndarray, q: float) -> float:
        return float(np.percentile(a, q)) if len(a) else float("nan")

    prio = "SCHED_FIFO" if args.realtime else "normal priority"
    rows = [
        Row("RC latency p50, telemetry flowing", p(both["rc_ms"], 50), "ms", p(alone["rc_ms"], 50), "RC alone",
            higher_is_better=False),
        Row("RC latency p99, telemetry flowing", p(both["rc_ms"], 99), "ms", p(alone["rc_ms"], 99), "RC alone",
            higher_is_better=False, goal="<= 1 ms under --realtime" if args.realtime else "",
            goal_met=p(both["rc_ms"], 99) <= 1.0 if args.realtime else None),
        Row("telemetry latency p50 (FC -> receiver)", p(both["tlm_ms"], 50), "ms", p(alone["rc_ms"], 50),
            "RC alone p50", higher_is_better=False),
        Row("telemetry latency p99 (FC -> receiver)", p(both["tlm_ms"], 99), "ms", p(alone["rc_ms"], 99),
            "RC alone p99", higher_is_better=False),
        Row("RC frames lost, telemetry flowing", float(both["rc_lost"]), "frames", float(alone["rc_lost"]),
            "RC alone", higher_is_better=False, goal="0", goal_met=both["rc_lost"] == 0,
            notes=f"of {both['rc_sent']} sent ({alone['rc_sent']} alone)"),
        Row("telemetry frames lost", float(both["tlm_lost"]), "frames", goal="0", goal_met=both["tlm_lost"] == 0,
            notes=f"of {both['tlm_sent']} sent; {both['ours']} flight-mode frames of ours interleaved"),
    ]
    write_result("telemetry", rows, {"seconds": args.seconds, "priority": prio, "rc_hz": 1 / RC_PERIOD_S,
                                     "telemetry_hz": 1 / TLM_PERIOD_S})


if __name__ == "__main__":
    main()
