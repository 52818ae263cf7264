"""Channel units (raw <-> us <-> normalized), channel maps, and codec round trips over every
11-bit value in every channel position."""

import numpy as np
import pytest

from pilot.rc import channels, crsf, sbus
from pilot.rc.channels import AETR, TAER, ChannelMap

ALL_RAW = np.arange(2048)


@pytest.mark.parametrize("protocol", channels.PROTOCOLS)
def test_raw_us_raw_exact_for_every_value(protocol):
    # Arrays
    us = channels.raw_to_us(ALL_RAW.astype(np.float64), protocol)
    back = channels.us_to_raw(us, protocol)
    assert back.dtype == np.uint16
    assert np.array_equal(back, ALL_RAW)
    # Scalars (the per-frame codec path)
    assert [channels.us_to_raw(channels.raw_to_us(v, protocol), protocol) for v in range(2048)] == list(range(2048))
    # Strictly increasing: distinct raw values never collapse to one us value.
    assert np.all(np.diff(us) > 0)


def test_scale_endpoints():
    assert channels.sbus_raw_to_us(173) == pytest.approx(988.125)
    assert channels.sbus_raw_to_us(992) == 1500.0
    assert channels.sbus_raw_to_us(1811) == pytest.approx(2011.875)
    assert channels.crsf_raw_to_us(172) == pytest.approx(988.0)
    assert channels.crsf_raw_to_us(1811) == pytest.approx(2012.0)
    # us -> raw rounds to nearest and clips to the 11-bit field.
    assert channels.sbus_us_to_raw(1500.2) == 992
    assert channels.sbus_us_to_raw(0.0) == 0 and channels.sbus_us_to_raw(5000.0) == 2047
    assert channels.crsf_us_to_raw(-1e9) == 0 and channels.crsf_us_to_raw(1e9) == 2047
    assert channels.crsf_us_to_raw(np.array([-1e9, 1e9])).tolist() == [0, 2047]


def test_normalized():
    assert channels.us_to_normalized(988.0) == -1.0
    assert channels.us_to_normalized(1500.0) == 0.0
    assert channels.us_to_normalized(2012.0) == 1.0
    assert channels.us_to_normalized(1244.0) == -0.5
    assert channels.us_to_normalized(500.0) == -1.0 and channels.us_to_normalized(3000.0) == 1.0
    assert channels.normalized_to_us(-1.0) == 988.0
    assert channels.normalized_to_us(0.0) == 1500.0
    assert channels.normalized_to_us(1.0) == 2012.0
    assert channels.normalized_to_us(7.0) == 2012.0 and channels.normalized_to_us(-7.0) == 988.0
    arr = channels.us_to_normalized(np.array([900.0, 988.0, 1500.0, 2012.0, 2100.0]))
    assert arr.tolist() == [-1.0, -1.0, 0.0, 1.0, 1.0]
    arr = channels.normalized_to_us(np.array([-2.0, -1.0, 0.25, 1.0, 2.0]))
    assert arr.tolist() == [988.0, 988.0, 1628.0, 2012.0, 2012.0]
    x = np.linspace(-1, 1, 101)
    assert np.allclose(channels.us_to_normalized(channels.normalized_to_us(x)), x)


def test_channel_maps():
    assert AETR.stick_indices == (0, 1, 2, 3)
    assert (AETR.roll, AETR.pitch, AETR.throttle, AETR.yaw) == (0, 1, 2, 3)
    assert (TAER.throttle, TAER.roll, TAER.pitch, TAER.yaw) == (0, 1, 2, 3)
    assert TAER.stick_indices == (1, 2, 0, 3)
    assert TAER.index("throttle") == 0 and AETR.index("yaw") == 3
    assert ChannelMap.from_name("taer") == TAER
    rtea = ChannelMap.from_name("RTEA")
    assert (rtea.yaw, rtea.throttle, rtea.pitch, rtea.roll) == (0, 1, 2, 3)


@pytest.mark.parametrize("name", ["AET", "AETRX", "AATR", "ABCD", ""])
def test_bad_map_names(name):
    with pytest.raises(ValueError, match="permutation of 'AETR'"):
        ChannelMap.from_name(name)


