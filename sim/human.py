"""A scripted human-like pilot: the PID expert seen through a model of a human.

What makes it human (Drones 2021 and the motor-control literature: visuomotor latency about
0.2 s, voluntary command bandwidth 2-3 Hz, physiological tremor near 8-12 Hz):

- reaction delay: the expert acts on what the pilot saw `delay_s` ago (a FIFO of views);
- command bandwidth: its sticks pass a first-order low-pass at `bandwidth_hz`;
- tremor: band-limited noise (AR(1) around `tremor_hz`) added after the low-pass;
- skill in [0, 1]: scales the per-flight gain errors (a pilot over- or under-reacts), a
  per-flight stick offset (a thumb that rests off centre) and the tremor amplitude, and adds
  delay; skill 1 is the expert with delay, bandwidth limit and a faint tremor.

The expert is a detuned copy of pilot.highlevel.control.CascadePid (`HUMAN_EXPERT`: softer position
and velocity gains) so the loop stays stable with 0.2 s of delay and the 2.5 Hz low-pass in
it. All randomness comes from the Generator given to reset(): same seed, same flight.
Here too: `HumanPilot`, the interface every simulated human implements (reset(rng),
sticks(now, view), called at 100 Hz by sim.stack's human task), `HumanView` (what a human
perceives), `ExpertHuman` (an ideal human: the PID expert, no delay, no noise) and
`NoisyExpert` (DART demonstrations: the expert with noise injected into what it flies).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from pilot.checks import require_non_negative, require_positive
from pilot.highlevel.control import CascadeConfig, CascadePid, PidConfig
from pilot.highlevel.shared import Pose, Setpoint, Sticks

# --- the interface, and the ideal human -------------------------------------------------


@dataclass(frozen=True)
class HumanView:
    """What the human pilot perceives: t s; pose = the true pose (T265 frame); the mission's
    setpoint (what the pilot is asked to fly; None before the planner runs); battery V."""

    t: float
    pose: Pose
    setpoint: Setpoint | None
    voltage_v: float


class HumanPilot(Protocol):
    def reset(self, rng: np.random.Generator) -> None: ...

    def sticks(self, now: float, view: HumanView) -> Sticks: ...


class ExpertHuman:
    """An ideal human: the PID expert on the true pose, no delay, no noise."""

    def __init__(self, config: CascadeConfig | None = None):
        self.pid = CascadePid(config)
        self._last_t: float | None = None

    def reset(self, rng: np.random.Generator) -> None:
        self.pid.reset()
        self._last_t = None

    def sticks(self, now: float, view: HumanView) -> Sticks:
        if self._last_t is None:
            self.pid.engage(Sticks(throttle=self.pid.config.hover_throttle), view.pose)
        dt = 0.01 if self._last_t is None else max(now - self._last_t, 1e-4)
        self._last_t = now
        return self.pid.compute(view.pose, view.setpoint or Setpoint.hold(view.pose), dt)


# --- a human-like pilot ------------------------------------------------------------------

# The expert a human imitates, detuned for the delay: the cascade's crossover well below
# 1 / delay, with the prediction across the delay (HumanModel.prediction). Checked by
# flying hover and circle at skills 0, 0.7, 1 (tests/recording/test_pilots.py).
HUMAN_EXPERT = CascadeConfig(
    position_kp_horizontal=0.7,
    position_kp_vertical=0.9,
    velocity_horizontal=PidConfig(kp=1.2, ki=0.25, kd=0.0),
    velocity_vertical=PidConfig(kp=0.16, ki=0.25, kd=0.0, output_min=-2.0, output_max=2.0,
                                integral_min=-0.5, integral_max=0.5),  # fmt: skip
    yaw_kp=1.2,
)


@dataclass(frozen=True)
class HumanModel:
    # s: visuomotor reaction delay at skill 1; lower skill adds up to `extra_delay_s`
    delay_s: float = 0.2
    extra_delay_s: float = 0.05
    # Hz: -3 dB bandwidth of the pilot's commands (first-order low-pass)
    bandwidth_hz: float = 2.5
    # Hz: centre of the tremor band; stick units (normalized): tremor std at skill 0 and 1
    tremor_hz: float = 9.0
    tremor_std_low_skill: float = 0.04
    tremor_std_high_skill: float = 0.005
    # relative std of the per-flight gain error per stick at skill 0 (0 at skill 1)
    gain_error_std: float = 0.25
    # stick units: std of the per-flight offset per stick at skill 0 (throttle excluded:
    # the vertical loop's integral absorbs it anyway)
    offset_std: float = 0.03
    # how much of the delay the pilot predicts across (0: none, 1: all of it)
    prediction: float = 1.0
    # the expert the human imitates
    expert: CascadeConfig = field(default_factory=lambda: HUMAN_EXPERT)

    def __post_init__(self) -> None:
        require_non_negative(self, "delay_s", "extra_delay_s", "tremor_std_low_skill", "tremor_std_high_skill",
                             "gain_error_std", "offset_std")
        require_positive(self, "bandwidth_hz", "tremor_hz")


class SyntheticHuman:
    """A human-like pilot (see the module doc). skill in [0, 1]."""

    def __init__(self, skill: float = 0.7, model: HumanModel | None = None):
        if not (isinstance(skill, (int, float)) and 0.0 <= skill <= 1.0):
            raise ValueError(f"skill must be a number in [0, 1], got {skill!r}")
        self.skill = float(skill)
        self.model = model or HumanModel()
        self.pid = CascadePid(self.model.expert)
        self.rng: np.random.Generator | None = None
        self._views: deque = deque()
        self._last_t: float | None = None
        self._expert_t: float | None = None

    @property
    def delay_s(self) -> float:
        return self.model.delay_s + (1.0 - self.skill) * self.model.extra_delay_s

    def reset(self, rng: np.random.Generator) -> None:
        m, clumsy = self.model, 1.0 - self.skill
        self.rng = rng
        self.pid.reset()
        self._views.clear()
        self._last_t = self._expert_t = None
        self.gains = 1.0 + clumsy * m.gain_error_std * rng.standard_normal(4)
        self.gains = np.clip(self.gains, 0.5, 1.5)
        self.offset = clumsy * m.offset_std * rng.standard_normal(4)
        self.offset[2] = 0.0
        self.tremor_std = m.tremor_std_high_skill + clumsy * (m.tremor_std_low_skill - m.tremor_std_high_skill)
        self._v_prev: np.ndarray | None = None
        self._acc = np.zeros(3)
        self._lp: np.ndarray | None = None  # low-passed sticks (roll, pitch, throttle, yaw)
        self._tremor = np.zeros(4)

    def _predict(self, seen, dt: float) -> Pose:
        """Where the pilot expects the drone to be now: the seen pose carried forward over the
        delay at the seen velocity and (low-passed) acceleration; people steer by prediction."""
        p, v = np.array(seen.pose.position), np.array(seen.pose.velocity)
        if self._v_prev is not None:
            a_raw = (v - self._v_prev) / dt
            k = min(1.0, dt / 0.1)  # 0.1 s smoothing of the differentiated velocity
            self._acc += k * (a_raw - self._acc)
        self._v_prev = v
        d = self.model.prediction * self.delay_s
        return Pose(tuple(p + v * d + 0.5 * self._acc * d * d), tuple(v + self._acc * d),
                    seen.pose.yaw + seen.pose.yaw_rate * d, seen.pose.yaw_rate)

    def sticks(self, now: float, view) -> Sticks:
        if self.rng is None:
            raise RuntimeError("SyntheticHuman.reset(rng) must be called before sticks()")
        m = self.model
        self._views.append(view)
        # the newest view at least delay_s old is what the pilot acts on now
        seen = self._views[0]
        while len(self._views) > 1 and self._views[1].t <= now - self.delay_s:
            self._views.popleft()
            seen = self._views[0]
        dt = 0.01 if self._last_t is None else max(now - self._last_t, 1e-4)
        self._last_t = now
        neutral = np.array([0.0, 0.0, m.expert.hover_throttle, 0.0])
        if seen.t > now - self.delay_s + 1e-9:
            target = neutral  # nothing seen long enough ago to have reacted to: hold the sticks
        else:
            if self._expert_t is None:
                self.pid.engage(Sticks(throttle=m.expert.hover_throttle), seen.pose)
            e_dt = 0.01 if self._expert_t is None else max(seen.t - self._expert_t, 1e-4)
            self._expert_t = seen.t
            pose = self._predict(seen, e_dt)
            want = self.pid.compute(pose, seen.setpoint or Setpoint.hold(seen.pose), e_dt)
            target = np.array([want.roll, want.pitch, want.throttle, want.yaw])
        # gain error around the neutral stick (hover throttle for the throttle stick)
        target = neutral + self.gains * (target - neutral) + self.offset
        # command bandwidth: first-order low-pass
        tau = 1.0 / (2.0 * math.pi * m.bandwidth_hz)
        a = dt / (tau + dt)
        self._lp = (neutral if self._lp is None else self._lp) + a * (target - (neutral if self._lp is None else self._lp))
        # tremor: AR(1) noise with a correlation time of one tremor period's quarter, scaled
        # to the wanted std (band-limited, not white: it stays near tremor_hz and below)
        rho = math.exp(-dt * 4.0 * m.tremor_hz)
        self._tremor = rho * self._tremor + math.sqrt(1.0 - rho * rho) * self.tremor_std * self.rng.standard_normal(4)
        out = self._lp + self._tremor
        return Sticks(roll=out[0], pitch=out[1], throttle=out[2], yaw=out[3])


# --- DART: the expert with noise injected ---------------------------------------------------


class NoisyExpert:
    """DART-style demonstrations (Laskey et al. 2017): the PID expert (sim.human.ExpertHuman)
    flies with slow AR(1) noise added to the sticks it sends (noise_std stick units, time
    constant tau_s), so the drone visits states off the expert's own narrow path; the label
    recorded is the expert's clean stick for the state it saw (`clean`)."""

    def __init__(self, noise_std: float = 0.05, tau_s: float = 0.3):
        self.expert, self.noise_std, self.tau_s = ExpertHuman(), noise_std, tau_s
        self.clean = None

    def reset(self, rng: np.random.Generator) -> None:
        self.expert.reset(rng)
        self.rng, self.n, self.clean = rng, np.zeros(4), None

    def sticks(self, now: float, view):
        c = self.expert.sticks(now, view)
        self.clean = c
        a = np.exp(-0.01 / self.tau_s)  # called at 100 Hz
        self.n = a * self.n + np.sqrt(1.0 - a * a) * self.noise_std * self.rng.standard_normal(4)
        return Sticks(c.roll + self.n[0], c.pitch + self.n[1], c.throttle + self.n[2], c.yaw + self.n[3])
