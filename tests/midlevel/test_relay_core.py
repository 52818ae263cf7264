"""The mid-level core (decode -> decide -> encode) fed bytes directly: protocols, bridging,
bit-exact pass-through, and that nothing malformed ever comes out."""

import numpy as np
import pytest

from pilot.midlevel.command_link import Authority, StickCommand
from pilot.midlevel.relay import FrameRecord, MidLevel
from pilot.midlevel.switch import EventKind, MidLevelSwitch, SwitchConfig, SwitchEvent
from pilot.rc import channels, crsf, sbus
from pilot.rc.frame import RcFrame

CYBER = tuple([1600.0, 1400.0, 1450.0, 1550.0] + [1500.0] * 12)


def human(ch8=2000.0, **flags) -> RcFrame:
    raw = [1000, 1010, 300, 990, 1811, 173, 992, ch8, 5, 2047, 0, 1500, 700, 800, 900, 1000]
    us = [channels.sbus_raw_to_us(v) if i != 7 else ch8 for i, v in enumerate(raw)]
    return RcFrame(tuple(us), **flags)


def synced(core: MidLevel) -> MidLevel:
    """Out of sync, the SBUS parser trusts a frame only once a second one follows it; two
    frames at start put it in sync, as the first 14 ms of any real stream do."""
    if core.rx_protocol == "sbus":
        core.on_rx_bytes(sbus.encode_frame(human(ch8=1000.0)) * 2, -0.014, None)
        core.stats = type(core.stats)()
    return core


def engaged_core(rx="sbus", fc="sbus", hook=None) -> tuple[MidLevel, float]:
    core = synced(MidLevel(MidLevelSwitch(SwitchConfig(debounce_s=0.0)), rx, fc, hook=hook))
    enc = sbus.encode_frame if rx == "sbus" else crsf.encode_frame
    t = 0.0
    core.on_rx_bytes(enc(human()), t, StickCommand(1, 1, t, 0xF, CYBER))
    assert core.switch.authority is Authority.CYBER
    return core, t


def test_first_frame_waits_for_sync_then_frames_go_out_one_by_one():
    core = MidLevel()
    a = sbus.encode_frame(human(ch8=1000.0))
    assert core.on_rx_bytes(a, 0.0, None) == b""  # a lone candidate is not trusted yet
    assert core.on_rx_bytes(a, 0.007, None) == a + a  # confirmed: both go out
    assert core.on_rx_bytes(a, 0.014, None) == a  # in sync: every frame at once


def test_passthrough_is_byte_for_byte_including_sbus2_footer_and_flags():
    core = synced(MidLevel())
    for footer in (0x00, 0x04, 0x14, 0x24, 0x34):
        data = sbus.encode_frame(human(ch8=1000.0, ch17=True, frame_lost=True), footer=footer)
        assert core.on_rx_bytes(data, 0.0, None) == data


def test_engaged_output_replaces_sticks_and_keeps_every_other_bit():
    core, t = engaged_core()
    for k in range(1, 20):
        frame = human(ch18=bool(k % 2))
        data = sbus.encode_frame(frame, footer=0x14)
        out = core.on_rx_bytes(data, t + 0.007 * k, StickCommand(1, 1 + k, t + 0.007 * k, 0xF, CYBER))
        raw_in, flags_in = sbus.decode_raw(data)
        raw_out, flags_out = sbus.decode_raw(out)
        assert raw_out[:4] == [sbus.channels.sbus_us_to_raw(v) for v in CYBER[:4]]
        assert raw_out[4:] == raw_in[4:] and flags_out == flags_in and out[24] == data[24]


def test_crsf_in_sbus_out_bridge_and_back():
    frame = human(ch8=1000.0)
    core = MidLevel(rx_protocol="crsf", fc_protocol="sbus")
    out = core.on_rx_bytes(crsf.encode_frame(frame), 0.0, None)
    got = sbus.decode_frame(out)
    # Each protocol quantizes to its own counts (<= 0.63 us apart): within one count.
    assert np.allclose(got.channels_us, frame.channels_us, atol=0.63)
    core = synced(MidLevel(rx_protocol="sbus", fc_protocol="crsf"))
    out = core.on_rx_bytes(sbus.encode_frame(frame), 0.0, None)
    assert np.allclose(crsf.decode_frame(out).channels_us, frame.channels_us, atol=0.63)


