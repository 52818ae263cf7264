"""The mid-level relay: decode -> decide -> encode, for every receiver frame.

`MidLevel` is the I/O-free core (bytes in, bytes out, on the caller's clock); it runs in
lockstep against the simulator through byte channels. `SerialRelay` is the on-board edge
around it: two serial ports, the UDP command listener, port recovery, live stats.

Like bolderflight/sbus's two-line relay (`tx.data(rx.data()); tx.Write()`), a frame goes out
as soon as it is decoded. Every frame is forwarded, in order: a read brings two frames only
when the relay was held up, and the flight controller should still see every frame the
receiver sent. A late relay forwards late, never drops: the parser is fed each read with its
times (gaps inferred from them, see pilot.rc.line_timing), and a frame it cannot vouch for
yet (the last of a read that coalesced a pause) goes out with the next read, or when a poll
without receiver bytes shows the line idle. Recording is offered after the frames are built, through one hook, so a slow
or failing recorder never stops or delays the relay (output is written before it is recorded).
"""

from __future__ import annotations

import math
import os
import select
import selectors
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Literal, Union

import serial

from pilot.midlevel.command_link import (
    LINK_QUALITY_UNKNOWN,
    Authority,
    CommandListener,
    CyberPilotKind,
    MidLevelStatus,
    StatusFlag,
    StickCommand,
    status_flags,
)
from pilot.midlevel.switch import MidLevelSwitch, SwitchEvent
from pilot.midlevel.telemetry import TelemetryUplink, pilot_label
from pilot.rc.crsf_telemetry import TYPE_LINK_STATISTICS, decode_telemetry
from pilot.rc import crsf, sbus
from pilot.rc.channels import Protocol
from pilot.rc.frame import RcFrame, Received
from pilot.serial_port import PortError, open_port


@dataclass(frozen=True)
class FrameRecord:
    """One frame on one wire, as offered to the recorder.

    t: s, caller's clock. wire: "rx" (from the receiver) or "fc" (to the flight controller).
    raw: the bytes exactly as on that wire. frame: decoded (None for non-RC CRSF frames).
    seq: the receiver frame's number (1, 2, ...); an "fc" record carries the seq of the "rx"
    frame it was made from, so a log answers what the FC got for every receiver frame
    (None: a non-RC frame passed on).
    """

    t: float
    wire: Literal["rx", "fc"]
    protocol: Protocol
    raw: bytes
    frame: RcFrame | None
    authority: Authority
    seq: int | None = None


@dataclass(frozen=True)
class TelemetryRecord:
    """A non-RC CRSF frame on the telemetry path, as offered to the recorder.

    t: s, caller's clock. direction: "fc_to_rx" (FC telemetry towards the transmitter, ours
    included: injected) or "rx_to_fc" (the receiver's link statistics). decoded: the payload's
    fields (pilot.rc.crsf_telemetry.decode_telemetry) or None for types we do not read.
    """

    t: float
    direction: Literal["fc_to_rx", "rx_to_fc"]
    raw: bytes
    injected: bool
    decoded: dict | None


RelayRecord = Union[FrameRecord, TelemetryRecord, SwitchEvent]

_RX_ALIVE, _FAILSAFE, _FRAME_LOST, _COMMAND_FRESH, _ENGAGE_HIGH = (
    int(f) for f in (StatusFlag.RX_ALIVE, StatusFlag.FAILSAFE, StatusFlag.FRAME_LOST, StatusFlag.COMMAND_FRESH,
                     StatusFlag.ENGAGE_HIGH))
RelayHook = Callable[[RelayRecord], None]


def make_parser(protocol: Protocol) -> sbus.SbusParser | crsf.CrsfParser:
    # Fed host reads (feed_read): read times are not byte times on a busy host, so idle gaps
    # are inferred from read times and byte counts at the line rate (pilot.rc.line_timing).
    if protocol == "sbus":
        return sbus.SbusParser()
    if protocol == "crsf":
        return crsf.CrsfParser()
    raise ValueError(f"unknown protocol {protocol!r}; expected 'sbus' or 'crsf'")


