"""Who flies: the mid-level's decision core (pure: frames, commands and times in, frame out).

`SwitchConfig` is the one owner of the engage rule (channel, thresholds, debounce): the relay
reports its reading in the status (`StatusFlag.ENGAGE_HIGH`), the high level reads that flag,
and simulated humans take the channel and the switch positions from the same object.
Channel numbers at every API are 1-based (channel 1 = roll in AETR); `channels_us` sequences
are indexed 0-based, channel n at index n - 1.

Rules (paper section 2.2, with the safety margins of trusted flight stacks):
- Channel 8 (configurable) high for `debounce_s` and a fresh cyber-pilot command: the cyber
  pilot flies. "High" means above `engage_above_us`; once engaged it stays high until the
  channel drops below `release_below_us` (hysteresis).
- Channel 8 low: the human flies from the very next output frame. A single low frame counts
  (a glitch cannot be told from a takeover, so the safe reading wins); engaging again needs a
  new debounce.
- No fresh command (older than `stale_after_s`): the human's sticks pass through and the event
  is recorded; the cyber pilot comes back by itself once commands are fresh again.
- Receiver failsafe flag, or no receiver frames: never override. The failsafe frame passes
  through unchanged so the flight controller's own failsafe acts; re-engaging needs a new
  debounce after the receiver recovers.
- Optionally (`min_link_quality_pct`, CRSF receivers): no engaging while the receiver's link
  quality is below the minimum; the human keeps the sticks and the event is recorded.
- Channels outside the replace mask always pass through bit-exact.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Literal, NamedTuple, Sequence

from pilot.frozen import Frozen
from pilot.midlevel.command_link import ALL_MASK, STICK_MASK, Authority, StickCommand
from pilot.rc.frame import NUM_CHANNELS, RcFrame


class EventKind(enum.Enum):
    ENGAGE = "engage"  # the cyber pilot takes the sticks
    TAKEOVER = "takeover"  # the human took back control with the engage channel
    STALE_COMMAND = "stale_command"  # commands stopped: the human's sticks pass through
    LINK_LOW = "link_low"  # engaging refused: the receiver's link quality is below the minimum
    FAILSAFE = "failsafe"  # the receiver reports failsafe
    FAILSAFE_CLEARED = "failsafe_cleared"
    RX_LOST = "rx_lost"  # no receiver frames for the timeout
    RX_RESTORED = "rx_restored"


@dataclass(frozen=True)
class SwitchEvent(Frozen):
    t: float  # s, caller's clock
    kind: EventKind
    detail: str = ""


@dataclass(frozen=True)
class SwitchConfig(Frozen):
    # 1-based channel number of the human's engage switch (the paper's channel 8).
    engage_channel: int = 8
    # us; the engage channel must read above this to count as high (aux "high", ArduPilot).
    engage_above_us: float = 1800.0
    # us; while engaged, the channel counts as low only below this (hysteresis band).
    release_below_us: float = 1700.0
    # s; the engage channel must stay high this long before the cyber pilot engages
    # (ArduPilot wants mode switches stable for 200 ms).
    debounce_s: float = 0.2
    # s; a command older than this is stale (Betaflight's MSP override uses 300 ms; we are
    # stricter because commands come from the same board at 100 Hz).
    stale_after_s: float = 0.1
    # "sticks": channels 1-4 (roll, pitch, throttle, yaw in any channel map) come from the
    # cyber pilot; "all": all 16 channels do.
    replace: Literal["sticks", "all"] = "sticks"
    # us: where the radio's two-position engage switch sits (SBUS 1811 / 172, the ends of the
    # stick range): what simulated humans and tests send; the relay reads only the thresholds
    switch_high_us: float = 2012.0
    switch_low_us: float = 988.0
    # %: refuse to engage while the receiver's uplink link quality (CRSF link statistics) is
    # below this, or not reported: the human must keep a link good enough to take back
    # control. None: no check (SBUS receivers report no link quality)
    min_link_quality_pct: int | None = None

    def __post_init__(self) -> None:
        if not 1 <= self.engage_channel <= NUM_CHANNELS:
            raise ValueError(f"engage_channel must be 1..{NUM_CHANNELS}, got {self.engage_channel}")
        if self.replace == "sticks" and self.engage_channel <= 4:
            raise ValueError(f"engage_channel {self.engage_channel} is a stick channel (1-4); use an aux channel")
        if not self.release_below_us < self.engage_above_us:
            raise ValueError(
                f"release_below_us ({self.release_below_us}) must be below engage_above_us ({self.engage_above_us})"
            )
        if self.debounce_s < 0 or self.stale_after_s <= 0:
            raise ValueError(f"debounce_s must be >= 0 and stale_after_s > 0, got {self.debounce_s}, {self.stale_after_s}")
        if not (self.switch_high_us > self.engage_above_us and self.switch_low_us < self.release_below_us):
            raise ValueError(
                f"switch_high_us ({self.switch_high_us}) must be above engage_above_us ({self.engage_above_us}) and "
                f"switch_low_us ({self.switch_low_us}) below release_below_us ({self.release_below_us})"
            )
        if self.replace not in ("sticks", "all"):
            raise ValueError(f"replace must be 'sticks' or 'all', got {self.replace!r}")
        if self.min_link_quality_pct is not None and not (isinstance(self.min_link_quality_pct, int)
                                                          and 0 <= self.min_link_quality_pct <= 100):
            raise ValueError(f"min_link_quality_pct must be an integer 0..100 % or None, got {self.min_link_quality_pct!r}")

    @property
    def replace_mask(self) -> int:
        return STICK_MASK if self.replace == "sticks" else ALL_MASK

    def engage_us(self, channels_us: Sequence[float]) -> float:
        """The engage channel's value (us) in 16 channels (channel n at index n - 1)."""
        return channels_us[self.engage_channel - 1]

    def reads_high(self, channels_us: Sequence[float], engaged: bool) -> bool:
        """The engage channel counts as high: above engage_above_us to engage; once engaged
        (engaged=True) until it drops below release_below_us (hysteresis)."""
        us = self.engage_us(channels_us)
        return us >= self.release_below_us if engaged else us > self.engage_above_us

    def switch_us(self, high: bool) -> float:
        """us a simulated human's engage switch sends in position high / low."""
        return self.switch_high_us if high else self.switch_low_us


