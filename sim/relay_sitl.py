"""Software-in-the-loop harness around the real mid-level process, over pty pairs.

A simulated receiver writes SBUS frames into one pty, the mid-level (`cyberpilot midlevel`,
its own process) relays them into another, and a simulated flight-controller port reads and
checks what arrives; a simulated high level (its own process) sends stick commands over UDP.
Used by `cyberpilot relay-demo` (sim/cli_relay.py), by the end-to-end tests and by the relay-latency benchmark.

Every receiver frame carries its sequence number in channel 16 (an aux channel, which the
mid-level must pass through bit-exact), so each output frame is matched to its input frame.
"""

from __future__ import annotations

import json
import math
import os
import select
import socket
import subprocess
import sys
import threading
import time
import tty
from dataclasses import dataclass, field

from pilot.midlevel.switch import SwitchConfig
from pilot.rc import channels, sbus
from pilot.rc.frame import RcFrame

SEQ_CHANNEL = 15  # 0-based index of the tag channel (channel 16)
ARM_CHANNEL = 4  # channel 5
_SEQ_RAW_BASE = 173
_SEQ_MODULO = 1600


def try_realtime(priority: int | None) -> None:
    """Put the calling thread under SCHED_FIFO (Linux applies it to this thread only)."""
    if priority is None:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, PermissionError, OSError):
        pass  # measurements then include this harness's own scheduling delays


class PtyPair:
    """A pseudo-terminal: we hold the master fd; the slave path is a serial port for pyserial."""

    def __init__(self) -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo or line editing before the user sets its own mode
        self.slave_path = os.ttyname(self._slave)
        os.set_blocking(self.master, False)

    def close(self) -> None:
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> "PtyPair":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class ScriptedHuman:
    """The human's transmitter: gentle stick motion, armed, channel 8 switched on a schedule.

    engage_windows: (start s, end s) intervals with the engage channel high. switch: the
    mid-level's switch config (the process runs with its defaults): which channel, and the
    switch positions in us.
    """

    engage_windows: tuple[tuple[float, float], ...] = ((3.0, 10.0), (12.0, 1e9))
    switch: SwitchConfig = field(default_factory=SwitchConfig)

    def channels_us(self, t: float, seq: int) -> list[float]:
        ch = [1500.0] * 16
        ch[0] = 1500.0 + 60.0 * math.sin(2 * math.pi * 0.3 * t)  # roll
        ch[1] = 1500.0 + 40.0 * math.sin(2 * math.pi * 0.2 * t)  # pitch
        ch[2] = 1350.0  # throttle below centre: the paper's drone hovers there
        ch[ARM_CHANNEL] = 2000.0  # armed
        ch[5] = 1100.0  # a mode switch the cyber pilot does not own
        high = any(a <= t < b for a, b in self.engage_windows)
        ch[self.switch.engage_channel - 1] = self.switch.switch_us(high)
        ch[SEQ_CHANNEL] = channels.sbus_raw_to_us(_SEQ_RAW_BASE + seq % _SEQ_MODULO)
        return ch


def seq_of(frame: RcFrame) -> int:
    return channels.sbus_us_to_raw(frame.channels_us[SEQ_CHANNEL]) - _SEQ_RAW_BASE


class ReceiverSim(threading.Thread):
    """Writes one SBUS frame every `period_s` into the receiver pty's master."""

    def __init__(self, fd: int, human: ScriptedHuman, period_s: float, t0: float, duration_s: float,
                 realtime_priority: int | None = None):
        super().__init__(daemon=True, name="receiver-sim")
        self.fd, self.human, self.period_s, self.t0, self.duration_s = fd, human, period_s, t0, duration_s
        self.realtime_priority = realtime_priority
        self.sent: dict[int, tuple[float, RcFrame]] = {}  # seq mod 1600 -> (time after write, frame)
        self.count = 0
        self.stop = threading.Event()

    def run(self) -> None:
        try_realtime(self.realtime_priority)
        seq = 0
        next_t = self.t0
        while not self.stop.is_set():
            now = time.monotonic()
            if now - self.t0 > self.duration_s:
                return
            if now < next_t:
                time.sleep(min(next_t - now, 0.002))
                continue
            data = sbus.encode_frame(RcFrame.from_iterable(self.human.channels_us(now - self.t0, seq)))
            frame = sbus.decode_frame(data)  # the values as quantized on the wire
            key = seq % _SEQ_MODULO
            self.sent[key] = (time.monotonic(), frame)  # before the write: the reader may be fast
            try:
                os.write(self.fd, data)
            except BlockingIOError:
                pass  # nobody reads the slave yet: the frame is lost, as on a real wire
            self.sent[key] = (time.monotonic(), frame)
            self.count += 1
            seq += 1
            next_t += self.period_s


