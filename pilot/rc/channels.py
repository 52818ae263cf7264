"""Channel values in one place: protocol raw counts <-> microseconds <-> normalized [-1, 1].

Microseconds are the protocol-neutral unit (what flight controllers use internally), so one
`RcFrame` serves SBUS and CRSF. Both raw scales are linear maps that round-trip exactly:
raw -> us -> raw gives back every 11-bit value, so pass-through channels stay bit-exact.

- SBUS (Betaflight rx/sbus.c, PX4, INAV): us = 5 * raw / 8 + 880; raw 173..1811 ~ 988..2012,
  centre 992 = 1500 us. Every SBUS value is an exact binary fraction (x/8).
- CRSF (ExpressLRS, Betaflight rx/crsf.c): raw 172..1811 maps linearly onto 988..2012 us.

Normalized sticks: -1 = 988 us, 0 = 1500 us, +1 = 2012 us (full stick travel).
All functions accept Python scalars or numpy arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, MutableSequence

import numpy as np

from pilot.frozen import Frozen

RAW_MAX = 0x7FF  # 11-bit channel field
US_MIN = 988.0  # us, full low stick
US_MID = 1500.0  # us, centre
US_MAX = 2012.0  # us, full high stick
US_HALF_RANGE = (US_MAX - US_MIN) / 2.0  # 512 us

# SBUS raw scale: us = raw * 5/8 + 880
SBUS_RAW_MIN = 173
SBUS_RAW_MID = 992
SBUS_RAW_MAX = 1811
_SBUS_US_PER_COUNT = 5.0 / 8.0
_SBUS_US_OFFSET = 880.0
# the SBUS scale, us = offset + count * per_count (for pilot/rc/native's compiled codec)
SBUS_US_OFFSET, SBUS_US_PER_COUNT = _SBUS_US_OFFSET, _SBUS_US_PER_COUNT

# CRSF raw scale: raw 172..1811 <-> 988..2012 us
CRSF_RAW_MIN = 172
CRSF_RAW_MID = 992
CRSF_RAW_MAX = 1811
_CRSF_US_PER_COUNT = (US_MAX - US_MIN) / (CRSF_RAW_MAX - CRSF_RAW_MIN)  # 1024/1639

Protocol = Literal["sbus", "crsf"]
PROTOCOLS: tuple[Protocol, ...] = ("sbus", "crsf")


def _to_counts(x):
    """Round to the nearest count and clip to the 11-bit field (arrays come back as uint16)."""
    if isinstance(x, np.ndarray):
        return np.clip(np.rint(x), 0, RAW_MAX).astype(np.uint16)
    return min(RAW_MAX, max(0, round(x)))


def sbus_raw_to_us(raw):
    """SBUS 11-bit counts -> microseconds (exact: multiples of 1/8 us)."""
    return raw * _SBUS_US_PER_COUNT + _SBUS_US_OFFSET


def sbus_us_to_raw(us):
    """Microseconds -> SBUS counts, rounded to the nearest count and clipped to 11 bits."""
    return _to_counts((us - _SBUS_US_OFFSET) / _SBUS_US_PER_COUNT)


# every 11-bit count's microseconds, for decoding a frame without a call per channel
SBUS_US_OF_RAW: tuple[float, ...] = tuple(sbus_raw_to_us(v) for v in range(RAW_MAX + 1))


def sbus_us_to_raw_list(values_us) -> list[int]:
    """sbus_us_to_raw for a sequence of floats, the same counts, without a call per value
    (the per-frame path: one SBUS frame is encoded every 7 ms)."""
    off, per, hi = _SBUS_US_OFFSET, _SBUS_US_PER_COUNT, RAW_MAX
    out = [round((us - off) / per) for us in values_us]
    if out and (min(out) < 0 or max(out) > hi):  # clip only when needed (values off the 11-bit field)
        out = [0 if v < 0 else (hi if v > hi else v) for v in out]
    return out


def crsf_raw_to_us(raw):
    """CRSF 11-bit counts -> microseconds."""
    return US_MIN + (raw - CRSF_RAW_MIN) * _CRSF_US_PER_COUNT


def crsf_us_to_raw(us):
    """Microseconds -> CRSF counts, rounded to the nearest count and clipped to 11 bits."""
    return _to_counts((us - US_MIN) / _CRSF_US_PER_COUNT + CRSF_RAW_MIN)


_SCALES = {"sbus": (sbus_raw_to_us, sbus_us_to_raw), "crsf": (crsf_raw_to_us, crsf_us_to_raw)}


def raw_to_us(raw, protocol: Protocol):
    """Protocol counts -> microseconds."""
    return _SCALES[protocol][0](raw)


def us_to_raw(us, protocol: Protocol):
    """Microseconds -> protocol counts."""
    return _SCALES[protocol][1](us)


def us_to_normalized(us):
    """Microseconds -> normalized stick [-1, 1] (clipped): 988 -> -1, 1500 -> 0, 2012 -> +1."""
    x = (us - US_MID) / US_HALF_RANGE
    if type(x) is float:  # the per-status path: min(1.0, max(-1.0, x)), spelled out (NaN -> -1 too)
        return x if -1.0 <= x <= 1.0 else (1.0 if x > 1.0 else -1.0)
    return np.clip(x, -1.0, 1.0) if isinstance(x, np.ndarray) else min(1.0, max(-1.0, x))


def normalized_to_us(value):
    """Normalized stick [-1, 1] -> microseconds (clipped to 988..2012; NaN -> 988, stick low)."""
    if type(value) is float:  # the per-frame path: min(1.0, max(-1.0, value)), spelled out
        v = value if value > -1.0 else -1.0
        return US_MID + (v if v < 1.0 else 1.0) * US_HALF_RANGE
    v = np.clip(value, -1.0, 1.0) if isinstance(value, np.ndarray) else min(1.0, max(-1.0, value))
    return US_MID + v * US_HALF_RANGE


def put_sticks_us(channels_us: MutableSequence[float], channel_map, roll, pitch, throttle, yaw) -> None:
    """Write four normalized sticks ([-1, 1]) as microseconds (normalized_to_us) into their
    channels of channels_us (a list of 16 values, us) by channel_map (a ChannelMap)."""
    channels_us[channel_map.roll] = normalized_to_us(roll)
    channels_us[channel_map.pitch] = normalized_to_us(pitch)
    channels_us[channel_map.throttle] = normalized_to_us(throttle)
    channels_us[channel_map.yaw] = normalized_to_us(yaw)


# --- channel maps -----------------------------------------------------------------------

STICKS = ("roll", "pitch", "throttle", "yaw")  # the paper's first four channels, by meaning


@dataclass(frozen=True)
class ChannelMap(Frozen):
    """Which RC channel (0-based index) carries each stick.

    AETR (aileron=roll, elevator=pitch, throttle, rudder=yaw) is the default of FrSky,
    Futaba-in-Betaflight and ExpressLRS; TAER is Spektrum's and old Futaba's order.
    """

    name: str
    roll: int
    pitch: int
    throttle: int
    yaw: int

    def __post_init__(self) -> None:
        idx = (self.roll, self.pitch, self.throttle, self.yaw)
        if sorted(idx) != sorted(set(idx)) or not all(0 <= i < 16 for i in idx):
            raise ValueError(f"channel map {self.name!r}: stick channels must be 4 distinct indices in 0..15, got {idx}")

    @property
    def stick_indices(self) -> tuple[int, int, int, int]:
        """Channel indices of (roll, pitch, throttle, yaw)."""
        return (self.roll, self.pitch, self.throttle, self.yaw)

    def index(self, stick: str) -> int:
        if stick not in STICKS:
            raise ValueError(f"unknown stick {stick!r}; sticks are {STICKS}")
        return getattr(self, stick)

    @classmethod
    def from_name(cls, name: str) -> "ChannelMap":
        """'AETR', 'TAER' or any permutation of the letters A, E, T, R."""
        letters = name.upper()
        if sorted(letters) != sorted("AETR"):
            raise ValueError(f"channel map {name!r} is not a permutation of 'AETR' (e.g. AETR, TAER)")
        pos = {c: i for i, c in enumerate(letters)}
        return cls(letters, roll=pos["A"], pitch=pos["E"], throttle=pos["T"], yaw=pos["R"])


AETR = ChannelMap.from_name("AETR")
TAER = ChannelMap.from_name("TAER")
