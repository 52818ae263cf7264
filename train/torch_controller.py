"""A trained torch policy (checkpoint) as a pilot.control.Controller, for evaluation in the sim
without exporting: `TorchPolicyController(policy, rate_hz)`.

Called by the control task at its own rate (100 Hz), it infers on every call; the policy's
history is frames 1 / rate_hz apart (the dataset's fps), newest last, picked from the poses
seen so far (the newest one at or before each frame's time), and padded with the oldest
frame at the start of an engagement, as training pads with the episode's first frame.
Pose and setpoint: T265 frame, SI units (deploy.contract); the output: Sticks.

`IntegralTrim(controller)` wraps any Controller (this one, deploy.runtime.OnnxPolicy, ...)
with integral action on the position error: a behaviour-cloned policy is a map from what it
sees (state and setpoint, no voltage, no past sticks) to sticks, so it cannot know the hover
thrust of today's battery, which the demonstrator's integrator absorbed, and settles with an
altitude offset. The trim adds ki * integral(y_d - y) to the throttle, as the PID expert's
vertical integrator does; no voltage input, no change to the model or its contract.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque

import numpy as np

from deploy.contract import SETPOINT_NAMES, STATE_NAMES, action_to_sticks, setpoint_vector, state_vector
from pilot.shared import Pose, Setpoint, Sticks


class IntegralTrim:
    """Controller wrapper adding the integral action a behaviour-cloned policy lacks.

    - throttle: + throttle_ki * integral(y_d - y) dt (stick units), the way the PID expert's
      vertical integrator holds the hover thrust of the day's battery;
    - horizontal: the setpoint handed to the policy moves by setpoint_ki * integral(setpoint -
      position) dt per T265 axis (x right, z back), for steady wind or trim.
    Both integrals are clamped (throttle_limit stick, setpoint_limit_m m) and reset on engage;
    with seed_from_human the throttle integral starts so that the first throttle equals the
    human's at engage (bumpless, as the PID seeds its integrator: the human's throttle is the
    best guess of today's hover thrust). throttle_ki: stick / (m s); setpoint_ki: 1/s per axis (x, z)."""

    def __init__(self, controller, throttle_ki: float = 0.25, throttle_limit: float = 0.4,
                 setpoint_ki: tuple[float, float] = (0.0, 0.0), setpoint_limit_m: float = 0.3,
                 seed_from_human: bool = True):
        if not (math.isfinite(throttle_ki) and throttle_ki >= 0 and throttle_limit > 0):
            raise ValueError(f"IntegralTrim throttle_ki must be >= 0 stick/(m s) and throttle_limit > 0, "
                             f"got {throttle_ki!r}, {throttle_limit!r}")
        if len(setpoint_ki) != 2 or any(not (math.isfinite(k) and k >= 0) for k in setpoint_ki) or setpoint_limit_m <= 0:
            raise ValueError(f"IntegralTrim setpoint_ki must be 2 gains >= 0 (1/s) and setpoint_limit_m > 0, "
                             f"got {setpoint_ki!r}, {setpoint_limit_m!r}")
        self.inner = controller
        self.throttle_ki, self.throttle_limit = float(throttle_ki), float(throttle_limit)
        self.setpoint_ki = np.array([setpoint_ki[0], 0.0, setpoint_ki[1]])
        self.setpoint_limit_m = float(setpoint_limit_m)
        self.seed_from_human = seed_from_human
        self.throttle_trim = 0.0  # stick
        self.shift = np.zeros(3)  # m, T265 frame
        self._seed_throttle: float | None = None  # the human's throttle at engage, until the first tick

    def __getattr__(self, name):  # attach(), events, contract, ... of the wrapped controller
        return getattr(self.inner, name)

    def _clear(self) -> None:
        self.throttle_trim = 0.0
        self.shift[:] = 0.0
        self._seed_throttle = None

    def reset(self, pose: Pose | None = None) -> None:
        self._clear()
        self.inner.reset(pose)

    def engage(self, human_sticks: Sticks, pose: Pose | None = None) -> None:
        self._clear()
        if self.seed_from_human:
            self._seed_throttle = human_sticks.throttle
        self.inner.engage(human_sticks, pose)

    def _moved(self, pose: Pose, setpoint: Setpoint, dt: float) -> Setpoint:
        """Advance the integrals by dt; the setpoint to hand to the policy."""
        err = np.asarray(setpoint.position) - np.asarray(pose.position)
        lim = self.throttle_limit
        self.throttle_trim = min(lim, max(-lim, self.throttle_trim + self.throttle_ki * float(err[1]) * dt))
        if self.setpoint_ki.any():
            self.shift = np.clip(self.shift + self.setpoint_ki * err * dt, -self.setpoint_limit_m, self.setpoint_limit_m)
            setpoint = dataclasses.replace(setpoint, position=tuple(np.asarray(setpoint.position) + self.shift))
        return setpoint

    def _seed(self, throttle: float) -> None:
        if self._seed_throttle is not None and math.isfinite(throttle):
            lim = self.throttle_limit
            self.throttle_trim = min(lim, max(-lim, self._seed_throttle - throttle))
            self._seed_throttle = None

    def compute(self, pose: Pose, setpoint: Setpoint, dt: float) -> Sticks:
        s = self.inner.compute(pose, self._moved(pose, setpoint, dt), dt)
        self._seed(s.throttle)
        return Sticks(roll=s.roll, pitch=s.pitch, throttle=s.throttle + self.throttle_trim, yaw=s.yaw)

    def infer(self, pose: Pose, setpoint: Setpoint, dt: float) -> np.ndarray:
        """The raw-action call (deploy.guard.GuardedController uses it): the inner policy's
        action (4,) with the trim added to the throttle; non-finite values pass through for
        the guard to judge."""
        a = np.array(self.inner.infer(pose, self._moved(pose, setpoint, dt), dt), dtype=np.float32)
        self._seed(float(a[2]))
        a[2] += self.throttle_trim
        return a