def test_bad_map_indices():
    with pytest.raises(ValueError, match="4 distinct indices in 0..15"):
        ChannelMap("dup", roll=0, pitch=0, throttle=2, yaw=3)
    with pytest.raises(ValueError, match="4 distinct indices in 0..15"):
        ChannelMap("range", roll=0, pitch=1, throttle=2, yaw=16)
    with pytest.raises(ValueError, match="4 distinct indices in 0..15"):
        ChannelMap("neg", roll=-1, pitch=1, throttle=2, yaw=3)
    with pytest.raises(ValueError, match="unknown stick 'aileron'"):
        AETR.index("aileron")


def _all_value_frames():
    """2048 channel sets: across them every channel position takes every value 0..2047, and
    neighbouring channels always differ (so a bit leaking between fields shows)."""
    return [[(v + 131 * i) % 2048 for i in range(16)] for v in range(2048)]


def test_sbus_every_value_every_position():
    rng = np.random.default_rng(7)
    frames = []
    for raw in _all_value_frames():
        flags = int(rng.integers(0, 16))
        footer = int(rng.choice(sorted(sbus.VALID_FOOTERS)))
        data = sbus.encode_raw(raw, flags, footer)
        assert len(data) == 25 and data[0] == 0x0F and data[23] == flags and data[24] == footer
        assert sbus.decode_raw(data) == (raw, flags)
        # Through microseconds and RcFrame: bit-exact pass-through.
        frame = sbus.decode_frame(data)
        assert sbus.encode_frame(frame, footer) == data
        frames.append(data)
    many = sbus.decode_many(b"".join(frames))
    assert many.valid.all()
    assert np.array_equal(many.raw, np.array(_all_value_frames(), dtype=np.uint16))


def test_crsf_every_value_every_position():
    for raw in _all_value_frames():
        data = crsf.encode_raw(raw)
        assert len(data) == 26 and data[:3] == bytes([0xC8, 24, 0x16])
        assert crsf.decode_raw(data) == raw
        assert crsf.encode_frame(crsf.decode_frame(data)) == data


def test_sbus_to_crsf_bridge_keeps_stick_values_within_a_count():
    # SBUS in, CRSF out (README: the mid level bridges protocols): 988..2012 us survives within one CRSF count.
    for raw in range(173, 1812):
        us = channels.sbus_raw_to_us(raw)
        c = channels.crsf_us_to_raw(us)
        assert abs(channels.crsf_raw_to_us(c) - us) <= 0.5 * 1024 / 1639 + 1e-9


def test_sbus_counts_of_a_frame_are_the_scalar_conversions():
    us = [872.0, 880.0, 880.3125, 988.0, 1500.0, 1500.3125, 1500.9375, 2012.0, 2159.375, 2200.0, 5000.0, -3.0,
          1234.5, 1777.7, 990.0, 1499.6875]
    assert channels.sbus_us_to_raw_list(us) == [int(channels.sbus_us_to_raw(u)) for u in us]
    inside = us[1:10]
    assert channels.sbus_us_to_raw_list(inside) == [int(channels.sbus_us_to_raw(u)) for u in inside]


def test_sbus_encode_frame_matches_encode_raw_of_the_scalar_counts():
    from pilot.rc.frame import RcFrame

    rng = np.random.default_rng(11)
    for k in range(500):
        us = rng.uniform(700.0, 2300.0, 16) if k % 3 else 880.0 + 0.625 * rng.integers(0, 2048, 16)
        frame = RcFrame(tuple(us.tolist()), ch17=bool(k & 1), ch18=bool(k & 2), frame_lost=bool(k & 4),
                        failsafe=bool(k & 8))
        footer = sbus.SBUS2_FOOTERS[k % 4] if k % 5 == 0 else sbus.FOOTER
        flags = k & 15
        raw = [int(channels.sbus_us_to_raw(u)) for u in frame.channels_us]
        assert sbus.encode_frame(frame, footer) == sbus.encode_raw(raw, flags, footer)
