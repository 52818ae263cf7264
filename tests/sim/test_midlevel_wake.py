"""The mid-level in lockstep is woken, not polled (sim.lockstep.Wake, sim/native's run_events):
its step runs only at the poll instants where it has work, and the flights are the ones the
reference scheduler (tests/lockstep.py: every task at every one of its instants) flies, bit
for bit, deadlines included: the receiver-silence timeout fires with no byte arriving."""

import dataclasses
import math
import shlex
import shutil
from collections import deque

import numpy as np
import pytest

import sim.native as native
from pilot.midlevel.relay import MidLevel
from pilot.midlevel.switch import EventKind
from sim.lockstep import CompiledLockstep, Wake
from sim.receiver import ReceiverFault
from sim.stack import SimStack, StackConfig
from tests.lockstep import LockstepScheduler

HAVE_CC = native._compiler() is not None and shutil.which(shlex.split(native._compiler())[0]) is not None
needs_native = pytest.mark.skipif(not HAVE_CC or native.disabled_by_env(),
                                  reason="no native lockstep loop here (no C compiler, or CYBERPILOT_NATIVE=0)")


class WokenProbe:
    """A 1 kHz poller with a timed input queue, an inbox and a timer; logs each call."""

    name, rate_hz = "probe", 1000.0

    def __init__(self):
        self.timed, self.inbox, self.calls = deque(), [], []
        self.wake = Wake(timed=(self.timed,), inboxes=(self.inbox,), timer_s=[math.inf])

    def step(self, now):
        self.calls.append(now)
        while self.timed and self.timed[0][0] <= now:
            self.timed.popleft()
        self.inbox.clear()
        self.wake.timer_s[0] = math.inf


class Feeder:
    """At 100 Hz: at 0.02 s puts a chunk on the probe's queue that arrives at 0.0305 s; at
    0.05 s a datagram in its inbox (the probe, earlier in the order, sees it at the next poll);
    at 0.07 s sets its timer to 0.0900 s."""

    name, rate_hz = "feeder", 100.0

    def __init__(self, probe):
        self.probe = probe

    def step(self, now):
        if abs(now - 0.02) < 1e-9:
            self.probe.timed.append((0.0305, None, b"x"))
        if abs(now - 0.05) < 1e-9:
            self.probe.inbox.append(b"cmd")
        if abs(now - 0.07) < 1e-9:
            self.probe.wake.timer_s[0] = 0.09


@needs_native
def test_a_woken_task_runs_exactly_at_the_polls_where_it_has_work():
    probe = WokenProbe()
    runner = CompiledLockstep([probe, Feeder(probe)])
    assert runner._run_events is not None
    runner.run_until(0.2)
    # the first poll at or after the chunk's arrival, the poll after the datagram, the timer
    # (the probe starts with its timer at inf: no call at the first poll)
    assert [round(t, 6) for t in probe.calls] == [0.031, 0.051, 0.09]


def test_the_python_loop_polls_a_woken_task_at_every_instant():
    probe = WokenProbe()
    runner = CompiledLockstep([probe, Feeder(probe)])
    runner._run_events = None  # the Python loop (no compiler, CYBERPILOT_NATIVE=0)
    runner.run_until(0.01)
    assert len(probe.calls) == 11


def test_a_wake_timer_must_be_one_number_in_a_list():
    with pytest.raises(ValueError, match="one-element list"):
        Wake(timer_s=0.5)


def test_the_rx_timeout_is_never_due_before_check_rx_timeout_acts():
    """rx_timeout_after_s is at or before the first clock reading at which check_rx_timeout
    reports the silence, for awkward floats, and inf once reported or with no frame yet."""
    core = MidLevel()
    assert core.rx_timeout_after_s() == math.inf
    for last in (0.3, 0.7, 1.0 / 3.0, 12.345678, 1e4 + 0.1, 0.1 + 0.2):
        core.last_rx_t = last
        due = core.rx_timeout_after_s()
        ticks = np.arange(round(last * 1e6), round((last + 0.2) * 1e6)) * 1e-6  # 1 us grid
        first = next(t for t in ticks if t - last > core.rx_timeout_s)
        assert due <= first and first - due < 2e-6
    core.check_rx_timeout(core.last_rx_t + 1.0)
    assert core.switch.rx_lost and core.rx_timeout_after_s() == math.inf


