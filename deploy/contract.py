"""The observation/action contract between a trained policy and the drone that flies it.

A policy exported to ONNX carries this contract as JSON in the model's metadata
(`metadata_props[CONTRACT_KEY]`), so deployment needs nothing else: what the inputs are, in
which order and units, at what rate, how many past frames, which channel map its sticks are
for, and which dataset it learned from. Normalization lives inside the ONNX graph (inputs
are raw SI units), the stats are kept here for inspection.

Feature vectors (one frame; the same names are the LeRobot dataset's feature names):

- ``observation.state`` = STATE_NAMES: pose in the T265 frame (pilot.highlevel.frames: x right, y up,
  z back of the initial heading; m, m/s, rad, rad/s);
- ``observation.setpoint`` = SETPOINT_NAMES: the planner's s_hl with its feed-forward, same
  frame and units;
- ``action`` = ACTION_NAMES: the four sticks, normalized to [-1, 1] with the flight
  controller's signs (pilot.highlevel.shared.Sticks);
- ``observation.attitude`` = ATTITUDE_NAMES: the T265's roll and pitch (rad) and their rates
  (rad/s, d/dt of the angles), pilot.highlevel.shared.Attitude: orientation R = Ry(yaw)
  Rx(pitch) Rz(roll) in the T265 frame, pitch + = nose up, roll + = right side up. Its own
  feature, so observation.state keeps its 8 columns (every state policy and its ONNX as before).

ONNX signature (float32; B = batch, H = contract.history, K = contract.command_history):
    inputs  "state" [B, H, 8], "setpoint" [B, H, 8], and for image policies "image"
            [B, 3, height, width] (RGB, 0..1: ImageSpec; a graph may leave an input unread,
            as the cnn policy leaves "setpoint"); with K > 0 also "past_action" [B, K, 4]:
            the policy's own earlier outputs (ACTION_NAMES order, clamped to [-1, 1]) at
            now - K P .. now - P, P = command_period_s (deploy.history.pick_past_commands),
            oldest first; at engage every slot holds the human's sticks (integral action
            against battery sag without the setpoint: the hover throttle is in them);
            with attitude_names (= ATTITUDE_NAMES; empty: no such input, as in every
            contract before it) also "attitude" [B, H, 4], the same frames as "state";
    output  "action" [B, 4] (normalized sticks).
Frame H-1 is the newest; frames are 1 / rate_hz apart.

Pure: no torch, no onnxruntime (deploy.runtime loads models; train.export writes them).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

import numpy as np

from pilot.highlevel.shared import Pose, Setpoint, Sticks
from deploy.errors import DeployError

CONTRACT_KEY = "cyberpilot.contract"
CONTRACT_VERSION = 1

STATE_NAMES: tuple[str, ...] = ("x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "yaw_rad", "yaw_rate_rad_s")
SETPOINT_NAMES: tuple[str, ...] = ("x_d_m", "y_d_m", "z_d_m", "yaw_d_rad",
                                   "vx_d_m_s", "vy_d_m_s", "vz_d_m_s", "yaw_rate_d_rad_s")  # fmt: skip
ACTION_NAMES: tuple[str, ...] = ("roll", "pitch", "throttle", "yaw")
ATTITUDE_NAMES: tuple[str, ...] = ("roll_rad", "pitch_rad", "roll_rate_rad_s", "pitch_rate_rad_s")
POLICY_TYPES = ("mlp", "history", "cnn")


class ContractError(DeployError, ValueError):
    """A model's contract is missing, malformed, or does not match what the drone provides."""


def state_vector(pose: Pose, out: np.ndarray | None = None) -> np.ndarray:
    """Pose -> observation.state (STATE_NAMES order), float32. `out` is filled in place."""
    v = out if out is not None else np.empty(len(STATE_NAMES), np.float32)
    v[0:3] = pose.position
    v[3:6] = pose.velocity
    v[6] = pose.yaw
    v[7] = pose.yaw_rate
    return v


def attitude_vector(pose: Pose, out: np.ndarray | None = None) -> np.ndarray:
    """Pose.attitude -> observation.attitude (ATTITUDE_NAMES order), float32. ContractError
    where the pose has none (a source that gives no orientation)."""
    a = pose.attitude
    if a is None:
        raise ContractError("the pose has no attitude (roll, pitch and their rates): its source gives no orientation")
    v = out if out is not None else np.empty(len(ATTITUDE_NAMES), np.float32)
    v[0], v[1], v[2], v[3] = a.roll, a.pitch, a.roll_rate, a.pitch_rate
    return v


