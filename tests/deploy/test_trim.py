"""The integral trim travels in the contract and the drone flies what the sim evaluated."""

import pytest

from train import synthetic_models as synthetic
from deploy.contract import ContractError, PolicyContract
from deploy.cyber_pilot import build_cyber_pilot
from deploy.trim import DEFAULT_TRIM, IntegralTrim, trim_from_contract
from pilot.highlevel.control import CascadePid
from pilot.highlevel.shared import high_level_state


def test_contract_carries_the_trim_through_json():
    c = synthetic.contract_for("mlp", trim={"throttle_ki": 0.3, "throttle_limit": 0.5})
    back = PolicyContract.from_json(c.to_json())
    assert back.trim == {"throttle_ki": 0.3, "throttle_limit": 0.5}
    assert PolicyContract.from_json(synthetic.contract_for("mlp").to_json()).trim is None
    with pytest.raises(ContractError, match="trim must be an object"):
        synthetic.contract_for("mlp", trim=0.25)


def test_the_drone_wraps_the_policy_in_its_contracts_trim(tmp_path):
    with_trim, bare = tmp_path / "trim.onnx", tmp_path / "bare.onnx"
    synthetic.linear_pilot_model(with_trim, contract=synthetic.contract_for("mlp", trim=dict(DEFAULT_TRIM, throttle_ki=0.4)))
    synthetic.linear_pilot_model(bare)
    cp = build_cyber_pilot(str(with_trim), CascadePid(), high_level_state())
    assert cp.error is None and isinstance(cp.policy, IntegralTrim) and cp.policy.throttle_ki == 0.4
    cp = build_cyber_pilot(str(bare), CascadePid(), high_level_state())
    assert cp.error is None and not isinstance(cp.policy, IntegralTrim)
    assert [type(t).__name__ for t in cp.tasks] == ["CyberPilotTask"]  # nothing else runs beside a bare policy


def test_the_trims_seed_window_travels_in_the_contract(tmp_path):
    """seed_window_s from the contract; 0 s (the instant's throttle): no task watches the human."""
    from deploy.trim import HumanThrottleTask

    for window_s, watched in ((1.0, True), (0.5, True), (0.0, False)):
        path = tmp_path / f"w{window_s}.onnx"
        synthetic.linear_pilot_model(path, contract=synthetic.contract_for("mlp", trim=dict(DEFAULT_TRIM, seed_window_s=window_s)))
        cp = build_cyber_pilot(str(path), CascadePid(), high_level_state())
        assert cp.error is None and cp.policy.seed_window_s == window_s
        assert any(isinstance(t, HumanThrottleTask) and t.trim is cp.policy for t in cp.tasks) == watched


def test_a_contract_with_unknown_trim_gains_never_flies(tmp_path):
    path = tmp_path / "odd.onnx"
    synthetic.linear_pilot_model(path, contract=synthetic.contract_for("mlp", trim={"throttle_kd": 1.0}))
    cp = build_cyber_pilot(str(path), CascadePid(), high_level_state())
    assert cp.policy is None and "unknown fields ['throttle_kd']" in cp.error  # the PID flies
    with pytest.raises(ContractError):
        trim_from_contract(object(), {"nope": 1})


class _Fixed:
    """An inner controller flying fixed sticks (the trim's seed is then the only throttle change)."""

    def __init__(self, throttle: float):
        self.throttle = throttle

    def reset(self, pose=None):
        pass

    def engage(self, human_sticks, pose=None):
        pass

    def compute(self, pose, setpoint, dt):
        from pilot.highlevel.shared import Sticks

        return Sticks(throttle=self.throttle)


def _first_throttle(trim, human_throttle: float) -> float:
    """The first throttle after an engage from a human holding human_throttle, in hover at the setpoint."""
    from pilot.highlevel.shared import Pose, Setpoint, Sticks

    trim.engage(Sticks(throttle=human_throttle), Pose((0.0, 1.0, 0.0)))
    return trim.compute(Pose((0.0, 1.0, 0.0)), Setpoint((0.0, 1.0, 0.0)), 0.01).throttle


def test_the_trim_seeds_from_the_humans_mean_throttle_over_the_window():
    """A pilot's throttle oscillating 0.1 stick around a hover of -0.2 with a 1 s period: the
    engage comes at a peak (-0.1), the first throttle is the mean over the last second (-0.2),
    not the peak; with no throttle observed, or a 0 s window, it is the peak, as before."""
    import numpy as np

    def fed(window_s: float) -> IntegralTrim:
        trim = IntegralTrim(_Fixed(-0.35), seed_window_s=window_s)
        for k in range(301):  # 3 s at 100 Hz, ending on the peak
            t = 0.01 * k
            trim.observe_human(t, -0.2 + 0.1 * np.cos(2 * np.pi * (t - 3.0)))
        return trim

    assert _first_throttle(fed(1.0), -0.1) == pytest.approx(-0.2, abs=2e-3)
    assert _first_throttle(fed(0.0), -0.1) == pytest.approx(-0.1, abs=1e-9)
    assert _first_throttle(IntegralTrim(_Fixed(-0.35)), -0.1) == pytest.approx(-0.1, abs=1e-9)
    trim = fed(1.0)
    _first_throttle(trim, -0.1)
    assert _first_throttle(trim, -0.12) == pytest.approx(-0.12, abs=1e-9)  # an engage empties the window
    trim.observe_human(0.5, 0.3)  # time went back (another flight): only the new sample counts
    assert _first_throttle(trim, -0.1) == pytest.approx(0.3 if 0.3 - (-0.35) <= 0.4 else -0.35 + 0.4)
    with pytest.raises(ValueError, match="seed_window_s must be >= 0 s"):
        IntegralTrim(_Fixed(0.0), seed_window_s=-1.0)


