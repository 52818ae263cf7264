"""The RC receiver model: a pilot input source turned into SBUS frames on a timed link, with
the faults real receivers show.

Each step (one per frame period) samples the source, encodes the frame with `pilot`'s SBUS
codec and writes it to a `TimedByteChannel`: the first byte leaves at the step's time plus
jitter, the frame is readable once its 25 bytes are on the wire (3 ms later).

Faults:
- frame-lost bursts (random, `frame_lost_probability`, or scheduled "frame_lost"): the
  receiver repeats the last good values with the frame-lost flag set (not a failsafe);
- link loss (scheduled "link_loss", or a burst longer than `failsafe_after_s`): after
  `failsafe_after_s` of lost frames the receiver enters failsafe, in its mode:
  "no_pulses" (output stops) or "hold" (frames continue with the failsafe flag set and the
  hold values: the last good frame, or `hold_frame` if given);
- "unplugged": no bytes at all (cable out), whatever the link does.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable, Literal, Protocol

import numpy as np

from pilot.rc.channels import AETR, ChannelMap, put_sticks_us
from pilot.rc.frame import NUM_CHANNELS, RcFrame
from pilot.rc.sbus import FRAME_WIRE_TIME_S, encode_frame

from sim.link import TimedByteChannel

FailsafeMode = Literal["no_pulses", "hold"]
FaultKind = Literal["frame_lost", "link_loss", "unplugged"]
FRAME_PERIODS_S = (0.007, 0.009, 0.014)  # SBUS high speed, FrSky, analog
JITTER_NOISE_LEN = 1024  # gaussian jitter draws made at a time (one per frame)


class RcSource(Protocol):
    def rc_frame(self, now: float) -> RcFrame:
        """The pilot's input at `now` (s) as an RcFrame (us)."""
        ...


class StickSource:
    """A pilot input source the code sets: four sticks normalized to [-1, 1] plus aux channels.

    arm: sets the arm channel (default channel 5) high (2012 us) or low (988 us).
    """

    def __init__(self, channel_map: ChannelMap = AETR, arm_channel: int = 4):
        self.channel_map = channel_map
        self.arm_channel = arm_channel
        # us; an array, so the receiver's C step (sim/native) reads the channels in place
        self._ch = np.full(NUM_CHANNELS, 1500.0)
        self._ch[channel_map.throttle] = 988.0
        self._ch[arm_channel] = 988.0
        self._frame: RcFrame | None = None

    def set_sticks(self, roll: float, pitch: float, throttle: float, yaw: float) -> None:
        put_sticks_us(self._ch, self.channel_map, roll, pitch, throttle, yaw)
        self._frame = None

    def set_arm(self, armed: bool) -> None:
        self.set_channel(self.arm_channel, 2012.0 if armed else 988.0)

    def set_channel(self, index: int, us: float) -> None:
        self._ch[index] = float(us)
        self._frame = None

    def rc_frame(self, now: float) -> RcFrame:
        if self._frame is None:
            self._frame = RcFrame(tuple(self._ch.tolist()))
        return self._frame

    @property
    def channels_us(self) -> np.ndarray:
        """The 16 channels (us) as the next frame will carry them (the array itself: read only)."""
        return self._ch


@dataclass(frozen=True)
class ReceiverFault:
    """A scheduled fault: kind, start time (s), duration (s)."""

    kind: FaultKind
    start_s: float
    duration_s: float

    def __post_init__(self) -> None:
        if self.kind not in ("frame_lost", "link_loss", "unplugged"):
            raise ValueError(f"fault kind must be frame_lost, link_loss or unplugged, got {self.kind!r}")
        if self.duration_s < 0:
            raise ValueError(f"fault duration_s must be >= 0, got {self.duration_s}")

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.start_s + self.duration_s


