"""Real-time SITL: the real `cyberpilot midlevel` process between the simulated receiver and
the simulated flight controller (pty pairs), the high level on real threads over UDP."""

import threading

import numpy as np
import pytest

from pilot.midlevel.command_link import Authority
from sim.sitl_stack import RealtimeStack
from sim.stack import StackConfig


@pytest.mark.realtime
def test_realtime_stack_engages_and_survives_a_dead_high_level():
    rt = RealtimeStack(StackConfig(mission="hover", engage_at_s=0.5))
    try:
        rt.start_midlevel()
        killer = threading.Timer(4.0, rt.kill_high_level)
        killer.start()
        rt.run(6.0)
        killer.join()
        log = rt.stack.log_task.flight_log([], False)
    finally:
        rt.close()
    # What matters on a loaded machine, not how fast (the benches time it): no crash, the
    # cyber pilot took over after engage and flew most of the time until the kill ...
    assert not log.crashed
    cyber = log.authority == int(Authority.CYBER)
    assert cyber[(log.t > 1.2) & (log.t < 3.9)].mean() > 0.5
    # ... and held the hover (the FC saw its sticks, not the human's only)
    err = np.linalg.norm(log.truth_position - log.setpoint_position, axis=1)[(log.t > 1.5) & (log.t < 3.9)]
    assert err.max() < 0.2
    # after the kill the mid-level's stale-command rule gave the human the sticks; the
    # (ideal) human flies on
    assert not cyber[log.t > 4.5].any()
    report = rt.scheduler.report()
    assert {t.name for t in report.tasks} >= {"pose", "planner", "control", "communication"}


def test_the_realtime_stack_shares_its_variables_under_the_rw_lock():
    """Its high level runs on real threads: unlike the lockstep stack's, its shared state locks."""
    from pilot.highlevel.shared import RWLock

    rt = RealtimeStack(StackConfig(mission="hover"))
    try:
        assert isinstance(rt.stack.state.lock, RWLock)
    finally:
        rt.close()
