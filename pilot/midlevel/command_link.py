"""The local link between the high level and the mid-level: small versioned UDP messages.

The high level sends a StickCommand at its control rate; the mid-level answers each with a
MidLevelStatus (who has authority, the human's channels) to the command's source address.
Both sides run on one companion computer, so timestamps are on one monotonic clock (or on
simulated time in lockstep) and a command's age is meaningful to the receiver.

Wire format, little-endian, version 2 (90 bytes for a command):

    magic "CP" | version u8 | kind u8 | session u32 | seq u32 | t_ns i64 | <kind body> | crc32 u32

    command body: mask u16 (bit i: channel i+1 provided) | 16 x f32 channel values in us
    hello body:   (none) - "send me your status": the high level's first word, before it
                  knows the human's sticks and so has no command to send yet
    pilot body:   pilot u8 (CyberPilotKind: which cyber pilot makes the commands: the PID, the
                  policy, or the PID with the policy in shadow) - for the transmitter's display
    status body:  authority u8 | flags u8 | last_command_seq u32 | 16 x f32 input channels us
                  | frames_in u32 | frames_out u32 | commands_rejected u32
                  | link_quality u8 (%, 255: unknown) | rssi i8 (dBm, 0: unknown)

Version 2 added the pilot message and the status's link fields (CRSF link statistics).

The crc32 (zlib) covers everything before it. `session` is a random id the sender picks at
start, so a restarted high level is not mistaken for a replay of the old one.
"""

from __future__ import annotations

import enum
import math
import os
import socket
import struct
import zlib
from dataclasses import dataclass, field

from pilot.compiled import is_compiled
from pilot.frozen import Frozen
from pilot.rc import channels
from pilot.rc.frame import NUM_CHANNELS
from pilot.errors import MidLevelError

MAGIC = b"CP"
VERSION = 2
DEFAULT_COMMAND_PORT = 14650  # UDP port the mid-level listens on (loopback)

_HEAD_FORMAT = "<2sBBIIq"  # magic, version, kind, session, seq, t_ns
_HEAD = struct.Struct(_HEAD_FORMAT)
_CRC = struct.Struct("<I")
_COMMAND_BODY = struct.Struct("<H16f")
_STATUS_BODY = struct.Struct("<BBI16fIIIBb")
_PILOT_BODY = struct.Struct("<B")
# head and body in one pack / unpack ('<': no padding, so the bytes are head + body)
_COMMAND = struct.Struct(_HEAD_FORMAT + _COMMAND_BODY.format[1:])
_STATUS = struct.Struct(_HEAD_FORMAT + _STATUS_BODY.format[1:])

COMMAND_SIZE = _HEAD.size + _COMMAND_BODY.size + _CRC.size
STATUS_SIZE = _HEAD.size + _STATUS_BODY.size + _CRC.size
HELLO_SIZE = _HEAD.size + _CRC.size
PILOT_SIZE = _HEAD.size + _PILOT_BODY.size + _CRC.size
LINK_QUALITY_UNKNOWN = 255

# Command values are clamped to full stick travel: the cyber pilot gets the same authority as
# the human's sticks, never more.
COMMAND_US_MIN = channels.US_MIN
COMMAND_US_MAX = channels.US_MAX

STICK_MASK = 0x000F  # channels 1-4
ALL_MASK = 0xFFFF


class Kind(enum.IntEnum):
    COMMAND = 1
    STATUS = 2
    HELLO = 3
    PILOT = 4


class CyberPilotKind(enum.IntEnum):
    """Which cyber pilot makes the commands (the high level's guard rung, deploy.guard)."""

    UNKNOWN = 0  # no pilot message yet (a PID-only high level sends none)
    PID = 1
    POLICY = 2
    SHADOW = 3  # the PID flies, the policy runs beside it without authority


class Authority(enum.IntEnum):
    """Who flies: the human's sticks, or the cyber pilot's commands."""

    HUMAN = 0
    CYBER = 1


class StatusFlag(enum.IntFlag):
    RX_ALIVE = 0x01  # receiver frames are arriving
    FAILSAFE = 0x02  # the receiver reports failsafe
    FRAME_LOST = 0x04  # the last frame had the frame-lost flag
    COMMAND_FRESH = 0x08  # the last command is younger than the stale limit
    ENGAGE_HIGH = 0x10  # the switch reads the engage channel high (SwitchConfig.reads_high)


_FLAGS: dict[int, StatusFlag] = {}


