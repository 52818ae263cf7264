"""The mid-level's on-board edge: `SerialRelay` runs pilot.midlevel.relay's I/O-free `MidLevel`
core between two serial ports (receiver and flight controller, optionally the FC's own
telemetry line) and the UDP command listener, with port recovery and live stats.

The core decides every frame; this module only moves bytes: it reads the receiver port with
the read's times, writes whole frames to the FC port, answers each output frame with a
status datagram, and reopens a port that failed (a receiver unplugged mid-flight).
"""

from __future__ import annotations

import os
import select
import selectors
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import serial

from pilot.midlevel.command_link import CommandListener, CyberPilotKind, StickCommand
from pilot.midlevel.relay import MidLevel
from pilot.rc.channels import Protocol
from pilot.serial_port import PortError, open_port


def _write_whole(fd: int, data: bytes, wait_s: float) -> float | None:
    """Write all of `data` to a non-blocking fd, so no partial frame is left on the wire.

    Returns the s spent waiting for room (0.0 mostly), or None if the port took nothing
    (backed up: the caller skips the frame). Only time spent waiting for the port counts
    against wait_s, never time the process was not running; a port that takes part of a
    frame and then no more for wait_s raises TimeoutError (a dead port).
    """
    view = memoryview(data)
    waited = 0.0
    while view:
        try:
            n = os.write(fd, view)
        except BlockingIOError:
            n = 0
        if n == 0 and len(view) == len(data):
            return None
        view = view[n:]
        if view:
            if waited >= wait_s:
                raise TimeoutError(f"port took {len(data) - len(view)} of {len(data)} bytes, then none for {waited:.3f} s")
            t0 = time.monotonic()
            select.select([], [fd], [], wait_s - waited)
            waited += time.monotonic() - t0
    return waited


@dataclass
class PortStats:
    opens: int = 0
    errors: int = 0
    last_error: str = ""


@dataclass
class SerialRelayStats:
    rx: PortStats = field(default_factory=PortStats)
    fc: PortStats = field(default_factory=PortStats)
    tlm: PortStats = field(default_factory=PortStats)  # the FC's telemetry line, when it is its own port
    fc_backlog_drops: int = 0  # frames not written because the FC port was backed up
    fc_slow_writes: int = 0  # writes that had to wait for room in the FC port
    rx_backlog_drops: int = 0  # telemetry frames not written because the receiver port was backed up
    latency_s: deque = field(default_factory=lambda: deque(maxlen=2000))  # read -> written
    telemetry_latency_s: deque = field(default_factory=lambda: deque(maxlen=2000))  # FC read -> receiver written


class _ManagedPort:
    """A serial port that reopens itself after errors (a receiver unplugged mid-flight)."""

    def __init__(self, path: str, protocol: Protocol, role: str, stats: PortStats, reopen_interval_s: float):
        self.path, self.protocol, self.role, self.stats = path, protocol, role, stats
        self.reopen_interval_s = reopen_interval_s
        self.port: serial.Serial | None = None
        self._next_try = 0.0

    def ensure_open(self, now: float) -> bool:
        if self.port is not None:
            return True
        if now < self._next_try:
            return False
        self._next_try = now + self.reopen_interval_s
        try:
            self.port = open_port(self.path, self.protocol, self.role)
            self.stats.opens += 1
            return True
        except PortError as e:
            self._fail(str(e))
            return False

    def fail(self, error: Exception) -> None:
        self._fail(f"{type(error).__name__}: {error}")
        if self.port is not None:
            try:
                self.port.close()
            except Exception:  # noqa: BLE001 - closing a dead port may fail too
                pass
            self.port = None

    def _fail(self, message: str) -> None:
        self.stats.errors += 1
        self.stats.last_error = message


