"""Small ONNX policies built without torch (onnx.helper), each carrying a PolicyContract.

For tests, benchmarks and `cyberpilot policy-synth`: real ONNX files that
onnxruntime loads exactly like an exported policy, with known behaviour:

- `mlp_model`: an MLP on the flattened history of state and setpoint (the shape of issue 6's
  "mlp"/"history" policies), weights from a passed-in numpy Generator;
- `linear_pilot_model`: a one-layer "MLP" whose fixed weights are a PD hover controller
  (good enough to fly the sim near hover: a well-behaved policy);
- `constant_model`: sticks = a constant (NaN, Inf, 1e6, full throttle, ...), whatever the input;
- `slow_model`: a MatMul chain that takes milliseconds on one thread (deadline faults);
- `hung_model`: a Loop that never ends (the watchdog's case); `sometimes_slow_model`: slow
  only when the state's x is above a threshold;
- `cnn_model`: a small conv net on a 3 x H x W image plus state and setpoint.

Inputs are raw SI units as the contract says; normalization (mean/std) is inside the graph,
as in exported models. Needs the `onnx` package (dev/train extras), imported lazily: the
on-board runtime (deploy.runtime) never imports this module.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from deploy.contract import ACTION_NAMES, CONTRACT_KEY, SETPOINT_NAMES, STATE_NAMES, ImageSpec, PolicyContract

OPSET = 17
N_STATE = len(STATE_NAMES)
N_SETPOINT = len(SETPOINT_NAMES)
N_ACTION = len(ACTION_NAMES)


def _onnx():
    try:
        import onnx
        from onnx import TensorProto, helper, numpy_helper
    except ImportError as e:  # pragma: no cover - dev/train extras install onnx
        raise ImportError("building ONNX models needs the 'onnx' package (pip install cyberpilot[dev])") from e
    return onnx, TensorProto, helper, numpy_helper


def contract_for(policy_type: str = "mlp", history: int = 1, rate_hz: float = 50.0,
                 image: ImageSpec | None = None, **kw) -> PolicyContract:
    if policy_type == "cnn" and image is None:
        image = ImageSpec()
    return PolicyContract(policy_type=policy_type, rate_hz=rate_hz, history=history, image=image,
                          source_dataset=kw.pop("source_dataset", "synthetic"), **kw)


class _Graph:
    """Accumulates nodes and initializers with unique names."""

    def __init__(self) -> None:
        self.onnx, self.TP, self.h, self.nh = _onnx()
        self.nodes: list = []
        self.inits: list = []
        self._n = 0

    def name(self, base: str) -> str:
        self._n += 1
        return f"{base}_{self._n}"

    def const(self, value, base: str = "c", dtype=np.float32) -> str:
        n = self.name(base)
        self.inits.append(self.nh.from_array(np.asarray(value, dtype=dtype), n))
        return n

    def op(self, op_type: str, inputs: Sequence[str], base: str | None = None, out: str | None = None, **attrs) -> str:
        o = out or self.name(base or op_type.lower())
        self.nodes.append(self.h.make_node(op_type, list(inputs), [o], **attrs))
        return o

    def model(self, inputs: list, output: str, contract: PolicyContract, doc: str = ""):
        h, TP = self.h, self.TP
        out_vi = h.make_tensor_value_info("action", TP.FLOAT, ["batch", N_ACTION])
        if output != "action":
            self.op("Identity", [output], out="action")
        graph = h.make_graph(self.nodes, "policy", inputs, [out_vi], initializer=self.inits)
        m = h.make_model(graph, opset_imports=[h.make_opsetid("", OPSET)], producer_name="cyberpilot.synthetic",
                         doc_string=doc)
        m.ir_version = 9  # readable by onnxruntime >= 1.16
        if contract is not None:
            h.set_model_props(m, {CONTRACT_KEY: contract.to_json()})
        self.onnx.checker.check_model(m)
        return m

    def inputs(self, contract: PolicyContract) -> list:
        h, TP = self.h, self.TP
        vis = [h.make_tensor_value_info("state", TP.FLOAT, ["batch", contract.history, N_STATE]),
               h.make_tensor_value_info("setpoint", TP.FLOAT, ["batch", contract.history, N_SETPOINT])]
        if contract.image is not None:
            vis.append(h.make_tensor_value_info("image", TP.FLOAT,
                                                ["batch", 3, contract.image.height, contract.image.width]))
        if contract.command_history:
            vis.append(h.make_tensor_value_info("past_action", TP.FLOAT, ["batch", contract.command_history, N_ACTION]))
        if contract.attitude_names:
            vis.append(h.make_tensor_value_info("attitude", TP.FLOAT,
                                                ["batch", contract.history, len(contract.attitude_names)]))
        return vis

    def flat_obs(self, contract: PolicyContract, mean=None, std=None) -> str:
        """[B, H*16]: state and setpoint frames concatenated, normalized ((x - mean) / std)."""
        cat = self.op("Concat", ["state", "setpoint"], axis=2)  # [B, H, 16]
        if mean is not None:
            cat = self.op("Sub", [cat, self.const(mean)])
            cat = self.op("Div", [cat, self.const(std)])
        return self.op("Flatten", [cat], axis=1)


def _save(model, path: str | Path | None):
    if path is not None:
        Path(path).write_bytes(model.SerializeToString())
    return model


def mlp_model(path: str | Path | None = None, contract: PolicyContract | None = None,
              hidden: Sequence[int] = (64, 64), rng: np.random.Generator | None = None,
              output_tanh: bool = True):
    """An MLP: normalized flattened [state, setpoint] history -> hidden Tanh layers -> 4 sticks
    (tanh-squashed by default). Weights ~ N(0, 1/fan_in) from rng (default seed 0).
    Returns the onnx ModelProto (also written to path if given); weights in model.graph.initializer."""
    contract = contract or contract_for("mlp")
    rng = rng if rng is not None else np.random.default_rng(0)
    g = _Graph()
    n_in = contract.history * (N_STATE + N_SETPOINT)
    x = g.flat_obs(contract, mean=np.zeros(N_STATE + N_SETPOINT, np.float32),
                   std=np.ones(N_STATE + N_SETPOINT, np.float32))
    sizes = [n_in, *hidden, N_ACTION]
    for i in range(len(sizes) - 1):
        w = rng.normal(0.0, 1.0 / np.sqrt(sizes[i]), (sizes[i], sizes[i + 1])).astype(np.float32)
        b = (0.01 * rng.normal(size=sizes[i + 1])).astype(np.float32)
        x = g.op("Gemm", [x, g.const(w, "w"), g.const(b, "b")])
        if i < len(sizes) - 2 or output_tanh:
            x = g.op("Tanh", [x])
    return _save(g.model(g.inputs(contract), x, contract, "synthetic MLP"), path)


# PD hover gains of linear_pilot_model (sticks per m and per m/s; see its docstring)
PILOT_GAINS = {"kp_xz": 0.25, "kd_xz": 0.35, "kp_y": 0.6, "kd_y": 0.5, "k_yaw": 0.5, "hover_throttle": -0.2}


def linear_pilot_model(path: str | Path | None = None, contract: PolicyContract | None = None,
                       gains: dict | None = None, hover_throttle: float | None = None):
    """A PD controller as a one-layer policy (no integrator), valid near yaw 0:
    roll = kp (x_d - x) + kd (vx_d - vx); pitch = -(kp (z_d - z) + kd (vz_d - vz)) (stick
    forward flies toward -z); throttle = hover + kp_y (y_d - y) + kd_y (vy_d - vy);
    yaw = -k_yaw (yaw_d - yaw) (yaw stick + = nose right = yaw decreasing). Clipped to [-1, 1].
    Uses the newest frame of the history only."""
    k = dict(PILOT_GAINS, **(gains or {}))
    if hover_throttle is not None:
        k["hover_throttle"] = hover_throttle
    contract = contract or contract_for("mlp")
    H = contract.history
    w = np.zeros((H, N_STATE + N_SETPOINT, N_ACTION), np.float32)
    s, p = 0, N_STATE  # offsets of state / setpoint within one frame
    # roll from x, vx
    w[-1, p + 0, 0], w[-1, s + 0, 0] = k["kp_xz"], -k["kp_xz"]
    w[-1, p + 4, 0], w[-1, s + 3, 0] = k["kd_xz"], -k["kd_xz"]
    # pitch from z, vz (negative)
    w[-1, p + 2, 1], w[-1, s + 2, 1] = -k["kp_xz"], k["kp_xz"]
    w[-1, p + 6, 1], w[-1, s + 5, 1] = -k["kd_xz"], k["kd_xz"]
    # throttle from y, vy
    w[-1, p + 1, 2], w[-1, s + 1, 2] = k["kp_y"], -k["kp_y"]
    w[-1, p + 5, 2], w[-1, s + 4, 2] = k["kd_y"], -k["kd_y"]
    # yaw
    w[-1, p + 3, 3], w[-1, s + 6, 3] = -k["k_yaw"], k["k_yaw"]
    b = np.array([0.0, 0.0, k["hover_throttle"], 0.0], np.float32)
    g = _Graph()
    x = g.flat_obs(contract)
    y = g.op("Gemm", [x, g.const(w.reshape(-1, N_ACTION), "w"), g.const(b, "b")])
    y = g.op("Clip", [y, g.const(-1.0), g.const(1.0)])
    return _save(g.model(g.inputs(contract), y, contract, "PD hover controller as a policy"), path)


def constant_model(value, path: str | Path | None = None, contract: PolicyContract | None = None):
    """sticks = value (4 numbers or one, NaN/Inf allowed) for every input; the output still
    depends on the input graph-wise (0 * state), so nothing is folded away at load."""
    contract = contract or contract_for("mlp")
    v = np.broadcast_to(np.asarray(value, np.float32), (N_ACTION,)).copy()
    g = _Graph()
    last = g.op("Gather", ["state", g.const(contract.history - 1, "idx", np.int64)], axis=1)  # [B, 8]
    first4 = g.op("Slice", [last, g.const([0], "s", np.int64), g.const([N_ACTION], "e", np.int64),
                            g.const([1], "ax", np.int64)])
    zero = g.op("Mul", [first4, g.const(0.0)])
    y = g.op("Add", [zero, g.const(v, "value")])
    return _save(g.model(g.inputs(contract), y, contract, f"constant sticks {v.tolist()}"), path)


def slow_model(path: str | Path | None = None, contract: PolicyContract | None = None,
               size: int = 256, depth: int = 64, value=(0.0, 0.0, -0.2, 0.0)):
    """A chain of `depth` [size x size] MatMuls (each 2*size^3 flops; 256 x 64 is ~2 GFLOP,
    tens of ms on one thread) feeding sticks = value (+ 0 * the chain's result)."""
    contract = contract or contract_for("mlp")
    g = _Graph()
    rng = np.random.default_rng(1)
    w = (rng.normal(size=(size, size)) / np.sqrt(size)).astype(np.float32)
    last = g.op("Gather", ["state", g.const(contract.history - 1, "idx", np.int64)], axis=1)  # [B, 8]
    s = g.op("ReduceSum", [last], keepdims=0)  # scalar
    x = g.op("Add", [g.op("Mul", [s, g.const(0.0)]), g.const(rng.normal(size=(size, size)).astype(np.float32), "x0")])
    wn = g.const(w, "w")
    for _ in range(depth):
        x = g.op("Tanh", [g.op("MatMul", [x, wn])])
    tot = g.op("ReduceSum", [x], keepdims=0)
    zero = g.op("Mul", [tot, g.const(0.0)])
    base = g.op("Mul", [g.op("Slice", [last, g.const([0], "s", np.int64), g.const([N_ACTION], "e", np.int64),
                                       g.const([1], "ax", np.int64)]), g.const(0.0)])
    y = g.op("Add", [g.op("Add", [base, zero]), g.const(np.asarray(value, np.float32), "value")])
    return _save(g.model(g.inputs(contract), y, contract, f"{depth} x MatMul {size}x{size}"), path)


def hung_model(path: str | Path | None = None, contract: PolicyContract | None = None,
               trip_count: int = 2**62, value=(0.0, 0.0, -0.2, 0.0)):
    """A model that never returns: a Loop of `trip_count` iterations (2^62: centuries) whose
    body adds 1 to a carried scalar; sticks = value (+ 0 * the loop's result). Only
    onnxruntime's RunOptions.terminate (deploy.watchdog) stops it."""
    contract = contract or contract_for("mlp")
    g = _Graph()
    h, TP = g.h, g.TP
    body = h.make_graph(
        [h.make_node("Identity", ["cond_in"], ["cond_out"]),
         h.make_node("Add", ["acc_in", "one"], ["acc_out"])],
        "spin",
        [h.make_tensor_value_info("i", TP.INT64, []), h.make_tensor_value_info("cond_in", TP.BOOL, []),
         h.make_tensor_value_info("acc_in", TP.FLOAT, [])],
        [h.make_tensor_value_info("cond_out", TP.BOOL, []), h.make_tensor_value_info("acc_out", TP.FLOAT, [])],
        initializer=[g.nh.from_array(np.asarray(1.0, np.float32), "one")],
    )
    last = g.op("Gather", ["state", g.const(contract.history - 1, "idx", np.int64)], axis=1)  # [B, 8]
    acc0 = g.op("ReduceSum", [last], keepdims=0)  # depends on the input: nothing is folded away
    loop = g.op("Loop", [g.const(trip_count, "trips", np.int64), g.const(True, "go", np.bool_), acc0], body=body)
    base = g.op("Mul", [g.op("Slice", [last, g.const([0], "s", np.int64), g.const([N_ACTION], "e", np.int64),
                                       g.const([1], "ax", np.int64)]), g.const(0.0)])
    y = g.op("Add", [g.op("Add", [base, g.op("Mul", [loop, g.const(0.0)])]), g.const(np.asarray(value, np.float32))])
    return _save(g.model(g.inputs(contract), y, contract, f"Loop x {trip_count}: hangs"), path)


def sometimes_slow_model(path: str | Path | None = None, contract: PolicyContract | None = None,
                         slow_above_x_m: float = 0.0, size: int = 256, depth: int = 64,
                         value=(0.0, 0.0, -0.2, 0.0)):
    """Fast (a constant) while the state's x (T265, m) is at most `slow_above_x_m`, and a
    slow_model-sized MatMul chain (tens of ms) when it is above: late on some ticks only."""
    contract = contract or contract_for("mlp")
    g = _Graph()
    h, TP = g.h, g.TP
    rng = np.random.default_rng(1)
    w = (rng.normal(size=(size, size)) / np.sqrt(size)).astype(np.float32)
    last = g.op("Gather", ["state", g.const(contract.history - 1, "idx", np.int64)], axis=1)  # [B, 8]
    px = g.op("ReduceSum", [g.op("Slice", [last, g.const([0], "s", np.int64), g.const([1], "e", np.int64),
                                           g.const([1], "ax", np.int64)])], keepdims=0)
    # the chain starts from the input (an outer-scope value), so it cannot be folded away
    nodes, x = [h.make_node("Mul", ["x0", px], ["xin"])], "xin"
    for k in range(depth):
        nodes.append(h.make_node("MatMul", [x, "w"], [f"m{k}"]))
        nodes.append(h.make_node("Tanh", [f"m{k}"], [f"t{k}"]))
        x = f"t{k}"
    nodes += [h.make_node("ReduceSum", [x], ["tot"], keepdims=0), h.make_node("Mul", ["tot", "zero"], ["slow_out"])]
    inits = [g.nh.from_array(w, "w"), g.nh.from_array(rng.normal(size=(size, size)).astype(np.float32), "x0"),
             g.nh.from_array(np.asarray(0.0, np.float32), "zero")]
    slow = h.make_graph(nodes, "slow", [], [h.make_tensor_value_info("slow_out", TP.FLOAT, [])], initializer=inits)
    fast = h.make_graph([h.make_node("Constant", [], ["fast_out"], value=g.nh.from_array(np.asarray(0.0, np.float32)))],
                        "fast", [], [h.make_tensor_value_info("fast_out", TP.FLOAT, [])])
    cond = g.op("Greater", [px, g.const(slow_above_x_m)])
    branch = g.op("If", [cond], then_branch=slow, else_branch=fast)
    base = g.op("Mul", [g.op("Slice", [last, g.const([0], "s", np.int64), g.const([N_ACTION], "e", np.int64),
                                       g.const([1], "ax", np.int64)]), g.const(0.0)])
    y = g.op("Add", [g.op("Add", [base, branch]), g.const(np.asarray(value, np.float32))])
    return _save(g.model(g.inputs(contract), y, contract, f"slow when x > {slow_above_x_m} m"), path)


def cnn_model(path: str | Path | None = None, contract: PolicyContract | None = None,
              channels: Sequence[int] = (16, 32, 32), hidden: int = 64, rng: np.random.Generator | None = None):
    """A small CNN: image [B,3,h,w] -> stride-2 3x3 convs with Relu -> global average pool,
    concatenated with the flattened state/setpoint history -> Gemm/Tanh -> 4 sticks."""
    contract = contract or contract_for("cnn")
    if contract.image is None:
        raise ValueError("cnn_model needs a contract with an image spec")
    rng = rng if rng is not None else np.random.default_rng(0)
    g = _Graph()
    x = "image"
    c_in = 3
    for c in channels:
        w = (rng.normal(size=(c, c_in, 3, 3)) / np.sqrt(9 * c_in)).astype(np.float32)
        x = g.op("Relu", [g.op("Conv", [x, g.const(w, "k"), g.const(np.zeros(c), "kb")],
                               kernel_shape=[3, 3], strides=[2, 2], pads=[1, 1, 1, 1])])
        c_in = c
    feat = g.op("Flatten", [g.op("GlobalAveragePool", [x])], axis=1)  # [B, c]
    obs = g.flat_obs(contract)
    parts = [feat, obs]
    if contract.command_history:  # its own past commands, flattened
        parts.append(g.op("Flatten", ["past_action"], axis=1))
    if contract.attitude_names:  # roll, pitch and their rates, flattened
        parts.append(g.op("Flatten", ["attitude"], axis=1))
    z = g.op("Concat", parts, axis=1)
    n_in = c_in + contract.history * (N_STATE + N_SETPOINT + len(contract.attitude_names)) \
        + contract.command_history * N_ACTION
    w1 = (rng.normal(size=(n_in, hidden)) / np.sqrt(n_in)).astype(np.float32)
    w2 = (rng.normal(size=(hidden, N_ACTION)) / np.sqrt(hidden)).astype(np.float32)
    z = g.op("Tanh", [g.op("Gemm", [z, g.const(w1, "w"), g.const(np.zeros(hidden), "b")])])
    z = g.op("Tanh", [g.op("Gemm", [z, g.const(w2, "w"), g.const(np.zeros(N_ACTION), "b")])])
    return _save(g.model(g.inputs(contract), z, contract, "synthetic CNN"), path)


def history_probe_model(path: str | Path | None = None, contract: PolicyContract | None = None):
    """sticks = (x of frame 0 (oldest), x of frame H-1 (newest), 0, 0): shows what history
    the runtime feeds (tests of the ring buffer)."""
    contract = contract or contract_for("history", history=4)
    g = _Graph()
    x = g.op("Gather", ["state", g.const(0, "i", np.int64)], axis=2)  # [B, H]
    oldest = g.op("Gather", [x, g.const([0], "i", np.int64)], axis=1)  # [B, 1]
    newest = g.op("Gather", [x, g.const([contract.history - 1], "i", np.int64)], axis=1)
    zeros = g.op("Mul", [g.op("Concat", [oldest, newest], axis=1), g.const(0.0)])
    y = g.op("Concat", [oldest, newest, zeros], axis=1)
    return _save(g.model(g.inputs(contract), y, contract, "history probe"), path)


def past_command_probe_model(path: str | Path | None = None, contract: PolicyContract | None = None):
    """sticks = (throttle of the oldest past command, throttle of the newest, x of the newest
    state, 0): shows which of its own past commands the runtime feeds (a cnn contract with
    command_history; the image is declared, not read); its throttle is the pose's x, so a
    test can tell which tick gave a command."""
    contract = contract or contract_for("cnn", image=ImageSpec(height=8, width=8), command_history=3)
    if not contract.command_history:
        raise ValueError("past_command_probe_model needs a contract with command_history >= 1")
    g = _Graph()
    thr = g.op("Gather", ["past_action", g.const(2, "i", np.int64)], axis=2)  # [B, K]
    oldest = g.op("Gather", [thr, g.const([0], "i", np.int64)], axis=1)  # [B, 1]
    newest = g.op("Gather", [thr, g.const([contract.command_history - 1], "i", np.int64)], axis=1)
    x = g.op("Gather", ["state", g.const(0, "i", np.int64)], axis=2)  # [B, H]
    x_new = g.op("Gather", [x, g.const([contract.history - 1], "i", np.int64)], axis=1)
    zero = g.op("Mul", [oldest, g.const(0.0)])
    y = g.op("Concat", [oldest, newest, x_new, zero], axis=1)
    return _save(g.model(g.inputs(contract), y, contract, "past command probe"), path)


def attitude_probe_model(path: str | Path | None = None, contract: PolicyContract | None = None):
    """sticks = (roll, pitch, roll rate of the oldest attitude frame, x of the oldest state
    frame): shows which attitude the runtime feeds, and that its frames are the state's (a cnn
    contract with attitude_names; the image is declared, not read)."""
    from deploy.contract import ATTITUDE_NAMES

    contract = contract or contract_for("cnn", image=ImageSpec(height=8, width=8), attitude_names=ATTITUDE_NAMES)
    if not contract.attitude_names:
        raise ValueError("attitude_probe_model needs a contract with attitude_names")
    g = _Graph()
    att = g.op("Gather", ["attitude", g.const(0, "i", np.int64)], axis=1)  # [B, 4]: the oldest frame
    first3 = g.op("Slice", [att, g.const([0], "s", np.int64), g.const([3], "e", np.int64), g.const([1], "ax", np.int64)])
    x = g.op("Gather", ["state", g.const(0, "i", np.int64)], axis=2)  # [B, H]
    x_old = g.op("Gather", [x, g.const([0], "i", np.int64)], axis=1)  # [B, 1]
    y = g.op("Concat", [first3, x_old], axis=1)
    return _save(g.model(g.inputs(contract), y, contract, "attitude probe"), path)


def model_without_contract(path: str | Path | None = None):
    """A valid policy-shaped ONNX model with no contract in its metadata."""
    m = mlp_model(None, contract_for("mlp"))
    del m.metadata_props[:]
    return _save(m, path)


def model_with_metadata(contract_json: str, path: str | Path | None = None, contract: PolicyContract | None = None):
    """A policy-shaped model whose contract metadata is the given text (e.g. a contract
    for a different feature order, or broken JSON); the graph is built for `contract`."""
    m = mlp_model(None, contract or contract_for("mlp"))
    del m.metadata_props[:]
    _, _, h, _ = _onnx()
    h.set_model_props(m, {CONTRACT_KEY: contract_json})
    return _save(m, path)
