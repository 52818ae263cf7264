"""The ONNX policy as a pilot.highlevel.control.Controller, on onnxruntime (no torch).

`OnnxPolicy(path)` loads a model exported with its PolicyContract (deploy.contract) and checks,
before anything flies, that the drone can feed it: the file exists and is ONNX, the contract
is in the metadata and matches this build's features and channel map, and the graph's inputs
and output have the contract's names, types and shapes. Any failure is a `PolicyLoadError`
whose message says what was wrong; the caller then flies the PID alone (deploy.pilot).

Per tick (`infer`): the pose and setpoint go into preallocated float32 buffers (raw SI units,
T265 frame: normalization is in the graph), the history (contract.history frames,
1 / contract.rate_hz apart, newest last) is picked from a ring of recent frames by the one
history rule (deploy.history.pick_history: the newest frame at or before each slot's time,
as training and evaluation pick them), the FPV image
(cnn policies) is read from the shared variable "image" (H x W x 3 uint8 RGB, the newest
camera frame, whatever writes it: the sim's camera task, pilot.highlevel.vision's capture
sources through the vision thread), resized to the contract's size if it differs
(ImageSpec.resize: INTER_AREA, as train.convert resized the training frames) and scaled to
0..1 CHW in place, once per new frame. A contract with command_history K > 0 also gets
"past_action": the policy's own earlier outputs (clamped to [-1, 1]) kept in a ring with
their tick times and picked by deploy.history.pick_past_commands (K slots, now - K P ..
now - P), as training paired the dataset's earlier actions with each label; engage() seeds
the ring with the human's sticks (the hover throttle the human was holding), and a tick
without that seed is a PolicyInputError. A contract with attitude_names also gets "attitude":
the pose's roll, pitch and their rates (pilot.highlevel.shared.Attitude, deploy.contract
attitude_vector), the same history frames as the state; a pose without an attitude (a source
that gives no orientation) is a PolicyInputError (a breach under the guard: the PID flies).
An image that cannot be trusted is an `ImageInputError` (the guard's breach: the PID flies):
none yet, older than max_image_age_s behind the newest pose (stale: the camera stopped), or
new frames with unchanged pixels for longer than max_frozen_s (frozen: a driver re-sending
its last buffer). onnxruntime runs on one intra-op and one inter-op thread, sequentially, so
a 100 Hz control thread owns one core and nothing spins. `infer` returns the raw action (may
be non-finite: the guard, deploy.guard, decides); `compute` is the plain Controller call.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deploy.contract import (ACTION_NAMES, ATTITUDE_NAMES, CONTRACT_KEY, SETPOINT_NAMES, STATE_NAMES,
                             ContractError, PolicyContract, action_is_finite, action_to_sticks,
                             attitude_vector, setpoint_vector, state_vector, sticks_to_action)  # fmt: skip
from deploy.history import pick_history, pick_past_commands
from pilot.highlevel.shared import Pose, Setpoint, SharedState, Sticks
from deploy.errors import DeployError

ONNX_MAGIC_HINT = "an ONNX model (protobuf ModelProto, usually *.onnx)"


class PolicyLoadError(DeployError):
    """The model cannot fly on this drone (missing, not ONNX, no or mismatched contract)."""


class PolicyInputError(DeployError, RuntimeError):
    """This tick's input cannot be built (e.g. no camera image yet, wrong image size)."""


