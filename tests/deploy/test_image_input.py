"""The image input of a cnn policy on board (deploy.runtime, deploy.guard, deploy.contract):
frames of another size are resized as the training frames were (cv2.INTER_AREA), a stale or
frozen camera is an ImageInputError, and under the guard that is a breach: the PID flies on
that very tick, with the reason in the event."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from deploy.contract import ContractError, ImageSpec, PolicyContract
from deploy.guard import GuardedController, Rung
from deploy.runtime import ImageInputError, OnnxPolicy
from deploy.watchdog import InferenceTiming
from pilot.highlevel.control import CascadePid
from pilot.highlevel.shared import Pose, Setpoint, Sticks, high_level_state
from train import synthetic_models as syn

POSE = Pose((0.0, 1.0, 0.0))
SP = Setpoint((0.0, 1.0, 0.0))


@pytest.fixture(scope="module")
def cnn_48x64(tmp_path_factory):
    c = syn.contract_for("cnn", image=ImageSpec(height=48, width=64))
    p = tmp_path_factory.mktemp("img") / "cnn.onnx"
    syn.cnn_model(p, contract=c)
    return p


def test_a_camera_frame_of_another_size_is_resized_like_the_training_frames(cnn_48x64):
    import cv2

    state = high_level_state()
    pol = OnnxPolicy(cnn_48x64, state=state)
    frame = np.random.default_rng(0).integers(0, 256, (96, 128, 3), dtype=np.uint8)
    state.write("image", frame, t=0.0)
    pol.infer(POSE, SP, 0.01)
    want = cv2.resize(frame, (64, 48), interpolation=cv2.INTER_AREA)  # what train.convert does
    np.testing.assert_allclose(pol._image_in[0], want.transpose(2, 0, 1) / 255.0, atol=1e-6)


def test_frozen_frames_are_an_image_error_after_max_frozen_s(cnn_48x64):
    state = high_level_state()
    pol = OnnxPolicy(cnn_48x64, state=state, max_frozen_s=0.3)
    frozen = np.full((48, 64, 3), 90, np.uint8)
    state.write("image", frozen, t=0.0)
    pol.infer(POSE, SP, 0.01)
    for k in range(1, 13):  # the camera keeps writing, the pixels never change
        t = k / 30.0
        state.write("image", frozen.copy(), t=t)
        state.write("pose", POSE, t=t)
        if t <= 0.3 + 1e-9:  # unchanged since t = 0 for up to 0.3 s: still trusted
            pol.infer(POSE, SP, 0.01)
    with pytest.raises(ImageInputError, match="have not changed") as e:
        pol.infer(POSE, SP, 0.01)
    assert e.value.kind == "frozen"
    moved = frozen.copy()
    moved[0, 0, 0] += 1  # a live camera: the next new frame differs
    state.write("image", moved, t=0.45)
    state.write("pose", POSE, t=0.45)
    pol.infer(POSE, SP, 0.01)


def _guarded(model, state, **kw):
    ctrl = GuardedController(OnnxPolicy(model, **kw), CascadePid(), state=state,
                             timing=InferenceTiming(clock="modelled"))  # fmt: skip
    ctrl.attach(state)
    ctrl.engage(Sticks(throttle=-0.2), POSE)
    return ctrl


@pytest.mark.parametrize("case", ["stale", "frozen", "missing"])
def test_a_blind_image_policy_is_a_breach_and_the_pid_flies(cnn_48x64, case):
    state = high_level_state()
    ctrl = _guarded(cnn_48x64, state, max_image_age_s=0.2, max_frozen_s=0.2)
    rng = np.random.default_rng(1)
    t = 0.0
    if case != "missing":
        for k in range(5):  # a live camera: the policy flies
            t = k / 30.0
            state.write("image", rng.integers(0, 256, (48, 64, 3), dtype=np.uint8), t=t)
            state.write("pose", POSE, t=t)
            ctrl.compute(POSE, SP, 0.01)
        assert ctrl.rung == Rung.POLICY
        still = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
        for k in range(5, 30):
            t = k / 30.0
            if case == "frozen":
                state.write("image", still, t=t)
            state.write("pose", POSE, t=t)
            sticks = ctrl.compute(POSE, SP, 0.01)
            if ctrl.rung != Rung.POLICY:
                break
    else:
        sticks = ctrl.compute(POSE, SP, 0.01)
    assert ctrl.rung == Rung.PID and isinstance(sticks, Sticks)  # the PID flew that very tick
    assert ctrl.events[-1].reason.startswith(f"breach: image {case}")
    if case != "missing":
        assert 0.2 < t < 0.2 + 5 / 30.0 + 0.1  # within a few frames of the limit


def test_image_spec_in_the_contract():
    c = syn.contract_for("cnn", image=ImageSpec(height=48, width=64, rate_hz=30.0))
    back = PolicyContract.from_json(c.to_json())
    assert back.image == c.image and back.image.channels == "RGB" and back.image.scale == pytest.approx(1 / 255)
    with pytest.raises(ContractError, match="channels must be 'RGB'"):
        ImageSpec(channels="BGR")
    with pytest.raises(ContractError, match="resize must be one of"):
        ImageSpec(resize="nearest")
    bad = c.to_json().replace('"width": 64', '"width": 64, "gamma": 2.2')
    with pytest.raises(ContractError, match="image must be an object with fields"):
        PolicyContract.from_json(bad)
    assert dataclasses.replace(c.image, height=96).height == 96


# --- the policy's own past commands (contract.command_history) ---


@pytest.fixture(scope="module")
def past_probe(tmp_path_factory):
    c = syn.contract_for("cnn", image=ImageSpec(height=8, width=8), command_history=3, command_period_s=0.5)
    p = tmp_path_factory.mktemp("past") / "probe.onnx"
    syn.past_command_probe_model(p, contract=c)
    return p


def _tick(pol_or_ctrl, state, k, dt=0.01):
    """Tick k: a new camera frame, the pose at x = k / 1000 m (the probe's throttle answer)."""
    t = k * dt
    pose = Pose((k / 1000.0, 1.0, 0.0))
    state.write("image", np.random.default_rng(k).integers(0, 256, (8, 8, 3), dtype=np.uint8), t=t)
    state.write("pose", pose, t=t)
    return pol_or_ctrl.infer(pose, SP, dt) if isinstance(pol_or_ctrl, OnnxPolicy) else pol_or_ctrl.compute(pose, SP, dt)


def test_past_commands_start_as_the_humans_sticks_then_are_the_policys_own_one_period_back(past_probe):
    state = high_level_state()
    pol = OnnxPolicy(past_probe, state=state)
    assert pol.contract.command_history == 3 and "past_action" in pol.info.inputs
    pol.engage(Sticks(throttle=0.3), POSE)
    seen = np.array([_tick(pol, state, k) for k in range(160)])  # 100 Hz ticks; tick k's throttle: k / 1000
    oldest, newest = seen[:, 0], seen[:, 1]
    # newest slot (0.5 s back): the human's throttle until the policy's first command is 0.5 s old
    assert np.allclose(newest[:50], 0.3) and np.allclose(newest[50:], (np.arange(50, 160) - 50) / 1000.0)
    # oldest slot (1.5 s back)
    assert np.allclose(oldest[:150], 0.3) and np.allclose(oldest[150:], (np.arange(150, 160) - 150) / 1000.0)
    # engage again: forgotten, the new human sticks are the seed
    pol.engage(Sticks(throttle=-0.4), POSE)
    assert _tick(pol, state, 200)[1] == pytest.approx(-0.4)


def test_the_runtime_and_training_pick_the_same_past_commands(past_probe):
    """Training's rows on the dataset's grid (train.trainer.past_command_rows, 50 fps, the
    human's first row standing for the seed) and the runtime's ring at 50 Hz ticks give the
    policy the commands of the same ticks."""
    from train.trainer import past_command_rows

    state = high_level_state()
    pol = OnnxPolicy(past_probe, state=state)
    pol.engage(Sticks(throttle=0.0), POSE)
    n = 120
    rows = past_command_rows(np.zeros(n, np.int64), np.arange(n), 3, 0.5 * 50)
    for k in range(n):
        _tick(pol, state, k, dt=0.02)
        got_ticks = np.rint(pol._past_in[0, :, 2] * 1000.0)  # the seed (throttle 0) reads as tick 0
        assert got_ticks.tolist() == rows[k].tolist(), k


def test_without_the_seed_the_tick_is_refused_and_under_the_guard_the_pid_flies(past_probe):
    from deploy.runtime import PolicyInputError

    state = high_level_state()
    pol = OnnxPolicy(past_probe, state=state)
    with pytest.raises(PolicyInputError, match="engage"):
        _tick(pol, state, 0)
    ctrl = _guarded(past_probe, state)  # engaged: seeded with the human's throttle -0.2
    _tick(ctrl, state, 1)
    assert ctrl.rung == Rung.POLICY and ctrl.last_policy_action[1] == pytest.approx(-0.2)  # the seed


def _with_contract(src, contract: PolicyContract, dst) -> None:
    """Copy the ONNX model src to dst with `contract` in its metadata instead of its own."""
    import onnx

    from deploy.contract import CONTRACT_KEY

    m = onnx.load(str(src))
    for p in m.metadata_props:
        if p.key == CONTRACT_KEY:
            p.value = contract.to_json()
    onnx.save(m, str(dst))


def _refused_without_the_input(tmp_path, without: PolicyContract, contract: PolicyContract, says: str,
                               state) -> OnnxPolicy:
    """A synthetic cnn built for `without` but carrying `contract` is refused (PolicyLoadError
    matching `says`); one built for `contract` loads: returned, reading `state`."""
    from deploy.runtime import PolicyLoadError

    syn.cnn_model(tmp_path / "m.onnx", contract=without)
    _with_contract(tmp_path / "m.onnx", contract, tmp_path / "bad.onnx")
    with pytest.raises(PolicyLoadError, match=says):
        OnnxPolicy(tmp_path / "bad.onnx")
    syn.cnn_model(tmp_path / "ok.onnx", contract=contract)
    return OnnxPolicy(tmp_path / "ok.onnx", state=state)


def test_command_history_in_the_contract_and_the_model(tmp_path):
    c = syn.contract_for("cnn", image=ImageSpec(height=8, width=8), command_history=2, command_period_s=0.25)
    back = PolicyContract.from_json(c.to_json())
    assert (back.command_history, back.command_period_s) == (2, 0.25)
    # without past commands the JSON is what builds before the field wrote (they read it)
    plain = syn.contract_for("mlp")
    assert "command" not in plain.to_json() and PolicyContract.from_json(plain.to_json()).command_history == 0
    with pytest.raises(ContractError, match="command_history must be an integer >= 0"):
        dataclasses.replace(c, command_history=-1)
    with pytest.raises(ContractError, match="command_period_s must be a positive"):
        dataclasses.replace(c, command_period_s=0.0)
    # a contract that asks for past commands on a graph without that input does not load;
    # the synthetic cnn with the input loads and flies
    state = high_level_state()
    pol = _refused_without_the_input(tmp_path, dataclasses.replace(c, command_history=0), c, "past_action", state)
    pol.engage(Sticks(), POSE)
    assert np.isfinite(_tick(pol, state, 0)).all()


# --- the attitude (contract.attitude_names): roll, pitch and their rates from the shared Pose ---


def test_the_attitude_is_fed_from_the_pose_in_the_states_history_frames(tmp_path):
    from deploy.contract import ATTITUDE_NAMES
    from deploy.runtime import PolicyInputError
    from pilot.highlevel.shared import Attitude

    c = syn.contract_for("cnn", image=ImageSpec(height=8, width=8), history=3, rate_hz=50.0,
                         attitude_names=ATTITUDE_NAMES)
    syn.attitude_probe_model(tmp_path / "probe.onnx", contract=c)
    state = high_level_state()
    pol = OnnxPolicy(tmp_path / "probe.onnx", state=state)
    assert pol.info.inputs["attitude"][1:] == [3, 4]
    for k in range(30):  # 100 Hz ticks, 50 Hz history: the oldest slot is 2 frames = 0.04 s back
        t = k * 0.01
        pose = Pose((k / 1000.0, 1.0, 0.0), attitude=Attitude(roll=k / 100.0, pitch=-k / 200.0, roll_rate=k / 50.0))
        state.write("image", np.random.default_rng(k).integers(0, 256, (8, 8, 3), dtype=np.uint8), t=t)
        state.write("pose", pose, t=t)
        roll, pitch, roll_rate, x_old = pol.infer(pose, SP, 0.01)
        j = max(k - 4, 0)  # the oldest slot's tick
        assert x_old == pytest.approx(j / 1000.0, abs=1e-6)  # the state's frame ...
        assert (roll, pitch, roll_rate) == pytest.approx((j / 100.0, -j / 200.0, j / 50.0), abs=1e-6)  # ... is its
    # a pose without its attitude (a source that gives no orientation) is an input error, and
    # under the guard a breach: the PID flies
    with pytest.raises(PolicyInputError, match="attitude"):
        pol.infer(POSE, SP, 0.01)
    ctrl = _guarded(tmp_path / "probe.onnx", state)
    state.write("pose", POSE, t=1.0)
    state.write("image", np.zeros((8, 8, 3), np.uint8), t=1.0)
    ctrl.compute(POSE, SP, 0.01)
    assert ctrl.rung == Rung.PID


def test_attitude_names_in_the_contract_and_the_model(tmp_path):
    from deploy.contract import ATTITUDE_NAMES, attitude_vector
    from pilot.highlevel.shared import Attitude

    c = syn.contract_for("cnn", image=ImageSpec(height=8, width=8), attitude_names=ATTITUDE_NAMES)
    assert PolicyContract.from_json(c.to_json()).attitude_names == ATTITUDE_NAMES
    # without it the JSON is what builds before the field wrote (they read it)
    plain = syn.contract_for("cnn", image=ImageSpec(height=8, width=8))
    assert "attitude" not in plain.to_json() and PolicyContract.from_json(plain.to_json()).attitude_names == ()
    with pytest.raises(ContractError, match="only an image policy reads the attitude"):
        syn.contract_for("mlp", attitude_names=ATTITUDE_NAMES)
    with pytest.raises(ContractError, match="attitude features"):  # another order than the drone's
        dataclasses.replace(c, attitude_names=ATTITUDE_NAMES[::-1]).check_compatible()
    np.testing.assert_allclose(attitude_vector(Pose((0.0, 1.0, 0.0), attitude=Attitude(0.1, -0.2, 0.3, -0.4))),
                               [0.1, -0.2, 0.3, -0.4], rtol=1e-6)
    # a contract that asks for the attitude on a graph without that input does not load;
    # the synthetic cnn with the input loads and flies
    state = high_level_state()
    pol = _refused_without_the_input(tmp_path, plain, c, "attitude", state)
    pose = Pose((0.0, 1.0, 0.0), attitude=Attitude())
    state.write("image", np.zeros((8, 8, 3), np.uint8), t=0.0)
    state.write("pose", pose, t=0.0)
    assert np.isfinite(pol.infer(pose, SP, 0.01)).all()