@dataclass
class FcObservation:
    t: float  # s, when the first read containing the frame returned
    frame: RcFrame
    latency_s: float | None  # from the input frame's write to this read
    input_frame: RcFrame | None


class FcPortSim(threading.Thread):
    """Reads the flight controller's pty master, parses SBUS, matches frames to inputs."""

    def __init__(self, fd: int, receiver: ReceiverSim, realtime_priority: int | None = None):
        super().__init__(daemon=True, name="fc-sim")
        self.fd, self.receiver = fd, receiver
        self.realtime_priority = realtime_priority
        self.parser = sbus.SbusParser(gap_s=None)
        self.observed: list[FcObservation] = []
        self.stop = threading.Event()

    def run(self) -> None:
        try_realtime(self.realtime_priority)
        while not self.stop.is_set():
            r, _, _ = select.select([self.fd], [], [], 0.05)
            if not r:
                continue
            t = time.monotonic()
            try:
                data = os.read(self.fd, 4096)
            except (BlockingIOError, OSError):
                continue
            for rec in self.parser.feed(data):
                sent = self.receiver.sent.get(seq_of(rec.frame))
                self.observed.append(
                    FcObservation(t, rec.frame, t - sent[0] if sent else None, sent[1] if sent else None)
                )


class MidLevelProcess(subprocess.Popen):
    """`cyberpilot midlevel` as a child process. It binds its command port itself (port 0: any
    free one) and names it in its --json ready line: a port picked beforehand and handed over
    can be taken in between, which made start-up fail now and then on a busy machine. Its
    stdout (a pipe) then carries only the "stopped" line, unless `extra` asks for --stats: a
    caller that does must read them, or the pipe fills and the relay blocks."""

    def __init__(self, rx_path: str, fc_path: str, extra: list[str] | None = None):
        cmd = [sys.executable, "-m", "pilot.cli", "midlevel", "--rx", rx_path, "--fc", fc_path, "--json",
               "--command-port", "0", *(extra or [])]  # fmt: skip
        super().__init__(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.ready: dict = {}

    @property
    def command_port(self) -> int:
        return self.ready["command_port"]

    def wait_ready(self, timeout_s: float = 30.0) -> dict:
        """Block until the ready line (its serial ports open, its socket bound). RuntimeError, with
        its stderr, if it exits first or says nothing within timeout_s (then it is killed)."""
        timer = threading.Timer(timeout_s, self.kill)
        timer.start()
        try:
            line = self.stdout.readline()
        finally:
            timer.cancel()
        try:
            ready = json.loads(line) if line else {}
        except json.JSONDecodeError:
            ready = {}
        if ready.get("event") != "ready":
            self.kill()
            raise RuntimeError(f"the mid-level did not start (said {line.strip()!r}): {self.stderr.read()[-800:]}")
        self.ready = ready
        return ready


def start_midlevel(rx_path: str, fc_path: str, extra: list[str] | None = None,
                   timeout_s: float = 30.0) -> MidLevelProcess:
    """Start the mid-level on these pty paths and return it once it is ready (see MidLevelProcess)."""
    mid = MidLevelProcess(rx_path, fc_path, extra)
    mid.wait_ready(timeout_s)
    return mid


def start_highlevel(command_port: int, rate_hz: float = 100.0) -> subprocess.Popen:
    """Start the stand-in high level and return once it has sent its first command (its
    imports take a second or more on a busy machine: a receiver started before would fly
    the engage window with no commands)."""
    cmd = [sys.executable, "-m", "sim.relay_sitl", "highlevel", str(command_port), str(rate_hz)]
    high = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    if high.stdout.readline().strip() != "sending":
        high.kill()
        raise RuntimeError(f"the stand-in high level did not start (exit {high.wait()})")
    return high


def cyber_sticks(t: float) -> list[float]:
    """What the simulated high level commands: a distinct pattern, easy to tell from the human."""
    ch = [1500.0] * 16
    ch[0] = 1700.0 + 50.0 * math.sin(2 * math.pi * 1.0 * t)
    ch[1] = 1300.0
    ch[2] = 1420.0
    ch[3] = 1550.0
    return ch


def highlevel_main(command_port: int, rate_hz: float) -> None:
    """A stand-in high level: sends cyber_sticks at rate_hz until killed."""
    from pilot.midlevel.command_link import CommandSender

    sender = CommandSender(command_port)
    period = 1.0 / rate_hz
    next_t = time.monotonic()
    first = True
    while True:
        now = time.monotonic()
        sender.send(cyber_sticks(now), now)
        sender.poll_status()
        if first:
            print("sending", flush=True)  # start_highlevel waits for this line
            first = False
        next_t += period
        time.sleep(max(0.0, next_t - time.monotonic()))


@dataclass
class DemoReport:
    frames_sent: int
    frames_out: int
    malformed: int  # frames on the FC wire the parser rejected (must be 0)
    passthrough_violations: int  # non-stick channels that differ from the human's (must be 0)
    cyber_frames: int
    human_frames: int
    latency_s: list[float] = field(default_factory=list)


def classify(obs: FcObservation) -> str:
    """'human' if the FC got the human's sticks, 'cyber' if it got the high level's."""
    if obs.input_frame is None:
        return "unknown"
    return "human" if obs.frame.channels_us[:4] == obs.input_frame.channels_us[:4] else "cyber"


def passthrough_ok(obs: FcObservation) -> bool:
    return obs.input_frame is not None and obs.frame.channels_us[4:] == obs.input_frame.channels_us[4:] and (
        obs.frame.failsafe == obs.input_frame.failsafe
    )


def _percentile(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    v = sorted(values)
    return v[min(len(v) - 1, int(q * len(v)))]


def run_demo(duration_s: float = 20.0, period_s: float = 7e-3, kill_highlevel_at_s: float | None = None) -> int:
    """The main job until the full pipeline exists. Prints live stats; returns an exit code."""
    kill_at = kill_highlevel_at_s if kill_highlevel_at_s is not None else duration_s * 0.75
    human = ScriptedHuman(engage_windows=((duration_s * 0.15, duration_s * 0.5), (duration_s * 0.6, 1e9)))
    with PtyPair() as rx, PtyPair() as fc:
        try:
            mid = start_midlevel(rx.slave_path, fc.slave_path)
        except RuntimeError as e:
            print(f"demo: {e}", file=sys.stderr)
            return 1
        port = mid.command_port
        try:
            high = start_highlevel(port)
        except RuntimeError as e:
            mid.kill()
            print(f"demo: {e}", file=sys.stderr)
            return 1
        t0 = time.monotonic()
        receiver = ReceiverSim(rx.master, human, period_s, t0, duration_s)
        reader = FcPortSim(fc.master, receiver)
        reader.start()
        receiver.start()
        print(f"demo: receiver -> {rx.slave_path} -> mid-level (pid {mid.pid}) -> {fc.slave_path} -> flight controller; "
              f"high level (pid {high.pid}) on udp {port}", flush=True)
        print(f"demo: channel 8 high during {human.engage_windows[0][0]:.0f}-{human.engage_windows[0][1]:.0f} s and "
              f"from {human.engage_windows[1][0]:.0f} s; the high level is killed at {kill_at:.0f} s", flush=True)
        seen = 0
        killed = False
        while receiver.is_alive():
            time.sleep(1.0)
            t = time.monotonic() - t0
            if not killed and t >= kill_at:
                high.kill()
                killed = True
                print(f"demo: t={t:5.1f} s  killed the high level (pid {high.pid})", flush=True)
            new = reader.observed[seen:]
            seen += len(new)
            if new:
                kinds = [classify(o) for o in new]
                who = f"human {kinds.count('human'):3d} / cyber {kinds.count('cyber'):3d}"
                lat = [o.latency_s for o in new if o.latency_s is not None]
                ok = all(passthrough_ok(o) for o in new)
                print(f"demo: t={t:5.1f} s  {len(new):4d} frames/s to FC  flying: {who}  "
                      f"latency p50 {_percentile(lat, 0.5) * 1e3:.2f} ms p99 {_percentile(lat, 0.99) * 1e3:.2f} ms  "
                      f"aux channels bit-exact: {'yes' if ok else 'NO'}", flush=True)
        time.sleep(0.1)
        reader.stop.set()
        reader.join()
        high.kill()
        mid.terminate()
        mid.wait(5)
    obs = reader.observed
    report = DemoReport(
        frames_sent=receiver.count, frames_out=len(obs), malformed=reader.parser.stats.dropped,
        passthrough_violations=sum(not passthrough_ok(o) for o in obs),
        cyber_frames=sum(classify(o) == "cyber" for o in obs), human_frames=sum(classify(o) == "human" for o in obs),
        latency_s=[o.latency_s for o in obs if o.latency_s is not None],
    )
    print(f"demo: {report.frames_sent} frames from the receiver, {report.frames_out} reached the flight controller "
          f"({report.human_frames} with the human's sticks, {report.cyber_frames} with the cyber pilot's); "
          f"malformed {report.malformed}; pass-through violations {report.passthrough_violations}; "
          f"latency p50 {_percentile(report.latency_s, 0.5) * 1e3:.2f} ms, p99 {_percentile(report.latency_s, 0.99) * 1e3:.2f} ms")
    good = report.malformed == 0 and report.passthrough_violations == 0 and report.cyber_frames > 0 and report.frames_out > 0.95 * report.frames_sent
    print("demo: OK" if good else "demo: FAILED", flush=True)
    return 0 if good else 1


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "highlevel":
        highlevel_main(int(sys.argv[2]), float(sys.argv[3]))
    else:
        sys.exit("usage: python -m sim.relay_sitl highlevel PORT RATE_HZ")