class TorchPolicyController:
    """policy: a train.policies.PilotPolicy; rate_hz: its dataset's fps (Hz)."""

    def __init__(self, policy, rate_hz: float, threads: int | None = 1):
        import torch  # here, so IntegralTrim above imports without torch (on board)

        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0 Hz, got {rate_hz!r}")
        self.policy = policy.eval()
        self.rate_hz = float(rate_hz)
        self.history = policy.history
        if threads is not None:
            torch.set_num_threads(threads)
        self._frames: deque = deque()  # (t s, state [8], setpoint [8]) newest last
        self._span = (self.history - 1) / self.rate_hz  # s of past the policy looks at
        self._clock = 0.0
        self._torch = torch
        self._state_in = torch.zeros(1, self.history, len(STATE_NAMES))
        self._setpoint_in = torch.zeros(1, self.history, len(SETPOINT_NAMES))

    @classmethod
    def from_checkpoint(cls, path, threads: int | None = 1) -> "TorchPolicyController":
        from train.trainer import load_checkpoint

        policy, meta = load_checkpoint(path)
        return cls(policy, float(meta["contract"]["rate_hz"]), threads)

    def reset(self, pose: Pose | None = None) -> None:
        self._frames.clear()
        self._clock = 0.0

    def engage(self, human_sticks: Sticks, pose: Pose | None = None) -> None:
        self.reset(pose)

    def _push(self, pose: Pose, setpoint: Setpoint, dt: float) -> None:
        if self._frames:
            self._clock += dt
        self._frames.append((self._clock, state_vector(pose), setpoint_vector(setpoint)))
        # keep one frame older than the span, so the oldest slot always has a frame at or before it
        while len(self._frames) > 2 and self._frames[1][0] <= self._clock - self._span - 1e-9:
            self._frames.popleft()

    def _fill(self) -> None:
        frames = self._frames
        k = len(frames) - 1
        for j in range(self.history - 1, -1, -1):  # newest slot first, walking back in time
            t_j = self._clock - (self.history - 1 - j) / self.rate_hz
            while k > 0 and frames[k][0] > t_j + 1e-9:
                k -= 1
            self._state_in[0, j] = self._torch.from_numpy(frames[k][1])
            self._setpoint_in[0, j] = self._torch.from_numpy(frames[k][2])

    def infer(self, pose: Pose, setpoint: Setpoint, dt: float) -> np.ndarray:
        """The raw action (4,) for this tick."""
        self._push(pose, setpoint, dt)
        self._fill()
        with self._torch.no_grad():
            return self.policy(self._state_in, self._setpoint_in)[0].numpy()

    def compute(self, pose: Pose, setpoint: Setpoint, dt: float) -> Sticks:
        return action_to_sticks(self.infer(pose, setpoint, dt))
