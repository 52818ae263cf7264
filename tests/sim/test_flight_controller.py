import math

import numpy as np
import pytest

from sim.flight_controller import FlightControllerConfig
from sim.frames import euler_from_quat
from sim.receiver import ReceiverConfig, ReceiverFault
from tests.sim.helpers import quiet_sim, sbus_exact_throttle, tilt_deg


def test_hover_throttle_holds_altitude_for_10_s():
    sim = quiet_sim()
    u = sim.physics.params.hover_command(sim.battery.voltage)
    thr = sbus_exact_throttle(u)
    assert sim.arm(throttle=thr)
    zs = []
    for k in range(1, 101):
        sim.run_until(k * 0.1)
        zs.append(sim.physics.data.qpos[2])
    # open loop: only the 11-bit SBUS throttle quantization is left (< 0.05 % of thrust)
    assert max(abs(z - 1.0) for z in zs) < 0.3, zs[-1]
    assert tilt_deg(sim.physics.data.qpos) < 1.0
    assert np.linalg.norm(sim.physics.data.qpos[:2]) < 0.05


def roll_step(sim, stick=0.5, duration=1.0):
    thr = sbus_exact_throttle(sim.physics.params.hover_command(sim.battery.voltage))
    assert sim.arm(throttle=thr)
    sim.run_until(0.2)
    sim.source.set_sticks(stick, 0.0, thr, 0.0)
    t, roll = [], []
    for k in range(1, int(duration / 0.002) + 1):
        sim.run_until(0.2 + k * 0.002)
        t.append(k * 0.002)
        roll.append(euler_from_quat(*sim.physics.data.qpos[3:7].tolist())[0])
    return np.array(t), np.degrees(roll)


def test_fc_tracks_a_roll_step(record_property):
    sim = quiet_sim()
    target = 0.5 * sim.fc.config.max_angle_deg
    t, roll = roll_step(sim)
    # the SBUS frame arrives up to one period + 3 ms wire time after the stick moves
    rise = t[np.argmax(roll >= 0.9 * target)] - t[np.argmax(roll >= 0.1 * target)]
    overshoot = (roll.max() - target) / target
    final = roll[-100:].mean()
    record_property("roll_rise_time_s", rise)
    record_property("roll_overshoot", overshoot)
    print(f"roll step {target} deg: rise {rise * 1e3:.0f} ms, overshoot {overshoot * 100:.1f} %, final {final:.2f} deg")
    assert 0.03 < rise < 0.25
    assert overshoot < 0.15
    assert final == pytest.approx(target, abs=1.0)


def test_yaw_stick_sets_a_yaw_rate():
    sim = quiet_sim()
    thr = sbus_exact_throttle(sim.physics.params.hover_command(sim.battery.voltage))
    sim.arm(throttle=thr)
    sim.source.set_sticks(0.0, 0.0, thr, 0.5)  # yaw right
    sim.run_until(1.5)
    r = sim.physics.data.qvel[5]
    assert r == pytest.approx(-0.5 * math.radians(sim.fc.config.max_yaw_rate_deg_s), rel=0.1)


def test_arming_needs_throttle_low_and_switch_cycle():
    sim = quiet_sim()
    assert not sim.arm(throttle=-1.0) is False  # arms with throttle low
    sim.reset(0)
    src, fc = sim.source, sim.fc
    src.set_sticks(0, 0, 0.0, 0)  # throttle at mid
    src.set_arm(False)
    sim.run_until(0.1)
    src.set_arm(True)
    sim.run_until(0.3)
    assert not fc.armed  # throttle not low
    # a switch already high at boot does not arm even with throttle low
    sim.reset(0)
    src.set_sticks(0, 0, -1.0, 0)
    src.set_arm(True)
    sim.run_until(0.3)
    assert not fc.armed
    src.set_arm(False)
    sim.run_until(0.4)
    src.set_arm(True)
    sim.run_until(0.5)
    assert fc.armed


