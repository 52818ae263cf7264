"""Faults of the learned pilot, flown in lockstep through the whole stack (SimStack).

In every case: no non-finite value reaches the encoder (every frame to the FC is finite and
in range), the PID takes over on the tick of the breach, and channel 8 low gives the human
the sticks from the next frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

from deploy.guard import Rung
from pilot.highlevel.control import CascadePid
from tests.deploy.flight import (assert_nothing_bad_reached_the_fc, assert_pid_within_one_tick,
                                 assert_takeback_on_the_next_frame, fly, guard, pilot_config)  # fmt: skip


def test_a_good_policy_flies_without_a_breach(models):
    f = fly(models["pilot"])
    assert f.cp.error is None
    assert f.reasons() == ["engage: policy selected", "ch8 low"]
    assert f.controller.ticks[Rung.POLICY] > 350 and f.controller.ticks[Rung.PID] == 0
    s = f.log.summary(skip_s=1.0)
    assert not f.log.crashed and s["max_error_3d_cm"] < 30.0
    assert_nothing_bad_reached_the_fc(f)
    assert_takeback_on_the_next_frame(f)


@pytest.mark.parametrize("name, reason", [("nan", "non-finite output"), ("inf", "non-finite output"),
                                          ("huge", "commanded tilt 35.0 deg"), ("slow", "deadline 5.00 ms")])
def test_bad_outputs_hand_over_to_the_pid(models, name, reason):
    # the on-board deadline (5 ms) for the slow model (a MatMul chain of ~20 ms)
    f = fly(models[name], config=pilot_config(guard=guard(deadline_s=5e-3)) if name == "slow" else None)
    ev = [e for e in f.cp.events if e.reason.startswith("breach")]
    assert len(ev) == 1 and reason in ev[0].reason
    t = assert_pid_within_one_tick(f)
    # the breach came on the first policy tick (the engage tick) and the PID flew on
    assert t == pytest.approx(f.cp.events[0].t)
    assert not f.log.crashed and f.log.summary(skip_s=1.0)["max_error_3d_cm"] < 15.0
    assert_nothing_bad_reached_the_fc(f)
    assert_takeback_on_the_next_frame(f)


def _nan_burst(start: int, n: int):
    """Overwrite the real model's output with NaN for ticks start..start+n-1 of inference."""

    def wrap(policy):
        real = policy.infer
        count = [0]

        def infer(pose, sp, dt):
            a = real(pose, sp, dt)
            count[0] += 1
            if start <= count[0] < start + n:
                a = np.full(4, np.nan, np.float32)
            return a

        policy.infer = infer
        policy.calls = count

    return wrap


@pytest.mark.parametrize("n", [1, 100])
def test_nan_for_1_and_100_ticks(models, n):
    f = fly(models["pilot"], wrap_policy=_nan_burst(150, n))
    t = assert_pid_within_one_tick(f)
    engage_t = f.cp.events[0].t
    assert t == pytest.approx(engage_t + 149 * 0.01, abs=1e-6)  # the 150th policy tick
    assert f.cp.policy.calls[0] == 150  # latched: not asked again this engagement
    assert_nothing_bad_reached_the_fc(f)
    assert_takeback_on_the_next_frame(f)
    assert not f.log.crashed


@pytest.mark.parametrize("n", [1, 100])
def test_nan_for_1_and_100_ticks_in_shadow(models, n):
    """In shadow mode the NaN ticks are recorded (would-be breaches) and never fly."""
    f = fly(models["pilot"], config=pilot_config(shadow=True), wrap_policy=_nan_burst(150, n))
    samples = f.cp.shadow.shadow
    bad = [s for s in samples if "non-finite" in s.breach]
    assert len(bad) == n and all(math.isnan(s.would_be[0]) for s in bad)
    assert all(s.breach == "" or "non-finite" in s.breach or "deadline" in s.breach for s in samples)
    assert f.controller.ticks[Rung.POLICY] == 0
    assert_nothing_bad_reached_the_fc(f)
    assert_takeback_on_the_next_frame(f)