def status_flags(bits: int) -> StatusFlag:
    """StatusFlag(bits), from a cache: one is made per status, and the enum's own call is slow."""
    flags = _FLAGS.get(bits)
    if flags is None:
        flags = _FLAGS[bits] = StatusFlag(bits)
    return flags


class LinkMessageError(MidLevelError, ValueError):
    """A datagram that is not a valid link message (the text says what was wrong)."""


# StickCommand and MidLevelStatus are frozen dataclasses with their own __init__, writing the
# fields directly (from source into the instance dict, compiled into the native fields,
# pilot.compiled): two commands and one or two statuses are made per 10 ms, and the generated
# frozen __init__'s setattr per field cost more than encoding them.
_NATIVE = is_compiled(__file__)


@dataclass(frozen=True)
class StickCommand(Frozen):
    """What the high level wants on the wire.

    channels_us: 16 values in us (only those in `mask` are used; others may be anything finite).
    mask: bit i set = channel i+1 is provided. t: s, when the command was made (shared clock).
    """

    session: int
    seq: int
    t: float
    mask: int
    channels_us: tuple[float, ...]

    def __init__(self, session: int, seq: int, t: float, mask: int, channels_us: tuple[float, ...]) -> None:
        if _NATIVE:
            self.session, self.seq, self.t, self.mask, self.channels_us = session, seq, t, mask, channels_us  # type: ignore[misc]
        else:
            d = self.__dict__
            d["session"], d["seq"], d["t"], d["mask"], d["channels_us"] = session, seq, t, mask, channels_us


@dataclass(frozen=True)
class MidLevelStatus(Frozen):
    session: int
    seq: int
    t: float
    authority: Authority
    flags: StatusFlag
    last_command_seq: int
    channels_us: tuple[float, ...]  # the receiver's (human's) latest channels, us
    frames_in: int
    frames_out: int
    commands_rejected: int
    # %: the receiver's uplink link quality (CRSF link statistics); LINK_QUALITY_UNKNOWN if none
    link_quality_pct: int = LINK_QUALITY_UNKNOWN
    # dBm: the receiver's uplink RSSI (negative); 0 if unknown
    rssi_dbm: int = 0

    def __init__(self, session: int, seq: int, t: float, authority: Authority, flags: StatusFlag,
                 last_command_seq: int, channels_us: tuple[float, ...], frames_in: int, frames_out: int,
                 commands_rejected: int, link_quality_pct: int = LINK_QUALITY_UNKNOWN, rssi_dbm: int = 0) -> None:
        if _NATIVE:
            self.session, self.seq, self.t, self.authority, self.flags = session, seq, t, authority, flags  # type: ignore[misc]
            self.last_command_seq, self.channels_us, self.frames_in = last_command_seq, channels_us, frames_in  # type: ignore[misc]
            self.frames_out, self.commands_rejected = frames_out, commands_rejected  # type: ignore[misc]
            self.link_quality_pct, self.rssi_dbm = link_quality_pct, rssi_dbm  # type: ignore[misc]
        else:
            d = self.__dict__
            d["session"], d["seq"], d["t"], d["authority"], d["flags"] = session, seq, t, authority, flags
            d["last_command_seq"], d["channels_us"], d["frames_in"] = last_command_seq, channels_us, frames_in
            d["frames_out"], d["commands_rejected"] = frames_out, commands_rejected
            d["link_quality_pct"], d["rssi_dbm"] = link_quality_pct, rssi_dbm


def _seal(body: bytes) -> bytes:
    return body + _CRC.pack(zlib.crc32(body))


def _open(data: bytes, kind: Kind, size: int) -> tuple[int, int, int, memoryview]:
    if len(data) != size:
        raise LinkMessageError(f"{kind.name.lower()} must be {size} bytes, got {len(data)}")
    magic, version, got_kind, session, seq, t_ns = _HEAD.unpack_from(data)
    if magic != MAGIC:
        raise LinkMessageError(f"bad magic {magic!r} (expected {MAGIC!r})")
    if version != VERSION:
        raise LinkMessageError(f"unsupported link version {version} (this side speaks {VERSION})")
    if got_kind != kind:
        raise LinkMessageError(f"message kind {got_kind} is not {kind.name} ({int(kind)})")
    view = memoryview(data)
    (crc,) = _CRC.unpack_from(data, size - _CRC.size)
    if crc != zlib.crc32(view[: size - _CRC.size]):
        raise LinkMessageError("crc32 mismatch (corrupted datagram)")
    return session, seq, t_ns, view[_HEAD.size : size - _CRC.size]


