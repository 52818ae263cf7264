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
    """One flight, the labels of both ExpertLabelConfig.integrals beside it."""
    from sim.stack import SimStack, StackConfig
    from train.relabel import INTEGRALS, ExpertLabelConfig, ExpertLabelTask

    # the ideal human (sim.human.ExpertHuman) hovers, then hands over to the biased policy
    stack = SimStack(StackConfig(mission="hover", seed=3, engage_at_s=2.0, duration_s=9.0), controller=_BiasedPid())
    out = {}
    try:
        for mode in INTEGRALS:
            rec = _Labels(stack)
            out[mode] = (ExpertLabelTask(stack, rec, config=ExpertLabelConfig(integrals=mode)), rec)
            stack.add_task(out[mode][0])
        log = stack.run()
    finally:
        stack.close()
    return {mode: (task, np.array(rec.rows, float)) for mode, (task, rec) in out.items()}, log


def _per_second(rows):
    """(label - flown roll on the policy's frames, the whole seconds of them)."""
    t, cyber, label, flown = rows.T
    policy = (cyber > 0.5) & (t > t[cyber > 0.5][0] + 0.1)  # after the hand-over's first ticks
    assert policy.sum() > 500  # > 5 s at 100 Hz
    d, sec = label[policy] - flown[policy], np.floor(t[policy]).astype(int)
    whole = [s for s in np.unique(sec) if (sec == s).sum() >= 50]  # (not the partial first and last)
    return d, {int(s): float(np.median(d[sec == s])) for s in whole}


def test_a_biased_policys_frames_get_labels_that_take_the_bias_out(biased_flight):
    """Labels never re-seeded from what flew stay 0.8-1.4 ROLL_BIAS below what the biased policy
    flew, every second: "own" integrators saw the same states as the policy's, so the two
    differ by the bias (and the seeds: the human's mean sticks against the instant's); "held"
    ones do not take up the drift the policy's integrators do (the label is the trim plus the
    cascade's P and D terms). (Re-seeded from the flown sticks every second, as before issue
    #16's fix, the bias was absorbed at each re-seed and the label kept only the correction for
    the position error the bias had caused; it shrank as the policy's own integrators took
    that error up: label - flown -0.041 in the second from 3 s, -0.030 from 8 s.)"""
    runs, log = biased_flight
    assert not log.crashed
    for mode, (task, rows) in runs.items():
        assert task.handovers == 1, mode
        d, per_second = _per_second(rows)
        assert len(per_second) >= 6, mode
        for s, v in per_second.items():
            assert -1.4 * ROLL_BIAS < v < -0.8 * ROLL_BIAS, (mode, s, v)


def test_the_labels_before_the_hand_over_are_the_experts_own(biased_flight):
    """Before the hand-over the ideal human is the PID expert itself: the label is what flew
    (the same controller on the same pose)."""
    runs, _ = biased_flight
    for mode, (_, rows) in runs.items():
        t, cyber, label, flown = rows.T
        before = (cyber < 0.5) & (t > 0.5) & (t < t[cyber > 0.5][0]) & np.isfinite(flown)
        assert before.sum() > 100
        assert np.max(np.abs(label[before] - flown[before])) < 0.02, mode


def test_the_label_config_says_what_was_wrong():
    from train.errors import TrainError
    from train.relabel import ExpertLabelConfig

    with pytest.raises(TrainError, match="integrals must be one of"):
        ExpertLabelConfig(integrals="reseeded")
    with pytest.raises(TrainError, match="trim_tau_s must be > 0 s"):
        ExpertLabelConfig(trim_tau_s=0.0)
