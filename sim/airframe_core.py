"""The simulator's hot path, run at 500 Hz: the flight controller's loop (RC failsafe timer,
attitude and rate loops, mixer), the motor map (command -> commanded thrust at the battery's
voltage, and the current drawn) and the MuJoCo step.

It exists twice with one interface: `PyAirframeCore` here is the reference, readable and
always available; sim/native/airframe_core.c is the same code in C, compiled and loaded by
`sim.native` when a C compiler is present (the whole sim about 2x faster: see
bench/bench_sim.py). The C file also holds the twins of `Battery.step` (sim/battery.py),
`Disturbances._step` (sim/disturbances.py) and the lockstep's event loop (sim/lockstep.py).
Each twin performs the same floating-point operations in the same order, so a flight is the
same bit for bit either way (tests/sim/test_native_core.py); change both together. The C
file also has the steady-state SBUS wire, twins of `Receiver._step` (sim/receiver.py) and of
the FC's intake of a lone whole frame (`SbusParser.feed` then `FlightController._on_frame`,
sim/flight_controller.py; tests/sim/test_sbus_wire.py). Every other SBUS case, gusts and the
sensors stay in Python, where they are rare or the rates are lower.

Units: commands 0..1 (ESC signal, PX4 quad-X order), times s, angles rad, rates rad/s (body
FLU, MuJoCo's free-joint convention), thrust N.
"""

from __future__ import annotations

import os
from math import asin, atan2, sqrt

import mujoco

_mj_step = mujoco.mj_step

# environment switch: "0" forces the Python reference, "1" requires the native core
NATIVE_ENV = "CYBERPILOT_NATIVE"


