"""deploy.runtime: loading with contract checks, inputs, history, image, allocation."""

from __future__ import annotations

import json
import tracemalloc

import numpy as np
import pytest
from onnx import numpy_helper

from train import synthetic_models as syn
from deploy.contract import CONTRACT_KEY, PolicyContract
from deploy.runtime import OnnxPolicy, PolicyInputError, PolicyLoadError, load_session
from pilot.highlevel.control import Controller
from pilot.highlevel.shared import Pose, Setpoint, Sticks, high_level_state

POSE = Pose((0.1, 1.0, -0.2), (0.05, 0.0, -0.1), 0.1, 0.02)
SP = Setpoint((0.0, 1.2, 0.0), 0.0, (0.1, 0.0, 0.0), 0.0)


def mlp_reference(model_path, obs: np.ndarray) -> np.ndarray:
    """The synthetic MLP evaluated in numpy from the file's own weights."""
    import onnx

    m = onnx.load(str(model_path))
    w = {i.name: numpy_helper.to_array(i) for i in m.graph.initializer}
    x = obs.astype(np.float64)
    for node in m.graph.node:
        if node.op_type == "Sub":
            x = x - w[node.input[1]]
        elif node.op_type == "Div":
            x = x / w[node.input[1]]
        elif node.op_type == "Gemm":
            x = x @ w[node.input[1]] + w[node.input[2]]
        elif node.op_type == "Tanh":
            x = np.tanh(x)
    return x


def test_policy_is_a_controller_and_matches_numpy(models):
    pol = OnnxPolicy(models["mlp"])
    assert isinstance(pol, Controller)
    assert pol.contract.policy_type == "mlp" and pol.contract.history == 1
    pol.reset()
    a = pol.infer(POSE, SP, 0.01).copy()
    obs = np.array([*POSE.position, *POSE.velocity, POSE.yaw, POSE.yaw_rate,
                    *SP.position, SP.yaw, *SP.velocity, SP.yaw_rate])
    np.testing.assert_allclose(a, mlp_reference(models["mlp"], obs), atol=1e-5)
    s = pol.compute(POSE, SP, 0.01)
    assert isinstance(s, Sticks)
    np.testing.assert_allclose([s.roll, s.pitch, s.throttle, s.yaw], a, atol=1e-6)
    assert 0 < pol.last_infer_s < 0.05


def test_session_uses_one_thread_sequential(models):
    import onnxruntime as ort

    sess, info = load_session(models["mlp"])
    # the options onnxruntime actually holds
    so = sess.get_session_options()
    assert so.intra_op_num_threads == 1 and so.inter_op_num_threads == 1
    assert so.execution_mode == ort.ExecutionMode.ORT_SEQUENTIAL
    assert info.inputs == {"state": ["batch", 1, 8], "setpoint": ["batch", 1, 8]}


def test_linear_pilot_sticks_have_the_expected_signs(models):
    pol = OnnxPolicy(models["pilot"])
    here = Pose((0.0, 1.0, 0.0))
    # target to the right (+x): roll right; forward (-z): stick forward (pitch +); above: more throttle
    right = pol.compute(here, Setpoint((0.5, 1.0, 0.0)), 0.01)
    fwd = pol.compute(here, Setpoint((0.0, 1.0, -0.5)), 0.01)
    up = pol.compute(here, Setpoint((0.0, 1.5, 0.0)), 0.01)
    hold = pol.compute(here, Setpoint((0.0, 1.0, 0.0)), 0.01)
    assert right.roll > 0.1 and fwd.pitch > 0.1 and up.throttle > hold.throttle
    assert (hold.roll, hold.pitch, hold.yaw) == (0.0, 0.0, 0.0)
    assert hold.throttle == pytest.approx(syn.PILOT_GAINS["hover_throttle"], abs=1e-6)


