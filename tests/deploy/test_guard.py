"""deploy.guard: the per-tick checks and the fallback ladder policy -> PID -> human, on real
ONNX models (onnxruntime) and the real CascadePid."""

from __future__ import annotations

import math

import numpy as np
import pytest

from deploy.cyber_pilot import CyberPilotConfig, PilotSelector, build_cyber_pilot
from deploy.guard import Guard, GuardConfig, GuardedController, Rung, TiltEstimator
from deploy.contract import action_is_finite
from deploy.runtime import OnnxPolicy, PolicyOutputError
from pilot.highlevel.control import CascadePid
from pilot.highlevel.shared import Pose, Setpoint, Sticks, high_level_state

HOVER = Pose((0.0, 1.0, 0.0))
SP = Setpoint((0.0, 1.0, 0.0))
HUMAN = Sticks(0.05, -0.02, -0.15, 0.0)
# where a policy must keep flying: a deadline a loaded shared machine cannot miss by accident
RELAXED = GuardConfig(deadline_s=0.25)


def check(guard: Guard, action, infer_s=1e-4, pose=HOVER, sp=SP, dt=0.01):
    return guard.check(np.asarray(action, np.float32), infer_s, pose, sp, dt)


# --- config ------------------------------------------------------------------------------


@pytest.mark.parametrize("kw, words", [
    ({"deadline_s": 0.0}, "deadline_s"),
    ({"stick_min": (-1, -1, 0.5, -1), "stick_max": (1, 1, 0.2, 1)}, "throttle range"),
    ({"rate_limit_per_s": (1, 1, 1)}, "needs 4 values"),
    ({"rate_limit_per_s": (1, 0, 1, 1)}, "rate_limit_per_s[pitch]"),
    ({"max_position_error_m": math.nan}, "max_position_error_m"),
    ({"geofence_min": (-1, 0, -1)}, "both geofence_min and geofence_max"),
    ({"geofence_min": (1, 0, -1), "geofence_max": (-1, 3, 1)}, "min < max"),
    ({"max_saturated_ticks": -1}, "max_saturated_ticks"),
])
def test_bad_config_names_the_field(kw, words):
    with pytest.raises(ValueError) as e:
        GuardConfig(**kw)
    assert words in str(e.value)


# --- Guard checks ------------------------------------------------------------------------


@pytest.mark.parametrize("action", [[math.nan, 0, 0, 0], [0, math.inf, 0, 0], [0, 0, -math.inf, 0]])
def test_non_finite_output_is_a_breach(action):
    sticks, reason = check(Guard(), action)
    assert sticks is None and "non-finite output" in reason


@pytest.mark.parametrize("i", range(4))
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_one_finiteness_check_for_the_guard_and_the_runtime(i, bad):
    """deploy.contract.action_is_finite: a non-finite value in any slot is a guard breach, and
    the runtime's plain compute refuses it, by the same function."""
    action = np.array([0.1, -0.1, 0.2, 0.0], np.float32)
    assert action_is_finite(action) and action_is_finite(action.tolist())
    action[i] = bad
    assert not action_is_finite(action)
    assert check(Guard(), action)[0] is None

    class Bad(OnnxPolicy):
        def __init__(self):  # no model: infer returns the bad action
            pass

        def infer(self, pose, setpoint, dt):
            return action

    with pytest.raises(PolicyOutputError, match="not finite"):
        Bad().compute(Pose((0.0, 1.0, 0.0)), Setpoint((0.0, 1.0, 0.0)), 0.01)


def test_guard_sticks_are_validated_sticks_with_the_rate_limited_values():
    g = Guard(GuardConfig(rate_limit_per_s=(1.0, 1.0, 1.0, 1.0)))
    g.start(Sticks(0.0, 0.0, -0.5, 0.0))
    sticks, reason = check(g, [0.5, -0.5, 1.0, 0.3], dt=0.1)
    assert reason == "" and type(sticks) is Sticks
    assert (sticks.roll, sticks.pitch, sticks.throttle, sticks.yaw) == pytest.approx((0.1, -0.1, -0.4, 0.1))