def _fields(data: bytes, kind: Kind, size: int, layout: struct.Struct) -> tuple:
    """Every field of a valid datagram of `kind` (head and body, `layout`): _open's checks in
    one pass for the common case (one unpack, the crc over the bytes); any failing check goes
    to _open, which raises saying which (in its order)."""
    if len(data) == size:
        v = layout.unpack_from(data)
        if v[0] == MAGIC and v[1] == VERSION and v[2] == kind \
                and _CRC.unpack_from(data, size - _CRC.size)[0] == zlib.crc32(data[: size - _CRC.size]):
            return v
    _open(data, kind, size)  # raises LinkMessageError
    return layout.unpack_from(data)  # (not reached: the checks are the same)


def encode_command(cmd: StickCommand) -> bytes:
    if len(cmd.channels_us) != NUM_CHANNELS:
        raise LinkMessageError(f"command needs {NUM_CHANNELS} channel values, got {len(cmd.channels_us)}")
    return _seal(_COMMAND.pack(MAGIC, VERSION, Kind.COMMAND, cmd.session, cmd.seq & 0xFFFFFFFF, round(cmd.t * 1e9),
                               cmd.mask, *cmd.channels_us))


def decode_command(data: bytes) -> StickCommand:
    """Parse and validate a command datagram (format only; freshness is the listener's job)."""
    v = _fields(data, Kind.COMMAND, COMMAND_SIZE, _COMMAND)  # size, magic, version, kind and crc, or LinkMessageError
    mask, values = v[6], v[7:]
    if mask == 0:
        raise LinkMessageError("command provides no channel (mask 0)")
    if not math.isfinite(sum(values)):  # one check for the common case: every value finite (float32s: no overflow)
        for i, x in enumerate(values):
            if mask >> i & 1 and not math.isfinite(x):
                raise LinkMessageError(f"channel {i + 1} value {x} is not finite")
    return StickCommand(v[3], v[4], v[5] * 1e-9, mask, values)


def encode_hello(session: int, seq: int, t: float) -> bytes:
    return _seal(_HEAD.pack(MAGIC, VERSION, Kind.HELLO, session, seq & 0xFFFFFFFF, round(t * 1e9)))


def decode_hello(data: bytes) -> tuple[int, int, float]:
    """(session, seq, t s) of a hello datagram."""
    session, seq, t_ns, _ = _open(data, Kind.HELLO, HELLO_SIZE)
    return session, seq, t_ns * 1e-9


def encode_status(st: MidLevelStatus) -> bytes:
    return _seal(_STATUS.pack(
        MAGIC, VERSION, Kind.STATUS, st.session, st.seq & 0xFFFFFFFF, round(st.t * 1e9),
        st.authority, st.flags, st.last_command_seq & 0xFFFFFFFF, *st.channels_us,
        st.frames_in & 0xFFFFFFFF, st.frames_out & 0xFFFFFFFF, st.commands_rejected & 0xFFFFFFFF,
        min(max(int(st.link_quality_pct), 0), 255), min(max(int(st.rssi_dbm), -128), 127),
    ))  # fmt: skip


_AUTHORITY = {int(a): a for a in Authority}  # value -> member, without an enum call per status


def decode_status(data: bytes) -> MidLevelStatus:
    v = _fields(data, Kind.STATUS, STATUS_SIZE, _STATUS)  # size, magic, version, kind and crc, or LinkMessageError
    authority = _AUTHORITY.get(v[6])
    return MidLevelStatus(
        v[3], v[4], v[5] * 1e-9, authority if authority is not None else Authority(v[6]), status_flags(v[7]), v[8],
        v[9:25], *v[25:],
    )  # fmt: skip


def encode_pilot(session: int, seq: int, t: float, pilot: CyberPilotKind) -> bytes:
    head = _HEAD.pack(MAGIC, VERSION, Kind.PILOT, session, seq & 0xFFFFFFFF, round(t * 1e9))
    return _seal(head + _PILOT_BODY.pack(int(pilot)))


def decode_pilot(data: bytes) -> tuple[int, int, float, CyberPilotKind]:
    """(session, seq, t s, pilot) of a pilot datagram."""
    session, seq, t_ns, body = _open(data, Kind.PILOT, PILOT_SIZE)
    (value,) = _PILOT_BODY.unpack(body)
    try:
        pilot = CyberPilotKind(value)
    except ValueError:
        raise LinkMessageError(f"unknown cyber pilot kind {value}") from None
    return session, seq, t_ns * 1e-9, pilot


# --- acceptance of commands (pure) ------------------------------------------------------


