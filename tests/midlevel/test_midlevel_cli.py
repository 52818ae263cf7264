"""`cyberpilot midlevel` as scripts drive it: --json output (ready, stats, stopped lines), every
protocol combination with --stats, the telemetry path back to the receiver, and the options
that do not go together. Real processes over pty pairs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest

from pilot.rc import crsf, sbus
from pilot.rc import crsf_telemetry as ct
from pilot.rc.frame import RcFrame
from sim import relay_sitl as sitl

pytestmark = pytest.mark.timeout(60)
ENCODE = {"sbus": sbus.encode_frame, "crsf": crsf.encode_frame}


def start(rx: str, fc: str, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "pilot.cli", "midlevel", "--rx", rx, "--fc", fc, "--json",
           "--command-port", "0", *extra]  # fmt: skip
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def next_json(proc: subprocess.Popen, event: str, timeout_s: float = 10.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        obj = json.loads(line)  # every stdout line is JSON
        if obj["event"] == event:
            return obj
    proc.kill()
    raise AssertionError(f"no {event!r} line; stderr: {proc.stderr.read()}")


def drain(fd: int) -> bytes:
    out = bytearray()
    while True:
        try:
            chunk = os.read(fd, 4096)
        except BlockingIOError:
            return bytes(out)
        if not chunk:
            return bytes(out)
        out += chunk


def stop(proc: subprocess.Popen) -> dict:
    proc.terminate()
    out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    lines = [json.loads(line) for line in out.splitlines()]
    assert lines[-1]["event"] == "stopped"
    return lines[-1]


@pytest.mark.realtime
@pytest.mark.parametrize("rx_protocol", ["sbus", "crsf"])
@pytest.mark.parametrize("fc_protocol", ["sbus", "crsf"])
def test_stats_json_in_every_protocol_combination(rx_protocol, fc_protocol):
    with sitl.PtyPair() as rx, sitl.PtyPair() as fc:
        mid = start(rx.slave_path, fc.slave_path, "--rx-protocol", rx_protocol, "--fc-protocol", fc_protocol,
                    "--stats")
        ready = next_json(mid, "ready")
        assert (ready["rx_protocol"], ready["fc_protocol"]) == (rx_protocol, fc_protocol)
        frame = RcFrame.centered(throttle_index=2)
        for k in range(60):
            os.write(rx.master, ENCODE[rx_protocol](frame.with_channels({9: 1000.0 + k})))
            if rx_protocol == "crsf" and k % 20 == 0:
                os.write(rx.master, ct.encode_link_statistics(-60, -65, 93, 7))
            time.sleep(0.007)
            drain(fc.master)
        stats = next_json(mid, "stats")
        while stats["frames_in"] < 60:
            stats = next_json(mid, "stats")
        assert stats["frames_out"] == stats["frames_in"] == 60  # the human's frames, every one
        assert stats["authority"] == "human" and stats["parser"]["protocol"] == rx_protocol
        assert stats["parser"]["dropped"] == 0 and stats["commands"]["rejected"] == 0
        assert stats["latency"]["p99_us"] is not None
        assert stats["link_quality_pct"] == (93 if rx_protocol == "crsf" else None)
        assert ("telemetry" in stats) == (rx_protocol == fc_protocol == "crsf")  # a CRSF FC's own line
        assert stop(mid)["frames_out"] == 60


@pytest.mark.realtime
@pytest.mark.parametrize("fc_protocol", ["crsf", "sbus"])
def test_fc_telemetry_reaches_the_receiver_and_the_transmitter_sees_who_flies(fc_protocol):
    """A CRSF FC's telemetry comes back on its own line; an FC fed SBUS sends it on another
    UART (--fc-telemetry). Either way the receiver gets the FC's frames byte for byte, never
    the corrupt ones, and our flight mode while the engage switch is high."""
    with sitl.PtyPair() as rx, sitl.PtyPair() as fc, sitl.PtyPair() as tlm:
        extra = ["--fc-telemetry", tlm.slave_path] if fc_protocol == "sbus" else []
        mid = start(rx.slave_path, fc.slave_path, "--rx-protocol", "crsf", "--fc-protocol", fc_protocol,
                    "--flight-mode-rate", "20", *extra)
        ready = next_json(mid, "ready")
        assert ready["telemetry"] == (tlm.slave_path if fc_protocol == "sbus" else fc.slave_path)
        fc_line = tlm.master if fc_protocol == "sbus" else fc.master
        battery, attitude = ct.encode_battery(15.2, 3.1, 200, 80), ct.encode_attitude(0.01, -0.02, 1.5)
        bad = bytearray(battery)
        bad[5] ^= 0x40
        high = RcFrame.centered(throttle_index=2).with_channels({7: 2012.0})  # channel 8 high, no high level
        got = bytearray()
        for k in range(40):
            os.write(rx.master, crsf.encode_frame(high))
            if k % 4 == 0:
                os.write(fc_line, battery + bytes(bad) + attitude)
            time.sleep(0.007)
            got += drain(rx.master)
            drain(fc.master)
        time.sleep(0.1)
        got += drain(rx.master)
        stop(mid)
    packets = ct.CrsfSplitter().feed(bytes(got))
    fc_frames = [p.raw for p in packets if p.frame_type != ct.TYPE_FLIGHT_MODE]
    modes = {ct.decode_telemetry(p.raw)["mode"] for p in packets if p.frame_type == ct.TYPE_FLIGHT_MODE}
    assert fc_frames == [battery, attitude] * 10  # byte for byte, in order, the corrupt copy never
    assert len(got) == sum(len(p.raw) for p in packets)  # nothing else on the receiver's wire
    assert modes == {"HUMAN"}  # switch high, no cyber pilot commanding: the human still flies


@pytest.mark.parametrize("args, words", [
    (["--rx-protocol", "sbus", "--fc-telemetry", "X"], "SBUS has no back channel"),
    (["--rx-protocol", "crsf", "--fc-protocol", "crsf", "--fc-telemetry", "X"], "on the FC port itself"),
    (["--rx-protocol", "crsf", "--no-telemetry", "--flight-mode-rate", "2"], "--flight-mode-rate"),
    (["--rx-protocol", "crsf", "--flight-mode-rate", "2"], "needs --fc-telemetry"),
    (["--min-link-quality", "50"], "SBUS reports no link quality"),
    (["--rx-protocol", "crsf", "--min-link-quality", "150"], "min_link_quality_pct"),
])
def test_options_that_do_not_go_together_are_refused(args, words):
    out = subprocess.run([sys.executable, "-m", "pilot.cli", "midlevel", "--rx", "/dev/null", "--fc", "/dev/null",
                          *args], capture_output=True, text=True, timeout=30)
    assert out.returncode == 2 and words in out.stderr and "Traceback" not in out.stderr
