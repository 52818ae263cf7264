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
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import NamedTuple, Protocol

import numpy as np

from pilot.checks import require_non_negative, require_positive
from pilot.highlevel.control import CascadeConfig, CascadePid, PidConfig
from pilot.highlevel.frames import heading_to_t265
from pilot.highlevel.shared import Pose, Setpoint, Sticks

# --- the interface, and the ideal human -------------------------------------------------


class HumanView(NamedTuple):
    """What the human pilot perceives: t s; pose = the true pose (T265 frame); the mission's
    setpoint (what the pilot is asked to fly; None before the planner runs); battery V.
    Immutable (a named tuple: one is made per human step, so it must be cheap to make)."""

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
    # efference copy: the prediction across the delay adds what the pilot's own commands since
    # the seen moment will have done (an internal model of the drone; the cerebellum as a Smith
    # predictor, Miall et al. 1993), not only the seen velocity and acceleration carried on
    efference_copy: bool = False
    # m/s^2 per stick unit of throttle at hover: the pilot's feel for the drone's collective
    # (the quad330: 18 N per stick unit at hover, 1.15 kg); used by the efference copy only
    throttle_accel_m_s2: float = 15.7
    # the pilot sees where the path goes (a known mission on the display, a gate ahead) and
    # steers for where the setpoint will be when the sticks act, not where it was seen
    setpoint_preview: bool = False

    def __post_init__(self) -> None:
        require_non_negative(self, "delay_s", "extra_delay_s", "tremor_std_low_skill", "tremor_std_high_skill",
                             "gain_error_std", "offset_std")
        require_positive(self, "bandwidth_hz", "tremor_hz", "throttle_accel_m_s2")


# The same pilot, practised on the "paper" drone (sim.realism.PAPER: 2.6x the thrust turbulence
# of "clean", no altitude hold). With the clean pilot's soft altitude loop (velocity gain 0.16
# stick per m/s: a disturbance-rejection bandwidth of about 1.5 rad/s) the turbulence moved the
# altitude by 20 cm RMS and up to 60 cm, and 12 of 33 circles ended on the floor at the
# circle's bottom (0.3-0.7 m above it). Raising that gain alone made the loop oscillate: the
# 0.2 s delay and the 2.5 Hz low-pass are in it, and the prediction by seen velocity and
# acceleration cannot cover commands given since. So this pilot (the delay, bandwidth, tremor,
# gain errors and offsets stay the clean pilot's):
# - predicts with an efference copy of its own commands (HumanModel.efference_copy), which keeps
#   a firmer altitude loop stable across the delay;
# - flies that firmer loop: vertical velocity gain 0.3 stick per m/s (clean 0.16);
# - steers for where the setpoint is when its sticks act (setpoint_preview): the missions are
#   known paths, and at 0.5-1 m/s the seen setpoint is 10-20 cm behind.
# On 7 seeds where the clean pilot crashed into the floor under "paper" (circle): 3 crashes,
# altitude RMSE 16.7 cm (the clean pilot: 7 crashes, 19.9 cm). Tried and dropped: a higher
# vertical gain without the copy (oscillates: 58 cm RMSE at 0.3), a longer prediction
# (prediction 1.3: diverges), smoother acceleration estimates (worse), a firmer position loop
# (no better), an integral 2x (worse), catching a sinking drone harder than letting a climbing
# one down (1/7 crashes, but 47-75 cm RMSE on seeds that did not crash before).
# "clean" keeps HumanModel() bit for bit (the recordings, the golden check, the clean tables).
PAPER_HUMAN = HumanModel(
    expert=replace(HUMAN_EXPERT, velocity_vertical=replace(HUMAN_EXPERT.velocity_vertical, kp=0.3)),
    efference_copy=True, setpoint_preview=True)

# the synthetic pilot for each sim realism profile (sim.realism.PROFILES)
HUMAN_MODELS: Mapping[str, HumanModel] = MappingProxyType({"clean": HumanModel(), "paper": PAPER_HUMAN})


def human_model_for(profile: str) -> HumanModel:
    """The synthetic pilot's model for a realism profile ("clean" or "paper")."""
    try:
        return HUMAN_MODELS[profile]
    except KeyError:
        raise KeyError(f"no synthetic-human model for realism profile {profile!r}; known: {', '.join(HUMAN_MODELS)}") \
            from None


class SyntheticHuman:
    """A human-like pilot (see the module doc). skill in [0, 1]; model: HumanModel() (the
    clean pilot) unless given, e.g. human_model_for(profile)."""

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
        self._sent: deque = deque()  # (t, intended sticks): the efference copy's memory

    def _predict(self, seen, dt: float, now: float) -> Pose:
        """Where the pilot expects the drone to be now: the seen pose carried forward over the
        delay at the seen velocity and (low-passed) acceleration; people steer by prediction.
        With the efference copy, the commands given since the seen moment add their effect."""
        p, v = np.array(seen.pose.position), np.array(seen.pose.velocity)
        if self._v_prev is not None:
            a_raw = (v - self._v_prev) / dt
            k = min(1.0, dt / 0.1)  # 0.1 s smoothing of the differentiated velocity
            self._acc += k * (a_raw - self._acc)
        self._v_prev = v
        d = self.model.prediction * self.delay_s
        if not self.model.efference_copy or not self._sent:
            return Pose(tuple(p + v * d + 0.5 * self._acc * d * d), tuple(v + self._acc * d),
                        seen.pose.yaw + seen.pose.yaw_rate * d, seen.pose.yaw_rate)
        return Pose(*self._carry(p, v, seen.t, seen.pose.yaw, now), seen.pose.yaw + seen.pose.yaw_rate * d,
                    seen.pose.yaw_rate)

    def _carry(self, p: np.ndarray, v: np.ndarray, t_seen: float, yaw: float, now: float):
        """Position and velocity (T265) carried from t_seen to now: the seen acceleration, plus
        the change of each later command against the one the seen motion answered (throttle ->
        vertical acceleration; roll, pitch -> tilt -> horizontal acceleration, as the FC's
        stabilize mode flies them), integrated per command period."""
        m, sent = self.model, self._sent
        while len(sent) > 1 and sent[1][0] <= t_seen:
            sent.popleft()
        u0 = sent[0][1]
        g, max_angle = m.expert.gravity_m_s2, math.radians(m.expert.stick_max_angle_deg)
        a_right0, a_fwd0 = g * math.tan(u0[0] * max_angle), g * math.tan(u0[1] * max_angle)
        t_prev, u, p, v = t_seen, u0, p.copy(), v.copy()
        for t_next, u_next in list(sent)[1:] + [(now, None)]:
            h = t_next - t_prev  # the command given at t_prev acts until the next one
            da = heading_to_t265((g * math.tan(u[0] * max_angle) - a_right0, 0.0,
                                  -(g * math.tan(u[1] * max_angle) - a_fwd0)), yaw)  # fmt: skip
            a = self._acc + da + np.array([0.0, m.throttle_accel_m_s2 * (u[2] - u0[2]), 0.0])
            v += a * h
            p += v * h
            t_prev, u = t_next, u_next
        return tuple(p), tuple(v)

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
            pose = self._predict(seen, e_dt, now)
            sp = seen.setpoint or Setpoint.hold(seen.pose)
            if m.setpoint_preview and seen.setpoint is not None:
                sp = sp.ahead(now - seen.t)  # where the setpoint is now, by its feed-forward
            want = self.pid.compute(pose, sp, e_dt)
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
        if m.efference_copy:  # the intended sticks (the pilot does not know its tremor)
            self._sent.append((now, self._lp.copy()))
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