def test_crsf_to_crsf_passes_link_statistics_and_rc_bit_exact():
    core = MidLevel(rx_protocol="crsf", fc_protocol="crsf")
    link = crsf.encode_packet(crsf.TYPE_LINK_STATISTICS, bytes(range(10)))
    rc = crsf.encode_frame(human(ch8=1000.0))
    assert core.on_rx_bytes(rc + link, 0.0, None) == rc + link


def test_sbus_failsafe_into_crsf_stops_the_output():
    core = synced(MidLevel(rx_protocol="sbus", fc_protocol="crsf"))
    assert core.on_rx_bytes(sbus.encode_frame(human(failsafe=True)), 0.0, None) == b""
    assert core.stats.suppressed == 1


def test_every_frame_of_a_read_goes_out_in_order():
    """A read brings two frames when the relay was held up. Both go out, in order; the last
    one once the byte after it shows it was whole (the idle time the late read hides may sit
    anywhere in it), with the next read."""
    core = synced(MidLevel())
    a, b, c = (sbus.encode_frame(human(ch8=us)) for us in (1000.0, 1100.0, 1200.0))
    assert core.on_rx_bytes(a + b, 0.0, None) == a
    assert core.on_rx_bytes(c, 0.007, None) == b + c
    assert core.stats.frames_in == 3 and core.stats.frames_out == 3
    # or, if the receiver falls silent, once the silence shows the line idle
    assert core.on_rx_bytes(a + b, 0.030, None) == a
    assert core.on_rx_idle(0.0302, None) == b""
    assert core.on_rx_idle(0.040, None) == b


def test_output_is_written_before_the_recorder_sees_it():
    order = []
    core = synced(MidLevel(hook=lambda r: order.append("hook")))
    order.clear()
    core.on_rx_bytes(sbus.encode_frame(human(ch8=1000.0)), 0.0, None, write=lambda b: order.append("write"))
    assert order[0] == "write" and order.count("hook") == 2


def test_random_bytes_never_produce_a_malformed_output_frame():
    rng = np.random.default_rng(1)
    core, t = engaged_core()
    good = sbus.encode_frame(human())
    outputs = []
    for k in range(3000):
        chunk = rng.integers(0, 256, rng.integers(1, 60), dtype=np.uint8).tobytes()
        if k % 7 == 0:
            chunk += good * 3  # bursts of valid frames among the noise
        t += 0.007
        outputs.append(core.on_rx_bytes(chunk, t, StickCommand(1, k + 2, t, 0xF, CYBER)))
    stream = b"".join(outputs)
    assert len(stream) % sbus.FRAME_LEN == 0
    for i in range(0, len(stream), sbus.FRAME_LEN):
        sbus.check_frame(stream[i : i + sbus.FRAME_LEN])  # raises on anything malformed
    assert core.stats.frames_out > 300


def test_hook_sees_frames_and_events_and_its_errors_never_stop_the_relay():
    seen = []

    def hook(record):
        seen.append(record)
        if isinstance(record, FrameRecord) and record.wire == "fc":
            raise RuntimeError("disk full")

    core, t = engaged_core(hook=hook)
    data = sbus.encode_frame(human(ch8=1000.0))
    out = core.on_rx_bytes(data, 0.01, None)
    assert out == data  # takeover frame relayed despite the failing hook
    kinds = [r.kind for r in seen if isinstance(r, SwitchEvent)]
    assert kinds == [EventKind.ENGAGE, EventKind.TAKEOVER]
    wires = [r.wire for r in seen if isinstance(r, FrameRecord)]
    assert wires == ["rx", "fc"] * 4  # two sync frames, engage, takeover
    assert core.stats.hook_errors == 2 and "disk full" in core.stats.last_hook_error  # counted since sync


def test_receiver_silence_releases_the_cyber_pilot():
    events = []
    core, t = engaged_core(hook=lambda r: events.append(r) if isinstance(r, SwitchEvent) else None)
    core.check_rx_timeout(t + 0.05)
    assert core.switch.authority is Authority.CYBER
    core.check_rx_timeout(t + 0.2)
    assert core.switch.authority is Authority.HUMAN
    assert [e.kind for e in events][-1] is EventKind.RX_LOST


def test_unknown_protocol_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown protocol 'ppm'"):
        MidLevel(rx_protocol="ppm")


