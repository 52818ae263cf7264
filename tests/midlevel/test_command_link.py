"""The high-level -> mid-level command link: message format, acceptance rules, UDP."""

import dataclasses
import math
import struct
import time
import zlib

import pytest

from pilot.midlevel.command_link import (
    COMMAND_SIZE,
    LINK_QUALITY_UNKNOWN,
    PILOT_SIZE,
    LoopbackLink,
    STICK_MASK,
    Authority,
    CommandGate,
    CommandListener,
    CommandSender,
    LinkMessageError,
    MidLevelStatus,
    StatusFlag,
    StickCommand,
    decode_command,
    decode_status,
    encode_command,
    encode_status,
)

CH = tuple([1600.0, 1400.0, 1450.0, 1550.0] + [1500.0] * 12)


def cmd(seq=1, t=1.0, session=5, mask=STICK_MASK, ch=CH):
    return StickCommand(session, seq, t, mask, ch)


def test_command_round_trip_and_size():
    data = encode_command(cmd(seq=42, t=12.345678901))
    assert len(data) == COMMAND_SIZE == 90
    back = decode_command(data)
    assert (back.session, back.seq, back.mask, back.channels_us) == (5, 42, STICK_MASK, CH)
    assert back.t == pytest.approx(12.345678901, abs=1e-9)


def test_status_round_trip():
    st = MidLevelStatus(9, 3, 2.5, Authority.CYBER, StatusFlag.RX_ALIVE | StatusFlag.ENGAGE_HIGH, 77, CH, 10, 9, 1)
    back = decode_status(encode_status(st))
    assert back == st


def _reseal(data: bytes) -> bytes:
    body = data[:-4]
    return body + struct.pack("<I", zlib.crc32(body))


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda d: d[:-1], "must be 90 bytes"),
        (lambda d: _reseal(b"XX" + d[2:-4] + d[-4:]), "bad magic"),
        (lambda d: _reseal(d[:2] + bytes([9]) + d[3:]), "unsupported link version 9"),
        (lambda d: _reseal(d[:3] + bytes([2]) + d[4:]), "kind"),
        (lambda d: d[:-5] + bytes([d[-5] ^ 1]) + d[-4:], "crc32"),
    ],
)
def test_malformed_commands_are_rejected_with_reason(mutate, match):
    with pytest.raises(LinkMessageError, match=match):
        decode_command(mutate(encode_command(cmd())))


def test_non_finite_values_are_rejected():
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(LinkMessageError, match="channel 2 value"):
            decode_command(encode_command(cmd(ch=(1500.0, bad) + CH[2:])))
    # A NaN outside the mask is not used and does not matter.
    decode_command(encode_command(cmd(mask=0x1, ch=(1500.0, math.nan) + CH[2:])))


def test_gate_rejects_old_duplicate_replayed_and_counts():
    gate = CommandGate(max_age_s=0.1)
    assert gate.offer(encode_command(cmd(seq=1, t=1.00)), now=1.00) is not None
    assert gate.offer(encode_command(cmd(seq=1, t=1.00)), now=1.01) is None  # duplicate
    assert gate.offer(encode_command(cmd(seq=0, t=1.01)), now=1.01) is None  # older sequence
    assert gate.offer(encode_command(cmd(seq=2, t=1.01)), now=1.02) is not None
    assert gate.offer(encode_command(cmd(seq=3, t=0.80)), now=1.03) is None  # too old on arrival
    assert gate.offer(encode_command(cmd(seq=4, t=1.50)), now=1.03) is None  # from the future
    # A restarted high level (new session) is accepted if its timestamp is newer...
    assert gate.offer(encode_command(cmd(seq=1, t=1.04, session=99)), now=1.04) is not None
    # ...but a replay of the old session's traffic is not.
    assert gate.offer(encode_command(cmd(seq=50, t=1.02, session=5)), now=1.045) is None
    assert gate.offer(b"garbage", now=1.05) is None
    s = gate.stats
    assert (s.accepted, s.old_or_duplicate, s.too_old, s.from_future, s.malformed) == (3, 3, 1, 1, 1)
    assert s.rejected == 6


