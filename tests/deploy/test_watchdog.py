"""deploy.watchdog: a model that hangs or is late never stalls the control thread. The PID
flies on the tick the deadline passes, the late run is stopped (onnxruntime's terminate
flag), and in lockstep the deadline is checked against a modelled on-board latency, so a
flight does not depend on how loaded this machine is. Real ONNX models, real onnxruntime."""

from __future__ import annotations

import time

import pytest

from deploy.guard import GuardConfig, GuardedController, Rung
from deploy.runtime import OnnxPolicy
from deploy.watchdog import InferenceDeadline, InferenceTiming, PolicyWatchdog
from pilot.highlevel.control import CascadePid
from pilot.highlevel.shared import Pose, Setpoint, Sticks

HOVER = Pose((-0.5, 1.0, 0.0))  # x < 0: the sometimes-slow model is fast here
RIGHT = Pose((0.5, 1.0, 0.0))  # x > 0: ... and slow here (tens of ms)
SP = Setpoint((-0.5, 1.0, 0.0))
HUMAN = Sticks(0.0, 0.0, -0.15, 0.0)


def _wait_idle(watchdog: PolicyWatchdog, limit_s: float = 5.0) -> float:
    t0 = time.perf_counter()
    while watchdog.busy and time.perf_counter() - t0 < limit_s:
        time.sleep(0.005)
    return time.perf_counter() - t0


def test_a_hung_model_hands_over_to_the_pid_on_the_same_tick(models):
    c = GuardedController(OnnxPolicy(models["hung"]), CascadePid(), GuardConfig(deadline_s=0.02))
    c.engage(HUMAN, HOVER)
    assert c.rung == Rung.POLICY
    t0 = time.perf_counter()
    sticks = c.compute(HOVER, SP, 0.01)
    tick_s = time.perf_counter() - t0
    # the tick came back with the PID's sticks instead of waiting for a model that never returns
    assert isinstance(sticks, Sticks) and sticks == c.last_pid_sticks
    assert c.rung == Rung.PID and "deadline 20.00 ms" in c.events[-1].reason and "watchdog" in c.events[-1].reason
    assert tick_s < 1.0  # behaviour, not timing: a stalled tick would never come back at all
    # the endless Loop is terminated, and the policy stays out for the rest of the engagement
    assert _wait_idle(c.watchdog) < 5.0 and not c.watchdog.busy
    for _ in range(5):
        c.compute(HOVER, SP, 0.01)
    assert c.rung == Rung.PID and c.watchdog.timeouts == 1
    c.close()


def test_a_sometimes_slow_model_is_dropped_on_its_slow_tick_and_flies_again_after_a_ch8_cycle(models):
    # 10 ms: the fast branch (a constant) keeps it on a loaded 2-core machine, where 4 ms was
    # missed once; the slow branch (~1 GFLOP of MatMul, 20+ ms) never does
    c = GuardedController(OnnxPolicy(models["sometimes_slow"]), CascadePid(), GuardConfig(deadline_s=0.010))
    c.engage(HUMAN, HOVER)
    fast = [c.compute(HOVER, SP, 0.01) for _ in range(5)]
    assert c.rung == Rung.POLICY and all(isinstance(s, Sticks) for s in fast)
    s = c.compute(RIGHT, SP, 0.01)  # the slow branch
    assert c.rung == Rung.PID and isinstance(s, Sticks) and "deadline 10.00 ms" in c.events[-1].reason
    _wait_idle(c.watchdog)
    c.disengaged()
    c.note_ch8_low()
    c.engage(HUMAN, HOVER)  # the human cycled channel 8: a new engagement, fast again
    c.compute(HOVER, SP, 0.01)
    assert c.rung == Rung.POLICY
    c.close()


def test_no_new_engagement_while_a_late_run_is_still_going(models):
    pol = OnnxPolicy(models["hung"])
    c = GuardedController(pol, CascadePid(), GuardConfig(deadline_s=0.01))
    c.engage(HUMAN, HOVER)
    real_terminate = pol.terminate
    pol.terminate = lambda: None  # a run that ignores the stop (as a torch policy would)
    c.compute(HOVER, SP, 0.01)
    c.disengaged()
    c.note_ch8_low()
    c.engage(HUMAN, HOVER)
    assert c.rung == Rung.PID and "still running" in c.events[-1].reason
    real_terminate()
    assert _wait_idle(c.watchdog) < 5.0
    c.close()


def test_lockstep_checks_the_modelled_latency_not_this_machines_load(models):
    """The 20 ms slow branch on this CPU flies under the modelled 1 ms on-board latency: a
    lockstep result cannot depend on the host. A modelled latency above the deadline breaches
    on every machine alike."""
    modelled = InferenceTiming(clock="modelled", modelled_latency_s=1e-3)
    c = GuardedController(OnnxPolicy(models["sometimes_slow"]), CascadePid(), GuardConfig(deadline_s=0.004),
                          timing=modelled)
    c.engage(HUMAN, HOVER)
    for _ in range(3):
        c.compute(RIGHT, SP, 0.01)
    assert c.rung == Rung.POLICY
    c.close()
    late = InferenceTiming(clock="modelled", modelled_latency_s=6e-3)
    c = GuardedController(OnnxPolicy(models["pilot"]), CascadePid(), GuardConfig(deadline_s=0.005), timing=late)
    c.engage(HUMAN, HOVER)
    c.compute(HOVER, SP, 0.01)
    assert c.rung == Rung.PID and "6.00 ms > deadline 5.00 ms" in c.events[-1].reason
    c.close()


def test_lockstep_still_catches_a_model_that_truly_hangs(models):
    timing = InferenceTiming(clock="modelled", hang_after_s=0.05)
    w = PolicyWatchdog(OnnxPolicy(models["hung"]), 0.005, timing)
    with pytest.raises(InferenceDeadline, match="hang limit"):
        w.infer(HOVER, SP, 0.01)
    assert _wait_idle(w) < 5.0
    w.close()


def test_bad_timing_config_names_the_field():
    with pytest.raises(ValueError, match="clock"):
        InferenceTiming(clock="sundial")
    with pytest.raises(ValueError, match="modelled_latency_s"):
        InferenceTiming(modelled_latency_s=0.0)