def test_disarmed_motors_do_not_spin():
    sim = quiet_sim()
    sim.reset(0, keyframe=None)  # on the floor, motors stopped
    sim.source.set_sticks(0, 0, 0.8, 0)  # throttle up, never armed
    sim.run_until(1.0)
    assert not sim.fc.armed
    assert sim.physics.motor_commands == [0.0] * 4
    assert max(sim.physics.thrusts_n()) == 0.0 and max(sim.physics.rotor_speeds_rad_s()) == 0.0
    assert sim.physics.data.qpos[2] < 0.1
    # armed then disarmed: motors stop
    sim.reset(0, keyframe=None)
    assert sim.arm(throttle=-1.0)
    sim.run_until(0.3)
    assert min(sim.physics.motor_commands) > 0  # idle spin when armed
    idle_speed = min(sim.physics.rotor_speeds_rad_s())
    sim.source.set_arm(False)
    sim.run_until(0.6)
    assert not sim.fc.armed and sim.physics.motor_commands == [0.0] * 4
    assert max(sim.physics.rotor_speeds_rad_s()) < 0.01 * idle_speed  # spun down (30 ms lag)


@pytest.mark.parametrize("kind", ["unplugged", "no_pulses"])
def test_failsafe_on_frame_loss(kind):
    rc = ReceiverConfig(failsafe_mode="no_pulses", faults=(ReceiverFault("unplugged" if kind == "unplugged" else "link_loss", 1.0, 5.0),))
    sim = quiet_sim(receiver=rc)
    thr = sbus_exact_throttle(sim.physics.params.hover_command(sim.battery.voltage))
    sim.arm(throttle=thr)
    sim.source.set_sticks(0.3, 0, thr, 0)  # banked when the link goes
    sim.run_until(1.0)
    assert not sim.fc.failsafe
    # no_pulses: frames stop once the receiver declares failsafe (0.5 s), then the FC's 0.2 s
    delay = 0.0 if kind == "unplugged" else rc.failsafe_after_s
    sim.run_until(1.0 + delay + 0.15)
    assert not sim.fc.failsafe
    sim.run_until(1.0 + delay + 0.25)
    assert sim.fc.failsafe and sim.fc.armed
    sim.run_until(3.0)
    assert tilt_deg(sim.physics.data.qpos) < 3.0  # levelled
    assert sim.physics.data.qvel[2] < 0.0  # descending


def test_failsafe_on_the_failsafe_flag_and_recovery():
    rc = ReceiverConfig(failsafe_mode="hold", faults=(ReceiverFault("link_loss", 1.0, 1.0),))
    sim = quiet_sim(receiver=rc)
    thr = sbus_exact_throttle(sim.physics.params.hover_command(sim.battery.voltage))
    sim.arm(throttle=thr)
    sim.run_until(1.4)
    assert not sim.fc.failsafe  # frame-lost flags alone are not a failsafe
    assert sim.fc.last_frame.frame_lost
    sim.run_until(1.52)  # receiver declares failsafe at 1.5 s: frames keep coming, flag set
    assert sim.fc.last_frame.failsafe and sim.fc.failsafe
    sim.run_until(2.1)
    assert not sim.fc.failsafe and sim.fc.armed  # link back: pilot has the sticks again


def test_failsafe_cut_disarms():
    fcc = FlightControllerConfig(failsafe_action="cut")
    rc = ReceiverConfig(faults=(ReceiverFault("unplugged", 0.5, 5.0),))
    sim = quiet_sim(receiver=rc, flight_controller=fcc)
    sim.arm(throttle=-0.2)
    sim.run_until(0.8)
    assert not sim.fc.armed and sim.physics.motor_commands == [0.0] * 4


def test_config_errors_name_the_bad_value():
    with pytest.raises(ValueError, match="rate_hz"):
        FlightControllerConfig(rate_hz=250)
    with pytest.raises(ValueError, match="failsafe_action"):
        FlightControllerConfig(failsafe_action="land")
    with pytest.raises(ValueError, match="period_s"):
        ReceiverConfig(period_s=0.002)
