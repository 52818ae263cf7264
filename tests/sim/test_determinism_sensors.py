import math

import numpy as np
import pytest

from sim.battery import BatteryConfig
from sim.frames import T265Reference, yaw_quat
from sim.receiver import ReceiverConfig
from sim.simulator import SimConfig, Simulator, hover_collective
from tests.lockstep import LockstepScheduler
from tests.sim.position_hold import PositionHoldPilot


def flown(seed, runner="compiled", t_end=1.0):
    cfg = SimConfig(receiver=ReceiverConfig(frame_lost_probability=0.02), gnss=None)
    sim = Simulator(cfg, seed=seed)
    sim.arm(throttle=-0.15)
    if runner == "scheduler":
        sched = LockstepScheduler(sim.tasks)
        sched.run_until(t_end)
    else:
        sim.run_until(t_end)
    return sim


def test_same_seed_same_trajectory_bit_for_bit():
    a, b = flown(7), flown(7)
    assert a.physics.data.qpos.tobytes() == b.physics.data.qpos.tobytes()
    assert a.t265.latest == b.t265.latest
    c = flown(8)
    assert a.physics.data.qpos.tobytes() != c.physics.data.qpos.tobytes()


def test_compiled_runner_equals_pilot_lockstep_scheduler():
    a, b = flown(3, "compiled"), flown(3, "scheduler")
    assert a.physics.data.qpos.tobytes() == b.physics.data.qpos.tobytes()
    assert a.receiver.frames_sent == b.receiver.frames_sent


def test_receiver_period_and_jitter():
    sim = Simulator(SimConfig(receiver=ReceiverConfig(period_s=0.009, jitter_s=1e-4), t265=None, imu=None, barometer=None), seed=1)
    sim.reset(1, keyframe=None)
    ch = sim.link
    sim.fc.input = None  # read the link ourselves
    sim.run_until(1.0)
    times = [t for t, _ in ch.read_until(10.0)]
    d = np.diff(times)
    assert len(times) == pytest.approx(1.0 / 0.009, abs=2)
    assert d.mean() == pytest.approx(0.009, abs=2e-5)
    assert 2e-5 < d.std() < 3e-4


