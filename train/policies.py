"""Pilot policies in torch. Every policy takes the contract's raw inputs and returns sticks:

    action = policy(state, setpoint)   # state, setpoint [B, H, 8] (deploy.contract order, SI
                                       # units, T265 frame); action [B, 4] in [-1, 1]

so the exported ONNX graph is the whole policy (features and normalization included) and the
drone feeds it raw pose and setpoint.

Observation features (per frame, `observation_features`), chosen so the same manoeuvre looks
the same wherever and whichever way the drone faces:
    0-2   position error setpoint - position, in the heading frame (right, up, back), m
    3-5   velocity in the heading frame, m/s
    6-8   setpoint velocity feed-forward in the heading frame, m/s
    9     yaw error wrap(psi_d - psi), rad
    10    yaw rate, rad/s
    11    yaw-rate feed-forward, rad/s
The heading frame is pilot.highlevel.frames' (T265 axes turned about y by the current yaw psi).
Absolute position and yaw are not features: a policy should not learn where the room is.

Normalization: features and actions are standardized with the training set's mean and std,
held as buffers (saved in the checkpoint, baked into the ONNX graph). The network predicts
the normalized action; `forward` de-normalizes and clamps it to the stick range.

Policies (`POLICIES`):
    mlp      the newest frame only (history 1)
    history  a stack of the last H frames (default 5 = 0.08 s at 50 Hz), flattened into an MLP:
             it sees velocities change, so it damps better (measured: bench/bench_train.py;
             10 frames fitted the demonstrator's delayed reactions and flew worse)
    cnn      flies from the FPV camera: action = policy(state, setpoint, image), image
             [B, 3, height, width] RGB 0..1 (deploy.contract ImageSpec). A small convolutional
             encoder (4 conv layers, stride 8 in all, flattened so the marker's place in the
             frame is kept) and an MLP head that also gets the on-board inertial signals
             (CNN_INERTIAL: T265 velocity in the heading frame, yaw rate; the last `history`
             frames). The setpoint is never read: the task is defined by what the camera
             sees (train.visual_task). Inside the model: the pixels' per-channel
             standardization (dataset stats) and, in training mode only, augmentation
             (ImageAugment: shifts and crops, brightness and contrast, noise).
             With command_history K > 0 it also gets its own past commands
             (action = policy(state, setpoint, image, past_action), past_action [B, K, 4]:
             deploy.contract) and reads their throttle, standardized like the action: the
             hover throttle the battery's charge asks for is in it, which no image shows
             (integral action without the setpoint). Roll, pitch and yaw are not read: they
             carry no such bias, and copying them would only echo the last command.
             With attitude=True it also reads the T265's roll and pitch and their rates
             (action = policy(state, setpoint, image, past_action, attitude), attitude
             [B, H, 4] in deploy.contract ATTITUDE_NAMES order, rad and rad/s; the same
             frames as state), standardized with the dataset's stats: the camera is fixed to
             the body, so the marker's place in the image moves with the tilt, which the
             network can only tell from an offset when it knows the tilt.
"""

from __future__ import annotations

import torch
from torch import nn

FEATURE_NAMES = ("err_right_m", "err_up_m", "err_back_m", "vel_right_m_s", "vel_up_m_s", "vel_back_m_s",
                 "ff_right_m_s", "ff_up_m_s", "ff_back_m_s", "yaw_err_rad", "yaw_rate_rad_s", "yaw_rate_ff_rad_s")
N_FEATURES = len(FEATURE_NAMES)
N_ACTIONS = 4
STD_FLOOR = 1e-3  # below this a feature is treated as constant (std 1, so it passes through centred)


