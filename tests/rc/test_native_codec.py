"""pilot/rc/native's compiled SBUS encode and decode against the Python reference in
pilot/rc/sbus.py, bit for bit: every count, ties, clipping, flags and footers, random frames;
and the reference alone where the codec is switched off (CYBERPILOT_NATIVE=0, no compiler)."""

import os
import shlex
import shutil
import subprocess
import sys

import numpy as np
import pytest

from pilot.rc import native, sbus
from pilot.rc.channels import SBUS_US_OF_RAW, SBUS_US_OFFSET, SBUS_US_PER_COUNT
from pilot.rc.frame import RcFrame

HAVE_CC = native._compiler() is not None and shutil.which(shlex.split(native._compiler())[0]) is not None
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler: the compiled codec cannot be built here")


@pytest.fixture(scope="module")
def codec():
    if not HAVE_CC:
        pytest.skip("no C compiler")
    return native.load(required=True)


def _reference_bytes(frame: RcFrame, footer: int) -> bytes:
    flags = ((sbus.FLAG_CH17 if frame.ch17 else 0) | (sbus.FLAG_CH18 if frame.ch18 else 0)
             | (sbus.FLAG_FRAME_LOST if frame.frame_lost else 0) | (sbus.FLAG_FAILSAFE if frame.failsafe else 0))
    return sbus._encode_reference(frame.channels_us, flags, footer)


def _encode_c(codec, frame: RcFrame, footer: int) -> bytes | None:
    flags = ((sbus.FLAG_CH17 if frame.ch17 else 0) | (sbus.FLAG_CH18 if frame.ch18 else 0)
             | (sbus.FLAG_FRAME_LOST if frame.frame_lost else 0) | (sbus.FLAG_FAILSAFE if frame.failsafe else 0))
    return codec.encode_us(frame.channels_us, flags, footer, SBUS_US_OFFSET, SBUS_US_PER_COUNT)


@needs_cc
@pytest.mark.skipif(native.disabled_by_env(), reason="CYBERPILOT_NATIVE=0: the reference is chosen")
def test_the_codec_is_what_sbus_uses_where_a_compiler_is():
    assert sbus._CODEC is native.load(required=True) and native.unavailable_reason() is None


@needs_cc
def test_encode_gives_the_references_bytes_for_every_count_tie_and_clip(codec):
    counts = [SBUS_US_OF_RAW[c] for c in range(2048)]
    ties = [SBUS_US_OFFSET + (c + 0.5) * SBUS_US_PER_COUNT for c in range(-3, 2050)]  # round half to even
    off_range = [-1e6, 0.0, 500.0, 879.0, 2159.0, 2200.0, 1e9, -0.0]
    values = counts + ties + off_range
    for k in range(0, len(values), 16):
        ch = tuple(float(v) for v in (values[k:k + 16] + [1500.0] * 16)[:16])
        for flags in range(16):
            frame = RcFrame(ch, bool(flags & 1), bool(flags & 2), bool(flags & 4), bool(flags & 8))
            for footer in sorted(sbus.VALID_FOOTERS):
                assert _encode_c(codec, frame, footer) == _reference_bytes(frame, footer) \
                    == sbus.encode_frame(frame, footer), (k, flags, footer)


@needs_cc
def test_encode_and_decode_random_frames_as_the_reference(codec):
    rng = np.random.default_rng(11)
    for _ in range(3000):
        ch = tuple(rng.uniform(850.0, 2200.0, 16).tolist())
        frame = RcFrame(ch, *(bool(b) for b in rng.integers(0, 2, 4)))
        assert _encode_c(codec, frame, 0) == _reference_bytes(frame, 0)
        raw = bytearray(rng.integers(0, 256, 25, dtype=np.uint8).tobytes())
        raw[0], raw[23], raw[24] = sbus.HEADER, int(rng.integers(0, 16)), 0  # a valid frame, any payload
        raw = bytes(raw)
        values, flags = sbus._unpack(raw)
        ref = sbus._frame_from_raw(values, flags)
        got = codec.us_of(raw, SBUS_US_OF_RAW)
        # the same values, and the table's own float objects (no new float per channel)
        assert got == ref.channels_us and all(a is SBUS_US_OF_RAW[v] for a, v in zip(got, values))
        assert sbus.decode_frame(raw) == ref


@needs_cc
def test_the_codec_leaves_what_it_does_not_take_to_the_reference(codec):
    ints = RcFrame((1500,) * 16)
    assert codec.encode_us(ints.channels_us, 0, 0, SBUS_US_OFFSET, SBUS_US_PER_COUNT) is None
    assert sbus.encode_frame(ints) == _reference_bytes(ints, 0) == _reference_bytes(RcFrame((1500.0,) * 16), 0)
    huge = RcFrame((1.7e308,) + (1500.0,) * 15)  # (us - offset) / per overflows: round() raises
    assert codec.encode_us(huge.channels_us, 0, 0, SBUS_US_OFFSET, SBUS_US_PER_COUNT) is None
    with pytest.raises(OverflowError):
        sbus.encode_frame(huge)
    with pytest.raises(ValueError, match="25 bytes"):
        codec.us_of(b"\x0f" * 24, SBUS_US_OF_RAW)


def test_switched_off_the_reference_encodes_and_decodes_alone():
    code = ("from pilot.rc import sbus, native; from pilot.rc.frame import RcFrame; "
            "f = RcFrame((1234.5,) * 16, frame_lost=True); b = sbus.encode_frame(f); "
            "print(sbus._CODEC is None, native.unavailable_reason(), b.hex(), sbus.decode_frame(b).channels_us[0])")
    env = {**os.environ, "CYBERPILOT_NATIVE": "0", "PYTHONPATH": os.pathsep.join(sys.path)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout.split()
    frame = RcFrame((1234.5,) * 16, frame_lost=True)
    assert out[:2] == ["True", "CYBERPILOT_NATIVE=0"]
    assert out[2] == _reference_bytes(frame, 0).hex() and float(out[3]) == sbus.decode_frame(bytes.fromhex(out[2])).channels_us[0]


def test_without_a_compiler_the_reference_runs_and_says_why(tmp_path):
    """An on-board install with no C compiler: the codec is None, the reason is kept, and
    frames encode and decode through the reference, the same bytes."""
    code = ("from pilot.rc import sbus, native; from pilot.rc.frame import RcFrame; "
            "b = sbus.encode_frame(RcFrame((1600.25,) * 16)); "
            "print(sbus._CODEC is None, b.hex(), sbus.decode_frame(b).channels_us[3]); print(native.unavailable_reason())")
    env = {**os.environ, "CC": str(tmp_path / "no-such-cc"), "XDG_CACHE_HOME": str(tmp_path),
           "PYTHONPATH": os.pathsep.join(sys.path)}
    env.pop("CYBERPILOT_NATIVE", None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    first, reason = out.splitlines()[0].split(), out.splitlines()[1]
    assert first[0] == "True" and first[1] == _reference_bytes(RcFrame((1600.25,) * 16), 0).hex()
    assert float(first[2]) == sbus.decode_frame(bytes.fromhex(first[1])).channels_us[3]
    assert "no-such-cc" in reason
