"""CRSF (Crossfire, ExpressLRS): CRC8, the RC-channels frame codec and a stream parser.

Wire format (TBS CRSF spec; as ExpressLRS and Betaflight rx/crsf.c use it): 420000 baud 8N1
(416666 on some flight controllers). A frame is

    address (sync) | length | type | payload | CRC8

where length counts type + payload + CRC (2..62, so a frame is at most 64 bytes) and the CRC8
(polynomial 0xD5, DVB-S2) covers type + payload. RC channels packed (type 0x16) carries a
22-byte payload: 16 channels x 11 bits, least significant bit first, raw 172..1811 for
988..2012 us. CRSF frames carry no failsafe flag: a receiver in failsafe stops sending RC
frames (or sends its configured failsafe positions).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from pilot.rc import channels
from pilot.rc.frame import NUM_CHANNELS, RcFrame, Received
from pilot.rc.gap_framing import GapFramedParser
from pilot.rc.line_timing import DEFAULT_MARGIN_S, LineTiming
from pilot.rc.stream_clock import StreamClock
from pilot.errors import RcError

BAUD = 420_000
BYTE_TIME_S = 10 / BAUD  # 8N1: 23.8 us
# Idle time that ends a frame: bytes inside a frame are back to back, and frames leave >= 0.38 ms
# of idle line even at 1000 Hz (26 bytes = 0.62 ms on the wire). Host reads must prove as much.
DEFAULT_GAP_S = 0.25e-3

ADDRESS_FLIGHT_CONTROLLER = 0xC8  # the "sync byte" receivers send to the FC
ADDRESS_RADIO_TRANSMITTER = 0xEA
ADDRESS_RECEIVER = 0xEC
ADDRESS_TX_MODULE = 0xEE
ADDRESSES = frozenset((ADDRESS_FLIGHT_CONTROLLER, ADDRESS_RADIO_TRANSMITTER, ADDRESS_RECEIVER, ADDRESS_TX_MODULE))

TYPE_LINK_STATISTICS = 0x14
TYPE_RC_CHANNELS_PACKED = 0x16
# Payload lengths of the frame types we accept; other types are counted and dropped, since an
# 8-bit CRC alone lets too many random byte strings through.
PAYLOAD_LEN = {TYPE_LINK_STATISTICS: 10, TYPE_RC_CHANNELS_PACKED: 22}

MIN_LENGTH = 2  # type + CRC
MAX_FRAME_LEN = 64
MAX_LENGTH = MAX_FRAME_LEN - 2
RC_FRAME_LEN = 2 + 1 + 22 + 1  # 26 bytes

_CHANNEL_BITS = 11
_CHANNEL_MASK = 0x7FF


class CrsfFrameError(RcError, ValueError):
    """A byte string that is not a valid CRSF frame."""


def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for i in range(256):
        crc = i
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_D5 = _crc8_table(0xD5)


def crc8(data: bytes | bytearray | memoryview) -> int:
    """CRC8 DVB-S2 (poly 0xD5, init 0), as CRSF computes it over type + payload."""
    crc = 0
    for b in data:
        crc = _CRC8_D5[crc ^ b]
    return crc


def encode_packet(frame_type: int, payload: bytes, address: int = ADDRESS_FLIGHT_CONTROLLER) -> bytes:
    """address | length | type | payload | crc8."""
    if len(payload) + 2 > MAX_LENGTH:
        raise CrsfFrameError(f"payload of {len(payload)} bytes exceeds the 64-byte frame limit")
    body = bytes((frame_type,)) + payload
    return bytes((address, len(body) + 1)) + body + bytes((crc8(body),))


def encode_raw(raw: list[int] | tuple[int, ...], address: int = ADDRESS_FLIGHT_CONTROLLER) -> bytes:
    """16 raw 11-bit channel values -> a 26-byte RC-channels-packed frame."""
    if len(raw) != NUM_CHANNELS:
        raise CrsfFrameError(f"CRSF RC frame needs {NUM_CHANNELS} channels, got {len(raw)}")
    packed = 0
    for i, value in enumerate(raw):
        if not 0 <= value <= _CHANNEL_MASK:
            raise CrsfFrameError(f"channel {i + 1} raw value {value} is outside 0..2047")
        packed |= value << (_CHANNEL_BITS * i)
    return encode_packet(TYPE_RC_CHANNELS_PACKED, packed.to_bytes(22, "little"), address)


def encode_frame(frame: RcFrame, address: int = ADDRESS_FLIGHT_CONTROLLER) -> bytes:
    """RcFrame (us) -> 26 CRSF bytes. The SBUS flags have no place in CRSF and are dropped."""
    return encode_raw([channels.crsf_us_to_raw(us) for us in frame.channels_us], address)


def check_packet(data: bytes) -> None:
    """Raise CrsfFrameError saying what is wrong with one whole frame, or return."""
    if len(data) < 4:
        raise CrsfFrameError(f"CRSF frame must be at least 4 bytes, got {len(data)}")
    if data[0] not in ADDRESSES:
        raise CrsfFrameError(f"unknown address/sync byte 0x{data[0]:02X}")
    length = data[1]
    if not MIN_LENGTH <= length <= MAX_LENGTH:
        raise CrsfFrameError(f"length byte {length} outside {MIN_LENGTH}..{MAX_LENGTH}")
    if len(data) != length + 2:
        raise CrsfFrameError(f"length byte says {length + 2} bytes, got {len(data)}")
    want = crc8(data[2:-1])
    if data[-1] != want:
        raise CrsfFrameError(f"CRC8 mismatch: frame has 0x{data[-1]:02X}, computed 0x{want:02X}")


def decode_raw(data: bytes) -> list[int]:
    """26-byte RC-channels frame -> 16 raw values. Raises CrsfFrameError."""
    check_packet(data)
    if data[2] != TYPE_RC_CHANNELS_PACKED:
        raise CrsfFrameError(f"frame type 0x{data[2]:02X} is not RC channels packed (0x16)")
    if len(data) != RC_FRAME_LEN:
        raise CrsfFrameError(f"RC channels frame must be {RC_FRAME_LEN} bytes, got {len(data)}")
    packed = int.from_bytes(data[3:25], "little")
    return [(packed >> (_CHANNEL_BITS * i)) & _CHANNEL_MASK for i in range(NUM_CHANNELS)]


def decode_frame(data: bytes) -> RcFrame:
    """26 CRSF bytes -> RcFrame (us). Raises CrsfFrameError."""
    return _frame_from_raw(decode_raw(data))


def _frame_from_raw(raw: list[int]) -> RcFrame:
    return RcFrame(tuple(channels.crsf_raw_to_us(v) for v in raw))


@dataclass
class CrsfStats:
    """frames: RC frames reported; other_frames: valid frames of other accepted types;
    crc_errors: well-formed frames with a bad CRC; dropped_types: CRC-valid frames of types we
    do not accept (not trusted: their bytes are searched again, one skipped at a time);
    dropped: frame starts cut short by an idle gap (never completed with bytes after it);
    rejected_splices: CRC-valid frames followed at once by a byte that starts no frame (a short
    frame completed with the next frame's bytes can pass an 8-bit CRC); skipped_bytes: bytes
    discarded while searching for a frame start."""

    frames: int = 0
    other_frames: int = 0
    crc_errors: int = 0
    dropped_types: int = 0
    dropped: int = 0
    rejected_splices: int = 0
    skipped_bytes: int = 0


class CrsfParser(GapFramedParser):
    """Finds CRSF frames in a byte stream fed in chunks of any size (resyncs byte by byte on
    a bad address, length, type or CRC). RC frames are returned by feed(); other accepted
    frames (link statistics) wait in `take_other()` so a CRSF-to-CRSF relay can pass them on.

    Like SbusParser: an idle gap ends a frame, with gaps from byte times (`feed`: a partial
    frame before a gap is dropped, never completed across it) or inferred from host reads
    (`feed_read`, see pilot.rc.line_timing: the reads do not say where in the pause the line
    was idle, so a frame completed across such a gap is reported only when a whole valid
    frame follows it back to back); and a frame is reported only if the byte after it, when
    already buffered, is an address byte (the start of the next frame).

    gap_s: s of idle line that ends a frame; None: never use time.
    read_margin_s: s allowed for the driver's delivery delay when inferring gaps from reads.
    """

    def __init__(self, gap_s: float | None = DEFAULT_GAP_S, read_margin_s: float = DEFAULT_MARGIN_S) -> None:
        if gap_s is not None and gap_s <= BYTE_TIME_S:
            raise ValueError(f"gap_s must exceed the {BYTE_TIME_S * 1e6:.1f} us byte time, got {gap_s}")
        self.gap_s = gap_s
        self.stats = CrsfStats()
        self._timing = LineTiming(BYTE_TIME_S, gap_s, read_margin_s) if gap_s is not None else None
        self._buf = bytearray()
        self._base = 0  # stream offset of _buf[0]
        self._clock = StreamClock(BYTE_TIME_S)
        self._last_end_t: float | None = None  # estimated arrival of the last byte fed
        self._gaps: deque[int] = deque()  # stream offsets of buffered bytes read after an idle gap
        self._other: list[bytes] = []

    def reset(self) -> None:
        self._consume(len(self._buf))
        self._gaps.clear()
        self._clock.clear()
        self._last_end_t = None
        if self._timing is not None:
            self._timing.clear()

    def take_other(self) -> list[bytes]:
        """Valid non-RC frames seen since the last call, as raw bytes."""
        other, self._other = self._other, []
        return other

    def feed(self, data: bytes, t: float | None = None) -> list[Received]:
        """Feed bytes; t: s, arrival time of data's first byte (byte times known), or None."""
        if not data:
            return []
        out: list[Received] = []
        if t is not None:
            if self.gap_s is not None and self._last_end_t is not None and t - self._last_end_t >= self.gap_s:
                self._on_gap(out)
            self._last_end_t = t + (len(data) - 1) * BYTE_TIME_S
        return out + self._take(data, t)

    def feed_read(self, data: bytes, t_start_s: float, t_end_s: float | None = None) -> list[Received]:
        """Feed one host read, with gaps inferred from read times and byte counts (as
        SbusParser.feed_read)."""
        if self._timing is None:
            raise ValueError("feed_read infers idle gaps: construct the CrsfParser with a gap_s, not None")
        if not data:
            return []
        out: list[Received] = []
        if self._timing.observe(len(data), t_start_s, t_end_s) and self._buf:
            self._gaps.append(self._base + len(self._buf))
        end = t_start_s if t_end_s is None else t_end_s
        self._last_end_t = end
        return out + self._take(data, end - (len(data) - 1) * BYTE_TIME_S)

    def _take(self, data: bytes, t: float | None) -> list[Received]:
        self._clock.record(self._base + len(self._buf), t)
        self._buf += data
        out: list[Received] = []
        self._scan(out, at_gap=False)
        return out

    def _scan(self, out: list[Received], at_gap: bool) -> None:
        """Take every frame the buffer holds. at_gap: an idle gap follows the buffer, so a
        frame start that needs more bytes is cut: search on after it instead of waiting."""
        buf = self._buf
        cut = False
        while buf:
            if buf[0] not in ADDRESSES:
                self._skip(1)
                continue
            if len(buf) < 2 or len(buf) < buf[1] + 2 and MIN_LENGTH <= buf[1] <= MAX_LENGTH:
                if not at_gap:
                    break
                cut = True
                self._skip(1)
                continue
            length = buf[1]
            if not MIN_LENGTH <= length <= MAX_LENGTH:
                self._skip(1)
                continue
            frame_type = buf[2]
            expected = PAYLOAD_LEN.get(frame_type)
            if expected is not None and length != expected + 2:
                self._skip(1)
                continue
            if buf[length + 1] != crc8(memoryview(buf)[2 : length + 1]):
                self.stats.crc_errors += 1
                self._skip(1)
                continue
            if expected is None:
                # A type we do not accept: its CRC8 alone is no proof it is a frame, so do not
                # trust its length either (random bytes that pass the CRC would otherwise
                # swallow up to 64 bytes, real RC frames included). Count it, resync byte by byte.
                self.stats.dropped_types += 1
                self._skip(1)
                continue
            gap = self._gap_inside(length + 2)
            if gap is not None:
                # completed with bytes read after an idle gap: a reader that stalled inside
                # the frame, or a cut frame completed with the next one's bytes (passing the
                # CRC 1 time in 256). Only a whole valid frame right after it tells them apart.
                vouched = self._valid_at(length + 2)
                if vouched is None and not at_gap:
                    break  # wait: a late frame goes out late, not never
                if not vouched:
                    self.stats.dropped += 1
                    self._consume(gap - self._base)  # the cut frame before the gap
                    continue
            elif len(buf) > length + 2 and buf[length + 2] not in ADDRESSES:
                # the next frame does not start right after it: 1 in 256 splices pass the CRC
                self.stats.rejected_splices += 1
                self._skip(1)
                continue
            raw = bytes(buf[: length + 2])
            frame_t = self._clock.time_of(self._base)
            self._consume(length + 2)
            if frame_type == TYPE_RC_CHANNELS_PACKED:
                self.stats.frames += 1
                out.append(Received(decode_frame(raw), raw, frame_t))
            else:
                self.stats.other_frames += 1
                self._other.append(raw)
        if cut:
            self.stats.dropped += 1

    def _on_gap(self, out: list[Received]) -> None:
        """The line was idle after the buffered bytes: what waits there is a cut frame or
        noise, never to be completed across the gap; a whole frame after it is still taken."""
        if self._buf:
            self._scan(out, at_gap=True)

    def _gap_inside(self, frame_len: int) -> int | None:
        """The offset of a read gap strictly inside the frame_len bytes at _buf[0], if any."""
        for g in self._gaps:
            if g > self._base:
                return g if g < self._base + frame_len else None
        return None

    def _valid_at(self, pos: int) -> bool | None:
        """Is there a whole valid frame of an accepted type at _buf[pos]? None: not enough bytes."""
        buf = self._buf
        if len(buf) < pos + 3:
            return None
        length = buf[pos + 1]
        if buf[pos] not in ADDRESSES or not MIN_LENGTH <= length <= MAX_LENGTH:
            return False
        expected = PAYLOAD_LEN.get(buf[pos + 2])
        if expected is None or length != expected + 2:
            return False
        if len(buf) < pos + length + 2:
            return None
        return buf[pos + length + 1] == crc8(memoryview(buf)[pos + 2 : pos + length + 1])

    def _consume(self, n: int) -> None:
        del self._buf[:n]
        self._base += n
        gaps = self._gaps
        while gaps and gaps[0] <= self._base:
            gaps.popleft()
        self._clock.forget_before(self._base)