def test_saturated_throttle_flies_out_of_the_envelope(models):
    # full throttle is inside the stick range: the envelope (distance to setpoint) catches it
    f = fly(models["full_throttle"], config=pilot_config(guard=guard(max_position_error_m=0.5)))
    assert any("breach: position error" in r for r in f.reasons())
    assert_pid_within_one_tick(f)
    i = f.log.t >= f.cp.events[1].t
    assert f.log.truth_position[i, 1].max() < 1.0 + 1.5  # climbed, caught well before 1.5 m above
    assert not f.log.crashed
    assert_nothing_bad_reached_the_fc(f)
    assert_takeback_on_the_next_frame(f)


def test_saturated_outputs_count_as_a_breach(models):
    # raw throttle 1e6 is clamped to full stick, then the saturation count trips
    from train import synthetic_models as syn

    p = models["nan"].parent / "sat_throttle.onnx"
    syn.constant_model([0.0, 0.0, 1e6, 0.0], p)
    f = fly(p, config=pilot_config(guard=guard(max_saturated_ticks=5)))
    assert any("output saturated for 6 ticks" in r for r in f.reasons())
    assert_pid_within_one_tick(f)
    assert_nothing_bad_reached_the_fc(f)
    assert_takeback_on_the_next_frame(f)


def test_geofence(models):
    from train import synthetic_models as syn

    p = models["nan"].parent / "drift_right.onnx"
    syn.constant_model([0.25, 0.0, -0.12, 0.0], p)  # ~9 deg of roll: drifts right
    # T265 origin: where the sensor started (the hover point), so y = 0 is the start height
    fence = guard(geofence_min=(-0.6, -1.0, -2.0), geofence_max=(0.6, 3.0, 2.0), max_position_error_m=5.0)
    f = fly(p, config=pilot_config(guard=fence), duration_s=7.0, takeback_at_s=6.0)
    assert any(r.startswith("breach: geofence: x = 0.6") for r in f.reasons())
    assert_pid_within_one_tick(f)
    # it was flying out at speed: the PID stops it within a metre of the fence and brings it back
    assert np.abs(f.log.truth_position[:, 0]).max() < 1.6
    assert np.linalg.norm(f.log.errors()[-1, :3]) < 0.2
    assert_nothing_bad_reached_the_fc(f)
    assert_takeback_on_the_next_frame(f)


def test_deadline_below_the_models_time(models):
    f = fly(models["pilot"], config=pilot_config(guard=guard(deadline_s=1e-7)))
    assert any("deadline 0.00 ms" in r for r in f.reasons())
    assert_pid_within_one_tick(f)
    assert_nothing_bad_reached_the_fc(f)
    assert_takeback_on_the_next_frame(f)


@pytest.mark.parametrize("name, words", [("missing", "does not exist"), ("truncated", "not a loadable ONNX"),
                                         ("no_contract", "carries no contract"), ("text", "not a loadable ONNX")])
def test_bad_model_files_fly_pid_only(models, name, words):
    f = fly(models[name])
    assert words in f.cp.error and f.cp.policy is None
    assert f.reasons()[:2] == [f"policy not loaded: {f.cp.error}", "engage: no policy loaded"]
    assert f.controller.ticks[Rung.PID] > 350 and not f.log.crashed
    assert_nothing_bad_reached_the_fc(f)
    assert_takeback_on_the_next_frame(f)


def test_wrong_contract_flies_pid_only(models, tmp_path):
    from train import synthetic_models as syn

    p = tmp_path / "taer.onnx"
    syn.mlp_model(p, syn.contract_for("mlp", channel_map="TAER"))
    f = fly(p)
    assert "channel map TAER" in f.cp.error
    assert f.controller.ticks[Rung.PID] > 350 and not f.log.crashed
    assert_nothing_bad_reached_the_fc(f)