@dataclass(frozen=True)
class ReceiverConfig:
    # s between frames (7 ms high speed, 9 ms FrSky, 14 ms analog, or the receiver's own)
    period_s: float = 0.007
    # s, standard deviation of each frame's send time around its nominal slot (clipped to
    # +-3 sigma and to a third of the period); measured receivers show tens of us
    jitter_s: float = 50e-6
    # receiver failsafe mode: "no_pulses" (output stops) or "hold" (failsafe flag set)
    failsafe_mode: FailsafeMode = "hold"
    # s of continuous frame loss before the receiver declares failsafe (FrSky ~ 0.9 s,
    # ExpressLRS ~ 0.5 s; 0.5 s here)
    failsafe_after_s: float = 0.5
    # chance per frame that a frame-lost burst starts (0 = never), and the mean burst
    # length in frames (geometric)
    frame_lost_probability: float = 0.0
    frame_lost_mean_burst: float = 3.0
    # channel values a "hold" receiver sends in failsafe (None = the last good frame)
    hold_frame: RcFrame | None = None
    # SBUS footer byte (0x00; SBUS2 footers also allowed)
    footer: int = 0x00
    faults: tuple[ReceiverFault, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if not 0.003 < self.period_s <= 0.1:
            raise ValueError(f"period_s must exceed the 3 ms SBUS wire time and be <= 0.1 s, got {self.period_s}")
        if self.jitter_s < 0:
            raise ValueError(f"jitter_s must be >= 0, got {self.jitter_s}")
        if self.failsafe_mode not in ("no_pulses", "hold"):
            raise ValueError(f"failsafe_mode must be 'no_pulses' or 'hold', got {self.failsafe_mode!r}")
        if self.failsafe_after_s <= 0:
            raise ValueError(f"failsafe_after_s must be positive, got {self.failsafe_after_s}")
        if not 0.0 <= self.frame_lost_probability <= 1.0:
            raise ValueError(f"frame_lost_probability must be in 0..1, got {self.frame_lost_probability}")
        if self.frame_lost_mean_burst < 1.0:
            raise ValueError(f"frame_lost_mean_burst must be >= 1 frame, got {self.frame_lost_mean_burst}")


class _ReceiverState:
    """The state both steps share; the C twin (sim/native/airframe_core.c Receiver) has the same fields."""

    __slots__ = ("frames_sent", "in_failsafe", "lost_since", "last_good", "noise_n", "noise_i")


def _state_field(name: str, doc: str) -> property:
    return property(lambda self: getattr(self._s, name), lambda self, v: setattr(self._s, name, v), doc=doc)


class Receiver:
    """Receiver model as a Task at 1 / period_s.

    source: an RcSource, or a callable now -> RcFrame.
    out: the TimedByteChannel the flight controller (or the mid-level) reads.
    rng: numpy Generator (jitter, random frame loss).
    native: True runs the common case (no faults, no random frame loss, a StickSource, a
        TimedByteChannel out) in C (sim/native: same operations, same bytes, same times), the
        rest through the reference step below; False: the reference only; None: C when it builds.
    """

    name = "receiver"
    frames_sent = _state_field("frames_sent", "frames written to out since reset")
    in_failsafe = _state_field("in_failsafe", "the receiver is in failsafe (link lost)")
    _lost_since = _state_field("lost_since", "s, when the current run of lost frames began (None: none)")
    _last_good = _state_field("last_good", "the last frame taken from the source (RcFrame or None)")
    _noise_n = _state_field("noise_n", "jitter noise values drawn (the batch's length)")
    _noise_i = _state_field("noise_i", "index of the next jitter noise value")

    def __init__(self, source: RcSource | Callable[[float], RcFrame], config: ReceiverConfig | None = None,
                 out: TimedByteChannel | None = None, rng: np.random.Generator | None = None,
                 native: bool | None = None):
        self.config = c = config or ReceiverConfig()
        self.rate_hz = 1.0 / c.period_s
        self.source = source
        self._get = source.rc_frame if hasattr(source, "rc_frame") else source
        self.out = out if out is not None else TimedByteChannel()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._faults = list(c.faults)
        self._jit_max = min(3.0 * c.jitter_s, c.period_s / 3.0)
        self._noise_arr = np.zeros(JITTER_NOISE_LEN)  # the batch (C reads it), and as floats:
        self._noise: list[float] = []
        self._s = self._native_state(native)
        if self._s is None:
            self._s = _ReceiverState()
            self.step = self._step
        else:
            self.step = self._s.step  # the scheduler calls straight into C
        self.reset()

    def _native_state(self, native: bool | None):
        from sim import native as native_build

        if native is False or (native is None and native_build.disabled_by_env()):
            return None
        module = native_build.load(required=bool(native))
        if module is None:
            return None
        out = self.out
        # C takes a StickSource's frames onto a TimedByteChannel; other sources or links: _step
        src = self.source.channels_us if isinstance(self.source, StickSource) and isinstance(out, TimedByteChannel) \
            else None
        return module.Receiver((src, self._noise_arr, out), self._refill_noise, self._step, RcFrame, out,
                               out._timed.append if src is not None else None,
                               src.ctypes.data if src is not None else None, self._noise_arr.ctypes.data,
                               JITTER_NOISE_LEN, float(self.config.jitter_s), float(self._jit_max), FRAME_WIRE_TIME_S,
                               int(self.config.footer))

    @property
    def faults(self) -> list[ReceiverFault]:
        """The scheduled faults (assign a list, or use add_fault, so the C step sees them)."""
        return self._faults

    @faults.setter
    def faults(self, faults) -> None:
        self._faults = list(faults)
        self._update_fast()

    def _update_fast(self) -> None:
        if hasattr(self._s, "fast"):  # the C step takes only the fault-free, loss-free case
            self._s.fast = not self._faults and self.config.frame_lost_probability <= 0

    def reset(self, rng: np.random.Generator | None = None) -> None:
        if rng is not None:
            self.rng = rng
        self.frames_sent = 0
        self.frames_lost = 0
        self.in_failsafe = False
        self._lost_since = None
        self._burst_left = 0
        self._last_good = None
        self._cache_frame: RcFrame | None = None
        self._cache_bytes = b""
        self._noise = []
        self._noise_n = 0
        self._noise_i = 0
        self._update_fast()

    def add_fault(self, fault: ReceiverFault) -> None:
        self._faults.append(fault)
        self._update_fast()

    def _refill_noise(self) -> None:
        """The next JITTER_NOISE_LEN jitter draws (the C and the Python step read the same)."""
        self._noise_arr[:] = self.rng.standard_normal(JITTER_NOISE_LEN)
        self._noise = self._noise_arr.tolist()
        self._noise_n = JITTER_NOISE_LEN
        self._noise_i = 0

    def _encode(self, frame: RcFrame) -> bytes:
        if frame is not self._cache_frame and frame != self._cache_frame:
            self._cache_frame = frame
            self._cache_bytes = encode_frame(frame, self.config.footer)
        return self._cache_bytes

    def _active(self, kind: str, now: float) -> bool:
        for f in self._faults:
            if f.kind == kind and f.active(now):
                return True
        return False

    # step(now) is set by __init__: the C twin when there is one (it runs _step for what it
    # does not take), else _step, the reference

    def _step(self, now: float) -> None:
        c = self.config
        if c.jitter_s:
            # send-time jitter: gaussian, clipped to +-_jit_max (inlined: it runs every frame)
            i = self._noise_i
            if i >= self._noise_n:
                self._refill_noise()
                i = 0
            self._noise_i = i + 1
            j = self._noise[i] * c.jitter_s
            m = self._jit_max
            t_send = now + (m if j > m else (-m if j < -m else j))
        else:
            t_send = now
        lost = self._frame_lost(now)
        if lost:
            self.frames_lost += 1
            if self._lost_since is None:
                self._lost_since = now
            if now - self._lost_since >= c.failsafe_after_s:
                self.in_failsafe = True
        else:
            self._lost_since = None
            self.in_failsafe = False

        if self._faults and self._active("unplugged", now):
            return  # cable out: nothing on the wire
        if self.in_failsafe:
            if c.failsafe_mode == "no_pulses":
                return
            base = c.hold_frame or self._last_good or RcFrame.centered()
            frame = replace(base, failsafe=True, frame_lost=True)
        elif lost:
            last = self._last_good
            if last is None:
                return  # nothing received yet: a real receiver sends nothing before first link
            frame = replace(last, frame_lost=True)
        else:
            frame = self._last_good = self._get(now)
        self.out.write_at(self._encode(frame), t_send + FRAME_WIRE_TIME_S, t_send)
        self.frames_sent += 1

    def _frame_lost(self, now: float) -> bool:
        """Is this frame lost: a scheduled link loss or frame-lost fault, or a random burst."""
        c = self.config
        if self._faults and (self._active("link_loss", now) or self._active("frame_lost", now)):
            return True
        if c.frame_lost_probability > 0:
            if self._burst_left > 0:
                self._burst_left -= 1
                return True
            if self.rng.random() < c.frame_lost_probability:
                self._burst_left = int(self.rng.geometric(1.0 / c.frame_lost_mean_burst)) - 1
                return True
        return False