def test_gate_clamps_out_of_range_values():
    gate = CommandGate()
    got = gate.offer(encode_command(cmd(ch=(3000.0, 100.0, 1500.0, 1500.0) + CH[4:])), now=1.0)
    assert got.channels_us[:4] == (2012.0, 988.0, 1500.0, 1500.0)
    assert gate.stats.clamped == 1


def test_udp_sender_to_listener_and_status_back():
    listener = CommandListener(CommandGate(max_age_s=1.0), port=0)
    try:
        with CommandSender(port=listener.port) as sender:
            now = time.monotonic()
            for _ in range(3):
                sender.send(CH, now)
            deadline = time.monotonic() + 2.0
            got = None
            while got is None and time.monotonic() < deadline:
                got = listener.drain(time.monotonic())
            assert got is not None and got.seq == 3 and got.session == sender.session
            assert got.channels_us[:4] == CH[:4]
            st = MidLevelStatus(0, 1, now, Authority.HUMAN, StatusFlag.RX_ALIVE, 3, CH, 1, 1, 0)
            listener.reply(st)
            deadline = time.monotonic() + 2.0
            while sender.poll_status() is None and time.monotonic() < deadline:
                time.sleep(0.01)
            got_st = sender.latest_status
            assert got_st is not None and got_st.t == pytest.approx(st.t, abs=1e-9)
            assert dataclasses.replace(got_st, t=st.t) == st
    finally:
        listener.close()


def test_listener_port_in_use_is_a_clear_error():
    a = CommandListener(CommandGate(), port=0)
    try:
        with pytest.raises(OSError, match="another mid-level"):
            CommandListener(CommandGate(), port=a.port)
    finally:
        a.close()


def test_pilot_message_round_trip_and_rejects():
    from pilot.midlevel.command_link import CyberPilotKind, decode_pilot, encode_pilot

    data = encode_pilot(7, 3, 1.25, CyberPilotKind.SHADOW)
    assert len(data) == PILOT_SIZE and decode_pilot(data) == (7, 3, 1.25, CyberPilotKind.SHADOW)
    bad = bytearray(data)
    bad[-5] = 9  # an unknown kind (and a broken CRC)
    with pytest.raises(LinkMessageError):
        decode_pilot(bytes(bad))


def test_status_carries_the_receivers_link_quality():
    st = MidLevelStatus(1, 2, 0.5, Authority.HUMAN, StatusFlag.RX_ALIVE, 0, CH, 1, 1, 0, 87, -71)
    back = decode_status(encode_status(st))
    assert (back.link_quality_pct, back.rssi_dbm) == (87, -71)
    unknown = decode_status(encode_status(MidLevelStatus(1, 2, 0.5, Authority.HUMAN, StatusFlag(0), 0, CH, 1, 1, 0)))
    assert unknown.link_quality_pct == LINK_QUALITY_UNKNOWN


def test_the_listener_keeps_the_latest_pilot_and_counts_bad_ones():
    from pilot.midlevel.command_link import CyberPilotKind, encode_pilot

    link = LoopbackLink()
    link.send_pilot(CyberPilotKind.POLICY, 1.0)
    link._to_mid.append(b"CP" + bytes(PILOT_SIZE - 2))  # a pilot-sized datagram that is not one
    link.drain(1.0)
    assert link.pilot == (CyberPilotKind.POLICY, 1.0) and link.gate.stats.malformed == 1
    listener = CommandListener(CommandGate(), port=0)
    try:
        with CommandSender(port=listener.port) as sender:
            sender.send_pilot(CyberPilotKind.SHADOW, 2.0)
            deadline = time.monotonic() + 2.0
            while listener.pilot is None and time.monotonic() < deadline:
                listener.drain(2.0)
                time.sleep(0.005)
        assert listener.pilot == (CyberPilotKind.SHADOW, 2.0)
    finally:
        listener.close()
    assert encode_pilot(1, 1, 0.0, CyberPilotKind.PID) != encode_pilot(1, 1, 0.0, CyberPilotKind.POLICY)


def _reference_decode_status(data: bytes) -> MidLevelStatus:
    """decode_status as written with a separate head and body (the reference for the one-unpack form)."""
    magic, version, kind, session, seq, t_ns = struct.unpack_from("<2sBBIIq", data)
    assert (magic, version, kind) == (b"CP", 2, 2) and len(data) == 20 + struct.calcsize("<BBI16fIIIBb") + 4
    assert struct.unpack_from("<I", data, len(data) - 4)[0] == zlib.crc32(data[:-4])
    authority, flags, last_seq, *rest = struct.unpack_from("<BBI16fIIIBb", data, 20)
    return MidLevelStatus(session, seq, t_ns * 1e-9, Authority(authority), StatusFlag(flags), last_seq,
                          tuple(rest[:16]), *rest[16:])