def test_deadline():
    g = Guard(GuardConfig(deadline_s=5e-3))
    assert check(g, [0, 0, -0.2, 0], infer_s=4.9e-3)[0] is not None
    sticks, reason = check(g, [0, 0, -0.2, 0], infer_s=5.1e-3)
    assert sticks is None and "5.10 ms > deadline 5.00 ms" in reason


def test_rate_limit_per_stick_per_second():
    g = Guard(GuardConfig(rate_limit_per_s=(8.0, 8.0, 4.0, 8.0)))
    g.start(Sticks(0.0, 0.0, -0.2, 0.0))
    s, _ = check(g, [0.3, -0.3, 0.8, 0.01], dt=0.01)
    assert s.roll == pytest.approx(0.08) and s.pitch == pytest.approx(-0.08)
    assert s.throttle == pytest.approx(-0.16) and s.yaw == pytest.approx(0.01)
    for _ in range(3):
        s, _ = check(g, [0.3, -0.3, 0.8, 0.01], dt=0.01)
    assert s.roll == pytest.approx(0.3) and s.throttle == pytest.approx(-0.04)


def test_clamps_and_saturation_count():
    cfg = GuardConfig(stick_min=(-0.5, -0.5, -1.0, -0.5), stick_max=(0.5, 0.5, 0.9, 0.5),
                      rate_limit_per_s=(1e3,) * 4, max_saturated_ticks=3)
    g = Guard(cfg)
    g.start(Sticks(0.0, 0.0, 0.0, 0.0))
    for _ in range(3):
        s, reason = check(g, [0.0, 0.0, 5.0, -2.0])
        assert reason == "" and s.throttle == pytest.approx(0.9) and s.yaw == pytest.approx(-0.5)
    s, reason = check(g, [0.0, 0.0, 5.0, -2.0])
    assert s is None and "saturated for 4 ticks" in reason
    # an in-range tick resets the count
    g2 = Guard(cfg)
    for k in range(10):
        s, reason = check(g2, [0.0, 0.0, 5.0 if k % 2 else 0.0, 0.0])
        assert reason == ""


def test_commanded_tilt():
    g = Guard(GuardConfig(max_command_tilt_deg=30.0, stick_max_angle_deg=35.0))
    assert check(g, [0.8, 0.0, 0, 0])[1] == ""  # 28 deg
    sticks, reason = check(g, [0.7, 0.7, 0, 0])  # 24.5 deg each way: 34 deg combined
    assert sticks is None and reason.startswith("commanded tilt 34.")
    # a huge raw roll is clamped to full stick (35 deg): a breach on the first tick
    assert "commanded tilt 35.0 deg" in check(Guard(), [1e6, 0, 0, 0])[1]


def test_tilt_estimator_from_pose_acceleration():
    est = TiltEstimator(tau_s=0.0)
    a = 9.81 * math.tan(math.radians(30.0))  # accelerating right at 30 deg of tilt
    for k in range(5):
        est.update((a * k * 0.01, 0.0, 0.0), 0.01)
    assert math.degrees(est.tilt_rad) == pytest.approx(30.0, abs=1e-6)
    est.reset()
    for k in range(5):  # climbing at 2 m/s^2, accelerating back at g: atan(9.81 / 11.81)
        est.update((0.0, 2.0 * k * 0.01, 9.81 * k * 0.01), 0.01)
    assert est.tilt_rad == pytest.approx(math.atan2(9.81, 11.81), abs=1e-6)


