"""A reusable PID: output limits, anti-windup, derivative on measurement through a low-pass.

- Derivative on the measurement, not the error: a setpoint step gives no derivative kick.
  The raw difference is low-passed (first order, `derivative_cutoff_hz`); or pass the
  measured rate (`measurement_rate`, e.g. a velocity from the T265) and skip differencing.
- Anti-windup: "clamp" (conditional integration: the integrator stops while the output is
  saturated and the error pushes further into saturation) or "back_calculation" (the
  integrator is pulled back by `back_calculation_gain` * (saturated - unsaturated output)).
- The integral is kept in output units, so `seed(integral)` sets what the output is at zero
  error: that is how the controller engages bumplessly (from the human's sticks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pilot.frozen import Frozen
from pilot.checks import require_non_negative


@dataclass(frozen=True)
class PidConfig(Frozen):
    # output per unit error
    kp: float = 1.0
    # output per (unit error * s)
    ki: float = 0.0
    # output per (unit error / s), on the measurement
    kd: float = 0.0
    # output limits (the output is clipped to them)
    output_min: float = -math.inf
    output_max: float = math.inf
    # limits of the integral term, output units (None: the output limits)
    integral_min: float | None = None
    integral_max: float | None = None
    # Hz: low-pass on the differenced measurement (None: no filter)
    derivative_cutoff_hz: float | None = 20.0
    # "clamp", "back_calculation", or "none" (integrates through saturation: for comparison)
    anti_windup: str = "clamp"
    # 1/s: back-calculation gain (used with anti_windup="back_calculation")
    back_calculation_gain: float = 5.0

    def __post_init__(self) -> None:
        require_non_negative(self, "kp", "ki", "kd", "back_calculation_gain")
        if not self.output_min < self.output_max:
            raise ValueError(f"PidConfig.output_min ({self.output_min}) must be below output_max ({self.output_max})")
        lo, hi = self.integral_limits
        if not lo <= hi:
            raise ValueError(f"PidConfig integral limits ({lo}, {hi}) are reversed")
        if self.derivative_cutoff_hz is not None and not self.derivative_cutoff_hz > 0:
            raise ValueError(f"PidConfig.derivative_cutoff_hz must be > 0 Hz or None, got {self.derivative_cutoff_hz!r}")
        if self.anti_windup not in ("clamp", "back_calculation", "none"):
            raise ValueError(f"PidConfig.anti_windup must be 'clamp', 'back_calculation' or 'none', "
                             f"got {self.anti_windup!r}")

    @property
    def integral_limits(self) -> tuple[float, float]:
        lo = self.output_min if self.integral_min is None else self.integral_min
        hi = self.output_max if self.integral_max is None else self.integral_max
        return lo, hi


class Pid:
    """One PID loop. `update(setpoint, measurement, dt)` -> clipped output."""

    def __init__(self, config: PidConfig):
        self._config = config
        # derived once (the config is frozen): the integral's limits and the derivative
        # filter's time constant (s), the same values update() would compute each call
        self._integral_limits = config.integral_limits
        fc = config.derivative_cutoff_hz
        self._derivative_tau_s = None if fc is None else 1.0 / (2.0 * math.pi * fc)
        self.integral = 0.0  # output units
        self.derivative = 0.0  # filtered d(measurement)/dt
        self._last_measurement: float | None = None
        self.saturated = False  # the last output was clipped
        self.last_output = 0.0

    @property
    def config(self) -> PidConfig:
        return self._config

    def reset(self, integral: float = 0.0) -> None:
        """Forget the past: integral set (output units, clipped to its limits), no derivative."""
        self.seed(integral)
        self.derivative = 0.0
        self._last_measurement = None
        self.saturated = False

    def seed(self, integral: float) -> None:
        """Set the integral term (output units), e.g. to the output a human was holding."""
        lo, hi = self._integral_limits
        self.integral = min(hi, max(lo, float(integral)))

    def update(self, setpoint: float, measurement: float, dt: float, feedforward: float = 0.0,
               measurement_rate: float | None = None) -> float:
        """One step. dt: s since the last update (> 0). measurement_rate: d(measurement)/dt
        if measured (then it is used as is, unfiltered). feedforward: added to the output."""
        c = self._config
        if not dt > 0:
            raise ValueError(f"Pid.update needs dt > 0 s, got {dt!r}")
        error = setpoint - measurement
        if measurement_rate is not None:
            self.derivative = measurement_rate
        elif self._last_measurement is not None:
            raw = (measurement - self._last_measurement) / dt
            tau = self._derivative_tau_s
            if tau is None:
                self.derivative = raw
            else:
                alpha = dt / (dt + tau)
                self.derivative += alpha * (raw - self.derivative)
        self._last_measurement = measurement

        p_term = c.kp * error
        d_term = -c.kd * self.derivative
        lo_i, hi_i = self._integral_limits
        if c.anti_windup == "clamp":
            u_free = p_term + self.integral + d_term + feedforward
            pushing_up = error * c.ki > 0
            pushing_down = error * c.ki < 0
            if not ((u_free >= c.output_max and pushing_up) or (u_free <= c.output_min and pushing_down)):
                # min(hi, max(lo, x)) spelled out (the same value, ties and NaN included; no calls)
                i = self.integral + c.ki * error * dt
                i = i if i > lo_i else lo_i
                self.integral = i if i < hi_i else hi_i
            u_raw = p_term + self.integral + d_term + feedforward
            u = u_raw if u_raw > c.output_min else c.output_min
            u = u if u < c.output_max else c.output_max
        else:
            u_raw = p_term + self.integral + d_term + feedforward
            u = u_raw if u_raw > c.output_min else c.output_min
            u = u if u < c.output_max else c.output_max
            tracking = c.back_calculation_gain * (u - u_raw) if c.anti_windup == "back_calculation" else 0.0
            i = self.integral + dt * (c.ki * error + tracking)
            i = i if i > lo_i else lo_i
            self.integral = i if i < hi_i else hi_i
        self.saturated = u != u_raw
        self.last_output = u
        return u