class ImageInputError(PolicyInputError):
    """The camera image cannot be trusted: kind "missing", "stale", "frozen" or "format"."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


class PolicyOutputError(DeployError, RuntimeError):
    """The model returned something that is not four finite stick values."""


class CameraInput:
    """The newest camera frame for an image policy, at the policy's size (height x width px,
    uint8 RGB HWC; cv2.INTER_AREA, as train.convert made the training frames), under the image
    rules: none yet ("missing"), older than max_image_age_s (s) behind the newest pose
    ("stale"), new frames whose pixels have not changed for max_frozen_s (s) ("frozen": a
    driver re-sending its last buffer), or not H x W x 3 uint8 ("format"): ImageInputError.
    who names the policy in the messages. One reader for the ONNX runtime and train's lerobot
    adapter."""

    def __init__(self, who: str, height: int, width: int, max_image_age_s: float = 0.5, max_frozen_s: float = 0.5):
        self.who, self.height, self.width = who, height, width
        self.max_image_age_s = max_image_age_s
        self.max_frozen_s = max_frozen_s
        self.last_seq = -1  # the shared variable's seq of the last frame read
        self.frame = None  # the last new frame at the policy's size (uint8 HWC)
        self._frame_t = 0.0  # s: its time (the shared variable's stamp)
        # s: stamp of the last frame whose pixels changed, while the newer ones repeat it (None: live)
        self._unchanged_since: float | None = None

    def reset(self) -> None:
        """A new engagement: a frozen camera's time starts again."""
        self._unchanged_since = None

    def read(self, state: SharedState | None) -> tuple[np.ndarray, bool]:
        """(the newest frame at the policy's size, whether it is new since the last read), from
        state's "image" and "pose"; raises PolicyInputError without a state, ImageInputError
        when the rules above say the image cannot be trusted."""
        if state is None:
            raise PolicyInputError(f"{self.who} has no shared state to read the 'image' variable from (attach(state))")
        snap = state.snapshot("image", "pose")
        s, pose_s = snap["image"], snap["pose"]
        if s is None:
            raise ImageInputError("missing", f"{self.who}: no camera image yet (shared variable 'image' never written)")
        now = pose_s.t if pose_s is not None else s.t
        if now - s.t > self.max_image_age_s:
            raise ImageInputError("stale", f"{self.who}: the camera image is {now - s.t:.2f} s older than the pose "
                                           f"(limit {self.max_image_age_s:g} s)")
        new = s.seq != self.last_seq
        if new:
            img = self._fit(s.value)
            prev = self.frame
            if prev is not None and np.array_equal(img, prev):
                if self._unchanged_since is None:
                    self._unchanged_since = self._frame_t
            else:
                self._unchanged_since = None
                self.frame = img if img is not s.value else img.copy()
                self._frame_t = s.t
            self.last_seq = s.seq
        if self._unchanged_since is not None and now - self._unchanged_since > self.max_frozen_s:
            raise ImageInputError("frozen", f"{self.who}: the camera's frames have not changed for "
                                            f"{now - self._unchanged_since:.2f} s (limit {self.max_frozen_s:g} s)")
        return self.frame, new

    def _fit(self, img) -> np.ndarray:
        if not (isinstance(img, np.ndarray) and img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3):
            raise ImageInputError("format", f"{self.who} needs an H x W x 3 uint8 RGB image, got "
                                            f"{getattr(img, 'shape', type(img).__name__)} {getattr(img, 'dtype', '')}")
        if img.shape[:2] == (self.height, self.width):
            return img
        import cv2

        return cv2.resize(img, (self.width, self.height), interpolation=cv2.INTER_AREA)


def _run_options():
    import onnxruntime as ort

    ro = ort.RunOptions()
    ro.log_severity_level = 4  # a terminated run raises with the reason; no second report on stderr
    return ro


