"""Planner: trajectories start where the drone is, have the right geometry, load from config."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pilot.highlevel.frames import heading_axes
from pilot.highlevel.planner.mission_config import (load_mission_file, load_missions, mission_by_name,
                                                    mission_from_config, mission_from_spec, mission_to_config)
from pilot.highlevel.planner.missions import (CircleMission, FigureEightMission, HoverMission, LandingMission,
                                              SequenceMission, TakeoffMission, WaypointsMission)
from pilot.highlevel.planner.task import PlannerTask
from pilot.highlevel.shared import Pose, Setpoint, high_level_state
from tests.lockstep import LockstepScheduler

START = Setpoint((0.3, 1.2, -0.4), yaw=0.0)


def positions(seg, times, pose=None):
    return np.array([seg.sample(t, pose).position for t in times])


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, -2.3])
def test_circle_geometry_period_and_plane(yaw):
    m = CircleMission()  # the paper's: r 0.5 m at 0.1 m/s
    assert (m.radius_m, m.speed_m_s) == (0.5, 0.1)
    period = 2 * math.pi * 0.5 / 0.1
    assert m.period_s == pytest.approx(period)
    start = Setpoint(START.position, yaw)
    seg = m.build(start)
    t = np.linspace(0, period, 2001)
    p = positions(seg, t)
    np.testing.assert_allclose(p[0], start.position, atol=1e-12)  # starts on the start: no jump
    np.testing.assert_allclose(p[-1], start.position, atol=1e-9)  # one lap later, back
    right = heading_axes(yaw)[0]
    centre = np.array(start.position) - 0.5 * right
    np.testing.assert_allclose(np.linalg.norm(p - centre, axis=1), 0.5, atol=1e-12)
    np.testing.assert_allclose(p[1000], centre - 0.5 * right, atol=1e-9)  # half a lap: opposite side
    # the plane is orthogonal to the heading: no motion along the forward axis
    forward = heading_axes(yaw)[1]
    np.testing.assert_allclose((p - start.position) @ forward, 0.0, atol=1e-12)
    assert (p[:, 1].max() - p[:, 1].min()) == pytest.approx(1.0, abs=1e-4)  # 2 r in altitude
    # speed along the path and the velocity feed-forward
    v = np.array([seg.sample(x, None).velocity for x in t[:-1]])
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 0.1, atol=1e-12)
    fd = np.diff(p, axis=0) / np.diff(t)[:, None]
    np.testing.assert_allclose(fd, v, atol=2e-4)
    assert all(seg.sample(x, None).yaw == yaw for x in t[::100])  # heading held
    assert not seg.done(period - 0.01, None) and seg.done(period, None)
    np.testing.assert_allclose(seg.sample(period + 5.0, None).position, start.position, atol=1e-9)


def test_circle_direction_and_ramp():
    ccw = CircleMission().build(START)
    cw = CircleMission(clockwise=True).build(START)
    assert ccw.sample(1.0, None).position[1] > START.position[1]  # seen from behind: up first
    assert cw.sample(1.0, None).position[1] < START.position[1]
    ramped = CircleMission(radius_m=1.0, speed_m_s=0.5, ramp_s=2.0).build(START)
    assert ramped.sample(0.0, None).velocity == (0.0, 0.0, 0.0)  # no velocity step either
    assert np.linalg.norm(ramped.sample(1.0, None).velocity) == pytest.approx(0.25)
    assert np.linalg.norm(ramped.sample(5.0, None).velocity) == pytest.approx(0.5)


def test_figure_eight_starts_at_start_and_stays_in_its_box():
    m = FigureEightMission(width_m=1.0, height_m=0.5, period_s=20.0)
    seg = m.build(START)
    t = np.linspace(0, 20, 801)
    p = positions(seg, t) - START.position
    np.testing.assert_allclose(p[0], 0, atol=1e-12)
    np.testing.assert_allclose(p[-1], 0, atol=1e-9)
    assert p[:, 0].max() == pytest.approx(0.5, abs=1e-3) and p[:, 0].min() == pytest.approx(-0.5, abs=1e-3)
    assert p[:, 1].max() == pytest.approx(0.25, abs=1e-3)
    np.testing.assert_allclose(p[:, 2], 0, atol=1e-12)
    assert seg.done(20.0, None)


def test_waypoints_are_reached_in_order_at_the_speed_limit():
    wps = ((1.0, 0.0, 0.0), (1.0, 0.5, 0.0), (0.0, 0.5, -1.0, 90.0))
    m = WaypointsMission(waypoints=wps, speed_m_s=0.5, acceptance_radius_m=0.05)
    seg = m.build(START)
    drone = np.array(START.position)
    dt, t, last = 0.05, 0.0, None
    carrot_speeds = []
    while not seg.done(t, Pose(tuple(drone))) and t < 60:
        sp = seg.sample(t, Pose(tuple(drone)))
        if last is not None:
            carrot_speeds.append(np.linalg.norm(np.array(sp.position) - last) / dt)
        last = np.array(sp.position)
        drone += (last - drone) * 0.3  # a lagging follower
        t += dt
    assert [i for i, _ in seg.reached] == [0, 1, 2]
    times = [tr for _, tr in seg.reached]
    assert times == sorted(times)
    assert max(carrot_speeds) <= 0.5 + 1e-9
    np.testing.assert_allclose(drone, np.array(START.position) + (0.0, 0.5, -1.0), atol=0.05)
    assert seg.sample(t, None).yaw == pytest.approx(math.radians(90.0))


def test_waypoint_waits_for_the_drone_within_the_acceptance_radius():
    seg = WaypointsMission(waypoints=((0.2, 0, 0), (0.4, 0, 0)), speed_m_s=1.0, acceptance_radius_m=0.1).build(START)
    far = Pose(START.position)  # the drone does not move
    for k in range(100):
        sp = seg.sample(k * 0.1, far)
    assert seg.reached == [] and sp.position[0] == pytest.approx(0.5)  # carrot waits at waypoint 0
    near = Pose((0.45, 1.2, -0.4))
    seg.sample(10.1, near)
    assert [i for i, _ in seg.reached] == [0]
    absolute = WaypointsMission(waypoints=((0, 2, 0),), frame="t265").build(START)
    assert absolute.sample(0.0, None).position == START.position  # the carrot starts at the drone
    assert absolute.sample(100.0, None).position == (0.0, 2.0, 0.0)


def test_takeoff_profile():
    m = TakeoffMission(height_m=1.0, climb_speed_m_s=0.3, ramp_s=1.0)
    ground = Setpoint((0.0, 0.0, 0.0), 0.2)
    seg = m.build(ground)
    t = np.arange(0, 8, 0.01)
    sps = [seg.sample(x, None) for x in t]
    y = np.array([s.position[1] for s in sps])
    vy = np.array([s.velocity[1] for s in sps])
    assert y[0] == 0.0 and vy[0] == 0.0  # smooth start
    assert np.all(np.diff(y) >= 0) and y[-1] == pytest.approx(1.0)
    assert vy.max() == pytest.approx(0.3, abs=1e-9)
    duration = 1.0 / 0.3 + 1.0
    assert seg.sample(duration, None).position[1] == pytest.approx(1.0)
    assert all(s.position[0] == 0.0 and s.position[2] == 0.0 and s.yaw == 0.2 for s in sps)
    assert not seg.done(duration + 0.1, Pose((0, 0.5, 0)))  # profile over but the drone is low
    assert seg.done(duration + 0.1, Pose((0, 0.95, 0)))


def test_landing_profile_slows_for_touchdown():
    m = LandingMission(ground_y_m=0.0, descent_speed_m_s=0.4, flare_height_m=0.3, touchdown_speed_m_s=0.1,
                          overshoot_m=0.05, ramp_s=0.5)
    seg = m.build(Setpoint((0.0, 1.5, 0.0)))
    t = np.arange(0, 30, 0.01)
    sps = [seg.sample(x, None) for x in t]
    y = np.array([s.position[1] for s in sps])
    vy = np.array([s.velocity[1] for s in sps])
    assert y[0] == 1.5 and np.all(np.diff(y) <= 1e-12)
    assert y[-1] == pytest.approx(-0.05)
    assert vy.min() == pytest.approx(-0.4, abs=1e-9)
    assert np.all(vy[y < 0.3 - 1e-9] >= -0.1 - 1e-9)  # below the flare height: touchdown speed
    assert seg.done(30.0, None) and not seg.done(1.0, None)
    low = LandingMission().build(Setpoint((0, 0.1, 0)))  # already below the flare height
    assert low.sample(100.0, None).position[1] == pytest.approx(-0.05)


def test_sequence_continues_from_each_last_setpoint():
    m = SequenceMission((TakeoffMission(height_m=1.0), HoverMission(2.0), CircleMission(laps=0.5),
                            LandingMission()))  # fmt: skip
    seg = m.build(Setpoint((0, 0, 0)))
    t = np.arange(0, 80, 0.01)
    p = positions(seg, t)
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert steps.max() < 0.01  # no jump at any transition (<= 1 m/s over 10 ms)
    assert p[:, 1].max() == pytest.approx(1.5, abs=1e-3)  # 1 m takeoff + circle top (2 r above its start)
    assert seg.done(t[-1], None)
    assert p[-1][1] == pytest.approx(-0.05)


def test_missions_from_config_json_and_toml(tmp_path):
    cfg = {"missions": {
        "paper": {"type": "circle", "radius_m": 0.5, "speed_m_s": 0.1},
        "square": {"type": "waypoints", "waypoints": [[1, 0, 0], [1, 1, 0]], "speed_m_s": 0.2},
        "flight": {"type": "sequence", "steps": [{"type": "takeoff"}, {"type": "hover", "duration_s": 2}]},
    }}  # fmt: skip
    missions = load_missions(cfg)
    assert missions["paper"] == CircleMission()
    assert missions["square"].waypoints == ((1.0, 0.0, 0.0), (1.0, 1.0, 0.0))
    assert isinstance(missions["flight"].steps[1], HoverMission)
    (tmp_path / "m.json").write_text(json.dumps(cfg))
    assert load_mission_file(tmp_path / "m.json") == missions
    (tmp_path / "m.toml").write_text('[missions.c]\ntype = "circle"\nradius_m = 1.0\n')
    assert load_mission_file(tmp_path / "m.toml")["c"] == CircleMission(radius_m=1.0)
    for m in missions.values():
        assert mission_from_config(mission_to_config(m)) == m
    assert mission_by_name("circle") == CircleMission()
    with pytest.raises(KeyError, match="no mission 'nope'"):
        mission_by_name("nope")


def test_bad_configs_name_the_bad_value():
    with pytest.raises(ValueError, match=r"CircleMission.radius_m .* got -1"):
        CircleMission(radius_m=-1)
    with pytest.raises(ValueError, match="unknown mission type 'spiral'"):
        mission_from_config({"type": "spiral"})
    with pytest.raises(ValueError, match=r"mission 'x': .*no field\(s\) \['radius'\]"):
        load_missions({"x": {"type": "circle", "radius": 1}})
    with pytest.raises(ValueError, match=r"waypoints\[1\]"):
        WaypointsMission(waypoints=((0, 0, 0), (1, 2)))
    with pytest.raises(ValueError, match="touchdown_speed_m_s"):
        LandingMission(descent_speed_m_s=0.1, touchdown_speed_m_s=0.2)
    with pytest.raises(ValueError, match="frame"):
        WaypointsMission(waypoints=((0, 0, 0),), frame="enu")


def test_planner_task_holds_until_engaged_then_anchors_at_the_pose():
    state = high_level_state()
    task = PlannerTask(state, CircleMission(radius_m=0.5, speed_m_s=0.5))
    sched = LockstepScheduler([task])
    sched.run_until(0.5)
    assert state.read("setpoint") is None  # no pose yet: nothing to anchor to
    state.write("pose", Pose((1.0, 2.0, 3.0), yaw=0.1), t=0.5)
    sched.run_until(1.0)
    assert state.value("setpoint") == Setpoint((1.0, 2.0, 3.0), 0.1)  # hold while the human flies
    state.write("pose", Pose((1.5, 2.0, 3.0), yaw=0.1), t=1.0)
    state.write("engaged", True, t=1.0)
    writes_before = state.read("setpoint").seq
    sched.run_until(2.0)
    assert state.read("setpoint").seq - writes_before == 20  # 20 Hz
    seg = CircleMission(radius_m=0.5, speed_m_s=0.5).build(Setpoint((1.5, 2.0, 3.0), 0.1))
    expected = seg.sample(2.0 - 1.05, None)  # engaged seen at the 1.05 s step
    np.testing.assert_allclose(state.value("setpoint").position, expected.position, atol=1e-12)
    state.write("engaged", False, t=2.0)
    sched.run_until(2.1)
    assert state.value("setpoint") == Setpoint((1.5, 2.0, 3.0), 0.1)  # back to hold on disengage


def test_ramped_figure_eight_at_a_mean_speed():
    """The suite's figure eight: mean speed 0.5 m/s along the path, from rest, back to rest."""
    m = FigureEightMission.at_mean_speed(0.5, laps=2.0, ramp_s=1.0)
    assert m.period_s == pytest.approx(3.0486 / 0.5, rel=1e-4)  # path length of the 1 x 0.5 m eight: 3.049 m
    seg = m.build(START)
    assert seg.sample(0.0, None).velocity == (0.0, 0.0, 0.0)
    t_end = 2 * m.period_s + 1.0  # the trapezoid: each ramp costs half its length twice
    assert not seg.done(t_end - 0.01, None) and seg.done(t_end, None)
    np.testing.assert_allclose(seg.sample(t_end, None).position, START.position, atol=1e-9)
    assert seg.sample(t_end + 1.0, None).velocity == (0.0, 0.0, 0.0)
    t = np.linspace(1.0, 1.0 + m.period_s, 20001)  # one whole eight at cruise: 0.5 m/s mean
    p = positions(seg, t)
    travelled = np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))
    assert travelled / (t[-1] - t[0]) == pytest.approx(0.5, rel=1e-3)
    assert mission_by_name("figure_eight_0.5") == m