@pytest.mark.parametrize("name, words", [
    ("missing", ["does not exist"]),
    ("empty", ["empty", "0 bytes"]),
    ("truncated", ["not a loadable ONNX model", "truncated"]),
    ("text", ["not a loadable ONNX model"]),
    ("no_contract", ["carries no contract", CONTRACT_KEY]),
])
def test_bad_files_are_clear_load_errors(models, name, words):
    with pytest.raises(PolicyLoadError) as e:
        OnnxPolicy(models[name])
    for w in words:
        assert w in str(e.value)
    assert str(models[name]) in str(e.value)


def test_directory_is_not_a_model(tmp_path):
    with pytest.raises(PolicyLoadError, match="is not a file"):
        OnnxPolicy(tmp_path)


def _contract_dict(**changes) -> str:
    d = json.loads(syn.contract_for("mlp").to_json())
    d.update(changes)
    return json.dumps(d)


@pytest.mark.parametrize("text, words", [
    ("{not json", ["not valid JSON"]),
    (_contract_dict(state_names=["y_m", "x_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "yaw_rad", "yaw_rate_rad_s"]),
     ["state features", "differ"]),
    (_contract_dict(channel_map="TAER"), ["channel map TAER", "AETR"]),
    (_contract_dict(version=99), ["version 99"]),
    (_contract_dict(policy_type="transformer"), ["policy_type"]),
    (_contract_dict(bogus=1), ["unknown fields"]),
])
def test_mismatched_contracts_are_load_errors(tmp_path, text, words):
    p = tmp_path / "m.onnx"
    syn.model_with_metadata(text, p)
    with pytest.raises(PolicyLoadError) as e:
        OnnxPolicy(p)
    for w in words:
        assert w in str(e.value)


def test_graph_must_match_its_contract(tmp_path):
    # contract says history 4, the graph takes 1 frame
    p = tmp_path / "hist.onnx"
    syn.model_with_metadata(syn.contract_for("history", history=4).to_json(), p, contract=syn.contract_for("mlp"))
    with pytest.raises(PolicyLoadError, match=r"input 'state' has shape .*needs \[None, 4, 8\]"):
        OnnxPolicy(p)
    # contract says cnn (needs an image input), the graph has none
    p = tmp_path / "cnn.onnx"
    syn.model_with_metadata(syn.contract_for("cnn").to_json(), p, contract=syn.contract_for("mlp"))
    with pytest.raises(PolicyLoadError, match=r"inputs \['setpoint', 'state'\].*needs \['image', 'setpoint', 'state'\]"):
        OnnxPolicy(p)


def test_output_must_be_action_of_four(tmp_path):
    import onnx

    m = syn.mlp_model()
    m.graph.output[0].name = "sticks"
    m.graph.node[-1].output[0] = "sticks"
    onnx.checker.check_model(m)
    p = tmp_path / "out.onnx"
    p.write_bytes(m.SerializeToString())
    with pytest.raises(PolicyLoadError, match=r"outputs \['sticks'\], the contract needs \['action'\]"):
        OnnxPolicy(p)


def test_channel_map_of_the_drone_is_checked(models):
    with pytest.raises(PolicyLoadError, match="channel map AETR, the drone uses TAER"):
        OnnxPolicy(models["mlp"], channel_map="TAER")


def test_history_frames_are_one_period_apart_newest_last(models):
    # probe: sticks = (x of the oldest frame, x of the newest frame, 0, 0); contract 4 frames at 50 Hz
    pol = OnnxPolicy(models["probe"])
    assert pol.contract.history == 4 and pol.contract.rate_hz == 50.0
    pol.reset()
    dt = 0.01  # control at 100 Hz: history frames are every other tick
    xs = []
    for k in range(12):
        x = 0.1 * k
        a = pol.infer(Pose((x, 1.0, 0.0)), SP, dt)
        xs.append(x)
        newest = xs[-1]
        # oldest = the frame 3 periods (6 ticks) back, the first frame before there are enough
        oldest = xs[max(0, k - 6)]
        assert a[1] == pytest.approx(newest, abs=1e-6)
        assert a[0] == pytest.approx(oldest, abs=1e-6), k
    # reset starts a new history (padded with the first frame)
    pol.reset()
    a = pol.infer(Pose((5.0, 1.0, 0.0)), SP, dt)
    assert a[0] == pytest.approx(5.0) and a[1] == pytest.approx(5.0)


def test_history_at_the_contract_rate_with_uneven_ticks(models):
    pol = OnnxPolicy(models["probe"])
    t, xs = 0.0, []
    rng = np.random.default_rng(3)
    for k in range(40):
        dt = 0.0 if k == 0 else float(rng.uniform(0.008, 0.012))
        t += dt
        a = pol.infer(Pose((t, 1.0, 0.0)), SP, dt if k else 0.01)  # x = policy time: shows the frame's time
        xs.append(t)
        if t > 0.1:
            # the oldest frame is the newest stored one at or before 3 periods (60 ms) back
            # (deploy.history's rule, as datasets hold frames), never a later nearer one
            want = max(v for v in xs if v <= t - 0.06 + 1e-9)
            assert a[0] == pytest.approx(want, abs=1e-5)


def test_cnn_reads_the_shared_image(models):
    state = high_level_state()
    pol = OnnxPolicy(models["cnn"], state=state)
    spec = pol.contract.image
    with pytest.raises(PolicyInputError, match="no camera image yet"):
        pol.infer(POSE, SP, 0.01)
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (spec.height, spec.width, 3), dtype=np.uint8)
    state.write("image", img, t=0.0)
    a1 = pol.infer(POSE, SP, 0.01).copy()
    np.testing.assert_allclose(pol._image_in[0], img.transpose(2, 0, 1) / 255.0, atol=1e-6)
    state.write("image", np.zeros_like(img), t=0.05)
    a2 = pol.infer(POSE, SP, 0.01).copy()
    assert np.all(np.isfinite(a1)) and not np.allclose(a1, a2)  # the image matters
    state.write("image", np.zeros((10, 10), np.uint8), t=0.1)  # other sizes are resized; grey is refused
    with pytest.raises(PolicyInputError, match=r"H x W x 3 uint8 RGB image, got \(10, 10\)"):
        pol.infer(POSE, SP, 0.01)


def test_cnn_rejects_a_frozen_camera(models):
    state = high_level_state()
    pol = OnnxPolicy(models["cnn"], state=state, max_image_age_s=0.5)
    state.write("image", np.zeros((96, 128, 3), np.uint8), t=1.0)
    state.write("pose", POSE, t=1.4)
    assert np.all(np.isfinite(pol.infer(POSE, SP, 0.01)))
    state.write("pose", POSE, t=1.6)
    with pytest.raises(PolicyInputError, match="0.60 s older than the pose"):
        pol.infer(POSE, SP, 0.01)


def test_cnn_without_state_is_an_input_error(models):
    with pytest.raises(PolicyInputError, match="attach"):
        OnnxPolicy(models["cnn"]).infer(POSE, SP, 0.01)


@pytest.mark.parametrize("name", ["mlp", "probe"])
def test_preparing_inputs_allocates_nothing_per_tick(models, name):
    pol = OnnxPolicy(models[name])
    bufs = (pol._state_in, pol._setpoint_in)
    for _ in range(50):  # warm up
        pol.prepare(POSE, SP, 0.01)
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    for _ in range(2000):
        pol.prepare(POSE, SP, 0.01)
    grown = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    assert grown < 2048, f"{grown} bytes kept over 2000 ticks"
    assert pol._feeds["state"] is bufs[0] and pol._feeds["setpoint"] is bufs[1]


def test_contract_round_trip_from_the_model(models):
    pol = OnnxPolicy(models["pilot_history"])
    assert pol.contract == PolicyContract.from_json(pol.contract.to_json())
    assert pol.info.size_bytes == models["pilot_history"].stat().st_size