def test_envelope_tilt_position_error_geofence():
    g = Guard(GuardConfig(max_tilt_deg=40.0, tilt_filter_s=0.0, max_position_error_m=1.0,
                          geofence_min=(-2.0, 0.2, -2.0), geofence_max=(2.0, 3.0, 2.0)))
    assert check(g, [0, 0, -0.2, 0], pose=Pose((0.5, 1.0, 0.5)))[1] == ""
    assert "position error 1.22 m > 1 m" in check(g, [0, 0, -0.2, 0], pose=Pose((0.0, 1.0, 0.0)),
                                                   sp=Setpoint((0.7, 1.0, 1.0)))[1]
    r = check(g, [0, 0, -0.2, 0], pose=Pose((2.3, 1.0, 0.0)), sp=Setpoint((2.3, 1.0, 0.0)))[1]
    assert r == "geofence: x = 2.30 m outside [-2, 2] m (T265)"
    r = check(g, [0, 0, -0.2, 0], pose=Pose((0.0, 0.1, 0.0)), sp=Setpoint((0.0, 0.1, 0.0)))[1]
    assert r.startswith("geofence: y = 0.10 m")
    g.observe(Pose((0.0, 1.0, 0.0), (0.0, 0.0, 0.0)), 0.01)
    g.observe(Pose((0.0, 1.0, 0.0), (0.1, 0.0, 0.0)), 0.01)  # 10 m/s^2 sideways: 45.5 deg
    assert check(g, [0, 0, -0.2, 0])[1].startswith("tilt 45.")


# --- the ladder --------------------------------------------------------------------------


def _engaged(models, name, **kw) -> GuardedController:
    kw.setdefault("config", RELAXED if name == "pilot" else None)
    c = GuardedController(OnnxPolicy(models[name]), CascadePid(), **kw)
    c.engage(HUMAN, HOVER)
    return c


def test_policy_flies_from_the_humans_sticks(models):
    c = _engaged(models, "pilot")
    assert c.rung == Rung.POLICY
    s = c.compute(HOVER, Setpoint((1.0, 1.0, 0.0)), 0.01)
    # the policy wants roll 0.25; the rate limit (8/s) lets it move 0.08 from the human's 0.05
    assert s.roll == pytest.approx(HUMAN.roll + 0.08)
    assert c.ticks[Rung.POLICY] == 1 and [e.reason for e in c.events] == ["engage: policy selected"]


@pytest.mark.parametrize("name, reason", [("nan", "non-finite output"), ("inf", "non-finite output"),
                                          ("huge", "commanded tilt")])
def test_breach_hands_over_to_a_warm_pid_on_the_same_tick(models, name, reason):
    c = GuardedController(OnnxPolicy(models[name]), CascadePid())
    ref = CascadePid()  # the PID alone, on the same inputs: what the warm PID must output
    c.engage(HUMAN, HOVER)
    ref.engage(HUMAN, HOVER)
    rng = np.random.default_rng(0)
    for k in range(50):
        pose = Pose((0.01 * k, 1.0 + 0.002 * k, 0.0), tuple(rng.normal(0, 0.05, 3)), 0.01, 0.0)
        s = c.compute(pose, SP, 0.01)
        want = ref.compute(pose, SP, 0.01)
        assert s == want, k  # from the very first tick: the breach tick flies the PID
        assert all(math.isfinite(v) for v in (s.roll, s.pitch, s.throttle, s.yaw))
    assert c.rung == Rung.PID and reason in c.events[-1].reason and c.events[-1].from_ == "policy"
    assert c.ticks == {Rung.POLICY: 0, Rung.PID: 50, Rung.HUMAN: 0}
    # the rest of the engagement stays PID, re-engaging (channel 8 cycled) tries the policy again
    c.engage(HUMAN, HOVER)
    assert c.rung == Rung.POLICY


def test_one_bad_tick_then_pid_for_the_engagement(models):
    """A good policy that emits NaN on one tick (the real model's output overwritten: the
    fault is in the numbers the runtime returns) -> PID from that tick on."""
    pol = OnnxPolicy(models["pilot"])
    real_infer = pol.infer
    tick = {"n": 0}

    def infer(pose, sp, dt):
        a = real_infer(pose, sp, dt)
        tick["n"] += 1
        if tick["n"] == 10:
            a = a.copy()
            a[2] = np.nan
        return a

    pol.infer = infer
    c = GuardedController(pol, CascadePid(), RELAXED)
    c.engage(HUMAN, HOVER)
    rungs = []
    for _ in range(30):
        c.compute(HOVER, SP, 0.01)
        rungs.append(c.rung)
    assert rungs[:9] == [Rung.POLICY] * 9 and rungs[9:] == [Rung.PID] * 21
    assert tick["n"] == 10  # the policy is not asked again this engagement


