"""The real mid-level process relaying over pty pairs: takeover, a killed high level, bad
ports, and a receiver unplugged mid-flight."""

import os
import json
import subprocess
import sys
import time

import pytest
import serial

from pilot.midlevel.switch import SwitchConfig
from sim import relay_sitl as sitl
from pilot.rc import sbus

pytestmark = pytest.mark.timeout(120)


@pytest.fixture
def ptys():
    with sitl.PtyPair() as rx, sitl.PtyPair() as fc:
        yield rx, fc


@pytest.mark.realtime
def test_takeover_and_killed_high_level_end_to_end(ptys):
    rx, fc = ptys
    mid = sitl.start_midlevel(rx.slave_path, fc.slave_path)
    high = sitl.start_highlevel(mid.command_port)
    try:
        time.sleep(0.5)  # the high level is sending
        human = sitl.ScriptedHuman(engage_windows=((0.5, 2.0), (2.5, 1e9)))
        t0 = time.monotonic()
        receiver = sitl.ReceiverSim(rx.master, human, 0.007, t0, duration_s=4.5)
        reader = sitl.FcPortSim(fc.master, receiver)
        reader.start()
        receiver.start()
        time.sleep(3.5)
        high.kill()  # the high level dies mid-flight, the human keeps ch8 high
        t_kill = time.monotonic() - t0
        receiver.join()
        time.sleep(0.1)
        reader.stop.set()
        reader.join()
        assert mid.poll() is None, "the relay must survive the high level"
    finally:
        high.kill()
        mid.terminate()
        mid.wait(5)

    # What matters on a loaded machine (timing figures are the benches'): nothing malformed,
    # nearly every frame through and in order, the switch's rules frame by frame.
    obs = reader.observed
    assert reader.parser.stats.dropped == 0 and reader.parser.stats.skipped_bytes == 0  # nothing malformed
    assert len(obs) >= 0.97 * receiver.count
    seqs = [sitl.seq_of(o.frame) for o in obs]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs), "frames out of order or doubled"
    assert all(sitl.passthrough_ok(o) for o in obs), "aux channels must pass bit-exact"

    def t_of(o):
        return o.t - t0

    def engage_high(o):
        return SwitchConfig().reads_high(o.input_frame.channels_us, engaged=False)

    kinds = [(t_of(o), sitl.classify(o), engage_high(o)) for o in obs]
    # Before the first window: the human.
    assert all(k == "human" for t, k, _ in kinds if t < 0.5)
    # Engaged, never before the debounce (0.2 s after ch8 went high; a frame is read after the
    # mid-level decided it, so the read time bounds the decision from above), within the window.
    first_cyber = next(t for t, k, _ in kinds if k == "cyber")
    assert 0.5 + 0.2 <= first_cyber + 0.01
    assert any(k == "cyber" and 0.5 < o.t - o.latency_s - t0 < 2.0 for o, (_, k, _) in zip(obs, kinds))
    # Takeover: every frame whose input had ch8 low carries the human's sticks.
    assert all(k == "human" for t, k, high in kinds if not high)
    # After the kill: commands go stale within 100 ms and the human's sticks pass through: every
    # frame the receiver sent after that (+ 20 ms for a datagram in flight), however late a
    # starved process relayed or read it.
    late = [k for o, (_, k, _) in zip(obs, kinds) if o.t - o.latency_s - t0 > t_kill + 0.1 + 0.02]
    assert late and all(k == "human" for k in late)
    # And the cyber pilot did fly in the second window until the kill.
    assert any(k == "cyber" for t, k, _ in kinds if 2.8 < t < t_kill)


