"""SBUS: the codec for one 25-byte frame, a resyncing stream parser, and a vectorized decoder.

Wire format (Futaba; as Betaflight rx/sbus.c, PX4 and bolderflight/sbus read it):
100000 baud, 8E2, inverted line; 25 bytes = 3.0 ms on the wire.

    byte 0      header 0x0F
    bytes 1-22  16 channels x 11 bits, least significant bit first
    byte 23     flags: 0x01 ch17, 0x02 ch18, 0x04 frame lost, 0x08 failsafe (bits 4-7 zero)
    byte 24     footer 0x00, or SBUS2 0x04/0x14/0x24/0x34 (telemetry slots follow those)

The codec is pure (no I/O); the parser only buffers bytes it is fed.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from pilot.frozen import Frozen
from pilot.rc import channels, native
from pilot.rc.frame import NUM_CHANNELS, RcFrame, Received
from pilot.rc.gap_framing import GapFramedParser
from pilot.rc.line_timing import DEFAULT_MARGIN_S, LineTiming
from pilot.rc.stream_clock import StreamClock
from pilot.errors import RcError

BAUD = 100_000
BITS_PER_BYTE = 12  # start + 8 data + even parity + 2 stop
BYTE_TIME_S = BITS_PER_BYTE / BAUD  # 120 us
FRAME_LEN = 25
FRAME_WIRE_TIME_S = FRAME_LEN * BYTE_TIME_S  # 3.0 ms

HEADER = 0x0F
FOOTER = 0x00
SBUS2_FOOTERS = (0x04, 0x14, 0x24, 0x34)
VALID_FOOTERS = frozenset((FOOTER, *SBUS2_FOOTERS))

FLAG_CH17 = 0x01
FLAG_CH18 = 0x02
FLAG_FRAME_LOST = 0x04
FLAG_FAILSAFE = 0x08
FLAGS_RESERVED = 0xF0  # always zero on the wire; a set bit marks a false frame

_CHANNEL_BITS = 11
_CHANNEL_MASK = 0x7FF
_FIELD_SHIFTS = tuple(_CHANNEL_BITS * i for i in range(NUM_CHANNELS))
_PAYLOAD = slice(1, 23)  # the 22 channel bytes

# SBUS2 telemetry: after a frame with an SBUS2 footer, sensors answer in up to 8 slots of
# 3 bytes (slot id, 2 data bytes). Slot ids of all 32 slots (Futaba; as in PX4 and OpenTX).
TELEMETRY_SLOT_LEN = 3
TELEMETRY_SLOTS_PER_FRAME = 8
TELEMETRY_SLOT_IDS = frozenset(
    (0x03, 0x83, 0x43, 0xC3, 0x23, 0xA3, 0x63, 0xE3,
     0x13, 0x93, 0x53, 0xD3, 0x33, 0xB3, 0x73, 0xF3,
     0x0B, 0x8B, 0x4B, 0xCB, 0x2B, 0xAB, 0x6B, 0xEB,
     0x1B, 0x9B, 0x5B, 0xDB, 0x3B, 0xBB, 0x7B, 0xFB)
)  # fmt: skip

# Gap that marks a frame boundary when byte times are known. Bytes inside a frame are 120 us
# apart; frames are at least 4 ms apart (7 ms period - 3 ms wire time). Flight controllers
# resync on ~3 ms; 2 ms sits safely between.
DEFAULT_GAP_S = 2.0e-3
# The least idle time a host read must prove (pilot.rc.line_timing) to count as a gap: the
# proof is a lower bound that a late previous read shortens, and idle time is outside a
# frame (a receiver sends a frame's bytes back to back), so 4 byte times are enough.
READ_GAP_S = 0.5e-3


class SbusFrameError(RcError, ValueError):
    """A byte string that is not a valid SBUS frame."""


# --- codec ------------------------------------------------------------------------------


def encode_raw(raw: list[int] | tuple[int, ...], flags: int = 0, footer: int = FOOTER) -> bytes:
    """Encode 16 raw 11-bit channel values, the flags byte and a footer into 25 bytes."""
    if len(raw) != NUM_CHANNELS:
        raise SbusFrameError(f"SBUS frame needs {NUM_CHANNELS} channels, got {len(raw)}")
    if footer not in VALID_FOOTERS:
        raise SbusFrameError(f"footer 0x{footer:02X} is not 0x00 or an SBUS2 footer {SBUS2_FOOTERS}")
    if flags & ~0x0F:
        raise SbusFrameError(f"flags 0x{flags:02X} use reserved bits 4-7")
    packed = 0
    for i, value in enumerate(raw):
        if not 0 <= value <= _CHANNEL_MASK:
            raise SbusFrameError(f"channel {i + 1} raw value {value} is outside 0..2047")
        packed |= value << (_CHANNEL_BITS * i)
    return bytes((HEADER,)) + packed.to_bytes(22, "little") + bytes((flags, footer))


def _pack_channels(r: list[int]) -> int:
    """16 counts (0..2047) -> the 176-bit payload, channel 1 in the lowest bits (as a loop of
    `packed |= r[i] << 11 * i` builds it; spelled out: one frame is encoded every 7 ms)."""
    lo = r[0] | r[1] << 11 | r[2] << 22 | r[3] << 33 | r[4] << 44 | r[5] << 55 | r[6] << 66 | r[7] << 77
    hi = r[8] | r[9] << 11 | r[10] << 22 | r[11] << 33 | r[12] << 44 | r[13] << 55 | r[14] << 66 | r[15] << 77
    return lo | hi << 88


def decode_raw(data: bytes) -> tuple[list[int], int]:
    """Decode 25 bytes into (16 raw channel values, flags byte). Raises SbusFrameError."""
    check_frame(data)
    return _unpack(data)


def _unpack(data: bytes) -> tuple[list[int], int]:
    """Channels and flags of a frame already known to be valid."""
    packed = int.from_bytes(data[1:23], "little")  # (_PAYLOAD: mypyc indexes bytes by a slice constant as by an int)
    return [(packed >> shift) & _CHANNEL_MASK for shift in _FIELD_SHIFTS], data[23]


def check_frame(data: bytes) -> None:
    """Raise SbusFrameError saying what is wrong, or return if `data` is a valid frame."""
    if len(data) != FRAME_LEN:
        raise SbusFrameError(f"SBUS frame must be {FRAME_LEN} bytes, got {len(data)}")
    if data[0] != HEADER:
        raise SbusFrameError(f"bad header 0x{data[0]:02X} (expected 0x{HEADER:02X})")
    if data[24] not in VALID_FOOTERS:
        raise SbusFrameError(f"bad footer 0x{data[24]:02X} (expected 0x00 or SBUS2 0x04/0x14/0x24/0x34)")
    if data[23] & FLAGS_RESERVED:
        raise SbusFrameError(f"flags byte 0x{data[23]:02X} has reserved bits 4-7 set")


def is_valid_frame(data: bytes | bytearray | memoryview) -> bool:
    """Fast check of a 25-byte window: header, footer and reserved flag bits."""
    return data[0] == HEADER and data[24] in VALID_FOOTERS and not data[23] & FLAGS_RESERVED


def encode_frame(frame: RcFrame, footer: int = FOOTER) -> bytes:
    """RcFrame (us) -> 25 SBUS bytes."""
    if footer not in VALID_FOOTERS:
        raise SbusFrameError(f"footer 0x{footer:02X} is not 0x00 or an SBUS2 footer {SBUS2_FOOTERS}")
    flags = (
        (FLAG_CH17 if frame.ch17 else 0)
        | (FLAG_CH18 if frame.ch18 else 0)
        | (FLAG_FRAME_LOST if frame.frame_lost else 0)
        | (FLAG_FAILSAFE if frame.failsafe else 0)
    )
    if _CODEC is not None:  # the same bytes in C (None: values it leaves to the reference below)
        out = _CODEC.encode_us(frame.channels_us, flags, footer, _US_OFFSET, _US_PER_COUNT)
        if out is not None:
            return out
    return _encode_reference(frame.channels_us, flags, footer)


def _encode_reference(channels_us, flags: int, footer: int) -> bytes:
    """encode_frame's Python reference (the C codec is checked against it)."""
    # counts are clipped to 0..2047 by the conversion, so encode_raw's checks cannot fail
    packed = _pack_channels(channels.sbus_us_to_raw_list(channels_us))
    return bytes((HEADER,)) + packed.to_bytes(22, "little") + bytes((flags, footer))