def test_aux_low_flies_the_pid(models):
    f = fly(models["pilot"], policy_selected=False)
    assert f.reasons()[0] == "engage: PID selected" and f.controller.ticks[Rung.POLICY] == 0
    assert_takeback_on_the_next_frame(f)


class FailingPid(CascadePid):
    def __init__(self, fail_after_s: float):
        super().__init__()
        self.t, self.fail_after_s = 0.0, fail_after_s

    def compute(self, pose, setpoint, dt):
        self.t += dt
        if self.t > self.fail_after_s:
            raise FloatingPointError("PID diverged")
        return super().compute(pose, setpoint, dt)


def test_pid_fault_gives_the_human_the_sticks(models):
    # the policy breaches at once (NaN), the PID fails 1 s later: the control task sends
    # nothing, the mid-level's stale-command rule passes the human's frames
    f = fly(models["nan"], pid=FailingPid(fail_after_s=2.0), duration_s=6.0, takeback_at_s=5.0)
    ev = next(e for e in f.cp.events if e.reason.startswith("PID watchdog"))
    assert "FloatingPointError: PID diverged" in ev.reason and ev.to == "human"
    stale = [e for e in f.log.events if e.kind.value == "stale_command" and e.t >= ev.t]
    assert stale and stale[0].t - ev.t <= 0.1 + 0.02  # the mid-level's stale limit + one frame
    # from then on the control task stays silent (it does not even mirror the human) until
    # channel 8 is cycled: the FC gets the human's own frames, byte for byte, up to the takeback
    assert not any("without a channel 8 cycle" in r for r in f.reasons())
    after = [(t, rx, fc) for t, rx, fc in f.rx_fc if stale[0].t < t < 5.0]
    assert len(after) > 100 and all(fc.raw == rx.raw for t, rx, fc in after)
    assert f.stack.control.silent is False  # channel 8 went low at 5 s: the task may mirror again
    assert not f.log.crashed
    assert_nothing_bad_reached_the_fc(f)


def test_high_level_killed(models):
    # the whole high level stops at 3 s (pose, planner, control, communication, cyber pilot)
    f = fly(models["pilot"], kill_at_s=3.0, duration_s=6.0, takeback_at_s=5.0)
    stale = [e for e in f.log.events if e.kind.value == "stale_command"]
    assert stale and 3.0 < stale[0].t <= 3.0 + 0.1 + 0.02
    after = [(t, rx, fc) for t, rx, fc in f.rx_fc if t > stale[0].t]
    assert after and all(fc.raw == rx.raw for t, rx, fc in after)
    assert not f.log.crashed
    assert_nothing_bad_reached_the_fc(f)


def test_shadow_mode_records_the_policy_while_the_human_and_pid_fly(models):
    f = fly(models["pilot"], config=pilot_config(shadow=True))
    assert f.controller.ticks[Rung.POLICY] == 0 and "shadow mode" in f.reasons()[0]
    samples = f.cp.shadow.shadow
    flying = {s.flying for s in samples}
    assert flying == {"human", "pid"}
    ok = [s for s in samples if not s.breach]
    assert len(ok) > 500
    d = np.array([s.diff for s in ok])
    assert np.all(np.isfinite(d))
    # the PD policy and the PID expert agree roughly at hover; the throttle differs (no integrator)
    assert np.sqrt(np.mean(d[:, :2] ** 2)) < 0.1
    summ = f.cp.shadow.shadow_summary()
    # the inference times are measured (their bound lives in bench_policy, not in a timed test)
    infer_us = np.array([s.infer_s for s in samples]) * 1e6
    assert summ["ticks"] == len(samples) and np.all(infer_us[np.isfinite(infer_us)] > 0)
    assert summ["infer_p99_us"] == pytest.approx(np.percentile(infer_us[np.isfinite(infer_us)], 99))
    assert_takeback_on_the_next_frame(f)