@pytest.mark.parametrize("mission", [CircleMission(speed_m_s=1.0, laps=None), FigureEightMission(laps=None),
                                     FigureEightMission(period_s=6.0, laps=2.0, ramp_s=1.0)])
def test_feed_forward_is_the_trajectorys_derivatives(mission):
    """velocity and acceleration feed-forward are the derivatives of the position, so the
    control task can carry a 20 Hz sample to its own instant (Setpoint.ahead)."""
    seg = mission.build(Setpoint((0.3, 1.0, -0.2), 0.4))
    h = 1e-4
    for t in (0.5, 1.7, 2.3, 4.7, 12.5):  # not 1.0: the ramped eight's acceleration steps there
        p0, p1, p2 = (np.array(seg.sample(t + k * h, None).position) for k in (-1, 0, 1))
        sp = seg.sample(t, None)
        assert np.allclose(sp.velocity, (p2 - p0) / (2 * h), atol=1e-6)
        assert np.allclose(sp.acceleration, (p2 - 2 * p1 + p0) / h**2, atol=1e-3)
        # 50 ms ahead (one planner period) by the feed-forward: within a millimetre at 1 m/s
        assert np.allclose(sp.ahead(0.05).position, seg.sample(t + 0.05, None).position, atol=1e-3)


def test_mission_from_spec_takes_a_name_or_a_file(tmp_path):
    assert mission_from_spec("circle") == CircleMission()
    f = tmp_path / "m.json"
    f.write_text(json.dumps({"slow": {"type": "circle", "speed_m_s": 0.05}, "up": {"type": "takeoff"}}))
    assert mission_from_spec(str(f)).speed_m_s == 0.05  # the file's first
    assert isinstance(mission_from_spec(str(f), "up"), TakeoffMission)
    with pytest.raises(KeyError, match="no mission 'nope'"):
        mission_from_spec(str(f), "nope")