def session_options(intra_op_threads: int = 1):
    """onnxruntime options for the control thread: one intra-op thread, one inter-op thread,
    sequential execution, no spinning, full graph optimization."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = intra_op_threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    so.add_session_config_entry("session.inter_op.allow_spinning", "0")
    so.log_severity_level = 3  # errors only: load failures are reported through PolicyLoadError
    return so


@dataclass(frozen=True)
class ModelInfo:
    # the file loaded
    path: str
    # bytes
    size_bytes: int
    contract: PolicyContract
    # input name -> shape as the graph declares it (ints, or names for symbolic dims)
    inputs: dict
    # output name -> shape
    outputs: dict
    producer: str = ""


def _check_shape(what: str, got, want: list) -> None:
    """want: ints or None (None = any, e.g. the batch dim). A symbolic dim in the model is
    accepted for any want; a fixed dim must equal want (the batch dim must allow 1)."""
    if len(got) != len(want):
        raise PolicyLoadError(f"model {what} has shape {list(got)}, the contract needs rank {len(want)} {want}")
    for i, (g, w) in enumerate(zip(got, want)):
        if isinstance(g, int) and g > 0:
            if w is None and g != 1:
                raise PolicyLoadError(f"model {what} dim {i} (batch) is fixed to {g}; it must be 1 or symbolic")
            if w is not None and g != w:
                raise PolicyLoadError(f"model {what} has shape {list(got)}, the contract needs {want} "
                                      f"(dim {i}: {g} != {w})")


def load_session(path: str | os.PathLike, channel_map: str = "AETR", intra_op_threads: int = 1):
    """Open and validate a policy model: (onnxruntime.InferenceSession, ModelInfo).
    Raises PolicyLoadError with what was wrong."""
    p = Path(path)
    if not p.exists():
        raise PolicyLoadError(f"policy model {str(p)!r} does not exist")
    if not p.is_file():
        raise PolicyLoadError(f"policy model {str(p)!r} is not a file")
    data = p.read_bytes()
    if not data:
        raise PolicyLoadError(f"policy model {str(p)!r} is empty (0 bytes); expected {ONNX_MAGIC_HINT}")
    try:
        import onnxruntime as ort
    except ImportError as e:  # pragma: no cover - a base dependency
        raise PolicyLoadError(f"onnxruntime is not installed ({e}); install the cyberpilot base package") from None
    try:
        sess = ort.InferenceSession(data, session_options(intra_op_threads), providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime raises its own Fail/InvalidProtobuf/... classes
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise PolicyLoadError(f"policy model {str(p)!r} ({len(data)} bytes) is not a loadable ONNX model "
                              f"(truncated or not ONNX?): {msg}") from None
    meta = sess.get_modelmeta()
    text = meta.custom_metadata_map.get(CONTRACT_KEY)
    if text is None:
        raise PolicyLoadError(f"policy model {str(p)!r} carries no contract (metadata key {CONTRACT_KEY!r} missing; "
                              "export it with `cyberpilot export`, which embeds the contract)")
    try:
        contract = PolicyContract.from_json(text)
        contract.check_compatible(channel_map)
    except (ContractError, TypeError, ValueError) as e:
        raise PolicyLoadError(f"policy model {str(p)!r}: {e}") from None
    inputs = {i.name: list(i.shape) for i in sess.get_inputs()}
    outputs = {o.name: list(o.shape) for o in sess.get_outputs()}
    want_in = {"state": [None, contract.history, len(STATE_NAMES)],
               "setpoint": [None, contract.history, len(SETPOINT_NAMES)]}  # fmt: skip
    if contract.image is not None:
        want_in["image"] = [None, 3, contract.image.height, contract.image.width]
    if contract.command_history:
        want_in["past_action"] = [None, contract.command_history, len(ACTION_NAMES)]
    if contract.attitude_names:
        want_in["attitude"] = [None, contract.history, len(ATTITUDE_NAMES)]
    if set(inputs) != set(want_in):
        raise PolicyLoadError(f"policy model {str(p)!r} has inputs {sorted(inputs)}, its {contract.policy_type!r} "
                              f"contract needs {sorted(want_in)}")
    for i in sess.get_inputs():
        if i.type != "tensor(float)":
            raise PolicyLoadError(f"policy model input {i.name!r} is {i.type}, the contract needs tensor(float)")
        _check_shape(f"input {i.name!r}", i.shape, want_in[i.name])
    if list(outputs) != ["action"]:
        raise PolicyLoadError(f"policy model {str(p)!r} has outputs {list(outputs)}, the contract needs ['action']")
    o = sess.get_outputs()[0]
    if o.type != "tensor(float)":
        raise PolicyLoadError(f"policy model output 'action' is {o.type}, the contract needs tensor(float)")
    _check_shape("output 'action'", o.shape, [None, len(ACTION_NAMES)])
    info = ModelInfo(str(p), len(data), contract, inputs, outputs, meta.producer_name or "")
    return sess, info


class _TimedRing:
    """The newest `cap` rows (`width` float32 each) with their times (s of policy clock)."""

    def __init__(self, cap: int, width: int):
        self.cap = cap
        self.rows = np.zeros((cap, width), np.float32)
        self.times = np.zeros(cap)
        self.n = 0  # rows stored
        self.head = -1  # index of the newest

    def clear(self) -> None:
        self.n, self.head = 0, -1

    def push(self, t: float) -> np.ndarray:
        """The row for t (s); fill it in place."""
        self.head = (self.head + 1) % self.cap
        self.n = min(self.n + 1, self.cap)
        self.times[self.head] = t
        return self.rows[self.head]

    def ordered(self) -> np.ndarray:
        """Ring slots of the stored rows, oldest first."""
        return (self.head - self.n + 1 + np.arange(self.n)) % self.cap


class _History(_TimedRing):
    """The last frames (one per tick), and the pick of contract.history of them 1 / rate_hz
    apart by deploy.history.pick_history. The ring holds enough frames for ticks up to
    max_tick_hz (one frame older than the oldest slot)."""

    def __init__(self, history: int, rate_hz: float, width: int, max_tick_hz: float = 1000.0):
        self.h, self.period = history, 1.0 / rate_hz
        super().__init__(int(math.ceil((history - 1) * self.period * max_tick_hz)) + 2, width)

    def pick(self, out: np.ndarray) -> None:
        """out[j] = the frame for history slot j (oldest first) at the newest frame's time."""
        order = self.ordered()
        times = self.times[order]
        out[:] = self.rows[order[pick_history(times, times[-1], self.h, self.period)]]


