"""The real Futaba R7008SB SBUS2 capture (PX4 test data, ../shared/captures)."""

from collections import Counter

from pilot.rc import sbus

GROUP_GAP_S = 0.5e-3  # bytes in a frame are 120 us apart


def reference_frames(times, data):
    """Independent reference: split the wire at gaps > 0.5 ms, keep 25-byte groups that start
    with 0x0F and end in a valid footer. Returns [(time of first byte, 25 bytes)]."""
    groups, start = [], 0
    for i in range(1, len(data) + 1):
        if i == len(data) or times[i] - times[i - 1] > GROUP_GAP_S:
            groups.append((start, i))
            start = i
    return [
        (times[a], data[a:b])
        for a, b in groups
        if b - a == 25 and data[a] == 0x0F and data[b - 1] in (0x00, 0x04, 0x14, 0x24, 0x34)
    ]


def test_reference_sees_82_frames(sbus2_capture):
    times, data = sbus2_capture
    ref = reference_frames(times, data)
    assert len(ref) == 82


def test_capture_with_byte_times(sbus2_capture):
    times, data = sbus2_capture
    ref = reference_frames(times, data)
    parser = sbus.SbusParser()
    got = []
    for t, b in zip(times, data):
        got += parser.feed(bytes([b]), t)
    # Exactly the frames on the wire, in order, at their times.
    assert [r.raw for r in got] == [raw for _, raw in ref]
    assert [r.t for r in got] == [t for t, _ in ref]
    assert parser.stats.frames == 82
    # The frame missing a byte near 0.060 s and the one cut in two near 1.230 s.
    assert parser.stats.dropped == 2
    # 21 telemetry slots of 3 bytes (03 C0 2E / 03 C4 00) after the 0x04-footer frames; a slot
    # counts once a header, another slot id or a line gap follows it, and the capture ends
    # right after the last one
    assert parser.stats.telemetry_bytes == 20 * 3
    # Only the partial frame the capture starts with is skipped as noise.
    assert parser.stats.skipped_bytes == 13


def test_capture_without_times(sbus2_capture):
    times, data = sbus2_capture
    ref = {raw for _, raw in reference_frames(times, data)}
    for chunk in (1, 7, 64, len(data)):
        parser = sbus.SbusParser()
        got = []
        for i in range(0, len(data), chunk):
            got += parser.feed(data[i : i + chunk])
        # Without times the gaps are invisible: footer-then-header resync only.
        assert len(got) == 82, chunk
        assert all(r.raw in ref for r in got)
        assert all(r.t is None for r in got)
        assert parser.stats.dropped == 2
        assert parser.stats.frames == 82


def test_capture_footers_and_values(sbus2_capture):
    times, data = sbus2_capture
    parser = sbus.SbusParser()
    got = []
    for t, b in zip(times, data):
        got += parser.feed(bytes([b]), t)
    footers = [r.raw[24] for r in got]
    # SBUS2 footers cycle 0x04, 0x14, 0x24, 0x34; where a frame is missing (dropped), the
    # cycle skips its slot, so check each step against the time between frames (15 ms period).
    cycle = [0x04, 0x14, 0x24, 0x34]
    for (ra, fa), (rb, fb) in zip(zip(got, footers), zip(got[1:], footers[1:])):
        steps = round((rb.t - ra.t) / 0.015)
        assert steps >= 1
        assert fb == cycle[(cycle.index(fa) + steps) % 4], (ra.t, hex(fa), hex(fb))
    assert Counter(footers).keys() == set(cycle)
    # Sticks do not move in this capture: every frame holds the same values.
    values = {r.frame.channels_us for r in got}
    assert len(values) == 1
    us = values.pop()
    assert all(1000.0 <= v <= 2000.0 for v in us)
    assert us[:6] == (1530.625, 1520.0, 1940.0, 1520.0, 1100.0, 1940.0)  # raw 1041 1024 1696 1024 352 1696
    assert us[6:] == (1520.0,) * 10
    assert not any(r.frame.failsafe or r.frame.frame_lost or r.frame.ch17 or r.frame.ch18 for r in got)
    # Frames are 15 ms apart.
    dts = [b.t - a.t for a, b in zip(got, got[1:])]
    assert min(dts) > 0.0149