def setpoint_vector(sp: Setpoint, out: np.ndarray | None = None) -> np.ndarray:
    """Setpoint -> observation.setpoint (SETPOINT_NAMES order), float32."""
    v = out if out is not None else np.empty(len(SETPOINT_NAMES), np.float32)
    v[0:3] = sp.position
    v[3] = sp.yaw
    v[4:7] = sp.velocity
    v[7] = sp.yaw_rate
    return v


def action_is_finite(action) -> bool:
    """All four raw action values (ACTION_NAMES order) are finite, no NaN or inf: the one
    check of a policy's output, made by the runtime's compute and by the guard."""
    return math.isfinite(action[0]) and math.isfinite(action[1]) and math.isfinite(action[2]) \
        and math.isfinite(action[3])


def action_to_sticks(action) -> Sticks:
    """action (ACTION_NAMES order, normalized) -> Sticks (clamped to [-1, 1] by Sticks)."""
    r, p, t, y = (float(a) for a in action)
    return Sticks(roll=r, pitch=p, throttle=t, yaw=y)


def sticks_to_action(sticks: Sticks) -> np.ndarray:
    return np.array([sticks.roll, sticks.pitch, sticks.throttle, sticks.yaw], np.float32)


IMAGE_CHANNELS = "RGB"
IMAGE_RESIZE = ("area",)


