"""DAgger labels (train.relabel.ExpertLabelTask) on the real sim stack: the expert's integrators
are its own, so a label says what the expert would fly in the state, not what flew; and none
but "own" winds up on a policy's steady error."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pilot.highlevel.control import CascadeConfig, CascadePid
from pilot.midlevel.command_link import Authority

ROLL_BIAS = 0.05  # normalized stick: the biased policy's error, small enough never to saturate
THROTTLE_BIAS = -0.03  # normalized stick: the lagging policy's (it settles 1.5 cm low)
STICKS = ("roll", "pitch", "throttle", "yaw")


class _BiasedPid(CascadePid):
    """A policy that is the PID expert plus a constant roll stick: it flies the hover, and its
    own integrators take up part of the drift the bias causes, as a trained policy's would."""

    def compute(self, pose, setpoint, dt):
        s = super().compute(pose, setpoint, dt)
        return replace(s, roll=s.roll + ROLL_BIAS)


class _LaggingPd(CascadePid):
    """A policy without integral action (the expert's P and D terms, its integrators held at
    the hand-over's seed) and a throttle stick THROTTLE_BIAS low: it hovers with a steady
    altitude error it never removes, as a cloned policy's small steady lags."""

    def __init__(self):
        c = CascadeConfig()
        super().__init__(replace(c, velocity_horizontal=replace(c.velocity_horizontal, ki=0.0),
                                 velocity_vertical=replace(c.velocity_vertical, ki=0.0)))

    def compute(self, pose, setpoint, dt):
        s = super().compute(pose, setpoint, dt)
        return replace(s, throttle=s.throttle + THROTTLE_BIAS)


class _Labels:
    """Where the label task writes (a Recorder's write): each label beside the sticks that flew
    and who flew them at that tick: rows of (t, cyber, label roll..yaw, flown roll..yaw)."""

    def __init__(self, stack):
        self.stack, self.rows = stack, []

    def write(self, topic: str, t: float, msg: dict) -> None:
        st = self.stack
        flown = st.control.last_sticks
        cyber = st.authority_source() == Authority.CYBER
        f = [np.nan] * 4 if flown is None else [getattr(flown, k) for k in STICKS]
        self.rows.append((t, cyber, *(msg[k] for k in STICKS), *f))


def _fly(controller, mission: str = "hover", duration_s: float = 9.0, modes=None):
    """One flight (the ideal human, sim.human.ExpertHuman, hovers, then hands over to
    controller at 2 s), the labels of each ExpertLabelConfig.integrals beside it."""
    from sim.stack import SimStack, StackConfig
    from train.relabel import INTEGRALS, ExpertLabelConfig, ExpertLabelTask

    stack = SimStack(StackConfig(mission=mission, seed=3, engage_at_s=2.0, duration_s=duration_s),
                     controller=controller)
    out = {}
    try:
        for mode in modes or INTEGRALS:
            rec = _Labels(stack)
            out[mode] = (ExpertLabelTask(stack, rec, config=ExpertLabelConfig(integrals=mode)), rec)
            stack.add_task(out[mode][0])
        log = stack.run()
    finally:
        stack.close()
        for task, _ in out.values():
            task.close()
    return {mode: (task, np.array(rec.rows, float)) for mode, (task, rec) in out.items()}, log


@pytest.fixture(scope="module")
def biased_flight():
    return _fly(_BiasedPid())


@pytest.fixture(scope="module")
def lagging_flight():
    return _fly(_LaggingPd())


def _per_second(rows, stick: str = "roll"):
    """{whole second: median of label - flown `stick` on the policy's frames}."""
    i = STICKS.index(stick)
    t, cyber, label, flown = rows[:, 0], rows[:, 1], rows[:, 2 + i], rows[:, 6 + i]
    policy = (cyber > 0.5) & (t > t[cyber > 0.5][0] + 0.1)  # after the hand-over's first ticks
    assert policy.sum() > 500  # > 5 s at 100 Hz
    d, sec = label[policy] - flown[policy], np.floor(t[policy]).astype(int)
    whole = [s for s in np.unique(sec) if (sec == s).sum() >= 50]  # (not the partial first and last)
    assert len(whole) >= 6
    return {int(s): float(np.median(d[sec == s])) for s in whole}