@dataclass
class CommandStats:
    accepted: int = 0
    malformed: int = 0  # bad size, magic, version, kind, crc or non-finite values
    old_or_duplicate: int = 0  # sequence not newer within a session, or an older session
    too_old: int = 0  # older than the stale limit when it arrived
    from_future: int = 0  # stamped ahead of the receiver's clock
    clamped: int = 0  # accepted with values clamped to full stick travel

    @property
    def rejected(self) -> int:
        return self.malformed + self.old_or_duplicate + self.too_old + self.from_future


@dataclass
class CommandGate:
    """Decides which command datagrams the mid-level accepts (no I/O, caller's clock).

    Accepts a command only if it is well formed, newer than the last accepted one (higher seq
    in the same session; a later timestamp from a new session), not older than `max_age_s`
    and not from the future (beyond `future_tolerance_s`). Values are clamped to 988..2012 us.
    """

    max_age_s: float = 0.1
    future_tolerance_s: float = 0.005
    stats: CommandStats = field(default_factory=CommandStats)
    last: StickCommand | None = None

    def offer(self, data: bytes, now: float) -> StickCommand | None:
        try:
            cmd = decode_command(data)
        except LinkMessageError:
            self.stats.malformed += 1
            return None
        last = self.last
        if last is not None and (
            (cmd.session == last.session and cmd.seq <= last.seq)
            or (cmd.session != last.session and cmd.t <= last.t)
        ):
            self.stats.old_or_duplicate += 1
            return None
        if now - cmd.t > self.max_age_s:
            self.stats.too_old += 1
            return None
        if cmd.t - now > self.future_tolerance_s:
            self.stats.from_future += 1
            return None
        lo, hi, ch = COMMAND_US_MIN, COMMAND_US_MAX, cmd.channels_us
        # values within travel are kept as they are (the common case, checked in C: finite, then
        # min and max); a NaN outside the mask becomes 988, as min(hi, max(lo, NaN)) gives
        if not (math.isfinite(sum(ch)) and lo <= min(ch) and max(ch) <= hi):
            clamped = tuple(min(hi, max(lo, v)) for v in ch)
            if any(cmd.mask >> i & 1 and clamped[i] != cmd.channels_us[i] for i in range(NUM_CHANNELS)):
                self.stats.clamped += 1
            cmd = StickCommand(cmd.session, cmd.seq, cmd.t, cmd.mask, clamped)
        self.stats.accepted += 1
        self.last = cmd
        return cmd


# --- UDP endpoints (I/O edge) -----------------------------------------------------------


def new_session_id() -> int:
    return int.from_bytes(os.urandom(4), "little")