def test_slow_model_misses_the_deadline(models):
    c = _engaged(models, "slow")
    s = c.compute(HOVER, SP, 0.01)
    assert c.rung == Rung.PID and "deadline 5.00 ms" in c.events[-1].reason and isinstance(s, Sticks)


def test_deadline_below_a_models_time(models):
    c = _engaged(models, "mlp", config=GuardConfig(deadline_s=1e-7))
    c.compute(HOVER, SP, 0.01)
    assert c.rung == Rung.PID and "deadline 0.00 ms" in c.events[-1].reason


def test_aux_selects_pid_or_policy(models):
    state = high_level_state()
    cfg = CyberPilotConfig(aux_channel=9)
    aux = [1500.0] * 16

    def set_aux(us):
        aux[8] = us
        state.write("aux_us", tuple(aux), t=0.0)

    c = GuardedController(OnnxPolicy(models["pilot"]), CascadePid(), RELAXED, state=state,
                          selector=PilotSelector(state, cfg))
    set_aux(1000.0)
    c.engage(HUMAN, HOVER)
    assert c.rung == Rung.PID and c.events[-1].reason == "engage: PID selected"
    set_aux(2000.0)
    c.compute(HOVER, SP, 0.01)
    assert c.rung == Rung.POLICY and c.events[-1].reason == "aux: policy selected"
    set_aux(1000.0)
    c.compute(HOVER, SP, 0.01)
    assert c.rung == Rung.PID and c.events[-1].reason == "aux: PID selected"
    # no aux known yet: the config decides
    assert PilotSelector(high_level_state(), CyberPilotConfig(aux_unknown="pid")).wants_policy() is False
    assert PilotSelector(high_level_state(), CyberPilotConfig()).wants_policy() is True


def test_after_a_breach_aux_cannot_bring_the_policy_back(models):
    state = high_level_state()
    state.write("aux_us", (1500.0,) * 8 + (2000.0,) + (1500.0,) * 7, t=0.0)
    c = GuardedController(OnnxPolicy(models["nan"]), CascadePid(), state=state,
                          selector=PilotSelector(state, CyberPilotConfig()))
    c.engage(HUMAN, HOVER)
    for _ in range(5):
        c.compute(HOVER, SP, 0.01)
    assert c.rung == Rung.PID and c.policy_blocked.startswith("non-finite")


def test_shadow_flag_and_no_policy_fly_the_pid(models):
    c = GuardedController(OnnxPolicy(models["pilot"]), CascadePid(), shadow=True)
    c.engage(HUMAN, HOVER)
    assert c.rung == Rung.PID and "shadow mode" in c.events[-1].reason
    c = GuardedController(None, CascadePid())
    c.engage(HUMAN, HOVER)
    assert c.rung == Rung.PID and c.events[-1].reason == "engage: no policy loaded"


class FailingPid(CascadePid):
    """The real PID, made to fail from a given tick on (the PID rung's fault)."""

    def __init__(self, fail_at: int, how: str = "raise"):
        super().__init__()
        self.n, self.fail_at, self.how = 0, fail_at, how

    def compute(self, pose, setpoint, dt):
        self.n += 1
        if self.n >= self.fail_at:
            if self.how == "raise":
                raise ZeroDivisionError("integrator")
            return "not sticks"
        return super().compute(pose, setpoint, dt)