class _Commands(_TimedRing):
    """The policy's own outputs (clamped sticks, ACTION_NAMES order) with their tick times, and
    the pick of `count` of them by deploy.history.pick_past_commands. The ring holds enough for
    ticks up to max_tick_hz (one command older than the oldest slot)."""

    def __init__(self, count: int, period_s: float, max_tick_hz: float = 1000.0):
        self.count, self.period = count, period_s
        super().__init__(int(math.ceil(count * period_s * max_tick_hz)) + 2, len(ACTION_NAMES))

    def push_action(self, t: float, action) -> None:
        np.clip(action, -1.0, 1.0, out=self.push(t))

    def pick(self, now: float, out: np.ndarray) -> None:
        """out[j] = the command for slot j (oldest first) at tick time now (s)."""
        order = self.ordered()
        out[:] = self.rows[order[pick_past_commands(self.times[order], now, self.count, self.period)]]


class OnnxPolicy:
    """A trained policy (ONNX + contract) behind the Controller interface.

    state: the SharedState to read "image" from (cnn policies); may be attached later.
    channel_map: the drone's stick channel map (the contract must match it).
    """

    def __init__(self, path: str | os.PathLike, state: SharedState | None = None, channel_map: str = "AETR",
                 intra_op_threads: int = 1, max_image_age_s: float = 0.5, max_frozen_s: float = 0.5):
        self.session, self.info = load_session(path, channel_map, intra_op_threads)
        self.contract = c = self.info.contract
        self.state = state
        h = c.history
        self._state_in = np.zeros((1, h, len(STATE_NAMES)), np.float32)
        self._setpoint_in = np.zeros((1, h, len(SETPOINT_NAMES)), np.float32)
        self._feeds: dict[str, np.ndarray] = {"state": self._state_in, "setpoint": self._setpoint_in}
        self._image_in = None
        if c.image is not None:
            self._image_in = np.zeros((1, 3, c.image.height, c.image.width), np.float32)
            self._feeds["image"] = self._image_in
        self._past_in = None
        self._commands = None
        if c.command_history:
            self._past_in = np.zeros((1, c.command_history, len(ACTION_NAMES)), np.float32)
            self._feeds["past_action"] = self._past_in
            self._commands = _Commands(c.command_history, c.command_period_s)
        self._attitude_in = None
        if c.attitude_names:
            self._attitude_in = np.zeros((1, h, len(ATTITUDE_NAMES)), np.float32)
            self._feeds["attitude"] = self._attitude_in
        self._ticked = False  # a tick since reset (the clock runs from the first one)
        self._outputs = ["action"]
        # a history frame: state, setpoint and (attitude_names) the attitude, side by side
        n_s, n_sp = len(STATE_NAMES), len(SETPOINT_NAMES)
        width = n_s + n_sp + (len(ATTITUDE_NAMES) if c.attitude_names else 0)
        self._hist = _History(h, c.rate_hz, width) if h > 1 else None
        self._frame = np.zeros((h, width), np.float32)  # picked history (h > 1)
        self._clock = 0.0  # s of policy time since reset (sum of dt)
        self._inv255 = np.float32(1.0 / 255.0)
        self.last_infer_s = math.nan  # s, wall time of the last session.run
        self._run_options = _run_options()  # its terminate flag stops a run (deploy.watchdog)
        # a dead or frozen camera must not leave a cnn policy flying on its last frame
        self._camera = (CameraInput("cnn policy", c.image.height, c.image.width, max_image_age_s, max_frozen_s)
                        if c.image is not None else None)

    def attach(self, state: SharedState) -> None:
        self.state = state

    # -- Controller --

    def reset(self, pose: Pose | None = None) -> None:
        """Forget the history (the next tick starts a new one)."""
        self._clock = 0.0
        self._ticked = False
        if self._hist is not None:
            self._hist.clear()
        if self._commands is not None:
            self._commands.clear()
        if self._camera is not None:
            self._camera.reset()

    def engage(self, human_sticks: Sticks, pose: Pose | None = None) -> None:
        """A new engagement: the history is forgotten, and the past commands (command_history)
        start as the human's sticks (the throttle that was holding the drone up)."""
        self.reset(pose)
        if self._commands is not None:
            self._commands.push_action(self._clock, sticks_to_action(human_sticks))

    def compute(self, pose: Pose, setpoint: Setpoint, dt: float) -> Sticks:
        a = self.infer(pose, setpoint, dt)
        if not action_is_finite(a):
            raise PolicyOutputError(f"policy output {a.tolist()} is not finite")
        return action_to_sticks(a)

    # -- the tick --

    def prepare(self, pose: Pose, setpoint: Setpoint, dt: float) -> None:
        """Fill the input buffers for this tick (dt: s since the last tick)."""
        att = self._attitude_in
        if att is not None and pose.attitude is None:
            raise PolicyInputError("policy reads the attitude (roll, pitch and their rates) but the pose has none: its "
                                   "source gives no orientation")
        if self._ticked:
            self._clock += dt
        self._ticked = True
        hist = self._hist
        if hist is None:
            state_vector(pose, self._state_in[0, 0])
            setpoint_vector(setpoint, self._setpoint_in[0, 0])
            if att is not None:
                attitude_vector(pose, att[0, 0])
        else:
            slot = hist.push(self._clock)
            n_s, n_sp = len(STATE_NAMES), len(SETPOINT_NAMES)
            state_vector(pose, slot[:n_s])
            setpoint_vector(setpoint, slot[n_s:n_s + n_sp])
            if att is not None:
                attitude_vector(pose, slot[n_s + n_sp:])
            hist.pick(self._frame)
            self._state_in[0] = self._frame[:, :n_s]
            self._setpoint_in[0] = self._frame[:, n_s:n_s + n_sp]
            if att is not None:
                att[0] = self._frame[:, n_s + n_sp:]
        if self._image_in is not None:
            self._prepare_image()
        if self._commands is not None:
            if not self._commands.n:
                raise PolicyInputError("policy fed its own past commands has none: engage(human_sticks) seeds them")
            self._commands.pick(self._clock, self._past_in[0])

    def _prepare_image(self) -> None:
        img, new = self._camera.read(self.state)
        if new:  # HWC uint8 -> CHW float 0..1, in place
            np.multiply(img.transpose(2, 0, 1), self._inv255, out=self._image_in[0], casting="unsafe")

    def run(self) -> np.ndarray:
        """Run the model on the prepared buffers: the raw action (4,), float32."""
        t0 = time.perf_counter()
        options = self._run_options
        try:
            out = self.session.run(self._outputs, self._feeds, options)[0]
        finally:
            if options.terminate:  # a terminated run's flag must not stop the next one
                self._run_options = _run_options()
        self.last_infer_s = time.perf_counter() - t0
        a = out[0]
        if self._commands is not None and action_is_finite(a):  # the next ticks' past commands
            self._commands.push_action(self._clock, a)
        return a

    def terminate(self) -> None:
        """Stop the run in flight (from another thread): onnxruntime checks the flag between
        nodes, and run() raises. The watchdog calls it when the deadline passed."""
        self._run_options.terminate = True

    def infer(self, pose: Pose, setpoint: Setpoint, dt: float) -> np.ndarray:
        """prepare + run: the raw action (roll, pitch, throttle, yaw; normalized sticks,
        possibly non-finite or out of range)."""
        self.prepare(pose, setpoint, dt)
        return self.run()