def decode_frame(data: bytes) -> RcFrame:
    """25 SBUS bytes -> RcFrame (us). Raises SbusFrameError on an invalid frame."""
    check_frame(data)
    return _frame_of(data)


def _frame_of(data: bytes) -> RcFrame:
    """The RcFrame of 25 bytes already known to be a valid frame (the C codec's channels when
    it is there, the Python reference's otherwise: the same floats)."""
    if _CODEC is None:
        return _frame_from_raw(*_unpack(data))
    flags = data[23]
    return RcFrame(_CODEC.us_of(data, _US_OF_RAW), bool(flags & FLAG_CH17), bool(flags & FLAG_CH18),
                   bool(flags & FLAG_FRAME_LOST), bool(flags & FLAG_FAILSAFE))


_US_OF_RAW = channels.SBUS_US_OF_RAW
_US_OFFSET, _US_PER_COUNT = channels.SBUS_US_OFFSET, channels.SBUS_US_PER_COUNT
# the per-frame encode and decode compiled (pilot/rc/native), or None: the Python reference
_CODEC = native.load()


def _frame_from_raw(raw: list[int], flags: int) -> RcFrame:
    us = _US_OF_RAW
    return RcFrame(
        tuple([us[v] for v in raw]),
        ch17=bool(flags & FLAG_CH17),
        ch18=bool(flags & FLAG_CH18),
        frame_lost=bool(flags & FLAG_FRAME_LOST),
        failsafe=bool(flags & FLAG_FAILSAFE),
    )


