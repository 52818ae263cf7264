"""Integral trim around a behaviour-cloned policy: the integral action the policy lacks.

A policy cloned from demonstrations maps what it sees (state and setpoint; no voltage, no
past sticks) to sticks, so it cannot know the hover thrust of today's battery, which the
demonstrator's integrator absorbed, and settles with an altitude offset (and the battery
sags over a flight). `IntegralTrim` adds ki * integral(y_d - y) dt to the throttle, seeded
at engage from the human's throttle, as the PID expert's vertical integrator does: from its
mean over the last `seed_window_s` while the human flew (`HumanThrottleTask` feeds it on
board), else from the throttle at that instant.

Where the policy also ran in shadow over that window (`CyberPilotConfig.shadow_when_not_flying`),
the seed is the difference of the two means, human's minus policy's: the hover thrust the
policy lacks, with the policy's first correction left to fly. The bumpless seed (first throttle
= the human's) cancels that correction: handed a drone in its vertical swing, the policy asks
for the stop and the seed turns it into a bias that the slow integral takes seconds to undo
(the throttle flew 0.40-0.45 stick above the expert's label for 0.8 s, and a takeover followed;
README #16).

It is part of the pilot that was validated: `train.export` writes its gains into the
model's contract (`PolicyContract.trim`) and `deploy.cyber_pilot.build_cyber_pilot` wraps
the ONNX policy in it on board, so the drone flies what the sim evaluated. Pure numpy.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from typing import Any, Mapping

import numpy as np

from pilot.highlevel.shared import Pose, Setpoint, SharedState, Sticks

# The gains train.export puts in a contract (the ones the evaluation flies by default)
DEFAULT_TRIM: dict[str, Any] = {"throttle_ki": 0.25, "throttle_limit": 0.4, "setpoint_ki": (0.0, 0.0),
                                "setpoint_limit_m": 0.3, "seed_from_human": True, "seed_window_s": 1.0}


def trim_from_contract(controller, trim: Mapping[str, Any] | None):
    """controller wrapped in IntegralTrim with a contract's trim gains (None: unwrapped)."""
    if trim is None:
        return controller
    known = set(DEFAULT_TRIM)
    unknown = set(trim) - known
    if unknown:
        from deploy.contract import ContractError  # noqa: PLC0415

        raise ContractError(f"contract trim has unknown fields {sorted(unknown)} (known: {sorted(known)})")
    kw = {**DEFAULT_TRIM, **trim}
    kw["setpoint_ki"] = tuple(kw["setpoint_ki"])
    return IntegralTrim(controller, **kw)


def _mean(window: deque[tuple[float, float]]) -> float:
    return sum(v for _, v in window) / len(window)