def test_the_human_throttle_task_observes_only_while_the_human_flies():
    from deploy.trim import HumanThrottleTask
    from pilot.highlevel.shared import Sticks

    state = high_level_state(threaded=False)
    trim = IntegralTrim(_Fixed(-0.35))
    task = HumanThrottleTask(state, trim)
    state.write("engaged", False, 0.0)
    for k in range(50):  # 0.5 s of the human at -0.25, each sample seen twice: counted once
        state.write("human_sticks", Sticks(throttle=-0.25 if k % 2 else -0.15), 0.01 * k)
        task.step(0.01 * k)
        task.step(0.01 * k + 0.005)
    state.write("engaged", True, 0.5)
    for k in range(50, 100):  # while the cyber pilot flies, the transmitter's throttle is not the trim
        state.write("human_sticks", Sticks(throttle=0.9), 0.01 * k)
        task.step(0.01 * k)
    assert trim.human_throttle_seed(Sticks(throttle=0.0)) == pytest.approx(-0.2)


def test_the_drone_seeds_the_trim_from_the_humans_mean_throttle(tmp_path):
    """On the sim stack, through build_cyber_pilot: the synthetic pilot hovers and hands over
    to a trimmed policy; the first throttle the policy asks for (its action with the trim, before
    the guard's rate limit from the human's sticks) is the mean of the human's throttle over the
    last second (the bumpless seed), not the throttle at that instant."""
    import numpy as np

    from deploy.cyber_pilot import CyberPilotConfig
    from deploy.trim import HumanThrottleTask
    from deploy.watchdog import InferenceTiming
    from sim.human import SyntheticHuman
    from sim.stack import SimStack, StackConfig

    path = tmp_path / "trim.onnx"
    synthetic.linear_pilot_model(path, contract=synthetic.contract_for("mlp", trim=dict(DEFAULT_TRIM)))
    state = high_level_state(threaded=False)
    # the policy flies whenever loaded (no aux switch), on the sim clock's modelled latency
    cfg = CyberPilotConfig(aux_channel=None, inference=InferenceTiming(clock="modelled"))
    cp = build_cyber_pilot(str(path), CascadePid(), state, cfg)
    assert cp.error is None and any(isinstance(t, HumanThrottleTask) for t in cp.tasks)
    rows = []

    class _Tap:
        name, rate_hz = "tap", 100.0

        def step(self, now):
            s = state.snapshot("engaged", "human_sticks", "sticks")
            if s["human_sticks"] is not None and s["sticks"] is not None:
                rows.append((bool(s["engaged"] and s["engaged"].value), stack.control.engaged, s["human_sticks"].t,
                             s["human_sticks"].value.throttle, float(cp.controller.last_policy_action[2])))

    stack = SimStack(StackConfig(mission="hover", seed=4, engage_at_s=3.0, duration_s=3.5),
                     controller=cp.controller, human=SyntheticHuman(0.5), state=state)
    try:
        for t in [*cp.tasks, _Tap()]:
            stack.add_task(t)
        stack.run()
    finally:
        stack.close()
    # the mid-level's "engaged" (the task observes the human until it reads it true), then
    # the control task's engage at its next tick: its first sticks are the policy's
    k = int(np.argmax([r[0] for r in rows]))
    human = {r[2]: r[3] for r in rows[:k]}  # the human's samples, by stamp, while the human flew
    t_last = max(human)
    window = [v for t, v in human.items() if t >= t_last - DEFAULT_TRIM["seed_window_s"]]
    assert len(window) >= 90  # about 1 s at 100 Hz
    first = next(r[4] for r in rows if r[1])
    assert first == pytest.approx(np.mean(window), abs=1e-6)  # (float32 action)
    assert abs(first - human[t_last]) > 0.01  # the instant's throttle was another (the pilot oscillates)