# --- vectorized decoder (logs) ----------------------------------------------------------

# Channel i starts at payload bit 11*i: byte 1 + (11*i)//8 of the frame, shifted by (11*i)%8.
_BIT0 = np.arange(NUM_CHANNELS) * _CHANNEL_BITS
_BYTE0 = 1 + _BIT0 // 8
_SHIFT = (_BIT0 % 8).astype(np.uint32)
# The 16 channels are two groups of 8 with the same layout, 11 bytes apart: channel j of a group
# starts at byte _BYTE0[j] (and _BYTE0[j] + 11) with shift _SHIFT[j]. A little-endian 32-bit
# word read there holds the whole 11-bit field.
_GROUP = 8
_GROUP_STRIDE = _GROUP * _CHANNEL_BITS // 8  # 11 bytes
_IS_FOOTER = np.zeros(256, dtype=bool)
_IS_FOOTER[sorted(VALID_FOOTERS)] = True


@dataclass(frozen=True)
class DecodedFrames(Frozen):
    """Many frames decoded at once. raw: (N, 16) uint16 counts; flags: (N,) uint8;
    valid: (N,) bool (header, footer and reserved bits checked; invalid rows hold garbage)."""

    raw: np.ndarray
    flags: np.ndarray
    valid: np.ndarray

    @property
    def channels_us(self) -> np.ndarray:
        """(N, 16) float64 microseconds."""
        return channels.sbus_raw_to_us(self.raw.astype(np.float64))

    @property
    def failsafe(self) -> np.ndarray:
        return (self.flags & FLAG_FAILSAFE) != 0

    @property
    def frame_lost(self) -> np.ndarray:
        return (self.flags & FLAG_FRAME_LOST) != 0


