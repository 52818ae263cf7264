"""shadow_when_not_flying (deploy.cyber_pilot): the policy flies when engaged and selected, and
runs in shadow whenever it does not fly, so every control tick has its would-be sticks; what it
computes in shadow never reaches anything that flies."""

from __future__ import annotations

import math

import numpy as np

from deploy.guard import Rung
from pilot.midlevel.relay import FrameRecord
from tests.deploy.flight import assert_nothing_bad_reached_the_fc, fly, pilot_config


def _fc_bytes(f) -> list[bytes]:
    return [r.raw for r in f.records if isinstance(r, FrameRecord) and r.wire == "fc"]


def test_the_shadow_run_changes_nothing_that_flies(models):
    plain = fly(models["pilot"], seed=3)
    shadow = fly(models["pilot"], seed=3, config=pilot_config(shadow_when_not_flying=True))
    assert _fc_bytes(plain) == _fc_bytes(shadow)  # every frame to the FC, byte for byte
    for name in ("truth_position", "sticks_fc", "authority"):
        assert np.array_equal(getattr(plain.log, name), getattr(shadow.log, name), equal_nan=True), name
    assert not plain.cp.shadow  # no samples without the option
    assert len(shadow.cp.shadow.shadow) > 400


def test_every_tick_has_the_policys_would_be_sticks(models):
    f = fly(models["pilot"], config=pilot_config(shadow_when_not_flying=True))  # ch8 high 1 s .. 5 s
    samples = f.cp.shadow.shadow
    t = np.array([s.t for s in samples])
    assert np.all(np.diff(t) > 0) and np.max(np.diff(t)) < 0.0101  # one per control tick, none missed
    flown = [s for s in samples if s.flying == Rung.POLICY.value]
    human = [s for s in samples if s.flying == Rung.HUMAN.value]
    assert flown and human and len(flown) + len(human) == len(samples)
    assert min(s.t for s in flown) > 1.0 and max(s.t for s in flown) < 5.05  # while engaged only
    sent = {round(r[0], 6): r[3] for r in f.probe.rows}  # what the control task wrote, per tick
    for s in flown:  # what it flew: the control task's sticks that tick
        w = sent[round(s.t, 6)]
        assert s.would_be == s.actual == (w.roll, w.pitch, w.throttle, w.yaw) and s.diff == (0.0,) * 4
    after = [s for s in human if s.t > 5.1]
    assert len(after) > 50 and all(all(math.isfinite(x) for x in s.would_be) and s.breach == "" for s in after)
    # in shadow it is the policy's own answer, not a copy of what the human flew
    assert np.mean([abs(s.diff[0]) + abs(s.diff[1]) for s in after]) > 1e-4
    assert f.controller.ticks[Rung.POLICY] == len(flown)


def test_a_nan_policy_breaches_flies_the_pid_and_is_recorded_in_shadow(models):
    f = fly(models["nan"], config=pilot_config(shadow_when_not_flying=True))
    assert any(r.startswith("breach: non-finite") for r in f.reasons())
    samples = f.cp.shadow.shadow
    on_pid = [s for s in samples if s.flying == Rung.PID.value]
    assert on_pid and all("non-finite" in s.breach and math.isnan(s.would_be[0]) for s in on_pid)
    assert_nothing_bad_reached_the_fc(f)