class PyAirframeCore:
    """The reference core. model, data: the MuJoCo model and data it steps."""

    kind = "python"

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData):
        self.model, self.data = model, data
        self._qpos, self._qvel, self._ctrl = data.qpos, data.qvel, data.ctrl
        self.dt = float(model.opt.timestep)
        self._half_dt = 0.5 * self.dt
        self.t = 0.0  # s, the physics state's time
        self.steps = 0  # mj_step calls so far
        self._motor = [0.0, 0.0, 0.0, 0.0]
        self.configure_motors(1.0, 1.0, 0.0, 0.0, 0.0)
        self.configure_rate_loop(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self.configure_fc(500.0, 0.2, False, 10.0, 0.0, True)
        self.set_fc_input(None, None)

    # --- motors and physics -------------------------------------------------------------

    def get_motor(self) -> list[float]:
        return list(self._motor)

    def set_motor(self, commands) -> None:
        u0, u1, u2, u3 = commands
        self._motor[:] = [float(u0), float(u1), float(u2), float(u3)]

    def configure_motors(self, thrust_max_n: float, voltage_ref_v: float, thrust_curve_k: float,
                         current_max_total_a: float, avionics_current_a: float) -> None:
        """The motor map and current draw (see sim/drone.py AirframeParams); voltage = reference."""
        self._tmax, self._vref, self._k = float(thrust_max_n), float(voltage_ref_v), float(thrust_curve_k)
        self._cmt, self._avionics = float(current_max_total_a), float(avionics_current_a)
        self.set_voltage(self._vref)

    def set_voltage(self, voltage_v: float) -> None:
        """Battery terminal voltage (V): thrust per motor (N) = T_max (V/V_ref)^2 ((1-k) u + k u^2)."""
        self.voltage = float(voltage_v)
        r = self.voltage / self._vref
        s = self._tmax * r * r
        self._lin = s * (1.0 - self._k)
        self._quad = s * self._k

    def current_a(self) -> float:
        """Battery current (A): motors ~ thrust^1.5 (momentum theory), plus the avionics."""
        tmax = self._tmax
        total = 0.0
        for t in self._ctrl.tolist():
            f = t / tmax
            if f > 0:
                total += f * sqrt(f)
        return self._avionics + self._cmt * 0.25 * total

    def physics_step(self, now: float) -> None:
        """Integrate from `t` up to `now`: one mj_step at the nominal rate, a batch if called slower."""
        t = self.t
        half = self._half_dt
        if now <= t + half:
            return  # first call at t = 0, or a repeated time: nothing to integrate
        ctrl = self._ctrl
        lin, quad = self._lin, self._quad
        u0, u1, u2, u3 = self._motor
        ctrl[0] = lin * u0 + quad * u0 * u0
        ctrl[1] = lin * u1 + quad * u1 * u1
        ctrl[2] = lin * u2 + quad * u2 * u2
        ctrl[3] = lin * u3 + quad * u3 * u3
        dt = self.dt
        t += dt
        n = 1
        while now > t + half:
            t += dt
            n += 1
        _mj_step(self.model, self.data, n)
        self.steps += n
        self.t = t

    # The C core also has configure_contact_culling() and culled_steps: it skips MuJoCo's
    # collision pass while the drone's bounding sphere is clear of every static collider. The
    # reference always runs it; that both agree is what shows the culling exact.

    # --- the flight controller's loop (sim/flight_controller.py keeps frames and arming) ---

    def configure_fc(self, rate_hz: float, failsafe_timeout_s: float, failsafe_cut: bool,
                     failsafe_disarm_after_s: float, failsafe_throttle: float,
                     require_switch_low_first: bool) -> None:
        """The loop rate (Hz) and the RC failsafe: timeout (s), cut or level-and-descend, disarm
        after (s), descent collective (0..1); and whether a disarm needs the switch seen low."""
        self._dt0 = 1.0 / rate_hz  # dt of the first step
        self._fs_timeout, self._fs_cut = float(failsafe_timeout_s), bool(failsafe_cut)
        self._fs_disarm_after, self._fs_throttle = float(failsafe_disarm_after_s), float(failsafe_throttle)
        self._require_low_first = bool(require_switch_low_first)
        self.reset_fc()

    def reset_fc(self) -> None:
        """Disarmed, no failsafe, no frame seen, sticks neutral, rate loop reset, motors off."""
        self.armed = False
        self.failsafe = False  # in RC failsafe now
        self.failsafe_since: float | None = None
        self.failsafe_events = 0
        self.last_valid_t: float | None = None  # s, the last valid, non-failsafe frame
        self.flag_failsafe = False  # the last frame carried the SBUS failsafe flag
        self.switch_seen_low = not self._require_low_first
        self.roll_sp = self.pitch_sp = self.yaw_rate_sp = self.throttle = 0.0
        self.fc_last_t: float | None = None
        self.reset_rate_loop()
        self.set_motor((0.0, 0.0, 0.0, 0.0))

    def set_fc_input(self, queue, on_input) -> None:
        """queue: a deque of (available_t, ...) entries, on_input(now) is called when its first
        entry is due; queue None: on_input(now) (if any) is called every step."""
        self._fc_queue, self._fc_on_input = queue, on_input

    def fc_disarm(self) -> None:
        self.armed = False
        if self._require_low_first:
            self.switch_seen_low = False  # arm again only after the switch was seen low
        self.set_motor((0.0, 0.0, 0.0, 0.0))

    def fc_step(self, now: float) -> None:
        """One FC loop at `now` (s): read the input due, the RC failsafe, the rate loop."""
        q = self._fc_queue
        if q is not None:
            if q and q[0][0] <= now:
                self._fc_on_input(now)
        elif self._fc_on_input is not None:
            self._fc_on_input(now)
        last = self.fc_last_t
        dt = self._dt0 if last is None else now - last
        self.fc_last_t = now
        lvt = self.last_valid_t
        if self.armed and (lvt is None or now - lvt > self._fs_timeout or self.flag_failsafe):
            if not self.failsafe:
                self.failsafe = True
                self.failsafe_since = now
                self.failsafe_events += 1
            if self._fs_cut or now - self.failsafe_since >= self._fs_disarm_after:
                self.fc_disarm()
        if not self.armed:
            return
        if self.failsafe:
            self.rate_loop(dt, 0.0, 0.0, 0.0, self._fs_throttle)
        else:
            self.rate_loop(dt, self.roll_sp, self.pitch_sp, self.yaw_rate_sp, self.throttle)

    # --- the flight controller's rate loop ----------------------------------------------

    def configure_rate_loop(self, attitude_kp: float, max_rate: float, kp_rp: float, ki_rp: float, kd_rp: float,
                            kp_yaw: float, ki_yaw: float, integrator_limit: float, idle: float) -> None:
        """Gains: attitude P (1/s), rate limit (rad/s), rate PID roll/pitch and PI yaw (motor
        command per rad/s, per rad, per rad/s^2), integrator clamp and idle command (0..1)."""
        self._gains = (float(attitude_kp), float(max_rate), float(kp_rp), float(ki_rp), float(kd_rp),
                       float(kp_yaw), float(ki_yaw), float(integrator_limit), float(idle))
        self.reset_rate_loop()

    def reset_rate_loop(self) -> None:
        self._i = [0.0, 0.0, 0.0]
        self._prev_rates: tuple[float, float] | None = None

    def reset_integrators(self) -> None:
        self._i = [0.0, 0.0, 0.0]

    @property
    def integrators(self) -> tuple[float, float, float]:
        return tuple(self._i)

    def rate_loop(self, dt: float, roll_sp: float, pitch_sp: float, yaw_rate_sp: float, thr: float) -> None:
        """One inner-loop step over dt (s): attitude setpoints (rad), yaw rate (rad/s, FLU) and
        collective (0..1) -> the four motor commands."""
        kp_att, mr, kp, ki, kd, kp_yaw, ki_yaw, lim, idle = self._gains
        _, _, _, w, x, y, z = self._qpos.tolist()
        _, _, _, p, q, r = self._qvel.tolist()
        roll = atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        s = 2.0 * (w * y - z * x)
        pitch = asin(1.0 if s > 1.0 else (-1.0 if s < -1.0 else s))

        p_sp = kp_att * (roll_sp - roll)
        q_sp = kp_att * (pitch_sp - pitch)
        p_sp = mr if p_sp > mr else (-mr if p_sp < -mr else p_sp)
        q_sp = mr if q_sp > mr else (-mr if q_sp < -mr else q_sp)
        ep, eq, er = p_sp - p, q_sp - q, yaw_rate_sp - r

        ii = self._i
        if thr > 0.05:  # no wind-up on the ground
            nlim = -lim
            # min(lim, max(-lim, v)), spelled out (same result, NaN included)
            v = ii[0] + ki * ep * dt
            v = v if v > nlim else nlim
            ii[0] = v if v < lim else lim
            v = ii[1] + ki * eq * dt
            v = v if v > nlim else nlim
            ii[1] = v if v < lim else lim
            v = ii[2] + ki_yaw * er * dt
            v = v if v > nlim else nlim
            ii[2] = v if v < lim else lim
        prev = self._prev_rates
        if prev is None or dt <= 0:
            dp = dq = 0.0
        else:
            dp = (p - prev[0]) / dt
            dq = (q - prev[1]) / dt
        self._prev_rates = (p, q)
        ur = kp * ep + ii[0] - kd * dp
        up = kp * eq + ii[1] - kd * dq
        uy = kp_yaw * er + ii[2]

        # quad-X mixer; desaturate: keep the attitude differences, shift the collective
        m1 = thr - ur - up - uy
        m2 = thr + ur + up - uy
        m3 = thr + ur - up + uy
        m4 = thr - ur + up + uy
        hi = m1  # max(m1, m2, m3, m4), spelled out
        if m2 > hi:
            hi = m2
        if m3 > hi:
            hi = m3
        if m4 > hi:
            hi = m4
        if hi > 1.0:
            d = hi - 1.0
            m1 -= d; m2 -= d; m3 -= d; m4 -= d  # fmt: skip
        out = self._motor
        out[0] = idle if m1 < idle else (1.0 if m1 > 1.0 else m1)
        out[1] = idle if m2 < idle else (1.0 if m2 > 1.0 else m2)
        out[2] = idle if m3 < idle else (1.0 if m3 > 1.0 else m3)
        out[3] = idle if m4 < idle else (1.0 if m4 > 1.0 else m4)


def make_core(model: mujoco.MjModel, data: mujoco.MjData, native: bool | None = None):
    """The core for a model: the native one when it can be built (native=None: unless
    CYBERPILOT_NATIVE=0), else the Python reference. native=True: the native one or an error."""
    if native is None:
        env = os.environ.get(NATIVE_ENV, "")
        native = {"0": False, "1": True}.get(env)
    if native is False:
        return PyAirframeCore(model, data)
    from sim import native as native_build

    module = native_build.load(required=bool(native))
    if module is None:
        return PyAirframeCore(model, data)
    return native_build.NativeAirframeCore(module, model, data)