def decode_many(frames: np.ndarray | bytes) -> DecodedFrames:
    """Decode N aligned frames, an (N, 25) uint8 array (or N*25 bytes), without a Python loop."""
    arr = np.frombuffer(frames, dtype=np.uint8) if isinstance(frames, (bytes, bytearray)) else np.asarray(frames)
    if arr.ndim == 1:
        if arr.size % FRAME_LEN:
            raise SbusFrameError(f"{arr.size} bytes is not a whole number of {FRAME_LEN}-byte frames")
        arr = arr.reshape(-1, FRAME_LEN)
    if arr.ndim != 2 or arr.shape[1] != FRAME_LEN or arr.dtype != np.uint8:
        raise SbusFrameError(f"expected an (N, {FRAME_LEN}) uint8 array, got {arr.shape} {arr.dtype}")
    arr = np.ascontiguousarray(arr)
    n = arr.shape[0]
    raw = np.zeros((n, 2, _GROUP), dtype=np.uint16)
    if n:
        # Zero-copy strided views (no gather): for channel j of both groups, the 32-bit word at
        # its first byte in every frame; the last one read ends at byte 24 of the last frame.
        for j in range(_GROUP):
            word: np.ndarray = np.ndarray(
                (n, 2), dtype="<u4", buffer=arr, offset=int(_BYTE0[j]), strides=(FRAME_LEN, _GROUP_STRIDE)
            )
            raw[:, :, j] = (word >> _SHIFT[j]) & _CHANNEL_MASK
    flags = arr[:, 23]
    valid = (arr[:, 0] == HEADER) & _IS_FOOTER[arr[:, 24]] & ((flags & FLAGS_RESERVED) == 0)
    return DecodedFrames(raw=raw.reshape(n, NUM_CHANNELS), flags=flags.copy(), valid=valid)


# --- stream parser ----------------------------------------------------------------------


@dataclass
class ParserStats:
    """Counters of a stream parser.

    frames: valid frames reported.
    dropped: frames that started in sync but were broken (missing bytes, bad footer, cut by a gap).
    rejected_splices: valid-looking frames not reported because the byte after them starts
        neither a frame nor a telemetry slot (a short frame completed with the next frame's
        bytes looks like this), or because, out of sync, another valid-looking frame starts
        inside them and both are followed by a valid frame (one of the two is a splice, and
        nothing tells which: neither is reported), counted once per rejected frame.
    resyncs: times the parser lost alignment and searched for a frame start again.
    skipped_bytes: bytes discarded while searching (noise, partial frames before the first sync).
    telemetry_bytes: SBUS2 telemetry-slot bytes skipped.
    """

    frames: int = 0
    dropped: int = 0
    rejected_splices: int = 0
    resyncs: int = 0
    skipped_bytes: int = 0
    telemetry_bytes: int = 0


