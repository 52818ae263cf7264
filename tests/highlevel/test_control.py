"""PID and the cascade controller, against the point-mass model of tests/highlevel/pointmass.py."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pilot.highlevel.control import CascadeConfig, CascadePid, Controller, ControlTask, Pid, PidConfig
from pilot.highlevel.planner.missions import CircleMission
from pilot.highlevel.planner.task import PlannerTask
from pilot.rc.channels import AETR, TAER
from pilot.highlevel.shared import Pose, Setpoint, Sticks, high_level_state
from tests.lockstep import LockstepScheduler
from tests.highlevel.pointmass import PointMass

DT = 0.01  # s, the paper's 100 Hz control period


def fly(model: PointMass, ctrl, setpoint, seconds: float, on_step=None):
    """Closed loop at 100 Hz; returns positions (N, 3) and sticks (N, 4: roll, pitch, thr, yaw)."""
    ps, ss = [], []
    for k in range(round(seconds / DT)):
        sp = setpoint(k * DT) if callable(setpoint) else setpoint
        if on_step:
            on_step(k * DT, model)
        s = ctrl.compute(model.pose(), sp, DT)
        model.step(s, DT)
        ps.append(model.position.copy())
        ss.append((s.roll, s.pitch, s.throttle, s.yaw))
    return np.array(ps), np.array(ss)


def hovering(y=1.0, **kw) -> tuple[PointMass, CascadePid]:
    m = PointMass(position=np.array([0.0, y, 0.0]), **kw)
    c = CascadePid()
    hover_stick = 2 * m.hover_collective * 1.0 - 1.0  # the throttle the human hovered with
    c.engage(Sticks(throttle=hover_stick), m.pose())
    return m, c


# --- PID ---------------------------------------------------------------------------------


def test_pid_terms_limits_and_no_derivative_kick():
    pid = Pid(PidConfig(kp=2.0, ki=1.0, kd=0.5, output_min=-1, output_max=1, derivative_cutoff_hz=None))
    assert pid.update(0.1, 0.0, 0.1) == pytest.approx(0.2 + 0.01)  # P + I (no derivative on the first call)
    # a setpoint step with the measurement still: no derivative kick (derivative on measurement)
    u = pid.update(0.3, 0.0, 0.1)
    assert u == pytest.approx(0.6 + 0.01 + 0.03)
    # measurement moving up at 1 unit/s: derivative pushes down by kd * 1
    u2 = pid.update(0.3, 0.1, 0.1)
    assert u2 == pytest.approx(2 * 0.2 + (0.04 + 0.02) - 0.5 * 1.0)
    assert pid.update(100.0, 0.0, 0.1) == 1.0 and pid.saturated


def test_pid_derivative_low_pass_attenuates_noise():
    rng = np.random.default_rng(0)
    noisy = rng.normal(0, 0.01, 2000)
    raw, filtered = (Pid(PidConfig(kp=0, kd=1.0, derivative_cutoff_hz=c)) for c in (None, 5.0))
    d_raw = [raw.update(0, x, 0.01) for x in noisy]
    d_f = [filtered.update(0, x, 0.01) for x in noisy]
    assert np.std(d_f[10:]) < 0.3 * np.std(d_raw[10:])
    measured = Pid(PidConfig(kp=0, kd=2.0))
    assert measured.update(0, 0, 0.01, measurement_rate=0.5) == pytest.approx(-1.0)  # rate used as is


@pytest.mark.parametrize("mode", ["clamp", "back_calculation"])
def test_anti_windup_recovers_fast_after_saturation(mode):
    """Plant x' = u - 0.3 with |u| <= 1, held at 0 for 5 s (setpoint 1), then released.
    Without anti-windup the integral grows all the time it is held and the recovery overshoots."""

    def run(anti_windup):
        pid = Pid(PidConfig(kp=2.0, ki=1.0, output_min=-1, output_max=1, integral_min=-100, integral_max=100,
                            anti_windup=anti_windup))  # fmt: skip
        x, xs = 0.0, []
        for k in range(1500):
            u = pid.update(1.0, x, DT)
            if k * DT >= 5.0:
                x += (u - 0.3) * DT
            xs.append(x)
        xs = np.array(xs[500:])
        outside = np.nonzero(np.abs(xs - 1.0) > 0.05)[0]
        return xs.max() - 1.0, (outside[-1] + 1) * DT

    overshoot, settle = run(mode)
    overshoot_none, settle_none = run("none")
    assert overshoot < 0.1 and settle < 4.0
    assert overshoot_none > 1.0 and settle_none > 2 * settle


def test_pid_seed_and_config_errors():
    pid = Pid(PidConfig(kp=1.0, ki=1.0, output_min=-1, output_max=1))
    pid.seed(0.4)
    assert pid.update(0.0, 0.0, DT) == pytest.approx(0.4)  # zero error: the seeded output
    pid.seed(5.0)
    assert pid.integral == 1.0  # clipped to the integral limits
    with pytest.raises(ValueError, match="kp"):
        PidConfig(kp=-1)
    with pytest.raises(ValueError, match="output_min"):
        PidConfig(output_min=1, output_max=0)
    with pytest.raises(ValueError, match="anti_windup"):
        PidConfig(anti_windup="magic")
    with pytest.raises(ValueError, match="dt > 0"):
        pid.update(0, 0, 0.0)
    with pytest.raises(ValueError, match="max_tilt_deg"):
        CascadeConfig(max_tilt_deg=50.0)


# --- the cascade on the point mass --------------------------------------------------------


def test_cascade_is_a_controller():
    assert isinstance(CascadePid(), Controller)


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, -2.5])
def test_stick_signs_in_the_heading_frame(yaw):
    c = CascadePid()
    pose = Pose((0.0, 1.0, 0.0), yaw=yaw)
    right, forward = (np.array(v) for v in (np.array([math.cos(yaw), 0, -math.sin(yaw)]),
                                            np.array([-math.sin(yaw), 0, -math.cos(yaw)])))  # fmt: skip
    to_right = c.compute(pose, Setpoint(tuple(np.array(pose.position) + right), yaw), DT)
    c.reset()
    ahead = c.compute(pose, Setpoint(tuple(np.array(pose.position) + forward), yaw), DT)
    c.reset()
    up = c.compute(pose, Setpoint((0.0, 2.0, 0.0), yaw), DT)
    c.reset()
    left_turn = c.compute(pose, Setpoint(pose.position, yaw + 0.5), DT)
    assert to_right.roll > 0.1 and abs(to_right.pitch) < 1e-9  # roll right to go right
    assert ahead.pitch > 0.1 and abs(ahead.roll) < 1e-9  # stick forward (nose down) to go ahead
    assert up.throttle > CascadeConfig().hover_throttle
    assert left_turn.yaw < 0  # nose left = yaw stick left (negative)
    # and the model agrees: a positive roll stick moves the point mass to its right
    m = PointMass(position=np.array([0.0, 1.0, 0.0]), yaw=yaw, hover_collective=0.4)
    for _ in range(30):
        m.step(Sticks(roll=0.2, throttle=-0.2), DT)
    assert float(m.position @ right) > 0.005 and abs(float(m.position @ forward)) < 1e-9


def test_hover_holds_position():
    m, c = hovering()
    ps, _ = fly(m, c, Setpoint((0.0, 1.0, 0.0)), 10.0)
    assert np.abs(ps - (0.0, 1.0, 0.0)).max() < 0.005


@pytest.mark.parametrize("yaw", [0.0, 1.0])
def test_step_converges_with_bounded_overshoot(yaw):
    m, c = hovering()
    m.yaw = yaw
    target = np.array([1.0, 1.5, -0.5])
    ps, _ = fly(m, c, Setpoint(tuple(target), yaw), 15.0)
    err = np.linalg.norm(ps - target, axis=1)
    assert err[-1] < 0.01  # converged
    assert err[round(8 / DT):].max() < 0.03
    # overshoot beyond the target along each moved axis, relative to the step
    start = np.array([0.0, 1.0, 0.0])
    for axis in range(3):
        step = target[axis] - start[axis]
        over = (ps[:, axis] - target[axis]) * np.sign(step)
        assert over.max() < 0.15 * abs(step), f"axis {axis}: overshoot {over.max():.3f} m"


def test_anti_windup_after_the_drone_was_held_down():
    """Tethered 6 s with the setpoint 1 m above, then released. The thrust integrator is
    bounded to the hover uncertainty (+-0.5 stick), so the release climb overshoots little and
    settles fast; with a +-1 bound (integrating up to full throttle) it overshoots > 1.5x more."""

    def run(bound):
        vv = CascadeConfig().velocity_vertical
        cfg = CascadeConfig(velocity_vertical=dataclasses.replace(vv, integral_min=-bound, integral_max=bound))
        m = PointMass(position=np.array([0.0, 1.0, 0.0]), held=True)
        c = CascadePid(cfg)
        c.engage(Sticks(throttle=-0.1), m.pose())

        def release(t, model):
            model.held = t < 6.0

        ps, ss = fly(m, c, Setpoint((0.0, 2.0, 0.0)), 16.0, on_step=release)
        after = ps[round(6 / DT):, 1]
        outside = np.nonzero(np.abs(after - 2.0) > 0.05)[0]
        return after.max() - 2.0, (outside[-1] + 1) * DT, ss

    overshoot, settle, sticks = run(CascadeConfig().velocity_vertical.integral_max)
    assert CascadeConfig().velocity_vertical.integral_max == 0.5
    c = CascadeConfig()
    # held: hover guess + P at the limited climb-rate setpoint + the integrator at its bound
    held = c.hover_throttle + c.velocity_vertical.kp * c.max_speed_vertical_m_s + c.velocity_vertical.integral_max
    assert sticks[: round(6 / DT), 2].max() == pytest.approx(min(held, 1.0))
    assert overshoot < 0.5 and settle < 3.0
    overshoot_wide, _, _ = run(1.0)
    assert overshoot_wide > 1.5 * overshoot


def test_engage_is_bumpless():
    m = PointMass(position=np.array([0.2, 1.3, -0.1]), velocity=np.array([0.3, -0.1, 0.2]), yaw=0.7,
                  roll=0.05, pitch=-0.03)  # fmt: skip
    human = Sticks(roll=0.15, pitch=-0.1, throttle=-0.05, yaw=0.2)
    c = CascadePid()
    c.engage(human, m.pose())
    hold = Setpoint.hold(m.pose())  # what the planner writes at engage
    first = c.compute(m.pose(), hold, DT)
    for got, want in zip((first.roll, first.pitch, first.throttle, first.yaw), (human.roll, human.pitch, human.throttle, human.yaw)):
        assert got == pytest.approx(want, abs=0.01)
    # and it stays continuous after that
    _, ss = fly(m, c, hold, 0.3)
    assert np.abs(np.diff(np.vstack([[first.roll, first.pitch, first.throttle, first.yaw], ss]), axis=0)).max() < 0.05
    # without the seeding the first throttle would be the hover guess, far from the human's
    cold = CascadePid()
    assert abs(cold.compute(Pose((0.2, 1.3, -0.1), (0.3, -0.1, 0.2), 0.7), hold, DT).throttle - human.throttle) > 0.05


def test_thrust_integrator_absorbs_battery_sag():
    m, c = hovering()

    def sag(t, model):
        model.battery = 1.0 - 0.2 * min(t / 40.0, 1.0)  # thrust per collective drops 20% over 40 s

    ps, ss = fly(m, c, Setpoint((0.0, 1.0, 0.0)), 60.0, on_step=sag)
    assert np.abs(ps[:, 1] - 1.0).max() < 0.03  # altitude held through the sag
    hover_collective_end = m.hover_collective / 0.8
    assert ss[-1, 2] == pytest.approx(2 * hover_collective_end - 1, abs=0.01)  # throttle rose to the new hover
    assert ss[-1, 2] - ss[0, 2] > 0.2


# --- the control task ---------------------------------------------------------------------


class FakeSink:
    def __init__(self):
        self.sent: list[tuple[tuple[float, ...], float, int]] = []

    def send(self, channels_us, t, mask=0x000F):
        self.sent.append((tuple(channels_us), t, mask))


class PoseTask:
    """The point mass as lockstep tasks: physics at 500 Hz publishing the pose at 200 Hz."""

    def __init__(self, state, model):
        self.name, self.rate_hz, self.state, self.model = "pose", 200.0, state, model

    def step(self, now):
        sticks = self.state.value("sticks")
        if sticks is not None:
            self.model.step(sticks, 1.0 / self.rate_hz, substeps=2)
        self.state.write("pose", self.model.pose(), now)


def test_control_task_mirrors_the_human_until_engaged_then_flies():
    state = high_level_state()
    sink = FakeSink()
    task = ControlTask(state, CascadePid(), sink=sink, channel_map=TAER)
    human = Sticks(roll=0.0, pitch=0.0, throttle=-0.1, yaw=0.0)
    state.write_many({"human_sticks": human, "pose": Pose((0, 1, 0)), "engaged": False}, t=0.0)
    task.step(0.0)
    channels, t, mask = sink.sent[-1]
    assert channels[:4] == human.to_channels_us(TAER)[:4] and mask == 0x000F and t == 0.0
    assert channels[0] == pytest.approx(1500 + (-0.1) * 512)  # TAER: throttle on channel 1
    state.write("engaged", True, t=0.01)
    state.write("pose", Pose((0, 1, 0)), t=0.01)
    task.step(0.01)
    assert task.engaged and state.value("sticks").throttle == pytest.approx(-0.1, abs=0.01)  # bumpless
    # a stale pose: level, zero yaw rate, last throttle, counted
    task.step(0.5)
    assert task.stale_pose_steps == 1
    s = state.value("sticks")
    assert (s.roll, s.pitch, s.yaw) == (0.0, 0.0, 0.0) and s.throttle == pytest.approx(-0.1, abs=0.01)


def test_circle_in_lockstep_pose_planner_control():
    """The whole high-level loop in lockstep: pose 200 Hz, planner 20 Hz, control 100 Hz."""
    state = high_level_state()
    model = PointMass(position=np.array([0.0, 1.0, 0.0]))
    sink = FakeSink()
    mission = CircleMission(radius_m=0.5, speed_m_s=0.1, ramp_s=2.0)
    planner = PlannerTask(state, mission, wait_for_engage=False)
    control = ControlTask(state, CascadePid(), sink=sink, channel_map=AETR, assume_engaged=True,
                          idle_sticks=Sticks(throttle=2 * model.hover_collective - 1))  # fmt: skip
    sched = LockstepScheduler([PoseTask(state, model), planner, control])
    errs = []
    for k in range(1, 341):
        sched.run_until(k * 0.1)
        sp = state.value("setpoint")
        if sp is not None and k > 20:
            errs.append(np.array(model.position) - sp.position)
    errs = np.array(errs)
    assert planner.done
    assert len(sink.sent) == pytest.approx(3400, abs=2)  # 100 Hz to the mid-level
    # tracking error (std, m) of the order of the paper's (1.4 cm lateral, 2.2 cm altitude)
    assert errs[:, 0].std() < 0.02 and errs[:, 1].std() < 0.02 and np.abs(errs[:, 2]).max() < 1e-6
    assert np.linalg.norm(model.position - (0.0, 1.0, 0.0)) < 0.02  # back at the start


def test_control_task_stays_silent_after_its_controller_yields_until_channel_8_is_low():
    """The last rung failed (compute -> None): nothing more goes to the mid-level, not even the
    human's mirrored sticks, so its stale rule keeps passing the human's own frames; a low
    channel 8 (the human's explicit takeover) lets the task mirror and engage again."""

    class Yielding(CascadePid):
        def compute(self, pose, setpoint, dt):
            return None

    state = high_level_state()
    task = ControlTask(state, Yielding())
    human = Sticks(roll=0.1, throttle=-0.3)
    # "engage_high": the mid-level's switch reading, from its status (CommunicationTask)
    state.write_many({"pose": Pose((0.0, 1.0, 0.0)), "human_sticks": human, "engaged": True, "engage_high": True}, 0.0)
    task.step(0.0)
    assert task.silent and state.read("sticks") is None and task.yielded_steps == 1
    state.write_many({"engaged": False, "pose": Pose((0.0, 1.0, 0.0))}, 0.01)  # the mid-level went stale
    for k in range(1, 5):
        task.step(0.01 * k)
    assert state.read("sticks") is None  # silent: no mirror while channel 8 stays high
    state.write("engage_high", False, 0.05)  # the human flips channel 8 low
    task.step(0.06)
    assert not task.silent and state.read("sticks").value == human  # mirroring again


def test_communication_task_shares_the_mid_levels_engage_reading():
    """The high level has no engage threshold of its own: "engage_high" is the status flag."""
    from pilot.highlevel.communication import CommunicationTask
    from pilot.midlevel.command_link import Authority, MidLevelStatus, StatusFlag

    class Link:
        def __init__(self):
            self.statuses = []

        def send(self, channels_us, t, mask=0):
            pass

        def poll_status(self):
            return self.statuses.pop(0) if self.statuses else None

    # channel 8 at 1000 us, yet the flag says high: the flag wins (the switch config may differ)
    ch = (1500.0,) * 7 + (1000.0,) + (1500.0,) * 8
    state, link = high_level_state(), Link()
    comm = CommunicationTask(state, link)
    for k, flags in enumerate((StatusFlag.RX_ALIVE | StatusFlag.ENGAGE_HIGH, StatusFlag.RX_ALIVE)):
        link.statuses.append(MidLevelStatus(0, k, 0.01 * k, Authority.HUMAN, flags, 0, ch, k, k, 0))
        comm.step(0.01 * k)
        assert state.value("engage_high") is (k == 0)


def test_communication_tells_the_mid_level_which_cyber_pilot_commands():
    """The pilot kind goes out when it changes and every pilot_every_s, never without one."""
    from pilot.highlevel.communication import CommunicationTask
    from pilot.midlevel.command_link import CyberPilotKind, LoopbackLink

    state, link = high_level_state(), LoopbackLink()
    comm = CommunicationTask(state, link, pilot_every_s=0.5)
    comm.step(0.0)
    link.drain(0.0)
    assert link.pilot is None  # a PID-only high level says nothing
    state.write("pilot_kind", int(CyberPilotKind.POLICY), 0.01)
    comm.step(0.01)
    link.drain(0.01)
    assert link.pilot == (CyberPilotKind.POLICY, pytest.approx(0.01))
    comm.step(0.02)  # unchanged and not yet due
    link.drain(0.02)
    assert link.pilot == (CyberPilotKind.POLICY, pytest.approx(0.01))
    state.write("pilot_kind", int(CyberPilotKind.PID), 0.03)
    comm.step(0.03)
    link.drain(0.03)
    assert link.pilot == (CyberPilotKind.PID, pytest.approx(0.03))
    comm.step(0.6)  # due again: repeated, so a restarted mid-level learns it
    link.drain(0.6)
    assert link.pilot == (CyberPilotKind.PID, pytest.approx(0.6))


def _vector_compute(pid: CascadePid, pose: Pose, setpoint: Setpoint, dt: float) -> Sticks:
    """CascadePid.compute as it was written with numpy vectors (the reference for the scalar
    form, which must give the same sticks to the bit)."""
    from pilot.highlevel.frames import t265_to_heading, wrap_angle

    c = pid.config
    p, v = np.array(pose.position), np.array(pose.velocity)
    sp, ff = np.array(setpoint.position), np.array(setpoint.velocity)
    v_sp = np.empty(3)
    v_sp[[0, 2]] = c.position_kp_horizontal * (sp[[0, 2]] - p[[0, 2]]) + ff[[0, 2]]
    speed = float(np.hypot(v_sp[0], v_sp[2]))
    if speed > c.max_speed_horizontal_m_s:
        v_sp[[0, 2]] *= c.max_speed_horizontal_m_s / speed
    v_sp[1] = min(c.max_speed_vertical_m_s, max(-c.max_speed_vertical_m_s,
                                                 c.position_kp_vertical * (sp[1] - p[1]) + ff[1]))
    acc_ff = setpoint.acceleration
    ax = pid.vel_x.update(v_sp[0], v[0], dt) + acc_ff[0]
    az = pid.vel_z.update(v_sp[2], v[2], dt) + acc_ff[2]
    a_norm = math.hypot(ax, az)
    if a_norm > pid._a_max:
        ax, az = ax * pid._a_max / a_norm, az * pid._a_max / a_norm
    throttle = c.hover_throttle + pid.vel_y.update(v_sp[1], v[1], dt)
    a_right, _, a_back = t265_to_heading((ax, 0.0, az), pose.yaw)
    g = c.gravity_m_s2
    roll = min(pid._max_tilt, max(-pid._max_tilt, math.atan2(a_right, g)))
    pitch = min(pid._max_tilt, max(-pid._max_tilt, math.atan2(-a_back, g)))
    rate_max = math.radians(c.max_yaw_rate_deg_s)
    rate = min(rate_max, max(-rate_max, c.yaw_kp * wrap_angle(setpoint.yaw - pose.yaw) + setpoint.yaw_rate))
    yaw_stick = -rate / pid._stick_yaw_rate + pid._yaw_fade
    pid._yaw_fade *= math.exp(-dt / c.engage_yaw_fade_s)
    return Sticks(roll=roll / pid._max_angle, pitch=pitch / pid._max_angle, throttle=throttle, yaw=yaw_stick)


def test_cascade_scalar_form_gives_the_vector_forms_sticks_to_the_bit():
    rng = np.random.default_rng(7)
    fast, ref = CascadePid(), CascadePid()
    human = Sticks(0.1, -0.2, -0.1, 0.3)
    fast.engage(human, Pose((0.0, 1.0, 0.0)))
    ref.engage(human, Pose((0.0, 1.0, 0.0)))
    for k in range(3000):
        scale = 5.0 if k % 7 == 0 else 0.3  # some ticks far off: the speed and tilt limits act
        pose = Pose(tuple(rng.normal(0.0, scale, 3)), tuple(rng.normal(0.0, scale, 3)),
                    float(rng.uniform(-4, 4)), float(rng.normal()))
        sp = Setpoint(tuple(rng.normal(0.0, scale, 3)), float(rng.uniform(-4, 4)), tuple(rng.normal(0.0, 0.2, 3)),
                      float(rng.normal(0.0, 0.1)), tuple(rng.normal(0.0, 0.5, 3)))
        dt = float(rng.uniform(0.005, 0.02))
        assert fast.compute(pose, sp, dt) == _vector_compute(ref, pose, sp, dt), k


def test_the_cascades_hypot_is_numpys_to_the_bit():
    """CascadePid's speed limit takes hypot through abs(complex) (C's hypot, as numpy's is):
    the same floats as np.hypot, on random values of every scale and on the special ones."""
    from pilot.highlevel.control.cascade import _libm_hypot

    rng = np.random.default_rng(3)
    for scale in (1e-300, 1e-3, 1.0, 1e3, 1e150):
        a, b = rng.normal(size=(2, 20000)) * scale
        ours = np.array([_libm_hypot(x, y) for x, y in zip(a.tolist(), b.tolist())])
        assert np.array_equal(ours, np.hypot(a, b))
    special = (0.0, -0.0, math.inf, -math.inf, math.nan, 5e-324, 1.7e308, -1.7e308)
    with np.errstate(over="ignore"):
        for x in special:
            for y in special:
                assert np.array_equal(_libm_hypot(x, y), float(np.hypot(x, y)), equal_nan=True), (x, y)


def test_pid_clamps_are_min_and_max_ties_and_nan_included():
    """Pid.update's spelled-out clamps give min(hi, max(lo, x))'s value, also at the limits,
    for signed zeros and for NaN (which max(lo, NaN) turns into lo)."""
    for lo, hi in ((-0.5, 0.5), (-0.0, 0.5), (-0.5, 0.0)):
        cfg = PidConfig(kp=1.0, ki=0.0, kd=0.0, output_min=lo, output_max=hi)
        for x in (0.0, -0.0, 0.5, -0.5, 0.7, -0.7, math.nan, math.inf, -math.inf):
            u = Pid(cfg).update(x, 0.0, 0.01)
            u_raw = 1.0 * (x - 0.0) + 0.0 + -0.0 * 0.0 + 0.0  # Pid's sum, integral and derivative 0
            want = min(hi, max(lo, u_raw))
            assert math.copysign(1.0, u) == math.copysign(1.0, want) and u == want, (lo, hi, x)


def test_pid_config_is_fixed_at_construction():
    pid = Pid(PidConfig(kp=1.0, ki=1.0, integral_min=-0.5, integral_max=0.5))
    with pytest.raises(AttributeError):
        pid.config = PidConfig()  # its limits and filter constant are derived from it once
    pid.seed(3.0)
    assert pid.integral == 0.5


def test_flown_setpoint_is_the_planners_sample_carried_along_and_kept_for_the_same_instant():
    state = high_level_state(threaded=False)
    task = ControlTask(state, CascadePid())
    state.write("setpoint", Setpoint((0.0, 1.0, 0.0), 0.1, (0.2, 0.0, -0.1), 0.05, (0.0, 0.1, 0.0)), t=1.0)
    sample = state.read("setpoint")
    a = task.flown_setpoint(sample, 1.05)
    assert a == sample.value.ahead(1.05 - 1.0)
    assert task.flown_setpoint(sample, 1.05) is a  # asked again at the same instant: the same one
    assert task.flown_setpoint(sample, 1.06) == sample.value.ahead(1.06 - 1.0)
    assert task.flown_setpoint(sample, 9.0) == sample.value.ahead(task.max_setpoint_lead_s)  # at most the lead