@dataclass(frozen=True)
class ImageSpec:
    """The image input of a cnn policy: "image" [B, 3, height, width] float32, channels in
    `channels` order, pixel values x `scale` (uint8 / 255 = 0..1; any further normalization is
    inside the graph). The drone feeds the newest camera frame at each tick; a frame of
    another size is resized to height x width by `resize` ("area": cv2.INTER_AREA, what
    train.convert does to recorded frames). rate_hz: the camera rate the policy learned at
    (frames older than the runtime's max_image_age_s, or repeated unchanged, are breaches)."""

    # the dataset's camera key
    key: str = "observation.images.fpv"
    # pixels
    height: int = 96
    width: int = 128
    channels: str = IMAGE_CHANNELS
    scale: float = 1.0 / 255.0
    # Hz: the camera's frame rate in the training data
    rate_hz: float = 30.0
    resize: str = "area"

    def __post_init__(self) -> None:
        if not (isinstance(self.height, int) and isinstance(self.width, int) and self.height >= 8 and self.width >= 8):
            raise ContractError(f"contract image size must be integers >= 8 (pixels), got {self.height}x{self.width}")
        if self.channels != IMAGE_CHANNELS:
            raise ContractError(f"contract image channels must be {IMAGE_CHANNELS!r} (the camera's order), got {self.channels!r}")
        if not (isinstance(self.scale, (int, float)) and math.isfinite(self.scale) and self.scale > 0):
            raise ContractError(f"contract image scale must be a positive number, got {self.scale!r}")
        if not (isinstance(self.rate_hz, (int, float)) and math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ContractError(f"contract image rate_hz must be a positive number (Hz), got {self.rate_hz!r}")
        if self.resize not in IMAGE_RESIZE:
            raise ContractError(f"contract image resize must be one of {IMAGE_RESIZE}, got {self.resize!r}")


@dataclass(frozen=True)
class PolicyContract:
    policy_type: str
    # Hz: how often the policy expects to be called (the dataset's fps); frames of the
    # history are 1 / rate_hz apart
    rate_hz: float
    # frames of state/setpoint the model sees (1 = the current frame only)
    history: int = 1
    state_names: tuple[str, ...] = STATE_NAMES
    setpoint_names: tuple[str, ...] = SETPOINT_NAMES
    action_names: tuple[str, ...] = ACTION_NAMES
    # channel map the sticks are for (pilot.rc.channels names: "AETR", "TAER", ...)
    channel_map: str = "AETR"
    # camera input (cnn policies), or None
    image: ImageSpec | None = None
    # the dataset the model learned from (repo id or path) and its feature stats
    # ({"observation.state": {"mean": [...], "std": [...]}, ...}), informative only
    source_dataset: str = ""
    stats: Mapping[str, Any] = field(default_factory=dict)
    version: int = CONTRACT_VERSION
    # integral trim the policy was validated with (deploy.trim: throttle_ki stick/(m s),
    # throttle_limit stick, setpoint_ki 1/s (x, z), setpoint_limit_m m, seed_from_human), or
    # None: the bare policy flies
    trim: Mapping[str, Any] | None = None
    # the policy's own past commands it is fed ("past_action" [B, K, 4]; 0: no such input,
    # as in every contract before it) and s between them
    command_history: int = 0
    command_period_s: float = 0.5
    # the attitude features the policy reads ("attitude" [B, H, 4] in ATTITUDE_NAMES order),
    # or () for none (every contract before them)
    attitude_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.policy_type not in POLICY_TYPES:
            raise ContractError(f"contract policy_type must be one of {POLICY_TYPES}, got {self.policy_type!r}")
        if not (isinstance(self.rate_hz, (int, float)) and math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ContractError(f"contract rate_hz must be a positive number (Hz), got {self.rate_hz!r}")
        if not (isinstance(self.history, int) and self.history >= 1):
            raise ContractError(f"contract history must be an integer >= 1 (frames), got {self.history!r}")
        if not (isinstance(self.command_history, int) and self.command_history >= 0):
            raise ContractError(f"contract command_history must be an integer >= 0 (commands), got {self.command_history!r}")
        if not (isinstance(self.command_period_s, (int, float)) and math.isfinite(self.command_period_s)
                and self.command_period_s > 0):
            raise ContractError(f"contract command_period_s must be a positive number (s), got {self.command_period_s!r}")
        if self.version != CONTRACT_VERSION:
            raise ContractError(f"contract version {self.version!r} is not supported (this build reads {CONTRACT_VERSION})")
        if self.trim is not None and not isinstance(self.trim, Mapping):
            raise ContractError(f"contract trim must be an object of gains or null, got {self.trim!r}")
        if self.attitude_names and self.image is None:
            raise ContractError(f"contract attitude_names: only an image policy reads the attitude, not {self.policy_type!r}")
        if (self.policy_type == "cnn") != (self.image is not None):
            raise ContractError(f"contract: a {self.policy_type!r} policy {'needs' if self.policy_type == 'cnn' else 'takes no'} image spec")

    def to_json(self) -> str:
        d = asdict(self)
        if not self.command_history:  # as contracts were before the field: older builds read it
            del d["command_history"], d["command_period_s"]
        if not self.attitude_names:  # likewise
            del d["attitude_names"]
        return json.dumps(d, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "PolicyContract":
        try:
            d = json.loads(text)
        except (TypeError, json.JSONDecodeError) as e:
            raise ContractError(f"contract is not valid JSON: {e}") from None
        if not isinstance(d, dict):
            raise ContractError(f"contract must be a JSON object, got {type(d).__name__}")
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise ContractError(f"contract has unknown fields {sorted(unknown)}")
        missing = {"policy_type", "rate_hz"} - set(d)
        if missing:
            raise ContractError(f"contract lacks required fields {sorted(missing)}")
        for k in ("state_names", "setpoint_names", "action_names", "attitude_names"):
            if k in d:
                d[k] = tuple(d[k])
        if d.get("image") is not None:
            if not isinstance(d["image"], dict) or set(d["image"]) - set(ImageSpec.__dataclass_fields__):
                raise ContractError(f"contract image must be an object with fields {sorted(ImageSpec.__dataclass_fields__)}, "
                                    f"got {d['image']!r}")
            d["image"] = ImageSpec(**d["image"])
        return cls(**d)

    def check_compatible(self, channel_map: str = "AETR") -> None:
        """Raise ContractError unless this build can feed the model: same feature names and
        order as the drone provides, and the drone's channel map."""
        for what, got, want in (("state", self.state_names, STATE_NAMES),
                                ("setpoint", self.setpoint_names, SETPOINT_NAMES),
                                ("action", self.action_names, ACTION_NAMES),
                                ("attitude", self.attitude_names, ATTITUDE_NAMES if self.attitude_names else ())):  # fmt: skip
            if tuple(got) != want:
                raise ContractError(f"model's {what} features {list(got)} differ from the drone's {list(want)}")
        if self.channel_map != channel_map:
            raise ContractError(f"model was trained for channel map {self.channel_map}, the drone uses {channel_map}")
