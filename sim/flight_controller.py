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
  "level_descend" (level, fixed throttle, disarm after `failsafe_disarm_after_s`) or "cut";
- loop timing: one loop per `rate_hz` period; with `loop_skip_probability` > 0 a loop now and
  then misses its cycle (an overrun): nothing runs, the motors hold their commands, and the
  next loop reads the input and integrates over both periods (jitter at the sim's step).

Sticks, body FLU: roll stick + = roll right; pitch stick + (forward) = nose down = positive
FLU pitch; yaw stick + = yaw right = negative FLU yaw rate; throttle -1..+1 -> collective 0..1.
The model reads the attitude and body rates from the physics directly (an ideal estimator:
the real FC's IMU fusion is not modelled).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from pilot.checks import require_positive
from pilot.rc.channels import AETR, US_HALF_RANGE, US_MID, ChannelMap
from pilot.rc.frame import RcFrame
from pilot.rc.sbus import BYTE_TIME_S, FRAME_LEN, SbusParser, decode_frame
from sim.link import TimedByteChannel

FailsafeAction = Literal["level_descend", "cut"]

# mixer rows (roll, pitch, yaw) for motors 1..4 (PX4 quad-X, FLU): see drone.xml's drawing
MIX = ((-1.0, -1.0, -1.0), (1.0, 1.0, -1.0), (1.0, -1.0, 1.0), (-1.0, 1.0, 1.0))


@dataclass(frozen=True)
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
    # chance per loop that it misses its cycle (an overrun; 0 = a perfect timer), 0..0.5
    loop_skip_probability: float = 0.0

    def __post_init__(self) -> None:
        if not 0 <= self.arm_channel < 16 or self.arm_channel in self.channel_map.stick_indices:
            raise ValueError(f"arm_channel must be a 0-based index 0..15 not used by a stick, got {self.arm_channel}")
        if not self.disarm_threshold_us < self.arm_threshold_us:
            raise ValueError(f"disarm_threshold_us {self.disarm_threshold_us} must be below arm_threshold_us {self.arm_threshold_us}")
        if not 0 < self.max_angle_deg < 90:
            raise ValueError(f"max_angle_deg must be in (0, 90), got {self.max_angle_deg}")
        if self.rate_hz < 500:
            raise ValueError(f"rate_hz must be >= 500 (inner rate loop), got {self.rate_hz}")
        require_positive(self, "max_yaw_rate_deg_s", "max_rate_deg_s", "failsafe_timeout_s", "failsafe_disarm_after_s")
        if self.failsafe_action not in ("level_descend", "cut"):
            raise ValueError(f"failsafe_action must be 'level_descend' or 'cut', got {self.failsafe_action!r}")
        if not 0.0 <= self.loop_skip_probability <= 0.5:
            raise ValueError(f"loop_skip_probability must be in 0..0.5, got {self.loop_skip_probability!r}")
        if not 0.0 <= self.failsafe_throttle <= 1.0:
            raise ValueError(f"failsafe_throttle must be in 0..1, got {self.failsafe_throttle}")


def _core_field(name: str, doc: str) -> property:
    """An FC state field that lives in the core (its loop reads and writes it every step)."""
    return property(lambda self: getattr(self._core, name), lambda self, v: setattr(self._core, name, v), doc=doc)


class FlightController:
    """The FC model as a Task.

    physics: a DronePhysics (state read from physics.data, commands written to
        physics.motor_commands).
    input: where SBUS bytes arrive: a TimedByteChannel (exact byte times), a ByteChannel
        (stamped with the step's time), or None (feed bytes with `feed_sbus`).

    The loop that runs every step (the RC failsafe timer, the attitude and rate loops and
    the mixer) is in the physics' core, C when it builds (sim/airframe_core.py is the
    reference); this class decodes the frames, arms and disarms, and sets the setpoints.
    """

    name = "flight_controller"
    armed = _core_field("armed", "motors armed")
    failsafe = _core_field("failsafe", "in RC failsafe now")
    failsafe_since = _core_field("failsafe_since", "s, when the current failsafe began (None: not in one)")
    failsafe_events = _core_field("failsafe_events", "failsafes entered since reset")
    last_valid_t = _core_field("last_valid_t", "s, time of the last valid, non-failsafe frame (None: none yet)")
    roll_sp = _core_field("roll_sp", "rad, roll setpoint from the stick")
    pitch_sp = _core_field("pitch_sp", "rad, pitch setpoint from the stick (+ = nose down)")
    yaw_rate_sp = _core_field("yaw_rate_sp", "rad/s, yaw-rate setpoint (FLU)")
    throttle = _core_field("throttle", "collective 0..1")
    _last_t = _core_field("fc_last_t", "s, the last step (None: no step yet)")

    def __init__(self, physics, config: FlightControllerConfig | None = None, input=None):
        self.config = c = config or FlightControllerConfig()
        self.rate_hz = c.rate_hz
        self.physics = physics
        self._core = core = physics.core
        core.configure_rate_loop(c.attitude_kp, math.radians(c.max_rate_deg_s), c.rate_kp_rp, c.rate_ki_rp,
                                 c.rate_kd_rp, c.rate_kp_yaw, c.rate_ki_yaw, c.integrator_limit,
                                 physics.params.idle_command)
        core.configure_fc(c.rate_hz, c.failsafe_timeout_s, c.failsafe_action == "cut", c.failsafe_disarm_after_s,
                          c.failsafe_throttle, c.require_switch_low_first)
        # the scheduler calls straight into the core; through the skip draw with loop jitter
        self.step = core.fc_step if c.loop_skip_probability <= 0 else self._step_with_skips
        self.rng = None
        self.skipped_loops = 0
        m = c.channel_map
        self._ir, self._ip, self._it, self._iy = m.roll, m.pitch, m.throttle, m.yaw
        self._max_angle = math.radians(c.max_angle_deg)
        self._max_yaw_rate = math.radians(c.max_yaw_rate_deg_s)
        # the C core decodes lone whole frames itself (the "wire", see _sync_wire)
        self._wire = getattr(core, "kind", None) == "native"
        if self._wire:
            core.configure_frames(c.arm_channel, self._ir, self._ip, self._it, self._iy, c.arm_threshold_us,
                                  c.disarm_threshold_us, c.throttle_arm_max_us, self._max_angle, self._max_yaw_rate,
                                  BYTE_TIME_S)
        self._parser: SbusParser | None = None
        self.input = input
        self.reset()

    def reset(self, rng=None) -> None:
        """rng: the numpy Generator the loop skips are drawn from (kept when None)."""
        if rng is not None:
            self.rng = rng
        if self._wire:
            self._core.wire_take()  # what C took belongs to the parser being replaced
            self._core.parser_idle = False
        self._parser = SbusParser(gap_s=self.config.parser_gap_s)
        self._last_frame: RcFrame | None = None
        self._frames = 0
        self.skipped_loops = 0
        self._u: list = []
        self._ui = 0
        self._core.reset_fc()

    def _step_with_skips(self, now: float) -> None:
        if self._ui >= len(self._u):  # uniforms in batches (one numpy call per loop is slow)
            if self.rng is None:
                raise RuntimeError("FlightController: loop_skip_probability needs an rng (reset(rng=...))")
            self._u = self.rng.random(512).tolist()
            self._ui = 0
        u = self._u[self._ui]
        self._ui += 1
        if u < self.config.loop_skip_probability:
            self.skipped_loops += 1
            return  # the loop missed its cycle: the core's last time stays, so the next dt spans both
        self._core.fc_step(now)

    # --- the wire: frames the C core decoded itself -------------------------------------
    #
    # With the C core and a TimedByteChannel input, the core's fc_step pops each lone, whole,
    # valid frame due while the parser is locked with nothing buffered (the steady state) and
    # applies it as feed_sbus would (SbusParser.feed's one-frame path, then _on_frame), without
    # a Python call. It keeps count; _sync_wire folds that into the parser and into frames /
    # last_frame whenever they are read, and before any Python read of the input.

    def _sync_wire(self) -> None:
        if not self._wire:
            return
        took = self._core.wire_take()
        if took is None:
            return
        n, last_end_t, slots_left, raw = took
        frame = decode_frame(raw)
        self._parser.took_lone_frames(n, last_end_t, slots_left, raw, frame)
        self._frames += n
        self._last_frame = frame

    @property
    def parser(self) -> SbusParser:
        """The SBUS stream parser (pilot.rc.sbus), with every frame the core decoded counted in.
        Feed it through feed_sbus (which tells the core whether it may take frames again)."""
        self._sync_wire()
        return self._parser

    @property
    def frames(self) -> int:
        """Frames decoded since reset."""
        self._sync_wire()
        return self._frames

    @property
    def last_frame(self) -> RcFrame | None:
        """The last frame decoded (None: none since reset)."""
        self._sync_wire()
        return self._last_frame

    @property
    def integrators(self) -> tuple[float, float, float]:
        """Rate-loop integrators (roll, pitch, yaw), motor command."""
        return self._core.integrators

    # --- input ------------------------------------------------------------------------

    @property
    def input(self):
        return self._input

    @input.setter
    def input(self, src) -> None:
        self._input = src
        # the sim's own link: the core peeks at its queue and calls back only when bytes are due
        # (or, on the wire, takes lone whole frames itself)
        timed = src._timed if isinstance(src, TimedByteChannel) else None
        self._sync_wire()
        self._core.set_fc_input(timed, self._read_input if src is not None else None)
        if self._wire:
            self._core.wire_on = timed is not None
            self._core.parser_idle = self._parser is not None and self._parser.idle

    def feed_sbus(self, data: bytes, t: float | None) -> int:
        """Feed raw SBUS bytes that arrived at t (s); returns the number of frames decoded."""
        self._sync_wire()
        frames = self._parser.feed(data, t)
        for rx in frames:
            self._on_frame(rx.frame, rx.t if rx.t is not None else t)
        if self._wire:
            self._core.parser_idle = self._parser.idle
        return len(frames)

    def _on_frame(self, frame: RcFrame, t: float | None) -> None:
        # the reference of the core's core_on_frame (sim/native/airframe_core.c): change both together
        c = self.config
        core = self._core
        self._frames += 1
        self._last_frame = frame
        core.flag_failsafe = frame.failsafe
        if frame.failsafe:
            return  # a "hold" receiver's failsafe frame: its values are not pilot input
        core.last_valid_t = t
        ch = frame.channels_us
        aux = ch[c.arm_channel]
        thr_us = ch[self._it]
        if aux < c.disarm_threshold_us:
            if core.armed:
                core.fc_disarm()
            core.switch_seen_low = True
        elif aux > c.arm_threshold_us and not core.armed and core.switch_seen_low and not core.failsafe:
            if thr_us < c.throttle_arm_max_us:
                core.armed = True
                core.reset_integrators()
        if core.failsafe:
            core.failsafe = False  # valid frames again: the pilot has the sticks back
            core.failsafe_since = None
        k = 1.0 / US_HALF_RANGE
        core.roll_sp = _clip1((ch[self._ir] - US_MID) * k) * self._max_angle
        core.pitch_sp = _clip1((ch[self._ip] - US_MID) * k) * self._max_angle
        core.yaw_rate_sp = -_clip1((ch[self._iy] - US_MID) * k) * self._max_yaw_rate
        core.throttle = 0.5 * (_clip1((thr_us - US_MID) * k) + 1.0)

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

    # step(now) is the core's fc_step (set in __init__): read the input due, the RC failsafe
    # (no valid frame for failsafe_timeout_s, or the failsafe flag), then the rate loop.


def _clip1(v: float) -> float:
    return 1.0 if v > 1.0 else (-1.0 if v < -1.0 else v)


