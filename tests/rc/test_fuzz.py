"""Fuzz: >= 10^6 random bytes with valid frames spliced in, fed in realistic chunks.

Checks: no exception; no false frame (every reported frame is a spliced one, at its offset);
resync within one frame. The SBUS rule (SbusParser docstring): out of sync, a candidate is
trusted only after a time gap or when a second valid frame follows it back to back, and then
both are reported; a frame directly followed by garbage (no gap, no next frame) fails footer
then header. So after a garbage run at most the first spliced frame may be lost, and before
one the last.
"""

import time

import numpy as np

from pilot.rc import crsf, sbus
from tests.rc.streams import crsf_followed, crsf_stream, gap_after as _gap_after, sbus_stream, slots_then_frame as _slots_then_frame

N_BYTES = 1_000_000
SEED = 20240611


def _chunks(rng, n, lo=64, hi=512):
    pos = 0
    while pos < n:
        step = int(rng.integers(lo, hi))
        yield pos, min(n, pos + step)
        pos += step


def _check(stream, reported_offsets, name, followed=None):
    """reported_offsets: stream offsets of the reported frames (None if unknown).
    followed(off): is the frame at off followed by what may follow a frame (default: another
    spliced frame, after any telemetry slots)?"""
    followed = followed or (lambda off: _slots_then_frame(stream, off))
    by_raw = {f: off for off, f in stream.frames.items()}
    assert len(by_raw) == len(stream.frames)  # random frames: all distinct
    offsets = []
    for raw, off in reported_offsets:
        assert raw in by_raw, f"{name}: false frame {raw.hex()}"
        if off is not None:
            assert off == by_raw[raw], f"{name}: frame reported at {off}, spliced at {by_raw[raw]}"
        offsets.append(by_raw[raw])
    assert offsets == sorted(offsets) and len(set(offsets)) == len(offsets), f"{name}: order/duplicates"
    found = set(offsets)
    missed = [off for off in stream.frames if off not in found]
    not_edge = [off for off in missed if off not in stream.first_of_burst and followed(off)]
    assert not not_edge, f"{name}: lost frames that were neither first after garbage nor last before it: {not_edge[:5]}"
    return len(found), len(missed)


def test_fuzz_sbus_without_times():
    rng = np.random.default_rng(SEED)
    s = sbus_stream(rng, N_BYTES)
    data = bytes(s.data)
    assert len(data) >= N_BYTES
    parser = sbus.SbusParser()
    got = []
    t0 = time.perf_counter()
    for a, b in _chunks(rng, len(data)):
        got += parser.feed(data[a:b])
    elapsed = time.perf_counter() - t0
    found, missed = _check(s, [(r.raw, None) for r in got], "sbus")
    assert parser.stats.frames == found
    # Frames back to back behind the first confirm it, and the last before garbage fails
    # footer then header: only those (or a rare garbage coincidence) lose their frame.
    last = {off for off in s.frames if not _slots_then_frame(s, off)}
    assert missed <= len(last) + 0.01 * len(s.burst_starts)
    assert elapsed < 20.0


def test_fuzz_sbus_with_times():
    rng = np.random.default_rng(SEED + 1)
    s = sbus_stream(rng, N_BYTES, gap_prob=0.3)
    data = bytes(s.data)
    t = np.arange(len(data)) * sbus.BYTE_TIME_S
    gaps = np.array(sorted(s.gap_before))
    # 5 ms of idle line before each gap frame.
    t += 5e-3 * np.searchsorted(gaps, np.arange(len(data)), side="right")
    # Chunks never span an idle gap (a UART read returns when the line goes idle).
    bounds = sorted({0, len(data), *gaps.tolist(), *(b for _, b in _chunks(rng, len(data)))})
    parser = sbus.SbusParser()
    got = []
    for a, b in zip(bounds, bounds[1:]):
        got += parser.feed(data[a:b], float(t[a]))
    # Recover each reported frame's offset from its time: times are unique and increasing.
    offsets = np.searchsorted(t, [r.t - 1e-9 for r in got])
    assert np.allclose(t[offsets], [r.t for r in got], atol=1e-9)
    _check(s, [(r.raw, int(o)) for r, o in zip(got, offsets)], "sbus+t",
           followed=lambda off: _slots_then_frame(s, off) or _gap_after(s, off))
    found = {r.raw for r in got}
    # A frame after an idle gap is trusted at once (unless garbage follows it directly).
    assert all(s.frames[off] in found for off in s.gap_before if _slots_then_frame(s, off) or _gap_after(s, off))


def test_fuzz_crsf():
    rng = np.random.default_rng(SEED + 2)
    s = crsf_stream(rng, N_BYTES)
    data = bytes(s.data)
    parser = crsf.CrsfParser()
    got = []
    for a, b in _chunks(rng, len(data)):
        got += parser.feed(data[a:b])
        parser.take_other()
    found, missed = _check(s, [(r.raw, None) for r in got], "crsf", followed=lambda off: crsf_followed(s, off))
    assert parser.stats.frames == found
    # CRSF resyncs byte by byte on address + length + type + CRC: the first frame after garbage
    # is lost only when garbage happens to form a long valid-CRC frame that swallows it; the
    # last before garbage is not reported (the byte after it starts no frame).
    last = sum(1 for off in s.frames if not crsf_followed(s, off))
    assert missed <= last + 0.01 * len(s.burst_starts)


# Out of sync, bytes that read as a frame two ways (hypothesis found this in a random stream):
# garbage ending "0f 5c e9", then a real frame whose byte 21 is 0x24 (an SBUS2 footer) and
# whose last 3 bytes, like the slot after it, start with slot ids. Read from the garbage's
# 0x0F, "0f 5c e9" + the frame's first 22 bytes is a valid frame, and the real frame's tail
# and its slot pass for two telemetry slots before the next header: both readings are
# confirmed by that next frame. One is a splice and nothing tells which: neither may go out.
TWO_READINGS = bytes.fromhex(
    "bce4a30f5ce90f38d12456f95157cc12dd1b1e4daae02c251dab04240b0b0453e4b40f9637d6090f5d2287b7"
    "1a36befe483eb08c5a206ba197082453ded6a32639a327eef332c573bd6263b9749326f20f2c7a08486eeb05"
    "6ff799cedc9fd64b6fd4b8c3b8db1a0f044b874bebb0e453")
REAL_AT = (6, 34, 80)  # where the real frames start (6: the one the garbage overlaps)


def test_two_readings_of_the_same_bytes_send_neither():
    spliced = TWO_READINGS[3:28]
    assert sbus.is_valid_frame(spliced) and sbus.is_valid_frame(TWO_READINGS[6:31])  # both look right
    for chunks in ([TWO_READINGS], [TWO_READINGS[i : i + 1] for i in range(len(TWO_READINGS))]):
        p = sbus.SbusParser()
        got = [r.raw for c in chunks for r in p.feed(c)]
        assert spliced not in got
        assert got == [TWO_READINGS[o : o + 25] for o in REAL_AT[1:]]  # the frames after it still go out
        assert p.stats.rejected_splices >= 2