def test_t265_frame_convention():
    ref = T265Reference((1.0, 2.0, 0.5), yaw0=0.0)
    # up -> +y, heading (+x world) -> -z, left (+y world) -> -x
    np.testing.assert_allclose(ref.position((1.0, 2.0, 1.5)), [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(ref.position((2.0, 2.0, 0.5)), [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(ref.position((1.0, 3.0, 0.5)), [-1, 0, 0], atol=1e-12)
    # the frame follows the initial heading
    ref90 = T265Reference((0, 0, 0), yaw0=math.pi / 2)
    np.testing.assert_allclose(ref90.position((0.0, 1.0, 0.0)), [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(ref90.quaternion(yaw_quat(math.pi / 2)), [1, 0, 0, 0], atol=1e-12)
    # a yaw left by 0.3 rad is a rotation about the T265's +y (up) by +0.3
    q = ref.quaternion(yaw_quat(0.3))
    np.testing.assert_allclose(q, [math.cos(0.15), 0, math.sin(0.15), 0], atol=1e-12)
    np.testing.assert_allclose(ref.position_to_world(ref.position((0.3, -0.2, 1.1))), (0.3, -0.2, 1.1), atol=1e-12)


def test_sensors_report_plausible_values():
    sim = Simulator(SimConfig(), seed=0)
    sim.arm(throttle=-0.15)
    sim.run_until(0.5)
    s = sim.t265.latest
    assert s is not None and abs(sim.time - s.t) <= 0.012  # latency + one sample
    true_y = sim.t265.reference.position(sim.physics.data.site_xpos[sim.physics.model.site("t265").id])[1]
    assert s.position[1] == pytest.approx(true_y, abs=0.05)
    imu = sim.imu.latest
    assert imu.accel[2] == pytest.approx(9.81, abs=1.5)  # specific force ~ g up in hover
    assert sim.barometer.latest.altitude_m == pytest.approx(sim.physics.data.qpos[2], abs=0.5)


def test_t265_dropouts_and_gnss_indoors():
    from sim.sensors import GnssConfig, T265Config

    sim = Simulator(SimConfig(t265=T265Config(dropout_probability=0.05), gnss=GnssConfig()), seed=0)
    sim.arm(throttle=-0.15)
    seen_none = False
    for k in range(1, 200):
        sim.run_until(k * 0.005)
        seen_none |= sim.t265.latest is None
    assert seen_none and sim.t265.samples > 0
    assert sim.gnss.latest is not None and not sim.gnss.latest.fix


def test_battery_sag_makes_the_pilot_raise_throttle():
    """Figure 10: holding altitude, the throttle command rises as the battery drains."""
    cfg = SimConfig(battery=BatteryConfig(capacity_ah=0.12), t265=None, imu=None, barometer=None)
    sim = Simulator(cfg, seed=0)
    pilot = PositionHoldPilot(math.radians(sim.fc.config.max_angle_deg), hover_collective(sim))
    sim.arm(throttle=2 * sim.physics.params.hover_command() - 1)
    d = sim.physics.data
    thr, volts = [], []
    for k in range(1, 1501):
        yaw = 0.0
        s = pilot.sticks(d.qpos[:3].tolist(), d.qvel[:3].tolist(), yaw, (0, 0, 1), 0.0, sim.battery.voltage, 0.01)
        # the pilot's hover feed-forward follows the sagging voltage, its PID the rest
        sim.source.set_sticks(*s)
        sim.run_until(k * 0.01)
        thr.append(s[2])
        volts.append(sim.battery.voltage)
    assert abs(d.qpos[2] - 1.0) < 0.1
    assert volts[-1] < volts[100] - 0.5
    assert np.mean(thr[-100:]) > np.mean(thr[100:200]) + 0.03


def test_compiled_runner_sensor_readings_equal_scheduler():
    # the sensors (T265 / IMU samples built lazily on read) see the same values under both runners
    a, b = flown(4, "compiled", 0.73), flown(4, "scheduler", 0.73)
    assert a.t265.latest == b.t265.latest and a.t265.samples == b.t265.samples
    assert a.imu.latest == b.imu.latest
    assert a.barometer.latest == b.barometer.latest
    assert a.physics.data.qvel.tobytes() == b.physics.data.qvel.tobytes()


def test_t265_attitude_is_the_bodys_tilt_in_the_t265_axes():
    """The sim's T265 quaternion and angular velocity give the high level's Attitude in the T265
    axes: pitch + = nose up, roll + = right side up, i.e. minus the body's FLU (ZYX) pitch and
    roll from MuJoCo's own state, and their rates from the body rates by the ZYX kinematics."""
    from pilot.highlevel.pose import pose_from_t265
    from sim.frames import euler_from_quat, quat_mul
    from sim.sensors import T265Config

    quiet = T265Config(position_noise_m=0.0, velocity_noise_m_s=0.0, orientation_noise_rad=0.0, latency_s=0.0)
    sim = Simulator(SimConfig(t265=quiet), seed=0)
    assert sim.arm(throttle=-0.1)
    d = sim.physics.data
    yaw, roll_w, pitch_w = 0.4, 0.12, -0.08  # FLU: roll right side down +, pitch nose down +
    q = quat_mul(quat_mul(yaw_quat(yaw), (math.cos(pitch_w / 2), 0.0, math.sin(pitch_w / 2), 0.0)),
                 (math.cos(roll_w / 2), math.sin(roll_w / 2), 0.0, 0.0))  # ZYX: yaw, then pitch, then roll
    d.qpos[3:7] = q
    d.qvel[3:6] = (0.3, -0.2, 0.1)  # body rates p, q, r (rad/s, FLU)
    import mujoco

    mujoco.mj_forward(sim.physics.model, d)  # sensordata of the state set above
    sim.t265.step(sim.time)  # a sample of it, without latency
    s = sim.t265.latest
    pose = pose_from_t265(s.position, s.quaternion, s.velocity, s.angular_velocity)
    r, p, y = euler_from_quat(*q)
    assert (r, p) == (pytest.approx(roll_w), pytest.approx(pitch_w))  # the independent reading of q
    assert pose.attitude.roll == pytest.approx(-roll_w, abs=1e-9)  # right side down = right side not up
    assert pose.attitude.pitch == pytest.approx(-pitch_w, abs=1e-9)  # FLU nose down = T265 nose up negated
    bp, bq, br = 0.3, -0.2, 0.1
    roll_dot = bp + math.tan(pitch_w) * (bq * math.sin(roll_w) + br * math.cos(roll_w))
    pitch_dot = bq * math.cos(roll_w) - br * math.sin(roll_w)
    assert pose.attitude.roll_rate == pytest.approx(-roll_dot, abs=1e-9)
    assert pose.attitude.pitch_rate == pytest.approx(-pitch_dot, abs=1e-9)
