"""The mid-level relay: decode -> decide -> encode, for every receiver frame.

`MidLevel` is the I/O-free core (bytes in, bytes out, on the caller's clock); it runs in
lockstep against the simulator through byte channels. `pilot.midlevel.serial_relay.SerialRelay`
is the on-board edge around it: two serial ports, the UDP command listener, port recovery,
live stats.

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
from dataclasses import dataclass
from typing import Callable, Literal, Union


from pilot.frozen import Frozen
from pilot.midlevel.command_link import (
    LINK_QUALITY_UNKNOWN,
    Authority,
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


@dataclass(frozen=True)
class FrameRecord(Frozen):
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
class TelemetryRecord(Frozen):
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
        sent = bytes(out)
        if write is not None and sent:
            write(sent)
        if records:
            self._offer(records)
        return sent

    def _link_statistics(self, now: float) -> list[RelayRecord]:
        """The receiver's non-RC frames (link statistics) since the last read: kept for the
        status and the engage check, recorded, and passed on by _relay if the FC speaks CRSF."""
        parser = self.parser
        if not isinstance(parser, crsf.CrsfParser):  # (only a CRSF receiver sends link statistics)
            return []
        self._other = parser.take_other()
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
        ours = self.uplink.shown_frame if injected and self.uplink is not None else None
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
        link = self.link
        rssi_dbm = 0 if lq == LINK_QUALITY_UNKNOWN or link is None else int(link[0]["uplink_rssi_1_dbm"])
        return MidLevelStatus(
            session=0, seq=seq, t=now, authority=self.switch.authority, flags=status_flags(flags),
            last_command_seq=command.seq if command else 0,
            channels_us=frame.channels_us if frame else (0.0,) * 16,
            frames_in=self.stats.frames_in, frames_out=self.stats.frames_out,
            commands_rejected=command_stats_rejected,
            link_quality_pct=lq, rssi_dbm=rssi_dbm,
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