def test_status_engage_high_is_the_switch_reading_with_its_hysteresis():
    from pilot.midlevel.command_link import StatusFlag

    core, t = engaged_core()
    cmd = StickCommand(1, 2, t, 0xF, CYBER)

    def status_after(ch8_us: float, now: float):
        core.on_rx_bytes(sbus.encode_frame(human(ch8=ch8_us)), now, cmd)
        return core.status(now, 1, 0, cmd)

    # engaged: 1750 us is inside the hysteresis band, still high (the cyber pilot keeps flying)
    st = status_after(1750.0, 0.007)
    assert st.authority is Authority.CYBER and st.flags & StatusFlag.ENGAGE_HIGH
    # below release_below_us: low, and the human has the sticks
    st = status_after(1690.0, 0.014)
    assert st.authority is Authority.HUMAN and not st.flags & StatusFlag.ENGAGE_HIGH
    # not engaged: 1750 us is not high (engaging needs above engage_above_us)
    st = status_after(1750.0, 0.021)
    assert not st.flags & StatusFlag.ENGAGE_HIGH
    st = status_after(2000.0, 0.028)
    assert st.flags & StatusFlag.ENGAGE_HIGH


def test_a_faulty_line_read_by_a_busy_host_never_makes_the_relay_invent_a_frame():
    """Cut frames, lost and doubled bytes, noise and a reader that stalls (tests/rc/line_faults):
    everything the flight controller gets is a frame the receiver sent, whole and in order."""
    from tests.rc.line_faults import LineFaults, reference_frames, simulate

    line = simulate("sbus", 5000, LineFaults(), seed=7)
    core = MidLevel()
    out = b"".join(core.on_rx_bytes(data, t0, None, read_end_s=t1) for data, t0, t1 in line.reads)
    out += core.on_rx_idle(line.reads[-1][2] + 0.02, None)
    assert len(out) % 25 == 0
    seqs = [line.seq_of(out[i : i + 25]) for i in range(0, len(out), 25)]
    assert None not in seqs and seqs == sorted(set(seqs))
    # as many as a flight controller wired to the receiver decodes (it sees the byte times)
    ref = {line.seq_of(raw) for raw, _ in reference_frames(line, sbus.DEFAULT_GAP_S)}
    assert len(ref & set(seqs)) >= 0.99 * len(ref)


def test_a_held_frame_is_released_by_the_time_the_parser_names():
    """A read that coalesced two frames after a stall: the last one waits for the byte after it.
    The parser says by when silence decides it (the relay wakes then, not a frame period later),
    and at that time the held frame goes out whole."""
    core = MidLevel()
    frames = [sbus.encode_frame(human(ch8=1000.0 + k)) for k in range(6)]
    out = b""
    for k in range(4):  # in sync: one frame a read, 7 ms apart
        out += core.on_rx_bytes(frames[k], 0.007 * k, None, read_end_s=0.007 * k + 1e-4)
        out += core.on_rx_idle(0.007 * k + 0.0065, None)
    assert out.endswith(frames[3]) and core.parser.decided_by() is None  # nothing waits
    t = 0.007 * 3 + 0.030  # the relay stalled: one read brings two frames
    out = core.on_rx_bytes(frames[4] + frames[5], t, None, read_end_s=t + 1e-4)
    held = core.parser.decided_by()
    assert out == frames[4] and held is not None and t < held < t + 0.01
    assert core.on_rx_idle(held - 1e-3, None) == b""  # not yet: a byte may still come
    assert core.on_rx_idle(held, None) == frames[5] and core.parser.decided_by() is None


def test_without_frame_records_the_hook_gets_the_events_and_the_bytes_are_the_same():
    got_all, got_events = [], []
    full, _ = engaged_core(hook=got_all.append)
    lean = synced(MidLevel(MidLevelSwitch(SwitchConfig(debounce_s=0.0)), hook=got_events.append, frame_records=False))
    lean.on_rx_bytes(sbus.encode_frame(human()), 0.0, StickCommand(1, 1, 0.0, 0xF, CYBER))
    for k in range(1, 6):
        t = 0.007 * k
        frame = human(ch8=1000.0 if k == 4 else 2000.0)  # channel 8 low once: a takeover event
        command = StickCommand(1, 1 + k, t, 0xF, CYBER)
        assert full.on_rx_bytes(sbus.encode_frame(frame), t, command) == lean.on_rx_bytes(sbus.encode_frame(frame), t, command)
    assert all(isinstance(r, SwitchEvent) for r in got_events)
    assert got_events == [r for r in got_all if isinstance(r, SwitchEvent)] != []
    assert any(isinstance(r, FrameRecord) for r in got_all)