_MASK_INDICES: dict[int, tuple[int, ...]] = {}


def _mask_indices(mask: int) -> tuple[int, ...]:
    """0-based channel indices whose bit is set in a replace mask (cached: two masks exist)."""
    idx = _MASK_INDICES.get(mask)
    if idx is None:
        idx = _MASK_INDICES[mask] = tuple(i for i in range(NUM_CHANNELS) if mask >> i & 1)
    return idx


class Decision(NamedTuple):
    """The frame to send and why. passthrough: the output equals the input frame exactly.
    Immutable (a named tuple: one is made per receiver frame, so it must be cheap to make)."""

    frame: RcFrame
    authority: Authority
    passthrough: bool
    events: tuple[SwitchEvent, ...] = ()


@dataclass
class MidLevelSwitch:
    config: SwitchConfig = field(default_factory=SwitchConfig)
    authority: Authority = Authority.HUMAN
    _high_since: float | None = None  # s, when the engage channel last went high
    _in_failsafe: bool = False
    _rx_lost: bool = False
    _stale_reported: bool = False
    _link_low_reported: bool = False

    def decide(self, frame: RcFrame, now: float, command: StickCommand | None,
               link_quality_pct: int | None = None) -> Decision:
        """Choose the output for one receiver frame. command: the newest accepted command.
        link_quality_pct: the receiver's uplink link quality (%; None: not reported, SBUS)."""
        cfg = self.config
        events: list[SwitchEvent] = []
        if self._rx_lost:
            self._rx_lost = False
            events.append(SwitchEvent(now, EventKind.RX_RESTORED))

        if frame.failsafe:
            if not self._in_failsafe:
                self._in_failsafe = True
                events.append(SwitchEvent(now, EventKind.FAILSAFE))
            self._release()
            return Decision(frame, Authority.HUMAN, True, tuple(events))
        if self._in_failsafe:
            self._in_failsafe = False
            events.append(SwitchEvent(now, EventKind.FAILSAFE_CLEARED))

        engaged = self.authority is Authority.CYBER
        if not cfg.reads_high(frame.channels_us, engaged):
            if engaged:
                us = cfg.engage_us(frame.channels_us)
                events.append(SwitchEvent(now, EventKind.TAKEOVER, f"channel {cfg.engage_channel} at {us:.0f} us"))
            self._release()
            return Decision(frame, Authority.HUMAN, True, tuple(events))
        if self._high_since is None:
            self._high_since = now

        mask = cfg.replace_mask
        fresh = command is not None and now - command.t <= cfg.stale_after_s and command.mask & mask == mask
        if not fresh or command is None:  # (fresh implies a command: this says so to the type checker)
            if not self._stale_reported:
                self._stale_reported = True
                age = "none" if command is None else f"{(now - command.t) * 1e3:.0f} ms old"
                events.append(SwitchEvent(now, EventKind.STALE_COMMAND, f"command {age}"))
            self.authority = Authority.HUMAN
            return Decision(frame, Authority.HUMAN, True, tuple(events))
        self._stale_reported = False

        if self.authority is Authority.HUMAN:
            if now - self._high_since < cfg.debounce_s:
                return Decision(frame, Authority.HUMAN, True, tuple(events))
            if cfg.min_link_quality_pct is not None and (link_quality_pct is None
                                                          or link_quality_pct < cfg.min_link_quality_pct):
                # the human must be able to take back control: no cyber pilot on a weak link
                if not self._link_low_reported:
                    self._link_low_reported = True
                    lq = "not reported" if link_quality_pct is None else f"{link_quality_pct}%"
                    events.append(SwitchEvent(now, EventKind.LINK_LOW,
                                              f"link quality {lq} < {cfg.min_link_quality_pct}%: not engaging"))
                return Decision(frame, Authority.HUMAN, True, tuple(events))
            self._link_low_reported = False
            self.authority = Authority.CYBER
            events.append(SwitchEvent(now, EventKind.ENGAGE, f"command seq {command.seq}"))

        # frame.with_channels(the masked channels of the command), built directly (every frame)
        ch = list(frame.channels_us)
        cmd_us = command.channels_us
        for i in _mask_indices(mask):
            ch[i] = float(cmd_us[i])
        out = RcFrame(tuple(ch), frame.ch17, frame.ch18, frame.frame_lost, frame.failsafe)
        return Decision(out, Authority.CYBER, False, tuple(events))

    @property
    def rx_lost(self) -> bool:
        """The receiver's silence was reported (rx_timeout) and no frame came since: a further
        rx_timeout does nothing."""
        return self._rx_lost

    def rx_timeout(self, now: float) -> tuple[SwitchEvent, ...]:
        """The receiver went silent: never override, and debounce again once it is back."""
        if self._rx_lost:
            return ()
        self._rx_lost = True
        self._release()
        return (SwitchEvent(now, EventKind.RX_LOST),)

    def _release(self) -> None:
        """The human flies; engaging again needs a new debounce."""
        self.authority = Authority.HUMAN
        self._high_since = None
        self._stale_reported = False