class IntegralTrim:
    """Controller wrapper adding the integral action a behaviour-cloned policy lacks.

    - throttle: + throttle_ki * integral(y_d - y) dt (stick units), the way the PID expert's
      vertical integrator holds the hover thrust of the day's battery;
    - horizontal: the setpoint handed to the policy moves by setpoint_ki * integral(setpoint -
      position) dt per T265 axis (x right, z back), for steady wind or trim.
    Both integrals are clamped (throttle_limit stick, setpoint_limit_m m) and reset on engage;
    with seed_from_human the throttle integral starts so that the first throttle equals the
    human's at engage (bumpless, as the PID seeds its integrator: the human's throttle is the
    best guess of today's hover thrust), or, where the policy ran in shadow over the seed
    window, at the human's mean throttle minus the policy's (offset_seed: module doc). throttle_ki: stick / (m s); setpoint_ki: 1/s per axis (x, z)."""

    def __init__(self, controller, throttle_ki: float = 0.25, throttle_limit: float = 0.4,
                 setpoint_ki: tuple[float, float] = (0.0, 0.0), setpoint_limit_m: float = 0.3,
                 seed_from_human: bool = True, seed_window_s: float = 1.0):
        if not (math.isfinite(throttle_ki) and throttle_ki >= 0 and throttle_limit > 0):
            raise ValueError(f"IntegralTrim throttle_ki must be >= 0 stick/(m s) and throttle_limit > 0, "
                             f"got {throttle_ki!r}, {throttle_limit!r}")
        if len(setpoint_ki) != 2 or any(not (math.isfinite(k) and k >= 0) for k in setpoint_ki) or setpoint_limit_m <= 0:
            raise ValueError(f"IntegralTrim setpoint_ki must be 2 gains >= 0 (1/s) and setpoint_limit_m > 0, "
                             f"got {setpoint_ki!r}, {setpoint_limit_m!r}")
        if not (math.isfinite(seed_window_s) and seed_window_s >= 0):
            raise ValueError(f"IntegralTrim seed_window_s must be >= 0 s, got {seed_window_s!r}")
        self.inner = controller
        self.throttle_ki, self.throttle_limit = float(throttle_ki), float(throttle_limit)
        self.setpoint_ki = np.array([setpoint_ki[0], 0.0, setpoint_ki[1]])
        self.setpoint_limit_m = float(setpoint_limit_m)
        self.seed_from_human = seed_from_human
        self.seed_window_s = float(seed_window_s)
        self._human: deque[tuple[float, float]] = deque()  # (s, stick): the human's throttle, the last window
        self._own: deque[tuple[float, float]] = deque()  # (s, stick): the policy's own throttle in shadow, the same
        self.last_own_throttle: float | None = None  # stick: the policy's throttle of its latest call, before the trim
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

    def observe_human(self, t: float, throttle: float) -> None:
        """The human's throttle stick at t (s) while the human flies: the engage's seed is
        their mean over the last seed_window_s (older samples are dropped)."""
        self._push(self._human, t, throttle)

    def observe_own(self, t: float, throttle: float) -> None:
        """The policy's own throttle (its action before the trim) at t (s), run in shadow while
        the human flies: with the human's, the engage's seed is the difference of the means."""
        self._push(self._own, t, throttle)

    def _push(self, window: deque[tuple[float, float]], t: float, throttle: float) -> None:
        """(t, throttle) into a seed window, samples older than seed_window_s dropped."""
        if self.seed_window_s <= 0 or not math.isfinite(throttle):
            return
        if window and t < window[-1][0]:
            window.clear()  # time went back: another flight
        window.append((float(t), float(throttle)))
        while window[0][0] < t - self.seed_window_s:
            window.popleft()

    def human_throttle_seed(self, human_sticks: Sticks) -> float:
        """The throttle the trim is seeded to at engage: the human's mean over the window
        (observe_human), or, with none observed, human_sticks' own."""
        return _mean(self._human) if self._human else human_sticks.throttle

    def offset_seed(self) -> float | None:
        """stick: the trim at engage when the policy ran in shadow over the window: the human's
        mean throttle minus the policy's (None: either window empty; the bumpless seed then)."""
        if not (self._human and self._own):
            return None
        return _mean(self._human) - _mean(self._own)

    def engage(self, human_sticks: Sticks, pose: Pose | None = None) -> None:
        seed, offset = self.human_throttle_seed(human_sticks), self.offset_seed()
        self._clear()
        self._human.clear()  # the next engage's windows start after this one
        self._own.clear()
        if self.seed_from_human:
            if offset is not None:
                self.throttle_trim = self._clamped(offset)
            else:
                self._seed_throttle = seed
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
            self.throttle_trim = self._clamped(self._seed_throttle - throttle)
            self._seed_throttle = None

    def _clamped(self, trim: float) -> float:
        return min(self.throttle_limit, max(-self.throttle_limit, trim))

    def compute(self, pose: Pose, setpoint: Setpoint, dt: float) -> Sticks:
        s = self.inner.compute(pose, self._moved(pose, setpoint, dt), dt)
        self.last_own_throttle = s.throttle
        self._seed(s.throttle)
        return Sticks(roll=s.roll, pitch=s.pitch, throttle=s.throttle + self.throttle_trim, yaw=s.yaw)

    def infer(self, pose: Pose, setpoint: Setpoint, dt: float) -> np.ndarray:
        """The raw-action call (deploy.guard.GuardedController uses it): the inner policy's
        action (4,) with the trim added to the throttle; non-finite values pass through for
        the guard to judge."""
        a = np.array(self.inner.infer(pose, self._moved(pose, setpoint, dt), dt), dtype=np.float32)
        self.last_own_throttle = float(a[2])
        self._seed(float(a[2]))
        a[2] += self.throttle_trim
        return a


class HumanThrottleTask:
    """At the control rate, after the control task: the human's throttle (shared
    "human_sticks", the mid-level's reading of the transmitter) into trim.observe_human while
    the human has the sticks (shared "engaged" not true), and the policy's own throttle of that
    tick's shadow run, if it ran, into trim.observe_own. It only reads; it changes nothing that
    flies until the next engage's seed."""

    name = "human_throttle"

    def __init__(self, state: SharedState, trim: IntegralTrim, rate_hz: float = 100.0):
        self.state, self.trim, self.rate_hz = state, trim, rate_hz
        self._last: object = None  # the last sample seen (each is observed once)

    def step(self, now: float) -> None:
        snap = self.state.snapshot("engaged", "human_sticks")
        engaged, human = snap["engaged"], snap["human_sticks"]
        own, self.trim.last_own_throttle = self.trim.last_own_throttle, None  # each shadow call is observed once
        if human is None or (engaged is not None and engaged.value):
            return
        if own is not None:
            self.trim.observe_own(now, own)
        if human is self._last:
            return
        self._last = human
        self.trim.observe_human(human.t, human.value.throttle)