class SerialRelay:
    """The mid-level process: receiver port -> MidLevel -> flight-controller port, and with a
    telemetry uplink (core.uplink, CRSF receivers) the FC's CRSF telemetry back to the receiver:
    read from the FC port itself when the FC speaks CRSF (its TX line), or from `telemetry_path`
    (a CRSF telemetry port of an FC fed SBUS).

    Ports are opened once at start (errors there are raised to the caller with a clear
    message) and reopened every `reopen_interval_s` if they fail later. Commands arrive on the
    CommandListener; each output frame is answered with a status datagram to the high level.
    """

    def __init__(
        self,
        core: MidLevel,
        rx_path: str,
        fc_path: str,
        listener: CommandListener | None,
        reopen_interval_s: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
        telemetry_path: str | None = None,
        pilot_timeout_s: float = 2.0,
    ):
        if core.uplink is not None and core.rx_protocol != "crsf":
            raise ValueError("telemetry needs a CRSF receiver: SBUS has no back channel to the transmitter")
        if core.uplink is not None and core.fc_protocol != "crsf" and telemetry_path is None:
            raise ValueError("the FC is fed SBUS: give the port its CRSF telemetry comes out of (telemetry_path)")
        if telemetry_path is not None and core.uplink is None:
            raise ValueError("telemetry_path given without a telemetry uplink (MidLevel(uplink=...))")
        self.core = core
        self.listener = listener
        self.clock = clock
        self.stats = SerialRelayStats()
        self.rx = _ManagedPort(rx_path, core.rx_protocol, "receiver", self.stats.rx, reopen_interval_s)
        self.fc = _ManagedPort(fc_path, core.fc_protocol, "flight controller", self.stats.fc, reopen_interval_s)
        # the port the FC's telemetry comes out of: its own line (CRSF FC) or a separate one
        self.tlm: _ManagedPort | None = None
        if telemetry_path is not None:
            self.tlm = _ManagedPort(telemetry_path, "crsf", "FC telemetry", self.stats.tlm, reopen_interval_s)
        elif core.uplink is not None:
            self.tlm = self.fc
        self.pilot_timeout_s = pilot_timeout_s  # s: a pilot message older than this is unknown
        self.command: StickCommand | None = None
        self._status_seq = 0
        self._selector = selectors.DefaultSelector()
        self._rx_registered: serial.Serial | None = None
        self._tlm_registered: serial.Serial | None = None
        ports = [self.rx, self.fc] + ([self.tlm] if self.tlm is not None and self.tlm is not self.fc else [])
        for port in ports:  # fail loudly at start: wrong path, busy port
            port.port = open_port(port.path, port.protocol, port.role)
            port.stats.opens += 1
        if listener is not None:
            self._selector.register(listener.fileno(), selectors.EVENT_READ, "cmd")

    def poll(self, timeout_s: float = 0.02) -> None:
        """One turn of the loop: wait for receiver bytes or commands, relay, check timeouts."""
        now = self.clock()
        if self.rx.ensure_open(now) and self._rx_registered is not self.rx.port:
            if self._rx_registered is not None:
                self.core.parser.reset()  # a reopened port starts mid-frame: sync again
            self._selector.register(self.rx.port.fileno(), selectors.EVENT_READ, "rx")
            self._rx_registered = self.rx.port
        self.fc.ensure_open(now)
        if self.tlm is not None and self.tlm.ensure_open(now) and self._tlm_registered is not self.tlm.port:
            self._selector.register(self.tlm.port.fileno(), selectors.EVENT_READ, "tlm")
            self._tlm_registered = self.tlm.port
        decide_at = self.core.parser.decided_by()  # a frame held for the byte after it: wake to release it
        if decide_at is not None:
            timeout_s = min(timeout_s, max(0.0, decide_at - self.clock()) + 1e-4)
        ready = {key.data for key, _ in self._selector.select(timeout_s)}
        now = self.clock()
        if "cmd" in ready and self.listener is not None:
            cmd = self.listener.drain(now)
            if cmd is not None:
                self.command = cmd
            pilot = self.listener.pilot
            fresh = pilot is not None and now - pilot[1] <= self.pilot_timeout_s
            self.core.pilot_kind = pilot[0] if fresh else CyberPilotKind.UNKNOWN
        if "tlm" in ready:
            self._telemetry(now)
        if self.tlm is not None:
            frame = self.core.telemetry_poll(now)
            if frame:
                self._write_rx(frame, now)
        if "rx" in ready:
            self._relay(now)
        elif self.rx.port is not None:
            t_read = self.clock()
            if self.core.on_rx_idle(t_read, self.command, write=lambda b: self._write(b, t_read)):
                self._reply()
        self.core.check_rx_timeout(self.clock())

    def _read(self, managed: _ManagedPort) -> bytes:
        """What a ready port holds (up to 4096 bytes); b"" after a failure (the port is failed,
        and reopened later)."""
        try:
            return managed.port.read(4096)
        except (serial.SerialException, OSError) as e:
            self._fail(managed, e)
            return b""

    def _relay(self, t_read: float) -> None:
        data = self._read(self.rx)
        if not data:
            return
        t_done = self.clock()  # with t_read, brackets the read for the parser's gap inference
        out = self.core.on_rx_bytes(data, t_read, self.command, write=lambda b: self._write(b, t_read),
                                    read_end_s=t_done)
        if out:
            self._reply()

    def _telemetry(self, t_read: float) -> None:
        """FC telemetry -> receiver: whole frames only (the uplink splits the stream)."""
        data = self._read(self.tlm)
        if data:
            out = self.core.on_fc_bytes(data, t_read)
            if out:
                self._write_rx(out, t_read)

    def _write_rx(self, out: bytes, t_read: float) -> None:
        """Telemetry frames -> the receiver port (its RX pin)."""
        if self._write_frames(self.rx, out) is None:
            self.stats.rx_backlog_drops += 1
        elif self.rx.port is not None:
            self.stats.telemetry_latency_s.append(self.clock() - t_read)

    def _write_frames(self, managed: _ManagedPort, out: bytes) -> float | None:
        """Write whole frames to a managed port: s waited for room (0.0 without a port, or when
        it failed: it is then failed and reopened later), None if skipped because the port is
        backed up (latest wins)."""
        port = managed.port
        if port is None:
            return 0.0
        try:
            # A backed-up port would take a partial frame: skip the frame instead (latest wins).
            if port.out_waiting > len(out):
                return None
            # Not port.write: pyserial raises its write timeout when the call *took* longer
            # than write_timeout, bytes all written or not, so a relay preempted for 50 ms on a
            # busy host would close a healthy port (and a pty cannot even be reopened).
            return _write_whole(port.fileno(), out, port.write_timeout or 0.05)
        except (serial.SerialException, OSError) as e:
            self._fail(managed, e)
            return 0.0

    def _fail(self, managed: _ManagedPort, error: Exception) -> None:
        """A port failed: stop watching its fd (the FC's port may also be the telemetry port
        read), close it; ensure_open reopens it later."""
        port = managed.port
        if port is not None:
            if self._rx_registered is port:
                self._rx_registered = None
                self._selector.unregister(port.fileno())
            if self._tlm_registered is port:
                self._tlm_registered = None
                self._selector.unregister(port.fileno())
        managed.fail(error)

    def _reply(self) -> None:
        """Answer an output frame with a status datagram to the high level."""
        if self.listener is not None:
            self._status_seq += 1
            rejected = self.listener.gate.stats.rejected
            self.listener.reply(self.core.status(self.clock(), self._status_seq, rejected, self.command))

    def _write(self, out: bytes, t_read: float) -> None:
        """RC frames -> the flight controller."""
        if self.fc.port is None:
            return
        waited = self._write_frames(self.fc, out)
        if waited is None:
            self.stats.fc_backlog_drops += 1
        elif self.fc.port is not None:
            self.stats.fc_slow_writes += waited > 0
            self.stats.latency_s.append(self.clock() - t_read)

    def run(self, stop: threading.Event, on_tick: Callable[[], None] | None = None) -> None:
        while not stop.is_set():
            self.poll()
            if on_tick is not None:
                on_tick()

    def close(self) -> None:
        for port in (self.rx, self.fc, self.tlm):
            if port is not None and port.port is not None:
                port.port.close()
                port.port = None
        self._selector.close()
        if self.listener is not None:
            self.listener.close()