def test_missing_port_is_a_clear_error(ptys):
    rx, _ = ptys
    out = subprocess.run(
        [sys.executable, "-m", "pilot.cli", "midlevel", "--rx", rx.slave_path, "--fc", "/dev/does-not-exist",
         "--command-port", "0"],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert out.returncode == 1
    assert "flight controller port /dev/does-not-exist does not exist" in out.stderr


def test_busy_port_is_a_clear_error(ptys):
    rx, fc = ptys
    holder = serial.Serial(rx.slave_path, exclusive=True)
    try:
        out = subprocess.run(
            [sys.executable, "-m", "pilot.cli", "midlevel", "--rx", rx.slave_path, "--fc", fc.slave_path,
             "--command-port", "0"],
            capture_output=True, text=True, timeout=30,
        )  # fmt: skip
    finally:
        holder.close()
    assert out.returncode == 1
    assert f"cannot open receiver port {rx.slave_path}" in out.stderr and "another process" in out.stderr


@pytest.mark.realtime
def test_receiver_unplugged_mid_flight_stops_output_and_relay_survives():
    rx, fc = sitl.PtyPair(), sitl.PtyPair()
    mid = sitl.start_midlevel(rx.slave_path, fc.slave_path, ["--stats"])
    try:
        human = sitl.ScriptedHuman(engage_windows=())
        receiver = sitl.ReceiverSim(rx.master, human, 0.007, time.monotonic(), duration_s=10.0)
        reader = sitl.FcPortSim(fc.master, receiver)
        reader.start()
        receiver.start()
        time.sleep(1.0)
        receiver.stop.set()
        receiver.join()
        rx.close()  # unplug: the receiver's tty hangs up under the mid-level
        n_before = len(reader.observed)
        time.sleep(1.5)
        assert mid.poll() is None, "the relay must survive an unplugged receiver"
        reader.stop.set()
        reader.join()
        assert n_before > 0
        # nearly every frame sent came through, and nothing after the unplug: every frame read
        # is one the receiver sent (read times on a loaded machine say nothing about invention)
        assert len(reader.observed) >= 0.97 * receiver.count
        assert len(reader.observed) <= receiver.count
        assert all(o.input_frame is not None and o.frame.channels_us == o.input_frame.channels_us
                   for o in reader.observed), "no frames may be invented"
        mid.terminate()
        lines = [json.loads(line) for line in mid.communicate(timeout=10)[0].splitlines()]  # every line is JSON
        stats = [o for o in lines if o["event"] == "stats"]
        assert len(stats) >= 2  # --stats reports once a second
        # the hang-up was seen, and reopening is tried
        assert stats[-1]["ports"]["rx_errors"] >= 1 and stats[-1]["ports"]["last_rx_error"]
        assert lines[-1]["event"] == "stopped"
    finally:
        mid.terminate()
        mid.wait(5)
        fc.close()


@pytest.mark.realtime
def test_crsf_receiver_bridged_to_sbus_flight_controller_over_ptys(ptys):
    """The paper's "regenerate the signal in any protocol": CRSF in at 420 kbaud, SBUS out."""
    from pilot.rc import crsf
    from pilot.rc.frame import RcFrame

    rx, fc = ptys
    mid = sitl.start_midlevel(rx.slave_path, fc.slave_path, ["--rx-protocol", "crsf"])
    try:
        sent = []
        parser = sbus.SbusParser(gap_s=None)
        got = []
        for k in range(100):
            frame = RcFrame.from_iterable([1000.0 + 5 * k + i for i in range(16)])
            os.write(rx.master, crsf.encode_frame(frame))
            sent.append(crsf.decode_frame(crsf.encode_frame(frame)))
            time.sleep(0.004)
            try:
                got += parser.feed(os.read(fc.master, 4096))
            except BlockingIOError:
                pass
        deadline = time.monotonic() + 1.0
        while len(got) < len(sent) and time.monotonic() < deadline:
            time.sleep(0.01)
            try:
                got += parser.feed(os.read(fc.master, 4096))
            except BlockingIOError:
                pass
    finally:
        mid.terminate()
        mid.wait(5)
    assert len(got) >= len(sent) - 1  # the SBUS side's first frame waits for its sync partner
    for out, want in zip(got[::-1], sent[::-1]):
        assert max(abs(a - b) for a, b in zip(out.frame.channels_us, want.channels_us)) <= 0.63


def test_a_relay_preempted_in_a_write_keeps_its_port(ptys, monkeypatch):
    """bench_relay lost every frame after ~18 s in one run of two: pyserial's write raised
    its 50 ms write timeout because the relay, at normal priority on a loaded CPU, was not
    scheduled for 50 ms inside the call (all bytes written); the relay closed the port, and
    reopening a pty raised termios.error, which killed the process. Now the write is timed
    only while it waits for the port, and a failed reopen is a PortError (retried)."""
    from pilot.midlevel.relay import MidLevel
    from pilot.midlevel.serial_relay import SerialRelay
    from pilot.serial_port import PortError, open_port

    rx, fc = ptys
    relay = SerialRelay(MidLevel(), rx.slave_path, fc.slave_path, None)
    try:
        real_write = os.write
        clock = [0.0]

        def preempted_write(fd, data):  # 80 ms pass while the process is not running
            clock[0] += 0.080
            return real_write(fd, data)

        monkeypatch.setattr(time, "monotonic", lambda: clock[0])
        monkeypatch.setattr(os, "write", preempted_write)
        frame = sbus.encode_frame(sitl.RcFrame.centered())
        relay._write(frame, 0.0)
        monkeypatch.undo()
        assert relay.fc.port is not None and relay.stats.fc.errors == 0
        assert os.read(fc.master, 100) == frame
    finally:
        relay.close()
    with pytest.raises(PortError, match="cannot open"):
        open_port(fc.slave_path, "sbus")  # a pty once configured refuses tcsetattr again


def test_a_backed_up_port_skips_frames_and_a_stuck_one_is_an_error(ptys):
    """Nobody reads the flight controller's port: frames go in whole until it is full; then a
    frame is skipped (nothing of it written), or, if only part of it fit and no room comes
    within the wait, the port counts as dead (TimeoutError: the relay closes it)."""
    from pilot.midlevel.serial_relay import _write_whole

    _, fc = ptys
    fd = os.open(fc.slave_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        frame = bytes(range(25))
        whole, stuck = 0, False
        for _ in range(10_000):
            try:
                r = _write_whole(fd, frame, 0.01)
            except TimeoutError:
                stuck = True
                break
            if r is None:
                break
            whole += 1  # written whole, maybe after waiting for room
        data = b""
        while True:
            try:
                chunk = os.read(fc.master, 65536)
            except BlockingIOError:
                break
            if not chunk:
                break
            data += chunk
        assert whole > 10 and data[: 25 * whole] == frame * whole
        assert len(data) == 25 * whole or (stuck and len(data) < 25 * (whole + 1))
    finally:
        os.close(fd)
