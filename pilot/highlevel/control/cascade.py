"""The paper's double-nested PID: position -> velocity -> (roll, pitch, thrust); yaw -> yaw rate.

Frames and signs (pilot.highlevel.frames, pilot.highlevel.shared.Sticks):
- position and velocity loops run in the T265 frame (x right, y up, z back of the initial
  heading), so their integrators hold world-fixed disturbances (wind, a tilted level);
- the horizontal velocity loop outputs an acceleration (m/s^2, T265), plus the setpoint's
  acceleration feed-forward, limited as a vector to tan(max_tilt) g, turned into the
  heading frame at the measured yaw: roll right accelerates toward the heading's right, stick
  forward (pitch +, nose down) accelerates forward (toward the heading's -z). A tilt of
  atan(a / g) is asked for; stick = tilt / stick_max_angle (the FC's full-stick angle);
- the vertical velocity loop outputs the throttle stick around `hover_throttle`. Its
  integrator holds the rest of the hover thrust, so it absorbs battery sag (the paper: the
  thrust command rises as the battery drains) and is seeded from the human's throttle on
  engage;
- yaw: rate = yaw_kp * wrap(psi_d - psi) + feed-forward (rad/s, + = nose left); yaw stick
  + = yaw right, so stick = -rate / stick_max_yaw_rate.

Engage is bumpless: `engage(human_sticks, pose)` seeds the integrators so that the first
output, with the setpoint holding the engage pose, equals the human's sticks; the yaw stick
fades from the human's to the loop's over `engage_yaw_fade_s`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from mypy_extensions import mypyc_attr

from pilot.frozen import Frozen
from pilot.checks import require_positive
from pilot.highlevel.control.pid import Pid, PidConfig
from pilot.highlevel.frames import heading_to_t265, wrap_angle
from pilot.highlevel.shared import Pose, Setpoint, Sticks


def _vel_xy() -> PidConfig:
    # m/s^2 per m/s of velocity error; limits set from max_tilt_deg by the controller. Tuned
    # on the full sim stack (the paper's circle): kp 6 with kd 0.15 (damping on the measured
    # velocity) tracks best; kp 9 oscillates, so the gain margin is about 1.5
    return PidConfig(kp=6.0, ki=0.4, kd=0.15)


def _vel_vertical() -> PidConfig:
    # throttle stick per m/s of velocity error; the integral holds hover thrust - hover_throttle
    # (+-0.5 stick: battery sag and payload, not more, so it cannot wind far)
    # (output limits are narrowed by the controller so hover_throttle + output stays in [-1, 1])
    return PidConfig(kp=0.8, ki=1.0, kd=0.0, output_min=-2.0, output_max=2.0, integral_min=-0.5, integral_max=0.5)


@dataclass(frozen=True)
class CascadeConfig(Frozen):
    # 1/s: horizontal position error -> velocity setpoint
    position_kp_horizontal: float = 2.0
    # 1/s: altitude error -> vertical velocity setpoint
    position_kp_vertical: float = 2.5
    # m/s: limits of the velocity setpoints
    max_speed_horizontal_m_s: float = 1.0
    max_speed_vertical_m_s: float = 0.8
    # horizontal velocity PID (x and z alike): m/s^2 per m/s
    velocity_horizontal: PidConfig = field(default_factory=_vel_xy)
    # vertical velocity PID: throttle stick per m/s
    velocity_vertical: PidConfig = field(default_factory=_vel_vertical)
    # normalized stick at which the drone hovers on a full battery (thrust/weight > 2: below
    # centre); only a starting guess, the vertical integrator learns the rest
    hover_throttle: float = -0.2
    # deg: largest tilt the controller asks for
    max_tilt_deg: float = 20.0
    # deg: attitude the FC gives at full roll / pitch stick (must match the FC's setting)
    stick_max_angle_deg: float = 35.0
    # 1/s: yaw error -> yaw rate
    yaw_kp: float = 2.0
    # deg/s: limit of the commanded yaw rate
    max_yaw_rate_deg_s: float = 60.0
    # deg/s: yaw rate the FC gives at full yaw stick (must match the FC's setting)
    stick_max_yaw_rate_deg_s: float = 180.0
    # s: time constant of the fade from the human's yaw stick at engage
    engage_yaw_fade_s: float = 0.3
    # m/s^2
    gravity_m_s2: float = 9.81

    def __post_init__(self) -> None:
        require_positive(self, "position_kp_horizontal", "position_kp_vertical", "max_speed_horizontal_m_s",
                         "max_speed_vertical_m_s", "stick_max_angle_deg", "yaw_kp", "max_yaw_rate_deg_s",
                         "stick_max_yaw_rate_deg_s", "gravity_m_s2")
        if not -1.0 <= self.hover_throttle <= 1.0:
            raise ValueError(f"CascadeConfig.hover_throttle must be a stick value in [-1, 1], got {self.hover_throttle!r}")
        if not 0 < self.max_tilt_deg <= min(self.stick_max_angle_deg, 60.0):
            raise ValueError(f"CascadeConfig.max_tilt_deg must be in (0, min(stick_max_angle_deg, 60)] deg, "
                             f"got {self.max_tilt_deg!r}")
        if not self.engage_yaw_fade_s >= 0:
            raise ValueError(f"CascadeConfig.engage_yaw_fade_s must be >= 0 s, got {self.engage_yaw_fade_s!r}")


def _libm_hypot(x: float, y: float) -> float:
    """np.hypot(x, y) as a float, without numpy's call: abs(complex) is C's hypot too (both are
    libm's, bit for bit: tests/highlevel/test_control.py); numpy's own for an overflow (inf)."""
    try:
        return abs(complex(x, y))
    except OverflowError:  # (complex's abs raises where hypot gives inf)
        return float(np.hypot(x, y))


# users subclass it (a PID with a fault, a biased expert): allowed where it is compiled (pilot.compiled)
@mypyc_attr(allow_interpreted_subclasses=True)
class CascadePid:
    """The paper's PID pilot, behind the Controller interface (reset / engage / compute)."""

    def __init__(self, config: CascadeConfig | None = None):
        self.config = c = config or CascadeConfig()
        a_max = c.gravity_m_s2 * math.tan(math.radians(c.max_tilt_deg))  # m/s^2
        vh = c.velocity_horizontal
        # each axis may reach 2 a_max (bounded windup); the vector is then limited to a_max as
        # a whole, so saturation keeps the direction of the asked acceleration
        self._a_max = a_max
        limited = replace(vh, output_min=max(vh.output_min, -2.0 * a_max), output_max=min(vh.output_max, 2.0 * a_max))
        self.vel_x = Pid(limited)  # T265 x (right), m/s^2
        self.vel_z = Pid(limited)  # T265 z (back), m/s^2
        vv = c.velocity_vertical
        # the loop's output is added to hover_throttle: limit it to full stick travel, so the
        # anti-windup sees the real saturation of the throttle
        self.vel_y = Pid(replace(vv, output_min=max(vv.output_min, -1.0 - c.hover_throttle),
                                 output_max=min(vv.output_max, 1.0 - c.hover_throttle)))  # fmt: skip
        self._max_angle = math.radians(c.stick_max_angle_deg)
        self._max_tilt = math.radians(c.max_tilt_deg)
        self._stick_yaw_rate = math.radians(c.stick_max_yaw_rate_deg_s)
        self._rate_max = math.radians(c.max_yaw_rate_deg_s)  # rad/s
        self._yaw_fade = 0.0  # yaw stick still carried over from the human
        self.reset()

    # -- Controller interface --

    def reset(self, pose: Pose | None = None) -> None:
        """Back to hover-guess state: integrators at zero (thrust at hover_throttle)."""
        for pid in (self.vel_x, self.vel_y, self.vel_z):
            pid.reset()
        self._yaw_fade = 0.0

    def engage(self, human_sticks: Sticks, pose: Pose | None = None) -> None:
        """Take over from the human: seed the integrators so the first output (setpoint = hold
        at `pose`) equals human_sticks."""
        c = self.config
        self.reset()
        v = np.zeros(3) if pose is None else np.array(pose.velocity)
        yaw = 0.0 if pose is None else pose.yaw
        vh, vv = c.velocity_horizontal, c.velocity_vertical
        # throttle: hover_throttle + P(0 - vy) + I = human throttle
        self.vel_y.seed(human_sticks.throttle - c.hover_throttle - vv.kp * (0.0 - v[1]))
        # roll / pitch: the acceleration the human's tilt asks for, in T265, minus the P terms
        g = c.gravity_m_s2
        a_right = g * math.tan(human_sticks.roll * self._max_angle)
        a_forward = g * math.tan(human_sticks.pitch * self._max_angle)
        a_t265 = heading_to_t265((a_right, 0.0, -a_forward), yaw)
        self.vel_x.seed(a_t265[0] - vh.kp * (0.0 - v[0]))
        self.vel_z.seed(a_t265[2] - vh.kp * (0.0 - v[2]))
        self._yaw_fade = human_sticks.yaw

    def compute(self, pose: Pose, setpoint: Setpoint, dt: float) -> Sticks:
        """Sticks for this period. pose, setpoint: T265 frame. dt: s since the last call."""
        # Scalar floats throughout (it runs at 100 Hz, per axis): the same IEEE operations, in
        # the same order, as the vector form, so the sticks are the same to the bit.
        c = self.config
        px, py, pz = pose.position
        vx, vy, vz = pose.velocity
        spx, spy, spz = setpoint.position
        ffx, ffy, ffz = setpoint.velocity
        # outer loop: position -> velocity setpoint (m/s), limited
        kp_h = c.position_kp_horizontal
        vsp_x = kp_h * (spx - px) + ffx
        vsp_z = kp_h * (spz - pz) + ffz
        speed = _libm_hypot(vsp_x, vsp_z)  # numpy's hypot, as the vector form used
        if speed > c.max_speed_horizontal_m_s:
            k = c.max_speed_horizontal_m_s / speed
            vsp_x, vsp_z = vsp_x * k, vsp_z * k
        v_max = c.max_speed_vertical_m_s
        # min(hi, max(lo, x)) spelled out below (the same value, ties and NaN included; no calls)
        vsp_y = c.position_kp_vertical * (spy - py) + ffy
        vsp_y = vsp_y if vsp_y > -v_max else -v_max
        vsp_y = vsp_y if vsp_y < v_max else v_max
        # inner loop: velocity -> acceleration (horizontal, m/s^2) and throttle stick
        acc_ff = setpoint.acceleration
        ax = self.vel_x.update(vsp_x, vx, dt) + acc_ff[0]
        az = self.vel_z.update(vsp_z, vz, dt) + acc_ff[2]
        a_norm = math.hypot(ax, az)
        if a_norm > self._a_max:
            ax, az = ax * self._a_max / a_norm, az * self._a_max / a_norm
        throttle = c.hover_throttle + self.vel_y.update(vsp_y, vy, dt)
        # (no vertical acceleration feed-forward: tried as (1 + a/g) on the learned hover
        # collective, it made the 1 m/s circle's altitude error worse, 3.7 -> 4.2 cm std)
        # T265 -> heading frame at the measured yaw (pilot.highlevel.frames.t265_to_heading)
        cy, sy = math.cos(pose.yaw), math.sin(pose.yaw)
        a_right = cy * ax - sy * az
        a_back = sy * ax + cy * az
        g = c.gravity_m_s2
        tilt = self._max_tilt
        roll = math.atan2(a_right, g)
        roll = roll if roll > -tilt else -tilt
        roll = roll if roll < tilt else tilt
        pitch = math.atan2(-a_back, g)  # nose down = forward
        pitch = pitch if pitch > -tilt else -tilt
        pitch = pitch if pitch < tilt else tilt
        # yaw: heading error -> yaw rate (rad/s, + = nose left) -> stick (+ = yaw right)
        rate_max = self._rate_max
        rate = c.yaw_kp * wrap_angle(setpoint.yaw - pose.yaw) + setpoint.yaw_rate
        rate = rate if rate > -rate_max else -rate_max
        rate = rate if rate < rate_max else rate_max
        yaw_stick = -rate / self._stick_yaw_rate + self._yaw_fade
        if c.engage_yaw_fade_s > 0:
            self._yaw_fade *= math.exp(-dt / c.engage_yaw_fade_s)
        else:
            self._yaw_fade = 0.0
        return Sticks(roll=roll / self._max_angle, pitch=pitch / self._max_angle, throttle=throttle, yaw=yaw_stick)