def _to_heading(v: torch.Tensor, c: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """T265 vectors [..., 3] -> heading frame at yaw (cos c, sin s): pilot.highlevel.frames.t265_to_heading."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return torch.stack((c * x - s * z, y, s * x + c * z), dim=-1)


def observation_features(state: torch.Tensor, setpoint: torch.Tensor) -> torch.Tensor:
    """[..., 8] state and setpoint (deploy.contract order) -> [..., N_FEATURES] (FEATURE_NAMES)."""
    psi = state[..., 6]
    c, s = torch.cos(psi), torch.sin(psi)
    err = _to_heading(setpoint[..., 0:3] - state[..., 0:3], c, s)
    vel = _to_heading(state[..., 3:6], c, s)
    ff = _to_heading(setpoint[..., 4:7], c, s)
    d = setpoint[..., 3] - psi
    yaw_err = torch.atan2(torch.sin(d), torch.cos(d))  # wrapped to (-pi, pi]
    return torch.cat((err, vel, ff, yaw_err[..., None], state[..., 7:8], setpoint[..., 7:8]), dim=-1)


class Standardizer(nn.Module):
    """(x - mean) / std with buffers; std below STD_FLOOR is replaced by 1."""

    def __init__(self, size: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(size))
        self.register_buffer("std", torch.ones(size))

    def set_stats(self, mean, std) -> None:
        mean = torch.as_tensor(mean, dtype=torch.float32).reshape(self.mean.shape)
        std = torch.as_tensor(std, dtype=torch.float32).reshape(self.std.shape)
        if not (torch.isfinite(mean).all() and torch.isfinite(std).all()):
            raise ValueError("normalization stats must be finite")
        self.mean.copy_(mean)
        self.std.copy_(torch.where(std < STD_FLOOR, torch.ones_like(std), std))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def inverse(self, y: torch.Tensor) -> torch.Tensor:
        return y * self.std + self.mean


def _mlp(n_in: int, hidden: tuple[int, ...], n_out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(n_in, h), nn.SiLU()]
        n_in = h
    layers.append(nn.Linear(n_in, n_out))
    return nn.Sequential(*layers)


class PilotPolicy(nn.Module):
    """Base: features -> standardize -> network -> de-standardize -> clamp to [-1, 1]."""

    policy_type = ""

    def __init__(self, history: int, hidden: tuple[int, ...] = (256, 256)):
        super().__init__()
        if not (isinstance(history, int) and history >= 1):
            raise ValueError(f"history must be an integer >= 1 (frames), got {history!r}")
        if not hidden or any(int(h) < 1 for h in hidden):
            raise ValueError(f"hidden must be a non-empty tuple of layer widths >= 1, got {hidden!r}")
        self.history = history
        self.hidden = tuple(int(h) for h in hidden)
        self.obs_norm = Standardizer(N_FEATURES)
        self.action_norm = Standardizer(N_ACTIONS)

    def config(self) -> dict:
        """Constructor arguments (JSON), so `build_policy(type, **config)` rebuilds the network."""
        return {"history": self.history, "hidden": list(self.hidden)}

    def features(self, state: torch.Tensor, setpoint: torch.Tensor) -> torch.Tensor:
        """[B, H, 8] x2 -> standardized features [B, H', N_FEATURES] of the frames this policy uses."""
        if state.shape[-2] != self.history or setpoint.shape[-2] != self.history:
            raise ValueError(f"{self.policy_type} policy takes {self.history} frames, got state "
                             f"{tuple(state.shape)} and setpoint {tuple(setpoint.shape)}")
        return self.obs_norm(observation_features(state, setpoint))

    def net_forward(self, feats: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward_normalized(self, state: torch.Tensor, setpoint: torch.Tensor) -> torch.Tensor:
        """The network's output: the normalized action (what the loss compares), [B, 4]."""
        return self.net_forward(self.features(state, setpoint))

    def forward(self, state: torch.Tensor, setpoint: torch.Tensor, normalized: bool = False) -> torch.Tensor:
        """Sticks [B, 4] in [-1, 1] from raw state and setpoint [B, H, 8] (normalized=True: the
        network's standardized output instead, for the loss; DDP needs it through forward)."""
        if normalized:
            return self.forward_normalized(state, setpoint)
        return torch.clamp(self.action_norm.inverse(self.forward_normalized(state, setpoint)), -1.0, 1.0)


class MlpPolicy(PilotPolicy):
    policy_type = "mlp"

    def __init__(self, history: int = 1, hidden: tuple[int, ...] = (256, 256)):
        if history != 1:
            raise ValueError(f"an mlp policy sees one frame (history 1), got history {history}; use 'history'")
        super().__init__(1, hidden)
        self.net = _mlp(N_FEATURES, self.hidden, N_ACTIONS)

    def net_forward(self, feats: torch.Tensor) -> torch.Tensor:
        return self.net(feats[:, -1, :])


class HistoryPolicy(PilotPolicy):
    policy_type = "history"

    def __init__(self, history: int = 10, hidden: tuple[int, ...] = (256, 256)):
        super().__init__(history, hidden)
        self.net = _mlp(N_FEATURES * history, self.hidden, N_ACTIONS)

    def net_forward(self, feats: torch.Tensor) -> torch.Tensor:
        return self.net(feats.reshape(feats.shape[0], -1))


# the observation features (FEATURE_NAMES indexes) the cnn policy gets besides the image:
# on-board inertial signals only (T265 velocity in the heading frame, yaw rate), nothing of the goal
CNN_INERTIAL = (3, 4, 5, 10)
# (height, width) of the cnn policy's image, pixels
DEFAULT_IMAGE_SIZE = (48, 64)
# the attitude input's width: roll, pitch, roll rate, pitch rate (deploy.contract ATTITUDE_NAMES)
N_ATTITUDE = 4


class ImageAugment(nn.Module):
    """Training-time augmentation of a batch [B, 3, H, W] (RGB 0..1), per sample: a crop of
    crop_min..1 of the frame shifted by up to shift_px pixels and resized back (bilinear,
    border pixels repeated), brightness x(1 +- brightness) +- brightness/3, contrast
    x(1 +- contrast) about the image mean, a per-channel gain x(1 +- color) (tinted light and
    walls), Gaussian noise of std 0..noise. Identity in eval mode (so the exported graph has
    none of it)."""

    def __init__(self, shift_px: float = 3.0, crop_min: float = 0.9, brightness: float = 0.3,
                 contrast: float = 0.25, color: float = 0.15, noise: float = 0.03):
        super().__init__()
        self.shift_px, self.crop_min = shift_px, crop_min
        self.brightness, self.contrast, self.color, self.noise = brightness, contrast, color, noise

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return x
        b, _, h, w = x.shape
        dev = x.device
        scale = self.crop_min + (1.0 - self.crop_min) * torch.rand(b, device=dev)
        # grid_sample's coordinates span -1..1 over the frame: a pixel is 2 / size of them
        tx = (torch.rand(b, device=dev) * 2 - 1) * self.shift_px * 2.0 / w
        ty = (torch.rand(b, device=dev) * 2 - 1) * self.shift_px * 2.0 / h
        theta = torch.zeros(b, 2, 3, device=dev)
        theta[:, 0, 0], theta[:, 1, 1], theta[:, 0, 2], theta[:, 1, 2] = scale, scale, tx, ty
        grid = nn.functional.affine_grid(theta, list(x.shape), align_corners=False)
        x = nn.functional.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=False)
        gain = 1.0 + (torch.rand(b, 1, 1, 1, device=dev) * 2 - 1) * self.brightness
        bias = (torch.rand(b, 1, 1, 1, device=dev) * 2 - 1) * self.brightness / 3.0
        c = 1.0 + (torch.rand(b, 1, 1, 1, device=dev) * 2 - 1) * self.contrast
        mean = x.mean(dim=(1, 2, 3), keepdim=True)
        x = (x - mean) * c + mean
        tint = 1.0 + (torch.rand(b, 3, 1, 1, device=dev) * 2 - 1) * self.color
        x = x * (gain * tint) + bias
        x = x + torch.randn_like(x) * (torch.rand(b, 1, 1, 1, device=dev) * self.noise)
        return x.clamp(0.0, 1.0)


class CnnPolicy(PilotPolicy):
    """Sticks from the FPV image and the inertial signals (see the module doc)."""

    policy_type = "cnn"

    def __init__(self, history: int = 1, hidden: tuple[int, ...] = (128,),
                 image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE, channels: tuple[int, ...] = (16, 32, 32, 32),
                 embedding: int = 128, augment: bool = True, command_history: int = 0,
                 command_period_s: float = 0.5, attitude: bool = False):
        super().__init__(history, hidden)
        self.attitude_enabled = bool(attitude)
        if not (isinstance(command_history, int) and command_history >= 0):
            raise ValueError(f"cnn command_history must be an integer >= 0 (past commands), got {command_history!r}")
        if not command_period_s > 0:
            raise ValueError(f"cnn command_period_s must be > 0 s, got {command_period_s!r}")
        self.command_history = command_history
        self.command_period_s = float(command_period_s)
        h, w = (int(v) for v in image_size)
        if h < 16 or w < 16:
            raise ValueError(f"cnn image_size must be at least 16 x 16 pixels, got {image_size!r}")
        if len(channels) != 4 or any(int(c) < 1 for c in channels):
            raise ValueError(f"cnn channels must be 4 layer widths >= 1, got {channels!r}")
        self.image_size = (h, w)
        self.channels = tuple(int(c) for c in channels)
        self.embedding = int(embedding)
        self.augment_enabled = bool(augment)
        self.pixel_norm = Standardizer(3)
        self.pixel_norm.set_stats([0.5] * 3, [0.25] * 3)
        self.augment = ImageAugment() if augment else nn.Identity()
        c0, c1, c2, c3 = self.channels
        self.encoder = nn.Sequential(
            nn.Conv2d(3, c0, 5, stride=2, padding=2), nn.SiLU(),
            nn.Conv2d(c0, c1, 3, stride=2, padding=1), nn.SiLU(),
            nn.Conv2d(c1, c2, 3, stride=2, padding=1), nn.SiLU(),
            nn.Conv2d(c2, c3, 3, stride=1, padding=1), nn.SiLU(),
            nn.Flatten())  # fmt: skip
        with torch.no_grad():
            n_flat = self.encoder(torch.zeros(1, 3, h, w)).shape[1]
        self.project = nn.Sequential(nn.Linear(n_flat, self.embedding), nn.SiLU())
        self.register_buffer("inertial_index", torch.tensor(CNN_INERTIAL, dtype=torch.long), persistent=False)
        n_att = N_ATTITUDE * history if self.attitude_enabled else 0
        if self.attitude_enabled:  # in the checkpoint only when read: older checkpoints load as before
            self.attitude_norm = Standardizer(N_ATTITUDE)
        self.head = _mlp(self.embedding + len(CNN_INERTIAL) * history + n_att + command_history, self.hidden,
                         N_ACTIONS)

    def config(self) -> dict:
        return {**super().config(), "image_size": list(self.image_size), "channels": list(self.channels),
                "embedding": self.embedding, "augment": self.augment_enabled,
                "command_history": self.command_history, "command_period_s": self.command_period_s,
                **({"attitude": True} if self.attitude_enabled else {})}

    def inertial(self, state: torch.Tensor) -> torch.Tensor:
        """[B, H, 8] state -> standardized [B, H, len(CNN_INERTIAL)]: heading-frame velocity and
        yaw rate (observation_features' columns, its stats), without touching the setpoint."""
        if state.shape[-2] != self.history:
            raise ValueError(f"cnn policy takes {self.history} frames of state, got {tuple(state.shape)}")
        psi = state[..., 6]
        vel = _to_heading(state[..., 3:6], torch.cos(psi), torch.sin(psi))
        raw = torch.cat((vel, state[..., 7:8]), dim=-1)
        i = self.inertial_index
        return (raw - self.obs_norm.mean[i]) / self.obs_norm.std[i]

    def encode(self, image: torch.Tensor) -> torch.Tensor:
        """[B, 3, H, W] RGB 0..1 -> [B, embedding] (augmented in training mode)."""
        if tuple(image.shape[-3:]) != (3, *self.image_size):
            raise ValueError(f"cnn policy takes images [B, 3, {self.image_size[0]}, {self.image_size[1]}] (RGB 0..1), "
                             f"got {tuple(image.shape)}")
        x = self.augment(image)
        x = (x - self.pixel_norm.mean[:, None, None]) / self.pixel_norm.std[:, None, None]
        return self.project(self.encoder(x))

    def past_throttle(self, past_action: torch.Tensor | None) -> torch.Tensor:
        """[B, K, 4] own past commands -> [B, K] their throttle, standardized like the action."""
        k = self.command_history
        if past_action is None or tuple(past_action.shape[-2:]) != (k, N_ACTIONS):
            raise ValueError(f"cnn policy with command_history {k} takes past_action [B, {k}, {N_ACTIONS}], got "
                             f"{None if past_action is None else tuple(past_action.shape)}")
        return (past_action[..., 2] - self.action_norm.mean[2]) / self.action_norm.std[2]

    def tilt(self, attitude: torch.Tensor | None) -> torch.Tensor:
        """[B, H, 4] roll, pitch, their rates (ATTITUDE_NAMES) -> standardized [B, H * 4]."""
        if attitude is None or tuple(attitude.shape[-2:]) != (self.history, N_ATTITUDE):
            raise ValueError(f"cnn policy with attitude takes attitude [B, {self.history}, {N_ATTITUDE}] (roll, pitch "
                             f"rad, their rates rad/s), got {None if attitude is None else tuple(attitude.shape)}")
        return self.attitude_norm(attitude).reshape(attitude.shape[0], -1)

    def forward_normalized(self, state: torch.Tensor, setpoint: torch.Tensor, image: torch.Tensor,
                           past_action: torch.Tensor | None = None,
                           attitude: torch.Tensor | None = None) -> torch.Tensor:
        parts = [self.encode(image), self.inertial(state).reshape(state.shape[0], -1)]
        if self.attitude_enabled:
            parts.append(self.tilt(attitude))
        if self.command_history:
            parts.append(self.past_throttle(past_action))
        return self.head(torch.cat(parts, dim=-1))

    def forward(self, state: torch.Tensor, setpoint: torch.Tensor, image: torch.Tensor,
                past_action: torch.Tensor | None = None, attitude: torch.Tensor | None = None,
                normalized: bool = False) -> torch.Tensor:
        """Sticks [B, 4] in [-1, 1] from state [B, H, 8], image [B, 3, h, w], (command_history
        > 0) its own past commands [B, K, 4] and (attitude) roll, pitch and their rates
        [B, H, 4] (setpoint: the contract's input, unused; normalized=True: the standardized
        output, for the loss)."""
        out = self.forward_normalized(state, setpoint, image, past_action, attitude)
        if normalized:
            return out
        return torch.clamp(self.action_norm.inverse(out), -1.0, 1.0)


POLICIES: dict[str, type[PilotPolicy]] = {"mlp": MlpPolicy, "history": HistoryPolicy, "cnn": CnnPolicy}
DEFAULT_HISTORY = {"mlp": 1, "history": 5, "cnn": 1}


def build_policy(policy_type: str, **config) -> PilotPolicy:
    """A fresh policy of a type (POLICIES) from its config (PilotPolicy.config())."""
    if policy_type not in POLICIES:
        raise ValueError(f"unknown policy type {policy_type!r}; known: {sorted(POLICIES)}")
    cls = POLICIES[policy_type]
    for k in ("hidden", "image_size", "channels"):
        if k in config:
            config[k] = tuple(config[k])
    return cls(**config)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())

