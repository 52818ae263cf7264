"""DAgger labels (train.relabel.ExpertLabelTask) on the real sim stack: the expert's integrators
are its own, so a label says what the expert would fly in the state, not what flew."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pilot.highlevel.control import CascadePid
from pilot.midlevel.command_link import Authority

ROLL_BIAS = 0.05  # normalized stick: the biased policy's error, small enough never to saturate


class _BiasedPid(CascadePid):
    """A policy that is the PID expert plus a constant roll stick: it flies the hover, and its
    own integrators take up part of the drift the bias causes, as a trained policy's would."""

    def compute(self, pose, setpoint, dt):
        s = super().compute(pose, setpoint, dt)
        return replace(s, roll=s.roll + ROLL_BIAS)


class _Labels:
    """Where the label task writes (a Recorder's write): each label beside the sticks that flew
    and who flew them at that tick."""

    def __init__(self, stack):
        self.stack, self.rows = stack, []

    def write(self, topic: str, t: float, msg: dict) -> None:
        st = self.stack
        flown = st.control.last_sticks
        cyber = st.authority_source() == Authority.CYBER
        self.rows.append((t, cyber, msg["roll"], np.nan if flown is None else flown.roll))


@pytest.fixture(scope="module")
def biased_flight():
    from sim.stack import SimStack, StackConfig
    from train.relabel import ExpertLabelTask

    # the ideal human (sim.human.ExpertHuman) hovers, then hands over to the biased policy
    stack = SimStack(StackConfig(mission="hover", seed=3, engage_at_s=2.0, duration_s=9.0), controller=_BiasedPid())
    rec = _Labels(stack)
    task = ExpertLabelTask(stack, rec)
    try:
        stack.add_task(task)
        log = stack.run()
    finally:
        stack.close()
    return task, np.array(rec.rows, float), log


def test_a_biased_policys_frames_get_labels_that_take_the_bias_out(biased_flight):
    """The labels stay ROLL_BIAS below what the biased policy flew, the whole flight: the
    expert's integrators saw the same states as the policy's, so they differ by the bias only.
    (With the integrators re-seeded from the flown sticks every second, as before issue #16's
    fix, the bias was absorbed at each re-seed and the label kept only the expert's correction
    for the position error the bias had caused; it shrank as the policy's own integrators took
    that error up: label - flown -0.041 in the second from 3 s, -0.030 from 8 s.)"""
    task, rows, log = biased_flight
    assert not log.crashed and task.handovers == 1
    t, cyber, label, flown = rows.T
    policy = (cyber > 0.5) & (t > t[cyber > 0.5][0] + 0.1)  # after the hand-over's first ticks
    assert policy.sum() > 500  # > 5 s at 100 Hz
    d = label[policy] - flown[policy]
    assert np.median(d) == pytest.approx(-ROLL_BIAS, abs=0.1 * ROLL_BIAS)
    # every second of it, not only the first after the hand-over
    sec = np.floor(t[policy]).astype(int)
    for s in np.unique(sec):
        if (sec == s).sum() < 50:  # (the hand-over's and the flight's last, partial seconds)
            continue
        assert np.median(d[sec == s]) == pytest.approx(-ROLL_BIAS, abs=0.1 * ROLL_BIAS), s


def test_the_labels_before_the_hand_over_are_the_experts_own(biased_flight):
    """Before the hand-over the ideal human is the PID expert itself: the label is what flew
    (the same controller on the same pose), so seeding at the hand-over starts from the trim."""
    _, rows, _ = biased_flight
    t, cyber, label, flown = rows.T
    before = (cyber < 0.5) & (t > 0.5) & (t < t[cyber > 0.5][0]) & np.isfinite(flown)
    assert before.sum() > 100
    assert np.max(np.abs(label[before] - flown[before])) < 0.02
