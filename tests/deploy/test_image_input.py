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
