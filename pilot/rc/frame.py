"""The protocol-neutral RC frame that every codec decodes to and encodes from."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Iterable, Mapping, Sequence

from pilot.compiled import is_compiled
from pilot.frozen import Frozen

if TYPE_CHECKING:
    import numpy as np

NUM_CHANNELS = 16
_NATIVE = is_compiled(__file__)  # RcFrame.__init__ writes the fields itself


@dataclass(frozen=True)
class RcFrame(Frozen):
    """One RC frame: 16 proportional channels in microseconds plus the SBUS flags.

    channels_us: channel 1..16 at index 0..15, in us (988..2012 is full stick travel; the
        11-bit fields allow about 880..2159 us on SBUS).
    ch17, ch18: SBUS digital channels (always False from CRSF).
    frame_lost: the receiver missed a frame and repeats the last values (not a failsafe).
    failsafe: the receiver has lost the link and is in failsafe ("hold" mode receivers keep
        sending frames with this flag set).
    """

    channels_us: tuple[float, ...]
    ch17: bool = False
    ch18: bool = False
    frame_lost: bool = False
    failsafe: bool = False

    # (the arguments' types are wider than the fields': decoders pass numpy's bools, callers
    # sequences; compiled by mypyc an argument's annotation is enforced, pilot.compiled)
    def __init__(self, channels_us: Sequence[float], ch17: bool | np.bool_ = False, ch18: bool | np.bool_ = False,
                 frame_lost: bool | np.bool_ = False, failsafe: bool | np.bool_ = False) -> None:
        # the generated frozen __init__ and its checks in one, the fields written directly:
        # frames are made several times per SBUS period, and the generated one's setattr per
        # field cost more than the checks (same values, same errors). From source into the
        # instance dict; compiled (pilot.compiled) into the native fields (flags as bools)
        if len(channels_us) != NUM_CHANNELS:
            raise ValueError(f"RcFrame needs {NUM_CHANNELS} channels, got {len(channels_us)}")
        # One sum is NaN or infinite exactly when some value is (the values are far from overflow).
        if not math.isfinite(sum(channels_us)):
            raise ValueError(f"RcFrame channels must be finite, got {channels_us}")
        ch = channels_us if type(channels_us) is tuple else tuple(channels_us)  # (a list: stored as a tuple)
        if _NATIVE:
            self.channels_us = ch  # type: ignore[misc]
            self.ch17, self.ch18 = bool(ch17), bool(ch18)  # type: ignore[misc]
            self.frame_lost, self.failsafe = bool(frame_lost), bool(failsafe)  # type: ignore[misc]
        else:
            d = self.__dict__
            d["channels_us"], d["ch17"], d["ch18"], d["frame_lost"], d["failsafe"] = ch, ch17, ch18, frame_lost, failsafe

    def channel(self, number: int) -> float:
        """Channel by its 1-based number, as printed on transmitters."""
        if not 1 <= number <= NUM_CHANNELS:
            raise ValueError(f"channel number must be 1..{NUM_CHANNELS}, got {number}")
        return self.channels_us[number - 1]

    def with_channels(self, values_us: Mapping[int, float]) -> "RcFrame":
        """A copy with the channels at the given 0-based indices replaced (us)."""
        ch = list(self.channels_us)
        for i, v in values_us.items():
            ch[i] = float(v)
        return replace(self, channels_us=tuple(ch))

    @classmethod
    def centered(cls, throttle_index: int | None = None, **flags: bool) -> "RcFrame":
        """All channels at 1500 us (and the throttle channel low, if given)."""
        ch = [1500.0] * NUM_CHANNELS
        if throttle_index is not None:
            ch[throttle_index] = 988.0
        return cls(tuple(ch), **flags)

    @classmethod
    def from_iterable(cls, values_us: Iterable[float], **flags: bool) -> "RcFrame":
        return cls(tuple(float(v) for v in values_us), **flags)


@dataclass(frozen=True, slots=True)
class Received:
    """A frame as a stream parser found it.

    frame: the decoded frame.
    raw: the frame's bytes exactly as they were on the wire.
    t: s, arrival of the frame's first byte on the caller's clock (None if no times were fed).
    """

    frame: RcFrame
    raw: bytes
    t: float | None