@pytest.mark.parametrize("how, words", [("raise", "ZeroDivisionError: integrator"), ("type", "not Sticks")])
def test_pid_watchdog_yields_to_the_human(models, how, words):
    state = high_level_state()
    state.write("human_sticks", HUMAN, t=0.0)
    c = GuardedController(OnnxPolicy(models["nan"]), FailingPid(fail_at=5, how=how), state=state)
    c.engage(HUMAN, HOVER)
    out = [c.compute(HOVER, SP, 0.01) for _ in range(8)]
    assert all(isinstance(s, Sticks) for s in out[:4]) and out[4:] == [None] * 4  # None = send nothing
    assert c.rung == Rung.HUMAN and words in c.events[-1].reason and c.events[-1].from_ == "pid"
    assert c.yielded_ticks == 4
    # commands went stale, the mid-level re-engaged on the mirror without a ch8 cycle: mirror the human
    c.disengaged("mid-level gave the human the sticks")
    c.engage(HUMAN, HOVER)
    assert c.rung == Rung.HUMAN and "without a channel 8 cycle" in c.events[-1].reason
    assert c.compute(HOVER, SP, 0.01) == HUMAN
    # the human cycles channel 8: a new engagement starts from the top of the ladder
    c.note_ch8_low()
    c.pid.fail_at = 10**9
    c.engage(HUMAN, HOVER)
    assert c.rung == Rung.POLICY


def test_events_go_to_the_callback_with_the_clock(models):
    got = []
    t = [12.5]
    c = GuardedController(OnnxPolicy(models["nan"]), CascadePid(), on_event=got.append, clock=lambda: t[0])
    c.engage(HUMAN, HOVER)
    t[0] = 12.51
    c.compute(HOVER, SP, 0.01)
    c.disengaged()
    assert [(e.t, e.from_, e.to) for e in got] == [(12.5, "human", "policy"), (12.51, "policy", "pid"),
                                                  (12.51, "pid", "human")]
    assert got == c.events and got[1].as_dict()["from"] == "policy"


@pytest.mark.parametrize("name, words", [("missing", "does not exist"), ("truncated", "not a loadable ONNX"),
                                         ("no_contract", "carries no contract")])
def test_build_never_raises_for_a_bad_model(models, name, words):
    cp = build_cyber_pilot(str(models[name]), CascadePid(), high_level_state())
    assert cp.policy is None and words in cp.error
    assert cp.events[0].to == "pid" and cp.events[0].reason.startswith("policy not loaded")
    cp.controller.engage(HUMAN, HOVER)
    assert cp.controller.rung == Rung.PID
    assert isinstance(cp.controller.compute(HOVER, SP, 0.01), Sticks)


def test_build_without_a_model_is_pid_only():
    cp = build_cyber_pilot(None, CascadePid(), high_level_state())
    assert cp.error is None and cp.policy is None and cp.events == []


def test_a_policy_input_error_is_a_breach(models):
    # a cnn policy without a camera image: PID from that tick
    state = high_level_state()
    c = GuardedController(OnnxPolicy(models["cnn"], state=state), CascadePid(), RELAXED, state=state)
    c.engage(HUMAN, HOVER)
    s = c.compute(HOVER, SP, 0.01)
    assert isinstance(s, Sticks) and c.rung == Rung.PID
    assert c.events[-1].reason == "breach: image missing: cnn policy: no camera image yet (shared variable 'image' never written)"


@pytest.mark.parametrize("model, shadow, want", [("pilot", False, "POLICY"), ("pilot", True, "SHADOW"), (None, False, "PID")])
def test_the_cyber_pilot_task_shares_which_pilot_commands(models, model, shadow, want):
    from pilot.midlevel.command_link import CyberPilotKind

    state = high_level_state()
    cp = build_cyber_pilot(None if model is None else str(models[model]), CascadePid(), state,
                           CyberPilotConfig(aux_channel=None, shadow=shadow, guard=RELAXED))
    cp.controller.engage(HUMAN, HOVER)
    state.write("pose", HOVER, 0.0)
    for task in cp.tasks:
        task.step(0.0)
    assert state.value("pilot_kind") == int(CyberPilotKind[want])
    cp.controller.close()