class SbusParser(GapFramedParser):
    """Finds SBUS frames in a byte stream fed in chunks of any size.

    Framing rules, strongest first:
    - An idle gap on the line ends a frame. With byte times (`feed`) the gap's place is
      known: bytes before it that do not make a whole frame are discarded, never completed
      with bytes from after it. Inferred from host reads (`feed_read`, pilot.rc.line_timing)
      it is only known to lie somewhere in the pause: it is placed before the read's first
      byte, and a frame completed across it goes out only when a whole valid frame follows
      it back to back (a reader that stalled inside a frame), or, if that read brought
      exactly the frame's rest, when the byte after it starts a frame.
    - Footer then header: a frame is reported only if the byte after it, when it is already
      buffered, starts the next frame (or, after an SBUS2 footer, telemetry slots and then a
      header). A short frame completed with the next frame's first bytes fails this check
      whenever more of that frame is buffered (coalesced reads, where timing cannot see the
      gap). A frame that starts inside a read that coalesced a pause and ends where the
      buffer ends waits for the byte after it (`line_idle` releases it if none comes).
    - In sync, a frame must start where the previous one ended (after any telemetry slots).
      Out of sync, a candidate header is trusted right after a gap, or when a second valid
      frame follows it back to back with no gap between (both are then reported), never
      across a gap; the stream's very first candidate is also confirmed by a gap right
      after it. Nor when another confirmed candidate starts inside it: the same bytes read
      two ways, one of them a splice, so neither is reported. So random bytes make a false
      frame only by being one, right before a real frame (SBUS has no checksum): without
      byte times, 2 of 30,000 seeded 1.5 kB streams of garbage runs and frames (3 before the
      two-readings rule).
    A frame that is broken while in sync is dropped and counted.

    gap_s: s of idle line that ends a frame when byte times are fed (2 ms: frames are >= 4 ms
        apart at 7 ms, bytes inside one 120 us); `feed_read` counts a proven idle time of
        min(gap_s, READ_GAP_S) as a gap. None: never use time (only `feed` without times).
    read_margin_s: s allowed for the driver's delivery delay when inferring gaps from reads.
    """

    def __init__(self, gap_s: float | None = DEFAULT_GAP_S, read_margin_s: float = DEFAULT_MARGIN_S):
        if gap_s is not None and gap_s <= BYTE_TIME_S:
            raise ValueError(f"gap_s must exceed the {BYTE_TIME_S * 1e6:.0f} us byte time, got {gap_s}")
        self.gap_s = gap_s
        self.stats = ParserStats()
        self._timing = LineTiming(BYTE_TIME_S, min(gap_s, READ_GAP_S), read_margin_s) if gap_s is not None else None
        self._buf = bytearray()
        self._base = 0  # stream offset of _buf[0]
        self._start = 0  # stream offset where feeding (re)started: nothing known before it
        # stream offsets (start, end) of the last read that came after a gap it could not place
        self._gap_read: tuple[int, int] | None = None
        self._gap_read_end: dict[int, int] = {}  # gap offset -> end of the read that began there
        self._rejected_at = -2  # offset of the last in-sync frame rejected by footer then header
        self._locked = False
        # stream offsets of bytes that came right after an idle gap, from the buffer on: a
        # header there may start a frame; a frame whose bytes span one needs the next frame
        self._gaps: deque[int] = deque()
        self._gap_at_end = False  # an idle gap follows the buffered bytes (set while finishing them)
        self._slots_left = 0  # SBUS2 telemetry slots that may still follow the last frame
        self._clock = StreamClock(BYTE_TIME_S)
        self._last_end_t: float | None = None  # estimated arrival of the last byte fed
        # the last frame decoded and its bytes: identical bytes decode to the same frame (SBUS
        # has no counter), and steady sticks send the same bytes frame after frame
        self._last_raw = b""
        self._last_frame: RcFrame | None = None

    def reset(self) -> None:
        """Forget buffered bytes, sync and read times (e.g. after the port was reopened). Keeps stats."""
        self._consume(len(self._buf))
        self._start = self._base
        self._gaps.clear()
        self._gap_read_end.clear()
        self._locked = False
        self._slots_left = 0
        self._clock.clear()
        self._last_end_t = None
        if self._timing is not None:
            self._timing.clear()

    def feed(self, data: bytes, t: float | None = None) -> list[Received]:
        """Feed bytes; t: s, arrival time of data's first byte (byte times known), or None."""
        if not data:
            return []
        out: list[Received] = []
        self._gap_read = None
        if t is not None:
            if self.gap_s is not None and self._last_end_t is not None and t - self._last_end_t >= self.gap_s:
                self._on_gap(out)
            self._last_end_t = t + (len(data) - 1) * BYTE_TIME_S
        self._take(data, t, out)
        return out

    @property
    def idle(self) -> bool:
        """Locked with nothing buffered or pending: feeding one whole valid frame now takes
        `feed`'s one-frame path (what sim.flight_controller's C core reproduces)."""
        return self._locked and not self._buf and not self._gaps and not self._gap_read_end and self._gap_read is None

    def took_lone_frames(self, n: int, last_end_t: float, slots_left: int, raw: bytes, frame: RcFrame) -> None:
        """Leave an idle parser as n feed(frame_bytes, t) calls would have, each a lone whole
        valid frame (the last one `raw`, decoded as `frame`; last_end_t: s, its last byte's
        time; slots_left: SBUS2 telemetry slots still to skip): an idle gap before each only
        ends an empty buffer, so the one-frame path moves the stream offset, the line's last
        byte time, the telemetry-slot count and the frame count, and clears the byte clock.
        For a decoder that took those frames itself (sim.flight_controller's C core);
        tests/sim/test_sbus_wire.py checks this against the parser fed for real."""
        if not self.idle:
            raise ValueError("took_lone_frames needs an idle parser (locked, nothing buffered or pending)")
        self._gap_read = None
        self._base += n * FRAME_LEN
        self._last_end_t = last_end_t
        self._clock.clear()
        self._slots_left = slots_left
        self.stats.frames += n
        self._last_raw, self._last_frame = raw, frame

    def feed_read(self, data: bytes, t_start_s: float, t_end_s: float | None = None) -> list[Received]:
        """Feed one host read, with gaps inferred from read times and byte counts.

        t_start_s: s, a clock read taken no later than the read call; t_end_s: s, one taken
        after it returned (default t_start_s). Received.t is then the latest time the frame's
        first byte can have arrived (read end less the bytes after it at the line rate).
        """
        if self._timing is None:
            raise ValueError("feed_read infers idle gaps: construct the SbusParser with a gap_s, not None")
        if not data:
            return []
        out: list[Received] = []
        if self._timing.observe(len(data), t_start_s, t_end_s):
            self._on_read_gap()
            start = self._base + len(self._buf)
            self._gap_read = (start, start + len(data))
            self._gap_read_end[start] = start + len(data)
        end = t_start_s if t_end_s is None else t_end_s
        self._last_end_t = end
        self._take(data, end - (len(data) - 1) * BYTE_TIME_S, out)
        return out

    def _take(self, data: bytes, t: float | None, out: list[Received]) -> None:
        if self._locked and not self._buf and len(data) == FRAME_LEN and is_valid_frame(data):
            out.append(self._take_whole_frame(bytes(data), t))  # the common case: one read, one frame
            return
        self._clock.record(self._base + len(self._buf), t)
        self._buf += data
        while (self._step_locked if self._locked else self._step_searching)(out):
            pass

    # Each step does one unit of work on the buffer and returns False when it needs more bytes.

    def _step_locked(self, out: list[Received]) -> bool:
        buf = self._buf
        if not buf:
            return False
        if buf[0] != HEADER:
            if self._slots_left and buf[0] in TELEMETRY_SLOT_IDS:
                # a slot counts only if a header or another slot id follows it; otherwise the
                # "slot id" was a stray byte and the slot may hide the next header: search
                if len(buf) <= TELEMETRY_SLOT_LEN:
                    return False
                nxt = buf[TELEMETRY_SLOT_LEN]
                if nxt != HEADER and (self._slots_left == 1 or nxt not in TELEMETRY_SLOT_IDS):
                    self._lose_lock()
                    return True
                self._slots_left -= 1
                self.stats.telemetry_bytes += TELEMETRY_SLOT_LEN
                self._consume(TELEMETRY_SLOT_LEN)
                return True
            self._lose_lock()
            return True
        if len(buf) < FRAME_LEN:
            return False
        if not is_valid_frame(buf):
            self.stats.dropped += 1
            self._rejected_at = self._base
            self._lose_lock()
            return True
        gap = self._gap_inside()
        if gap is not None and self._gap_read_end.get(gap) == self._base + FRAME_LEN:
            # The read that looked like a gap brought exactly the rest of this frame: the
            # idle time it proves may as well sit after it (a late read of a frame's last
            # bytes). Footer then header decides, once the byte after it is here.
            if len(buf) == FRAME_LEN and not self._gap_at_end:
                return False
            if len(buf) > FRAME_LEN and not _starts_next(buf, FRAME_LEN, buf[FRAME_LEN - 1]):
                self.stats.rejected_splices += 1
                self._lose_lock()
                self._consume(gap - self._base)
                return True
        elif gap is not None:
            # Completed with bytes read after an idle gap: either the reader stalled in the
            # middle of this frame, or a short frame is being completed with the next one's
            # bytes. Only a whole valid frame right after it tells them apart.
            confirmed = self._confirmed_by_next_frame()
            if confirmed is None:
                return False  # wait: a late frame goes out late, not never
            if not confirmed:
                self.stats.dropped += 1
                self._lose_lock()
                self._consume(gap - self._base)  # the bytes before the gap: a cut frame
                return True
        elif (len(buf) == FRAME_LEN and not self._gap_at_end and self._gap_read is not None
              and self._gap_read[0] < self._base < self._gap_read[1]):
            # A frame that starts inside a read that coalesced a pause (a stalled reader), and
            # ends where the buffer ends: the idle time may sit anywhere in that read, so wait
            # for the byte after the frame (it goes out late, with the next frame, or when the
            # line falls silent) rather than trust the frame's footer alone.
            return False
        elif len(buf) > FRAME_LEN and not _starts_next(buf, FRAME_LEN, buf[FRAME_LEN - 1]):
            # footer then header failed: the "frame" may hold the next frame's first bytes
            self.stats.rejected_splices += 1
            self._rejected_at = self._base
            self._lose_lock()
            self._skip(1)  # search again from inside it: the real next header may be there
            return True
        out.append(self._take_frame())
        return True

    def _step_searching(self, out: list[Received]) -> bool:
        buf = self._buf
        idx = buf.find(HEADER)
        if idx < 0:
            self._skip(len(buf))
            return False
        if idx:
            self._skip(idx)
            return True
        if len(buf) < FRAME_LEN:
            return False
        if not is_valid_frame(buf):
            self._skip(1)
            return True
        if self._after_gap and self._gap_inside() is None:
            if len(buf) > FRAME_LEN and not _starts_next(buf, FRAME_LEN, buf[FRAME_LEN - 1]):
                self.stats.rejected_splices += 1
                self._skip(1)
                return True
        else:
            if self._base == self._rejected_at + 1 or self._gap_inside() is not None:
                # A frame with one byte doubled is a byte too long; if its first data byte
                # is 0x0F, the window from there ends where the next frame starts. (A real
                # frame right after a cut frame's lone header comes after a gap, trusted above.)
                # And out of sync, a window across a gap is never one frame.
                self._skip(1)
                return True
            # Footer then header: trust the candidate only if a valid frame follows it.
            confirmed = self._confirmed_by_next_frame()
            if confirmed is None:
                return False
            if not confirmed:
                self._skip(1)
                return True
            # ... and only if no rival reading of the same bytes is as good: random bytes
            # that end with a header make a "frame" out of themselves and the real frame's
            # first bytes, and after an SBUS2 footer its last bytes can pass for slots.
            rival = self._confirmed_rival()
            if rival is None:
                return False
            if rival:
                self.stats.rejected_splices += 2
                self._skip(rival + 1)
                return True
        self._locked = True
        out.append(self._take_frame())  # a confirming frame is then taken in sync
        return True

    def _confirmed_rival(self) -> int | bool | None:
        """Out of sync, with the candidate at _buf[0] confirmed: the offset in _buf of a later
        header inside it whose window is also a valid frame confirmed by a following one (the
        same bytes read two ways), else False. None: not enough bytes yet to tell."""
        buf = self._buf
        j = 0
        while (j := buf.find(HEADER, j + 1, FRAME_LEN)) > 0:
            if self._gap_in(self._base + j + 1, self._base + j + FRAME_LEN):
                continue  # a window across a gap is never one frame
            if len(buf) < j + FRAME_LEN:
                if self._gap_at_end:
                    continue  # cut by the gap
                return None
            if is_valid_frame(memoryview(buf)[j : j + FRAME_LEN]):
                confirmed = self._confirmed_by_next_frame(j)
                if confirmed is None:
                    return None
                if confirmed:
                    return j
        return False

    def _confirmed_by_next_frame(self, at: int = 0) -> bool | None:
        """Is the candidate at _buf[at] followed back to back, after any telemetry slots, by a
        valid frame? None: not enough bytes yet.

        An idle gap between the two voids this: any run of bytes that ends at a gap is
        followed by a frame. Then only a candidate with nothing before it (the stream's first
        bytes) is confirmed, by the gap itself: it is framed by gaps, as a flight controller
        frames."""
        buf = self._buf
        end = at + FRAME_LEN
        pos = end
        slots = TELEMETRY_SLOTS_PER_FRAME if buf[end - 1] in SBUS2_FOOTERS else 0
        first = at == 0 and self._base == self._start
        while True:
            if self._gap_in(self._base + end, self._base + pos + 1):
                return first
            if pos >= len(buf):
                return (pos == len(buf) and first) if self._gap_at_end else None
            if buf[pos] == HEADER:
                break
            if not slots or buf[pos] not in TELEMETRY_SLOT_IDS:
                return False
            slots -= 1
            pos += TELEMETRY_SLOT_LEN
        if len(buf) < pos + FRAME_LEN:
            return False if self._gap_at_end else None  # the next "frame" is cut by the gap
        return is_valid_frame(memoryview(buf)[pos : pos + FRAME_LEN])

    def _gap_in(self, lo: int, hi: int) -> bool:
        """Is there a gap before a byte at a stream offset in lo..hi-1?"""
        return any(lo <= g < hi for g in self._gaps)

    def _take_whole_frame(self, raw: bytes, t: float | None) -> Received:
        """_take_frame for a frame that arrived alone with nothing buffered."""
        self._base += FRAME_LEN
        self._forget_gaps()
        self._clock.clear()
        self._slots_left = TELEMETRY_SLOTS_PER_FRAME if raw[24] in SBUS2_FOOTERS else 0
        self.stats.frames += 1
        return Received(self._decode(raw), raw, t)

    def _decode(self, raw: bytes) -> RcFrame:
        frame = self._last_frame
        if raw != self._last_raw or frame is None:
            frame = _frame_of(raw)  # validated by is_valid_frame
            self._last_raw, self._last_frame = raw, frame
        return frame

    def _take_frame(self) -> Received:
        raw = bytes(self._buf[:FRAME_LEN])
        t = self._clock.time_of(self._base)
        self._consume(FRAME_LEN)
        self._slots_left = TELEMETRY_SLOTS_PER_FRAME if raw[24] in SBUS2_FOOTERS else 0
        self.stats.frames += 1
        return Received(self._decode(raw), raw, t)

    def _lose_lock(self) -> None:
        self._locked = False
        self._slots_left = 0
        self.stats.resyncs += 1

    def _on_gap(self, out: list[Received]) -> None:
        """The line was idle after the buffered bytes: decide what they hold, drop the rest."""
        if self._buf:
            self._gap_at_end = True
            while (self._step_locked if self._locked else self._step_searching)(out):
                pass
            self._gap_at_end = False
        buf = self._buf
        if (self._locked and self._slots_left and len(buf) == TELEMETRY_SLOT_LEN and buf[0] in TELEMETRY_SLOT_IDS):
            self.stats.telemetry_bytes += TELEMETRY_SLOT_LEN  # the last slot: the gap ends it
            self._consume(TELEMETRY_SLOT_LEN)
        if self._buf:
            if self._locked and self._buf[0] == HEADER:
                self.stats.dropped += 1  # a frame cut short by the gap: never completed across it
                self._consume(len(self._buf))
            else:
                self._skip(len(self._buf))
        self._gaps.append(self._base)

    def _on_read_gap(self) -> None:
        """A read proved the line idle since the previous one, but not where in the pause: the
        gap is placed before the read's first byte, and a frame completed across it must be
        vouched for by the next frame (see _step_locked)."""
        buf = self._buf
        if buf and self._gaps and self._gaps[-1] > self._base and not (self._locked and len(buf) >= FRAME_LEN):
            # A partial frame already spans an earlier gap, and the line went idle again: it
            # cannot be one frame. (A whole frame waiting for its confirmation keeps waiting.)
            if self._locked and buf[0] == HEADER:
                self.stats.dropped += 1
                self._consume(len(buf))
            else:
                self._skip(len(buf))
        self._gaps.append(self._base + len(self._buf))

    def _gap_inside(self) -> int | None:
        """The offset of a gap strictly inside the frame-long window at _buf[0], if any."""
        for g in self._gaps:
            if g > self._base:
                return g if g < self._base + FRAME_LEN else None
        return None

    def _consume(self, n: int) -> None:
        del self._buf[:n]
        self._base += n
        self._forget_gaps()
        self._clock.forget_before(self._base)

    def _forget_gaps(self) -> None:
        gaps = self._gaps
        while gaps and gaps[0] < self._base:
            self._gap_read_end.pop(gaps.popleft(), None)

    @property
    def _after_gap(self) -> bool:
        """Did _buf[0] arrive right after an idle gap?"""
        return bool(self._gaps) and self._gaps[0] == self._base


def _starts_next(buf: bytearray, pos: int, footer: int) -> bool:
    """Can the bytes from buf[pos], right after a frame with this footer, follow a frame: a
    header, or after an SBUS2 footer telemetry slots and then a header (a slot id alone is
    one byte in eight)? True when the buffer ends before that is known."""
    if footer in SBUS2_FOOTERS:
        for _ in range(TELEMETRY_SLOTS_PER_FRAME):
            if pos >= len(buf) or buf[pos] not in TELEMETRY_SLOT_IDS:
                break
            pos += TELEMETRY_SLOT_LEN
    return pos >= len(buf) or buf[pos] == HEADER