@dataclass
class MidLevelStats:
    frames_in: int = 0
    frames_out: int = 0
    suppressed: int = 0  # failsafe frames not re-encoded because the output protocol has no flag
    hook_errors: int = 0
    last_hook_error: str = ""
    link_statistics: int = 0  # CRSF link-statistics frames from the receiver
    telemetry_to_rx: int = 0  # frames written towards the receiver (FC telemetry and ours)


class MidLevel:
    """Decode, decide, encode. No I/O: feed receiver bytes, get flight-controller bytes."""

    def __init__(
        self,
        switch: MidLevelSwitch | None = None,
        rx_protocol: Protocol = "sbus",
        fc_protocol: Protocol = "sbus",
        rx_timeout_s: float = 0.1,
        hook: RelayHook | None = None,
        uplink: TelemetryUplink | None = None,
        link_timeout_s: float = 1.0,
        frame_records: bool = True,
    ):
        self.switch = switch or MidLevelSwitch()
        self.rx_protocol = rx_protocol
        self.fc_protocol = fc_protocol
        self.parser = make_parser(rx_protocol)
        # s without a valid receiver frame before the receiver counts as lost (Betaflight
        # declares RX loss after 150 ms; we stop overriding sooner).
        self.rx_timeout_s = rx_timeout_s
        self.hook = hook
        # False: the hook gets switch events and telemetry records but no FrameRecords (a
        # caller that wants the events only; FrameRecords are not even built then)
        self.frame_records = frame_records
        self.stats = MidLevelStats()
        self.last_rx_t: float | None = None  # s, when the last valid frame arrived
        self.last_input: RcFrame | None = None
        self.seq_in = 0  # receiver frames seen (FrameRecord.seq)
        # the FC -> receiver direction (CRSF telemetry, the who-flies flight mode); None: off
        self.uplink = uplink
        # which cyber pilot the high level says commands (set by the edge from its pilot messages)
        self.pilot_kind = CyberPilotKind.UNKNOWN
        # the receiver's latest link statistics: (decoded fields, s); older than link_timeout_s = unknown
        self.link: tuple[dict, float] | None = None
        self.link_timeout_s = link_timeout_s
        self._other: list[bytes] = []  # this read's non-RC CRSF frames (passed on when the FC speaks CRSF)

    def on_rx_bytes(
        self,
        data: bytes,
        now: float,
        command: StickCommand | None,
        write: Callable[[bytes], None] | None = None,
        read_end_s: float | None = None,
    ) -> bytes:
        """Bytes from the receiver at `now` -> bytes for the flight controller (maybe empty).

        data: one read of the receiver port, whole. now: s, a clock read taken before the read
        call; read_end_s: s, one taken after it returned (default now). The parser infers the
        line's idle gaps from these times and the byte counts.
        write: if given, called with the output bytes before the recorder hook sees anything,
        so recording never delays the flight controller.
        """
        return self._relay(self.parser.feed_read(data, now, read_end_s), now, command, write)

    def on_rx_idle(
        self, now: float, command: StickCommand | None, write: Callable[[bytes], None] | None = None
    ) -> bytes:
        """No receiver bytes up to `now` (s): a frame the parser held for the byte after it
        goes out once the silence proves the line idle (see SbusParser.line_idle)."""
        received = self.parser.line_idle(now)
        return self._relay(received, now, command, write) if received else b""

    def _relay(
        self, received: list[Received], now: float, command: StickCommand | None, write: Callable[[bytes], None] | None
    ) -> bytes:
        out = bytearray()
        records: list[RelayRecord] = []
        if self.rx_protocol == "crsf":
            records += self._link_statistics(now)
        lq = self.link_quality_pct(now)
        frames = self.hook is not None and self.frame_records  # build FrameRecords only for a taker
        stats = self.stats
        for r in received:
            stats.frames_in += 1
            self.seq_in += 1
            decision = self.switch.decide(r.frame, now, command, None if lq == LINK_QUALITY_UNKNOWN else lq)
            encoded = self._encode(r, decision.frame, decision.passthrough)
            if frames:
                records.append(FrameRecord(now, "rx", self.rx_protocol, r.raw, r.frame, decision.authority,
                                           self.seq_in))
            if decision.events:
                records += decision.events
            if encoded:
                out += encoded
                stats.frames_out += 1
                if frames:
                    records.append(FrameRecord(now, "fc", self.fc_protocol, encoded, decision.frame,
                                               decision.authority, self.seq_in))
        if received:
            self.last_rx_t = now
            self.last_input = received[-1].frame
            self._show_authority(now)
        if self.rx_protocol == "crsf" and self.fc_protocol == "crsf":
            other = self._other  # link statistics: the FC uses them for RSSI/LQ
            out += b"".join(other)
            if frames:
                records += [FrameRecord(now, "fc", "crsf", raw, None, self.switch.authority) for raw in other]
        self._other = []
        out = bytes(out)
        if write is not None and out:
            write(out)
        if records:
            self._offer(records)
        return out

    def _link_statistics(self, now: float) -> list[RelayRecord]:
        """The receiver's non-RC frames (link statistics) since the last read: kept for the
        status and the engage check, recorded, and passed on by _relay if the FC speaks CRSF."""
        self._other = self.parser.take_other()
        records: list[RelayRecord] = []
        for raw in self._other:
            decoded = decode_telemetry(raw)
            if raw[2] == TYPE_LINK_STATISTICS and decoded is not None:
                self.link = (decoded, now)
                self.stats.link_statistics += 1
            records.append(TelemetryRecord(now, "rx_to_fc", raw, False, decoded))
        return records

    def link_quality_pct(self, now: float) -> int:
        """The receiver's uplink link quality (%), LINK_QUALITY_UNKNOWN without fresh statistics."""
        if self.link is None or now - self.link[1] > self.link_timeout_s:
            return LINK_QUALITY_UNKNOWN
        return int(self.link[0]["uplink_link_quality_pct"])

    def _show_authority(self, now: float) -> None:
        if self.uplink is not None and self.last_input is not None:
            engaged = self.switch.authority is Authority.CYBER
            self.uplink.set_authority(pilot_label(self.switch.authority, self.last_input.failsafe, self.pilot_kind),
                                      self.switch.config.reads_high(self.last_input.channels_us, engaged), now)

    def on_fc_bytes(self, data: bytes, now: float) -> bytes:
        """Bytes the flight controller sent on its CRSF TX line at `now` (s) -> bytes for the
        receiver: its whole frames unchanged (corrupt ones dropped and counted by the
        uplink's splitter), with our flight-mode frame after its own."""
        if self.uplink is None:
            return b""
        injected_before = self.uplink.stats.injected
        frames = self.uplink.feed(data, now)
        if not frames:
            return b""
        return self._to_receiver(frames, now, self.uplink.stats.injected - injected_before)

    def telemetry_poll(self, now: float) -> bytes:
        """Our periodic flight-mode frame for the receiver when one is due (between FC frames)."""
        frame = None if self.uplink is None else self.uplink.poll(now)
        return b"" if frame is None else self._to_receiver([frame], now, 1)

    def _to_receiver(self, frames: list[bytes], now: float, injected: int) -> bytes:
        ours = self.uplink.shown_frame if injected else None
        self.stats.telemetry_to_rx += len(frames)
        self._offer([TelemetryRecord(now, "fc_to_rx", raw, raw == ours, decode_telemetry(raw)) for raw in frames])
        return b"".join(frames)

    def check_rx_timeout(self, now: float) -> None:
        """Call periodically: a silent receiver releases the cyber pilot (nothing is sent)."""
        if self.last_rx_t is not None and now - self.last_rx_t > self.rx_timeout_s:
            self._offer(list(self.switch.rx_timeout(now)))

    def rx_timeout_after_s(self) -> float:
        """s: check_rx_timeout does nothing before this (inf: nothing until a frame arrives);
        a hair early (1 ns plus 1e-12 relative), so a clock read there rounds on its side."""
        last = self.last_rx_t
        if last is None or self.switch.rx_lost:
            return math.inf
        t = last + self.rx_timeout_s
        return t - (1e-9 + 1e-12 * abs(t))

    def status(self, now: float, seq: int, command_stats_rejected: int, command: StickCommand | None) -> MidLevelStatus:
        flags = 0  # StatusFlag bits, as an int until the end (IntFlag arithmetic is slow)
        frame = self.last_input
        if self.last_rx_t is not None and now - self.last_rx_t <= self.rx_timeout_s:
            flags |= _RX_ALIVE
        if frame is not None and frame.failsafe:
            flags |= _FAILSAFE
        if frame is not None and frame.frame_lost:
            flags |= _FRAME_LOST
        if command is not None and now - command.t <= self.switch.config.stale_after_s:
            flags |= _COMMAND_FRESH
        # the switch's own reading (thresholds, hysteresis): the high level's only source for it
        if frame is not None and self.switch.config.reads_high(frame.channels_us, self.switch.authority is Authority.CYBER):
            flags |= _ENGAGE_HIGH
        lq = self.link_quality_pct(now)
        return MidLevelStatus(
            session=0, seq=seq, t=now, authority=self.switch.authority, flags=status_flags(flags),
            last_command_seq=command.seq if command else 0,
            channels_us=frame.channels_us if frame else (0.0,) * 16,
            frames_in=self.stats.frames_in, frames_out=self.stats.frames_out,
            commands_rejected=command_stats_rejected,
            link_quality_pct=lq, rssi_dbm=0 if lq == LINK_QUALITY_UNKNOWN else int(self.link[0]["uplink_rssi_1_dbm"]),
        )  # fmt: skip

    def _encode(self, received: Received, frame: RcFrame, passthrough: bool) -> bytes:
        if passthrough and self.rx_protocol == self.fc_protocol:
            return received.raw  # bit-exact, flags and SBUS2 footer included
        if self.fc_protocol == "sbus":
            footer = received.raw[24] if self.rx_protocol == "sbus" else sbus.FOOTER
            return sbus.encode_frame(frame, footer)
        if frame.failsafe:
            # CRSF has no failsafe flag; a CRSF receiver in failsafe sends nothing ("no
            # pulses"), so the flight controller's own failsafe acts.
            self.stats.suppressed += 1
            return b""
        return crsf.encode_frame(frame)

    def _offer(self, records: list[RelayRecord]) -> None:
        if self.hook is None:
            return
        for record in records:
            try:
                self.hook(record)
            except Exception as e:  # noqa: BLE001 - a recorder bug must never stop the relay
                self.stats.hook_errors += 1
                self.stats.last_hook_error = f"{type(e).__name__}: {e}"


# --- the on-board edge ------------------------------------------------------------------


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

    def _relay(self, t_read: float) -> None:
        port = self.rx.port
        try:
            data = port.read(4096)
        except (serial.SerialException, OSError) as e:
            self._fail(self.rx, e)
            return
        if not data:
            return
        t_done = self.clock()  # with t_read, brackets the read for the parser's gap inference
        out = self.core.on_rx_bytes(data, t_read, self.command, write=lambda b: self._write(b, t_read),
                                    read_end_s=t_done)
        if out:
            self._reply()

    def _telemetry(self, t_read: float) -> None:
        """FC telemetry -> receiver: whole frames only (the uplink splits the stream)."""
        port = self.tlm.port
        try:
            data = port.read(4096)
        except (serial.SerialException, OSError) as e:
            self._fail(self.tlm, e)
            return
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