def _faults(stack):
    rx = stack.sim.receiver
    rx.add_fault(ReceiverFault("unplugged", 2.0, 0.35))  # silence: only the timer can wake it
    rx.add_fault(ReceiverFault("link_loss", 3.0, 0.8))  # the receiver's failsafe frames
    rx.add_fault(ReceiverFault("unplugged", 4.5, 0.2))


class _LateTimer:
    """The mid-level core as the stack's mid-level task sees it, its receiver timer late_s late
    (a wrapper: the compiled core's methods cannot be replaced, pilot.compiled)."""

    def __init__(self, core, late_s: float):
        self._core, self._late_s = core, late_s

    def __getattr__(self, name):
        return getattr(self._core, name)

    def rx_timeout_after_s(self) -> float:
        return self._core.rx_timeout_after_s() + self._late_s


def _fly(reference: bool, timer_late_s: float = 0.0):
    """circle with the receiver unplugged twice and a link loss, the high level gone at 5 s:
    the log, the switch events, every mid-level record, the mid-level's counters."""
    records = []
    stack = SimStack(StackConfig(mission="circle", duration_s=6.0, engage_at_s=0.5), hook=records.append)
    if timer_late_s:  # a mid-level whose timer comes late: what the test must catch
        stack.midlevel_task.core = _LateTimer(stack.midlevel_task.core, timer_late_s)
    if reference:
        stack._runner = LockstepScheduler(stack.tasks)
    _faults(stack)
    stack.run(5.0)
    stack.link.connected = False  # no more commands: the switch's stale-command rule
    log = stack.run()
    calls = stack.midlevel.stats.frames_in, stack.midlevel_task._status_seq, stack.link.gate.stats
    stack.close()
    return log, records, calls, stack.midlevel_task.steps


@needs_native
def test_the_woken_mid_level_flies_the_polled_flight_bit_for_bit():
    log_w, rec_w, calls_w, steps_w = _fly(reference=False)
    log_p, rec_p, calls_p, steps_p = _fly(reference=True)
    assert steps_p > 6000 and steps_w < steps_p / 3  # polled at 1 kHz for 6 s; woken: frames and commands
    for f in dataclasses.fields(log_w):
        a, b = getattr(log_w, f.name), getattr(log_p, f.name)
        if isinstance(a, np.ndarray):
            assert a.shape == b.shape and np.array_equal(a, b, equal_nan=True), f.name
        else:
            assert a == b, f.name
    assert rec_w == rec_p and calls_w == calls_p
    kinds = [e.kind for e in log_w.events]
    for kind in (EventKind.RX_LOST, EventKind.RX_RESTORED, EventKind.FAILSAFE, EventKind.STALE_COMMAND):
        assert kind in kinds, kind
    # the silence is reported at the first 1 kHz poll more than rx_timeout_s after the last frame
    rx_times = [r.t for r in rec_w if getattr(r, "wire", None) == "rx"]
    for lost in (e for e in log_w.events if e.kind == EventKind.RX_LOST):
        last = max(t for t in rx_times if t < lost.t)
        k = math.floor(last * 1000) + 1
        while k * 1e-3 - last <= 0.1:
            k += 1
        assert lost.t == pytest.approx(k * 1e-3, abs=1e-9)


@needs_native
def test_a_late_timer_changes_the_flight():
    """The comparison above would catch a missed deadline: a timer 2 ms late moves RX_LOST."""
    log_late = _fly(reference=False, timer_late_s=0.002)[0]
    log_p = _fly(reference=True)[0]
    lost = [[e.t for e in log.events if e.kind == EventKind.RX_LOST] for log in (log_late, log_p)]
    assert lost[0] and lost[0] != lost[1]