def test_with_the_policy_in_shadow_the_seed_is_the_offset_of_the_means():
    """Over the last second the human hovered at -0.2 (oscillating) and the policy, in shadow,
    asked for -0.3 on average: the trim starts at their difference, +0.1, so the policy's first
    correction flies (-0.15 asked -> -0.05), where the bumpless seed would cancel it into a
    bias (first throttle -0.2, the human's mean). Clamped to throttle_limit; with the human's
    window alone, or a 0 s window, bumpless as before."""
    import numpy as np

    def fed(window_s: float = 1.0, own: float | None = -0.3, limit: float = 0.4) -> IntegralTrim:
        trim = IntegralTrim(_Fixed(-0.15), seed_window_s=window_s, throttle_limit=limit)
        for k in range(301):  # 3 s at 100 Hz
            t = 0.01 * k
            trim.observe_human(t, -0.2 + 0.1 * np.cos(2 * np.pi * (t - 3.0)))
            if own is not None:
                trim.observe_own(t, own + 0.05 * np.sin(2 * np.pi * t))
        return trim

    assert fed().offset_seed() == pytest.approx(0.1, abs=2e-3)
    assert _first_throttle(fed(), -0.1) == pytest.approx(-0.05, abs=3e-3)
    assert _first_throttle(fed(own=None), -0.1) == pytest.approx(-0.2, abs=2e-3)  # bumpless: the human's mean
    assert _first_throttle(fed(window_s=0.0), -0.1) == pytest.approx(-0.1, abs=1e-9)  # the instant's
    assert _first_throttle(fed(own=-0.9, limit=0.4), -0.1) == pytest.approx(-0.15 + 0.4, abs=1e-9)
    trim = fed()
    _first_throttle(trim, -0.1)
    assert trim.offset_seed() is None  # an engage empties both windows
    trim.observe_own(1.0, float("nan"))
    assert not trim._own  # a non-finite action is no sample


def test_the_human_throttle_task_observes_the_policys_shadow_throttle_only_while_the_human_flies():
    from deploy.trim import HumanThrottleTask
    from pilot.highlevel.shared import Pose, Setpoint, Sticks

    state = high_level_state(threaded=False)
    inner = _Fixed(-0.3)
    trim = IntegralTrim(inner)
    task = HumanThrottleTask(state, trim)
    here = Pose((0.0, 1.0, 0.0))
    state.write("engaged", False, 0.0)
    for k in range(50):  # 0.5 s: the shadow run computes once a tick, the task sees it once
        state.write("human_sticks", Sticks(throttle=-0.2), 0.01 * k)
        trim.compute(here, Setpoint((0.0, 1.0, 0.0)), 0.01)
        task.step(0.01 * k)
        task.step(0.01 * k + 0.005)  # no new shadow call: nothing more observed
    assert len(trim._own) == 50 and trim.offset_seed() == pytest.approx(0.1)
    state.write("engaged", True, 0.5)
    inner.throttle = 0.9
    for k in range(50, 60):  # the policy flies: its own throttle is no shadow sample
        trim.compute(here, Setpoint((0.0, 1.0, 0.0)), 0.01)
        task.step(0.01 * k)
    assert len(trim._own) == 50 and trim.offset_seed() == pytest.approx(0.1)


def test_the_drone_seeds_the_trim_from_the_offset_when_the_policy_ran_in_shadow(tmp_path):
    """On the sim stack, through build_cyber_pilot with shadow_when_not_flying (the policy runs
    in shadow while the human flies): at the hand-over the trim starts at the human's mean
    throttle minus the policy's over the last second, measured from the policy's own shadow
    actions, and the first throttle is not the bumpless one (the human's mean)."""
    import numpy as np

    from deploy.cyber_pilot import CyberPilotConfig
    from deploy.watchdog import InferenceTiming
    from sim.human import SyntheticHuman
    from sim.stack import SimStack, StackConfig

    path = tmp_path / "trim.onnx"
    synthetic.linear_pilot_model(path, contract=synthetic.contract_for("mlp", trim=dict(DEFAULT_TRIM)))
    state = high_level_state(threaded=False)
    cfg = CyberPilotConfig(aux_channel=None, inference=InferenceTiming(clock="modelled"), shadow_when_not_flying=True)
    shadow: list = []
    cp = build_cyber_pilot(str(path), CascadePid(), state, cfg, on_shadow=shadow.append)
    trim = cp.policy
    engages: list = []
    engage = trim.engage

    def watched_engage(human_sticks, pose=None):
        engages.append({"offset": trim.offset_seed(), "human": [v for _, v in trim._human],
                        "own": [v for _, v in trim._own], "shadow_n": len(shadow)})
        engage(human_sticks, pose)
        engages[-1]["trim"] = trim.throttle_trim

    trim.engage = watched_engage
    stack = SimStack(StackConfig(mission="hover", seed=4, engage_at_s=3.0, duration_s=3.5),
                     controller=cp.controller, human=SyntheticHuman(0.5), state=state)
    try:
        for t in cp.tasks:
            stack.add_task(t)
        stack.run()
    finally:
        stack.close()
    hand_over = next(e for e in engages if e["offset"] is not None)  # the shadow's own restarts come first
    assert len(hand_over["human"]) >= 90 and len(hand_over["own"]) >= 90  # about 1 s at 100 Hz each
    assert hand_over["shadow_n"] >= 250  # the policy ran in shadow from the first pose to the hand-over
    want = np.mean(hand_over["human"]) - np.mean(hand_over["own"])
    assert hand_over["trim"] == pytest.approx(want, abs=1e-9)
    assert abs(want - (np.mean(hand_over["human"]) - hand_over["own"][-1])) > 1e-4  # not the instant's bumpless seed