@pytest.mark.parametrize("mode", ["own", "held", "leaky"])
def test_a_biased_policys_frames_get_labels_that_take_the_bias_out(biased_flight, mode):
    """Labels never re-seeded from what flew stay 0.8-1.4 ROLL_BIAS below what the biased policy
    flew, every second: "own" integrators saw the same states as the policy's, so the two
    differ by the bias (and the seeds: the human's mean sticks against the instant's); "held"
    ones do not take up the drift the policy's integrators do (the label is the trim plus the
    cascade's P and D terms), "leaky" ones take up little of it. (Re-seeded from the flown
    sticks every second, as before issue #16's fix, the bias was absorbed at each re-seed and
    the label kept only the correction for the position error the bias had caused; it shrank
    as the policy's own integrators took that error up: label - flown -0.041 in the second from
    3 s, -0.030 from 8 s.)"""
    runs, log = biased_flight
    assert not log.crashed
    task, rows = runs[mode]
    assert task.handovers == 1
    for s, v in _per_second(rows).items():
        assert -1.4 * ROLL_BIAS < v < -0.8 * ROLL_BIAS, (s, v)


def test_twin_labels_take_the_bias_out_until_the_policy_has(biased_flight):
    """"twin" integrators are the expert's on its own flight: in the first second the label is
    0.8-1.4 ROLL_BIAS below what flew; as the biased policy's own integrators take its bias up,
    the drone returns to a level hover at the setpoint, where the expert flies what the policy
    flies: the correction shrinks, never changing sign, every second."""
    runs, _ = biased_flight
    task, rows = runs["twin"]
    assert task.handovers == 1
    per_second = list(_per_second(rows).values())
    assert -1.4 * ROLL_BIAS < per_second[0] < -0.8 * ROLL_BIAS, per_second
    assert all(-1.4 * ROLL_BIAS < v < -0.5 * ROLL_BIAS for v in per_second), per_second
    assert per_second[-1] > per_second[0] + 0.1 * ROLL_BIAS, per_second


@pytest.mark.parametrize("mode", ["held", "leaky", "twin"])
def test_the_labels_do_not_wind_up_on_a_lagging_policy(lagging_flight, mode):
    """A policy without integral action, THROTTLE_BIAS low, hovers 1.5 cm below the setpoint for
    7 s: the label's throttle stays within |THROTTLE_BIAS| of the correction that removes the
    bias (label - flown = -THROTTLE_BIAS), every second; "twin"'s moves with the twin's own
    gust corrections (the expert would fly those too), "leaky"'s adds ki * leak_tau_s times the
    velocity error."""
    runs, log = lagging_flight
    assert not log.crashed
    for s, v in _per_second(runs[mode][1], "throttle").items():
        assert abs(v + THROTTLE_BIAS) < abs(THROTTLE_BIAS), (s, v)


def test_own_labels_wind_up_on_a_lagging_policy(lagging_flight):
    """The check above is the one "own" fails: open loop, its vertical integrator adds about
    0.04 stick/s of throttle (ki 1.0 stick per m/s s, 2.5 1/s on the 1.5 cm error) to the label
    while what flew stays put (issue #16's DAgger runs: the throttle label 0.2-0.5 stick above
    what the policy flew)."""
    runs, _ = lagging_flight
    per_second = list(_per_second(runs["own"][1], "throttle").values())
    assert per_second[-1] > 4 * abs(THROTTLE_BIAS) and per_second[-1] > per_second[0] + 0.1, per_second


def test_a_perfect_students_twin_labels_are_its_own_sticks():
    """The expert itself in the cyber pilot's seat (flying the T265's pose, the labels the true
    one): the "twin" labels are what it flew, within 0.01 stick on average per stick, after the
    hand-over: the label is the expert's action in the state, its memory included."""
    runs, log = _fly(CascadePid(), modes=("twin",))
    assert not log.crashed
    rows = runs["twin"][1]
    t, cyber = rows[:, 0], rows[:, 1] > 0.5
    policy = cyber & (t > t[cyber][0] + 0.1)
    d = np.abs(rows[policy, 2:6] - rows[policy, 6:10]).mean(axis=0)
    assert policy.sum() > 500 and (d < 0.01).all(), dict(zip(STICKS, d))


def test_the_labels_before_the_hand_over_are_the_experts_own(biased_flight):
    """Before the hand-over the ideal human is the PID expert itself: the label is what flew
    (the same controller on the same pose)."""
    runs, _ = biased_flight
    for mode, (_, rows) in runs.items():
        t, cyber, label, flown = rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 6]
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
    with pytest.raises(TrainError, match="leak_tau_s must be > 0 s"):
        ExpertLabelConfig(leak_tau_s=0.0)
