"""The synthetic supervisor's rule (sim.supervisor), on scripted views at 100 Hz: when it first
hands over (once steady; after engage_by_s once inside the hand-back bounds), when it takes over (the condition, then
its reaction time), when it hands back (recovered for the hold time), and that a flight on the
setpoint draws no takeover; the mission that starts at the first hand-over. The same rule through the whole stack:
tests/train/test_interventions.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pilot.highlevel.shared import Pose, Setpoint, Sticks
from sim.human import HumanView
from pilot.highlevel.planner.missions import CircleMission
from sim.supervisor import ENGAGE, HANDBACK, TAKEOVER, MissionAtHandover, Supervisor, SupervisorConfig

DT = 0.01


class StillHuman:
    def __init__(self):
        self.calls = 0

    def reset(self, rng):
        self.calls = 0

    def sticks(self, now, view):
        self.calls += 1
        return Sticks(throttle=-0.2)


def run(sup: Supervisor, error_at, t_end: float, velocity_at=None, position_at=None) -> list[tuple[float, bool]]:
    """Step the supervisor at 100 Hz: the drone error_at(t) m to the side of the setpoint."""
    sup.reset(np.random.default_rng(0))
    out = []
    for k in range(int(round(t_end / DT)) + 1):
        t = k * DT
        sp = (0.0, 1.0, 0.0)
        p = position_at(t) if position_at else (sp[0] + error_at(t), sp[1], sp[2])
        v = velocity_at(t) if velocity_at else (0.0, 0.0, 0.0)
        view = HumanView(t, Pose(p, v), Setpoint(sp), 16.0)
        out.append((t, sup.engage_high(t, view)))
        sup.sticks(t, view)
    return out


def test_on_the_setpoint_it_engages_once_and_never_takes_over():
    sup = Supervisor(StillHuman(), SupervisorConfig(engage_at_s=2.0))
    ch8 = run(sup, lambda t: 0.05, 20.0)
    assert [e.kind for e in sup.events] == [ENGAGE] and sup.events[0].t == pytest.approx(2.0)
    assert all(high == (t >= 2.0 - 1e-9) for t, high in ch8)
    s = sup.summary()
    assert s["takeovers"] == 0 and s["human_s"] == 0.0 and s["cyber_s"] == pytest.approx(18.0, abs=0.02)
    assert sup.human.calls == len(ch8)  # the human's sticks every tick, whoever flies


def test_takeover_comes_one_reaction_time_after_the_error_and_hands_back_once_recovered():
    cfg = SupervisorConfig(engage_at_s=1.0, takeover_error_m=0.2, reaction_s=0.25, handback_error_m=0.1,
                           handback_hold_s=1.0, min_human_s=1.0)
    sup = Supervisor(StillHuman(), cfg)
    # off by 0.3 m from t = 5 s (the policy goes wrong), back within 5 cm from t = 5.5 s
    ch8 = dict(run(sup, lambda t: 0.3 if 5.0 <= t < 5.5 else 0.05, 10.0))
    kinds = [e.kind for e in sup.events]
    assert kinds == [ENGAGE, TAKEOVER, HANDBACK]
    take, back = sup.events[1], sup.events[2]
    assert take.noticed_t == pytest.approx(5.0) and take.t == pytest.approx(5.25)  # the reaction time
    assert "position error 30 cm > 20 cm" in take.reason
    # recovered from 5.5 s; held 1 s -> 6.5 s (min_human_s after 5.25 s is 6.25 s: the hold decides)
    assert back.t == pytest.approx(6.5) and back.noticed_t == pytest.approx(5.5)
    assert ch8[5.24] and not ch8[5.25] and not ch8[6.49] and ch8[6.5]
    s = sup.summary()
    assert s["human_s"] == pytest.approx(1.25, abs=0.011) and s["takeovers"] == s["handbacks"] == 1


def test_a_short_excursion_inside_the_reaction_time_is_still_taken_over():
    """A person who noticed acts: the decision is not revisited inside the reaction time."""
    sup = Supervisor(StillHuman(), SupervisorConfig(engage_at_s=1.0, reaction_s=0.3))
    run(sup, lambda t: 0.3 if 3.0 <= t < 3.1 else 0.0, 6.0)
    assert [e.kind for e in sup.events][:2] == [ENGAGE, TAKEOVER] and sup.events[1].t == pytest.approx(3.3)


def test_it_holds_the_sticks_at_least_min_human_s():
    cfg = SupervisorConfig(engage_at_s=1.0, handback_hold_s=0.2, min_human_s=2.0, reaction_s=0.1)
    sup = Supervisor(StillHuman(), cfg)
    run(sup, lambda t: 0.5 if 3.0 <= t < 3.05 else 0.0, 8.0)
    take, back = sup.events[1], sup.events[2]
    assert back.t == pytest.approx(take.t + 2.0)


def test_tilt_and_geofence_take_over():
    # 8 m/s^2 sideways from 3 s: tilt atan(8 / 9.81) = 39 deg; the low-passed estimate passes 35 deg
    # (6.87 m/s^2) after -0.02 ln(1 - 6.87 / 8) = 0.04 s, seen on the next 10 ms tick
    sup = Supervisor(StillHuman(), SupervisorConfig(engage_at_s=1.0, tilt_filter_s=0.02))
    run(sup, lambda t: 0.0, 4.0, velocity_at=lambda t: (8.0 * max(0.0, t - 3.0), 0.0, 0.0))
    assert sup.events[1].kind == TAKEOVER and sup.events[1].reason.startswith("tilt ")
    assert sup.events[1].noticed_t == pytest.approx(3.05, abs=0.011)
    fence = SupervisorConfig(engage_at_s=1.0, geofence_min=(-1.0, 0.0, -1.0), geofence_max=(1.0, 3.0, 1.0),
                             geofence_margin_m=0.3, takeover_error_m=5.0, handback_error_m=1.0)
    sup = Supervisor(StillHuman(), fence)
    # the setpoint itself runs to the fence: no position error, only the fence's margin
    run(sup, lambda t: 0.0, 6.0, position_at=lambda t: (min(0.2 * t, 1.0), 1.0, 0.0))
    take = sup.events[1]
    assert take.kind == TAKEOVER and "from the geofence" in take.reason
    assert take.noticed_t == pytest.approx(3.5 + DT, abs=DT)  # x = 0.7 m: 0.3 m from the wall at 1 m


def test_the_first_hand_over_waits_for_a_steady_drone():
    """A settling drone (15 cm off, above the 10 cm hand-back bound, until 3 s) is handed over
    once it has held under the bound for the hold time, not at engage_at_s."""
    cfg = SupervisorConfig(engage_at_s=2.0, engage_by_s=6.0, handback_error_m=0.1, handback_hold_s=1.0)
    sup = Supervisor(StillHuman(), cfg)
    ch8 = dict(run(sup, lambda t: 0.15 if t < 3.0 else 0.05, 8.0))
    assert [e.kind for e in sup.events] == [ENGAGE]
    e = sup.events[0]
    assert e.t == pytest.approx(4.0) and e.noticed_t == pytest.approx(3.0) and "steady" in e.reason
    assert not ch8[3.99] and ch8[4.0] and sup.engaged_at == pytest.approx(4.0)
    # human and cyber time count from engage_at_s on (the human flying to settle is human time)
    s = sup.summary()
    assert s["cyber_s"] == pytest.approx(4.0, abs=0.011) and s["human_s"] == 0.0
    # steady before engage_at_s: at engage_at_s
    sup = Supervisor(StillHuman(), cfg)
    run(sup, lambda t: 0.15 if t < 0.5 else 0.05, 4.0)
    assert sup.events[0].t == pytest.approx(2.0)


def test_it_hands_back_only_a_drone_that_holds_still():
    """Crossing the setpoint at 0.6 m/s is no recovery: the hand-back waits until the speed
    relative to the setpoint is below handback_speed_m_s too, for the hold time."""
    cfg = SupervisorConfig(engage_at_s=1.0, reaction_s=0.1, handback_error_m=0.15, handback_speed_m_s=0.3,
                           handback_hold_s=0.5, min_human_s=0.5)
    sup = Supervisor(StillHuman(), cfg)
    run(sup, lambda t: 0.4 if 3.0 <= t < 3.5 else 0.0, 10.0, velocity_at=lambda t: (0.0, 0.6 if 3.5 <= t < 7.0 else 0.0, 0.0))
    kinds = [e.kind for e in sup.events]
    assert kinds == [ENGAGE, TAKEOVER, HANDBACK]
    assert sup.events[2].t == pytest.approx(7.5) and sup.events[2].noticed_t == pytest.approx(7.0)
    assert "speed < 0.3 m/s" in sup.events[2].reason


def test_after_engage_by_s_the_first_hand_over_waives_only_the_hold():
    """From engage_by_s the hand-over comes at the first tick under the hand-back bounds, held
    or not; never while the drone is off by more (a drone it would take back at once)."""
    cfg = SupervisorConfig(engage_at_s=2.0, engage_by_s=5.0, takeover_error_m=0.3, handback_error_m=0.1,
                           handback_hold_s=0.5)
    sup = Supervisor(StillHuman(), cfg)
    # inside the bound only for 0.2 s at a time (never held 0.5 s): at 5 s it waits for the next dip
    ch8 = dict(run(sup, lambda t: 0.05 if 0.3 < (t % 1.0) < 0.5 else 0.15, 8.0))
    assert [e.kind for e in sup.events] == [ENGAGE] and sup.events[0].t == pytest.approx(5.31, abs=0.011)
    assert "after 5 s, unheld: error 5 cm" in sup.events[0].reason and not ch8[5.29] and ch8[5.32]
    sup = Supervisor(StillHuman(), cfg)
    run(sup, lambda t: 0.05, 8.0, velocity_at=lambda t: (0.0, 0.5 if t < 5.5 else 0.0, 0.0))  # swinging through
    assert sup.events[0].t == pytest.approx(5.5)
    sup = Supervisor(StillHuman(), cfg)
    run(sup, lambda t: 0.15, 8.0)  # never within the bound: never handed over
    assert sup.events == [] and sup.summary()["cyber_s"] == 0.0
    sup = Supervisor(StillHuman(), SupervisorConfig(engage_at_s=2.0, engage_by_s=None, takeover_error_m=0.3,
                                                    handback_error_m=0.1))
    run(sup, lambda t: 0.15, 6.0)  # None: at engage_at_s, steady or not
    assert sup.events[0].t == pytest.approx(2.0)


def test_the_mission_starts_at_the_first_hand_over_and_runs_through_takeovers():
    cfg = SupervisorConfig(engage_at_s=1.0, engage_by_s=3.0, reaction_s=0.1, min_human_s=0.5)
    sup = Supervisor(StillHuman(), cfg)
    sup.reset(np.random.default_rng(0))
    start = Setpoint((0.3, 1.1, -0.2), 0.4)
    seg = MissionAtHandover(CircleMission(speed_m_s=0.5), sup).build(start)
    ref = CircleMission(speed_m_s=0.5).build(Setpoint(start.position, start.yaw))
    pose = Pose(start.position)
    got = []
    for k in range(600):
        t = k * DT
        err = 0.5 if 3.0 <= t < 3.2 else 0.0  # a takeover at 3.1 s
        sup.engage_high(t, HumanView(t, Pose((err, 0.0, 0.0)), Setpoint((0.0, 0.0, 0.0)), 16.0))
        got.append((t, seg.sample(t, pose)))
    t_e = sup.events[0].t
    assert t_e == pytest.approx(1.0) and TAKEOVER in [e.kind for e in sup.events]
    for t, sp in got:
        if t < t_e - 1e-9:
            assert sp.position == start.position and sp.velocity == (0.0, 0.0, 0.0)  # hover at the start
        else:
            assert sp.position == pytest.approx(ref.sample(t - t_e, pose).position)  # the mission, never restarted
    assert not seg.done(5.99, pose)


@pytest.mark.parametrize("kw, words", [
    ({"handback_error_m": 0.3, "takeover_error_m": 0.2}, "must be below takeover_error_m"),
    ({"engage_at_s": 3.0, "engage_by_s": 2.0}, "engage_by_s"),
    ({"handback_speed_m_s": 0.0}, "handback_speed_m_s"),
    ({"reaction_s": -0.1}, "reaction_s"),
    ({"geofence_min": (0, 0, 0)}, "give both geofence_min and geofence_max"),
    ({"geofence_min": (0, 0, 0), "geofence_max": (1, -1, 1)}, "with min < max"),
])
def test_bad_configs_are_refused(kw, words):
    with pytest.raises(ValueError, match=words):
        SupervisorConfig(**kw)


def test_the_sticks_are_the_wrapped_humans():
    h = StillHuman()
    sup = Supervisor(h)
    sup.reset(np.random.default_rng(0))
    view = HumanView(0.0, Pose((0.0, 1.0, 0.0)), None, 16.0)
    assert sup.sticks(0.0, view) == Sticks(throttle=-0.2) and math.isfinite(sup.tilt_deg)
