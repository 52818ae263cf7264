"""A stabilize-mode flight controller in the style of LibrePilot's Stabilize (attitude) mode.

It only understands RC frames: SBUS bytes in, decoded by `pilot.rc.sbus.SbusParser` (the
same parser the mid-level uses), motor commands out. The mid-level's bytes are the bytes this
model reads.

- roll / pitch sticks set attitude angles (up to `max_angle_deg`), yaw stick sets a yaw rate,
  throttle sets collective thrust directly (no altitude hold: the pilot holds altitude);
- cascaded loops: attitude P (outer) -> body-rate PID (inner) at `rate_hz` (>= 500 Hz);
- quad-X mixer (PX4 numbering, see drone.xml), desaturated towards attitude authority;
- arming on an aux channel (high) only with throttle low, after the switch was seen low;
- RC failsafe: no valid frame for `failsafe_timeout_s`, or the SBUS failsafe flag ->
  "level_descend" (level, fixed throttle, disarm after `failsafe_disarm_after_s`) or "cut".

Sticks, body FLU: roll stick + = roll right; pitch stick + (forward) = nose down = positive
FLU pitch; yaw stick + = yaw right = negative FLU yaw rate; throttle -1..+1 -> collective 0..1.
The model reads the attitude and body rates from the physics directly (an ideal estimator:
the real FC's IMU fusion is not modelled).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from pilot.rc.channels import AETR, US_HALF_RANGE, US_MID, ChannelMap
from pilot.rc.frame import RcFrame
from pilot.rc.sbus import SbusParser

from sim.link import TimedByteChannel

FailsafeAction = Literal["level_descend", "cut"]

# mixer rows (roll, pitch, yaw) for motors 1..4 (PX4 quad-X, FLU): see drone.xml's drawing
MIX = ((-1.0, -1.0, -1.0), (1.0, 1.0, -1.0), (1.0, -1.0, 1.0), (-1.0, 1.0, 1.0))


@dataclass
class FlightControllerConfig:
    # which channel carries each stick (AETR: roll ch1, pitch ch2, throttle ch3, yaw ch4)
    channel_map: ChannelMap = field(default_factory=lambda: AETR)
    # arming channel, 0-based index (4 = channel 5)
    arm_channel: int = 4
    # us: arm above, disarm below (ArduPilot's aux thresholds)
    arm_threshold_us: float = 1800.0
    disarm_threshold_us: float = 1200.0
    # us: arming is refused unless throttle is below this
    throttle_arm_max_us: float = 1050.0
    # require the arm switch to be seen low before arming (boot safety, as Betaflight)
    require_switch_low_first: bool = True
    # deg: attitude at full roll / pitch stick
    max_angle_deg: float = 35.0
    # deg/s: yaw rate at full yaw stick
    max_yaw_rate_deg_s: float = 180.0
    # deg/s: limit of the roll / pitch rate setpoints from the attitude loop
    max_rate_deg_s: float = 300.0
    # Hz: inner loop rate (LibrePilot runs its rate loop at the gyro rate, 500 Hz and up)
    rate_hz: float = 500.0
    # 1/s: attitude loop gain (rate setpoint per rad of attitude error), roll/pitch
    attitude_kp: float = 7.0
    # rate loop gains: motor command per rad/s (P), per rad (I), per rad/s^2 (D)
    rate_kp_rp: float = 0.045
    rate_ki_rp: float = 0.15
    rate_kd_rp: float = 0.0012
    rate_kp_yaw: float = 0.3
    rate_ki_yaw: float = 0.3
    # motor command: integrator clamp (each axis)
    integrator_limit: float = 0.1
    # s without a valid frame before the RC failsafe
    failsafe_timeout_s: float = 0.2
    # what the failsafe does: level and descend, or cut the motors (disarm)
    failsafe_action: FailsafeAction = "level_descend"
    # collective (0..1) while descending in failsafe (just under hover at mid charge)
    failsafe_throttle: float = 0.35
    # s in failsafe before disarming (landed by then from a few metres)
    failsafe_disarm_after_s: float = 10.0
    # parser gap, s (Betaflight-like resync on an inter-frame gap)
    parser_gap_s: float = 2.0e-3

    def __post_init__(self) -> None:
        if not 0 <= self.arm_channel < 16 or self.arm_channel in self.channel_map.stick_indices:
            raise ValueError(f"arm_channel must be a 0-based index 0..15 not used by a stick, got {self.arm_channel}")
        if not self.disarm_threshold_us < self.arm_threshold_us:
            raise ValueError(f"disarm_threshold_us {self.disarm_threshold_us} must be below arm_threshold_us {self.arm_threshold_us}")
        if not 0 < self.max_angle_deg < 90:
            raise ValueError(f"max_angle_deg must be in (0, 90), got {self.max_angle_deg}")
        if self.rate_hz < 500:
            raise ValueError(f"rate_hz must be >= 500 (inner rate loop), got {self.rate_hz}")
        for name in ("max_yaw_rate_deg_s", "max_rate_deg_s", "failsafe_timeout_s", "failsafe_disarm_after_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.failsafe_action not in ("level_descend", "cut"):
            raise ValueError(f"failsafe_action must be 'level_descend' or 'cut', got {self.failsafe_action!r}")
        if not 0.0 <= self.failsafe_throttle <= 1.0:
            raise ValueError(f"failsafe_throttle must be in 0..1, got {self.failsafe_throttle}")


class FlightController:
    """The FC model as a Task.

    physics: a DronePhysics (state read from physics.data, commands written to
        physics.motor_commands).
    input: where SBUS bytes arrive: a TimedByteChannel (exact byte times), a ByteChannel
        (stamped with the step's time), or None (feed bytes with `feed_sbus`).
    """

    name = "flight_controller"

    def __init__(self, physics, config: FlightControllerConfig | None = None, input=None):
        self.config = c = config or FlightControllerConfig()
        self.rate_hz = c.rate_hz
        self.physics = physics
        self._timed = None
        self.input = input
        # the rate loop and mixer run in the physics' core (C when it builds: sim/airframe_core.py)
        self._core = core = physics.core
        core.configure_rate_loop(c.attitude_kp, math.radians(c.max_rate_deg_s), c.rate_kp_rp, c.rate_ki_rp,
                                 c.rate_kd_rp, c.rate_kp_yaw, c.rate_ki_yaw, c.integrator_limit,
                                 physics.params.idle_command)
        self._rate_loop = core.rate_loop
        m = c.channel_map
        self._ir, self._ip, self._it, self._iy = m.roll, m.pitch, m.throttle, m.yaw
        self._max_angle = math.radians(c.max_angle_deg)
        self._max_yaw_rate = math.radians(c.max_yaw_rate_deg_s)
        self.reset()

    def reset(self) -> None:
        self.parser = SbusParser(gap_s=self.config.parser_gap_s)
        self.armed = False
        self.failsafe = False  # in RC failsafe now
        self.failsafe_since: float | None = None
        self.failsafe_events = 0
        self.last_frame: RcFrame | None = None
        self.last_valid_t: float | None = None  # s, time of the last valid, non-failsafe frame
        self.frames = 0
        self._switch_seen_low = not self.config.require_switch_low_first
        self._flag_failsafe = False
        # setpoints from the sticks
        self.roll_sp = 0.0  # rad
        self.pitch_sp = 0.0  # rad
        self.yaw_rate_sp = 0.0  # rad/s, FLU
        self.throttle = 0.0  # collective 0..1
        self._core.reset_rate_loop()
        self._last_t: float | None = None
        self._core.set_motor((0.0, 0.0, 0.0, 0.0))

    # --- input ------------------------------------------------------------------------

    @property
    def input(self):
        return self._input

    @input.setter
    def input(self, src) -> None:
        self._input = src
        # fast path for the sim's own link: peek at its queue instead of calling read_until
        self._timed = src._timed if isinstance(src, TimedByteChannel) else None

    def feed_sbus(self, data: bytes, t: float | None) -> int:
        """Feed raw SBUS bytes that arrived at t (s); returns the number of frames decoded."""
        frames = self.parser.feed(data, t)
        for rx in frames:
            self._on_frame(rx.frame, rx.t if rx.t is not None else t)
        return len(frames)

    def _on_frame(self, frame: RcFrame, t: float | None) -> None:
        c = self.config
        self.frames += 1
        self.last_frame = frame
        self._flag_failsafe = frame.failsafe
        if frame.failsafe:
            return  # a "hold" receiver's failsafe frame: its values are not pilot input
        self.last_valid_t = t
        ch = frame.channels_us
        aux = ch[c.arm_channel]
        thr_us = ch[self._it]
        if aux < c.disarm_threshold_us:
            if self.armed:
                self._disarm()
            self._switch_seen_low = True
        elif aux > c.arm_threshold_us and not self.armed and self._switch_seen_low and not self.failsafe:
            if thr_us < c.throttle_arm_max_us:
                self.armed = True
                self._core.reset_integrators()
        if self.failsafe:
            self.failsafe = False  # valid frames again: the pilot has the sticks back
            self.failsafe_since = None
        k = 1.0 / US_HALF_RANGE
        self.roll_sp = _clip1((ch[self._ir] - US_MID) * k) * self._max_angle
        self.pitch_sp = _clip1((ch[self._ip] - US_MID) * k) * self._max_angle
        self.yaw_rate_sp = -_clip1((ch[self._iy] - US_MID) * k) * self._max_yaw_rate
        self.throttle = 0.5 * (_clip1((thr_us - US_MID) * k) + 1.0)

    def _read_input(self, now: float) -> None:
        src = self.input
        read_until = getattr(src, "read_until", None)
        if read_until is not None:
            for t, data in read_until(now):
                self.feed_sbus(data, now if t is None else t)
        else:
            data = src.read_all()
            if data:
                self.feed_sbus(data, now)

    def _disarm(self) -> None:
        self.armed = False
        if self.config.require_switch_low_first:
            self._switch_seen_low = False  # arm again only after the switch was seen low
        self._core.set_motor((0.0, 0.0, 0.0, 0.0))

    # --- the loop -----------------------------------------------------------------------

    def step(self, now: float) -> None:
        c = self.config
        q = self._timed
        if q is not None:
            if q and q[0][0] <= now:  # same as feeding every chunk read_until(now) returns
                feed = self.feed_sbus
                while q and q[0][0] <= now:
                    _, t, data = q.popleft()
                    feed(data, now if t is None else t)
        elif self._input is not None:
            self._read_input(now)
        last = self._last_t
        dt = 1.0 / self.rate_hz if last is None else now - last
        self._last_t = now
        # RC failsafe
        lvt = self.last_valid_t
        if self.armed and (lvt is None or now - lvt > c.failsafe_timeout_s or self._flag_failsafe):
            if not self.failsafe:
                self.failsafe = True
                self.failsafe_since = now
                self.failsafe_events += 1
            if c.failsafe_action == "cut" or now - self.failsafe_since >= c.failsafe_disarm_after_s:
                self._disarm()
        if not self.armed:
            return
        if self.failsafe:
            self._rate_loop(dt, 0.0, 0.0, 0.0, c.failsafe_throttle)
        else:
            self._rate_loop(dt, self.roll_sp, self.pitch_sp, self.yaw_rate_sp, self.throttle)

    @property
    def integrators(self) -> tuple[float, float, float]:
        """Rate-loop integrators (roll, pitch, yaw), motor command."""
        return self._core.integrators


def _clip1(v: float) -> float:
    return 1.0 if v > 1.0 else (-1.0 if v < -1.0 else v)