def bind_udp(host: str, port: int, purpose: str, hint: str = "") -> socket.socket:
    """A non-blocking UDP socket bound to (host, port) (port 0: any free one). On failure the
    OSError says what it was for: "cannot <purpose> on udp host:port: <reason>[; <hint>]"."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    try:
        sock.bind((host, port))
    except OSError as e:
        sock.close()
        raise OSError(f"cannot {purpose} on udp {host}:{port}: {e.strerror}{'; ' + hint if hint else ''}") from e
    return sock


class CommandSender:
    """High-level side: sends StickCommands to the mid-level and reads its status replies."""

    def __init__(self, port: int = DEFAULT_COMMAND_PORT, host: str = "127.0.0.1", session: int | None = None):
        self.address = (host, port)
        self.session = new_session_id() if session is None else session
        self.seq = 0
        self.sock = bind_udp(host, 0, "send commands")
        self.latest_status: MidLevelStatus | None = None

    def send(self, channels_us: tuple[float, ...] | list[float], t: float, mask: int = STICK_MASK) -> None:
        self.seq += 1
        cmd = StickCommand(self.session, self.seq, t, mask, tuple(float(v) for v in channels_us))
        try:
            self.sock.sendto(encode_command(cmd), self.address)
        except OSError:
            pass  # nobody listening yet (ECONNREFUSED on loopback): the mid-level will see staleness

    def hello(self, t: float) -> None:
        """Ask the mid-level for its status without commanding anything."""
        self.seq += 1
        try:
            self.sock.sendto(encode_hello(self.session, self.seq, t), self.address)
        except OSError:
            pass

    def send_pilot(self, kind: CyberPilotKind, t: float) -> None:
        """Tell the mid-level which cyber pilot makes the commands (shown on the transmitter)."""
        self.seq += 1
        try:
            self.sock.sendto(encode_pilot(self.session, self.seq, t, kind), self.address)
        except OSError:
            pass

    def poll_status(self) -> MidLevelStatus | None:
        """The newest status received since the last call (None if none arrived)."""
        received = []
        while True:
            try:
                received.append(self.sock.recv(512))
            except (BlockingIOError, ConnectionRefusedError):
                break
        newest = None
        for data in reversed(received):  # the newest valid one wins: older ones need no decoding
            try:
                newest = decode_status(data)
                break
            except LinkMessageError:
                continue
        if newest is not None:
            self.latest_status = newest
        return newest

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> "CommandSender":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class CommandListener:
    """Mid-level side: a non-blocking UDP socket feeding a CommandGate; replies with status."""

    def __init__(self, gate: CommandGate, port: int = DEFAULT_COMMAND_PORT, host: str = "127.0.0.1"):
        self.gate = gate
        self.sock = bind_udp(host, port, "listen for commands",
                             "is another mid-level running? pick another --command-port")
        self.port = self.sock.getsockname()[1]
        self.peer: tuple[str, int] | None = None
        # the latest pilot message: (which cyber pilot, its time s on the shared clock)
        self.pilot: tuple[CyberPilotKind, float] | None = None

    def fileno(self) -> int:
        return self.sock.fileno()

    def drain(self, now: float) -> StickCommand | None:
        """Offer every pending datagram to the gate; return the newest accepted (or None)."""
        newest = None
        while True:
            try:
                data, peer = self.sock.recvfrom(512)
            except (BlockingIOError, ConnectionRefusedError):
                return newest
            if len(data) == HELLO_SIZE:
                try:
                    decode_hello(data)
                except LinkMessageError:
                    self.gate.stats.malformed += 1
                    continue
                self.peer = peer  # status replies go to whoever said hello
                continue
            if len(data) == PILOT_SIZE:
                self.pilot = _pilot_or_none(data, self.gate) or self.pilot
                continue
            cmd = self.gate.offer(data, now)
            if cmd is not None:
                newest = cmd
                self.peer = peer

    def reply(self, status: MidLevelStatus) -> None:
        if self.peer is not None:
            try:
                self.sock.sendto(encode_status(status), self.peer)
            except OSError:
                pass  # the high level is gone; it will be back or the commands go stale

    def close(self) -> None:
        self.sock.close()


def _pilot_or_none(data: bytes, gate: CommandGate) -> tuple[CyberPilotKind, float] | None:
    try:
        _, _, t, pilot = decode_pilot(data)
    except LinkMessageError:
        gate.stats.malformed += 1
        return None
    return pilot, t


# --- in-memory datagrams (lockstep runs) -------------------------------------------------


class LoopbackLink:
    """Both ends of the command link in memory, for lockstep runs: the same 90-byte
    datagrams, the same CommandGate and the same status replies as over UDP, delivered at
    once (no sockets, no threads). The high-level end has CommandSender's `send` and
    `poll_status`; the mid-level end has CommandListener's `drain` and `reply`."""

    def __init__(self, gate: CommandGate | None = None, session: int = 1):
        self.gate = gate or CommandGate()
        self.session = session
        self.seq = 0
        self._to_mid: list[bytes] = []
        self._to_high: list[bytes] = []
        self.latest_status: MidLevelStatus | None = None
        self.connected = True  # False: datagrams are dropped (the high level is gone)
        self.pilot: tuple[CyberPilotKind, float] | None = None  # as CommandListener.pilot

    # high-level end
    def send(self, channels_us, t: float, mask: int = STICK_MASK) -> None:
        self.seq += 1
        if self.connected:
            cmd = StickCommand(self.session, self.seq, t, mask, tuple(map(float, channels_us)))
            self._to_mid.append(encode_command(cmd))

    def send_pilot(self, kind: CyberPilotKind, t: float) -> None:
        self.seq += 1
        if self.connected:
            self._to_mid.append(encode_pilot(self.session, self.seq, t, kind))

    def poll_status(self) -> MidLevelStatus | None:
        newest = None
        for data in reversed(self._to_high):  # the newest valid one wins: older ones need no decoding
            try:
                newest = decode_status(data)
                break
            except LinkMessageError:
                continue
        self._to_high.clear()
        if newest is not None:
            self.latest_status = newest
        return newest

    # mid-level end
    def drain(self, now: float) -> StickCommand | None:
        newest = None
        for data in self._to_mid:
            if len(data) == PILOT_SIZE:
                self.pilot = _pilot_or_none(data, self.gate) or self.pilot
                continue
            cmd = self.gate.offer(data, now)
            if cmd is not None:
                newest = cmd
        self._to_mid.clear()
        return newest

    def reply(self, status: MidLevelStatus) -> None:
        if self.connected:
            self._to_high.append(encode_status(status))
