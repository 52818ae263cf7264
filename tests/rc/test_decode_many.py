"""The vectorized SBUS decoder equals the per-frame decoder."""

import numpy as np
import pytest

from pilot.rc import sbus


def test_decode_many_equals_decode_raw():
    rng = np.random.default_rng(2024)
    n = 4000
    raws = rng.integers(0, 2048, size=(n, 16))
    flags = rng.integers(0, 16, size=n)
    footers = rng.choice(sorted(sbus.VALID_FOOTERS), size=n)
    frames = np.frombuffer(
        b"".join(sbus.encode_raw(r.tolist(), int(f), int(e)) for r, f, e in zip(raws, flags, footers)),
        dtype=np.uint8,
    ).reshape(n, 25).copy()
    # Corrupt a third of the rows in header, footer or reserved flag bits.
    bad = rng.random(n) < 0.33
    which = rng.integers(0, 3, size=n)
    for i in np.flatnonzero(bad):
        if which[i] == 0:
            frames[i, 0] = rng.choice([b for b in range(256) if b != 0x0F])
        elif which[i] == 1:
            frames[i, 24] = rng.choice([b for b in range(256) if b not in sbus.VALID_FOOTERS])
        else:
            frames[i, 23] |= int(rng.integers(1, 16)) << 4
    many = sbus.decode_many(frames)
    assert many.raw.shape == (n, 16) and many.raw.dtype == np.uint16
    assert np.array_equal(many.valid, ~bad)
    for i in range(n):
        row = bytes(frames[i])
        assert many.valid[i] == sbus.is_valid_frame(row)
        if many.valid[i]:
            raw, fl = sbus.decode_raw(row)
            assert many.raw[i].tolist() == raw
            assert many.flags[i] == fl
            f = sbus.decode_frame(row)
            assert many.channels_us[i].tolist() == list(f.channels_us)
            assert many.failsafe[i] == f.failsafe and many.frame_lost[i] == f.frame_lost
        else:
            with pytest.raises(sbus.SbusFrameError):
                sbus.decode_raw(row)
    # Channel unpacking ignores validity: invalid rows still unpack the payload bits.
    assert np.array_equal(many.raw, raws.astype(np.uint16))
    # bytes input gives the same result as the array.
    again = sbus.decode_many(frames.tobytes())
    assert np.array_equal(again.raw, many.raw) and np.array_equal(again.valid, many.valid)


def test_decode_many_shape_errors():
    with pytest.raises(sbus.SbusFrameError, match="not a whole number of 25-byte frames"):
        sbus.decode_many(bytes(26))
    with pytest.raises(sbus.SbusFrameError, match=r"\(N, 25\) uint8"):
        sbus.decode_many(np.zeros((3, 24), dtype=np.uint8))
    with pytest.raises(sbus.SbusFrameError, match=r"\(N, 25\) uint8"):
        sbus.decode_many(np.zeros((3, 25), dtype=np.int32))
    empty = sbus.decode_many(b"")
    assert empty.raw.shape == (0, 16) and empty.valid.shape == (0,)


def test_decode_many_non_contiguous_and_single():
    rng = np.random.default_rng(5)
    raws = rng.integers(0, 2048, size=(30, 16))
    frames = np.frombuffer(b"".join(sbus.encode_raw(r.tolist()) for r in raws), dtype=np.uint8).reshape(30, 25)
    strided = frames[::3]  # a view with a row stride of 75 bytes
    assert not strided.flags.c_contiguous
    assert np.array_equal(sbus.decode_many(strided).raw, raws[::3].astype(np.uint16))
    # One frame: the last channel's 32-bit read ends exactly at the buffer's end.
    last = sbus.decode_many(frames[-1:].copy())
    assert last.raw[0].tolist() == raws[-1].tolist() and last.valid.tolist() == [True]