def test_status_and_command_codecs_match_a_plain_struct_reference():
    import random

    rng = random.Random(3)
    for k in range(300):
        ch = tuple(struct.unpack("<16f", struct.pack("<16f", *(rng.uniform(800, 2200) for _ in range(16)))))
        st = MidLevelStatus(rng.getrandbits(32), rng.getrandbits(32), rng.uniform(0, 1e4), Authority(k % 2),
                            StatusFlag(rng.getrandbits(5)), rng.getrandbits(32), ch, rng.getrandbits(32),
                            rng.getrandbits(32), rng.getrandbits(32), rng.randrange(256), rng.randrange(-128, 128))
        data = encode_status(st)
        head = struct.pack("<2sBBIIq", b"CP", 2, 2, st.session, st.seq, round(st.t * 1e9))
        body = struct.pack("<BBI16fIIIBb", st.authority, st.flags, st.last_command_seq, *ch, st.frames_in,
                           st.frames_out, st.commands_rejected, st.link_quality_pct, st.rssi_dbm)
        assert data == head + body + struct.pack("<I", zlib.crc32(head + body))
        back = decode_status(data)
        assert back == _reference_decode_status(data) and type(back.flags) is StatusFlag
        c = StickCommand(st.session, st.seq, st.t, rng.getrandbits(16) or 1, ch)
        assert decode_command(encode_command(c)) == StickCommand(c.session, c.seq, round(c.t * 1e9) * 1e-9, c.mask, ch)


def test_status_flags_are_the_enums_own_members():
    from pilot.midlevel.command_link import status_flags

    for bits in range(64):
        assert status_flags(bits) == StatusFlag(bits) and type(status_flags(bits)) is StatusFlag


def test_gate_keeps_commands_within_travel_and_clamps_the_rest():
    gate = CommandGate()
    inside = cmd(seq=1, t=1.0)
    assert gate.offer(encode_command(inside), 1.0) == inside and gate.stats.clamped == 0
    wide = cmd(seq=2, t=1.0, ch=(2500.0, 500.0) + CH[2:15] + (math.nan,))  # NaN outside the mask
    got = gate.offer(encode_command(wide), 1.0)
    assert got.channels_us == (2012.0, 988.0) + CH[2:15] + (988.0,) and gate.stats.clamped == 1


def test_commands_and_statuses_with_their_own_init_stay_frozen_dataclasses():
    """StickCommand and MidLevelStatus write their fields themselves (no generated __init__):
    still frozen dataclasses (fields, replace, eq, hash, pickle), keywords and defaults as
    declared; an Inertial too."""
    import pickle

    from pilot.highlevel.shared import Inertial

    cmd = StickCommand(session=7, seq=3, t=1.5, mask=STICK_MASK, channels_us=CH)
    st = MidLevelStatus(9, 3, 2.5, Authority.CYBER, StatusFlag.RX_ALIVE, 77, CH, 10, 9, 1)
    imu = Inertial((0.0, 0.0, 0.1), (0.0, 0.0, 9.81), 0.5, 1.25)
    for rec in (cmd, st, imu):
        with pytest.raises(dataclasses.FrozenInstanceError):
            rec.t = 0.0  # type: ignore[misc]
        cls = type(rec)
        assert rec == cls(**{f.name: getattr(rec, f.name) for f in dataclasses.fields(cls)})
        assert pickle.loads(pickle.dumps(rec)) == rec and hash(pickle.loads(pickle.dumps(rec))) == hash(rec)
    assert dataclasses.replace(cmd, seq=4).seq == 4 and dataclasses.replace(st, seq=5).seq == 5
    assert (st.link_quality_pct, st.rssi_dbm) == (LINK_QUALITY_UNKNOWN, 0)
    bare = Inertial((0.0, 0.0, 0.1), (0.0, 0.0, 9.81))
    assert math.isnan(bare.baro_altitude) and math.isnan(bare.t_sample)
