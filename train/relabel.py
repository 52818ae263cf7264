"""Expert relabelling (DAgger, Ross et al. 2011) where a privileged expert exists: the sim's PID
on the true pose labels the states the policy visits.

Two halves:
- flying (`ExpertLabelTask`): a task beside the stack's control task, at its rate, running
  the sim's PID expert (pilot.highlevel.control.CascadePid, sim.human.ExpertHuman's) on the true
  pose and the mission's setpoint, never flying, its integrators never seeded from what the
  policy flies (ExpertLabelConfig.integrals: with "twin", those of the expert flying a twin
  of the drone, closed loop), and recording its sticks on /expert/sticks; train.convert turns
  them into `complementary_info.expert_action`;
- training (`relabel`): a dataset's rows with the action replaced by the expert's where it is
  known, and the rows without a label weighted 0 (train.trainer's row weights).

The DART half (expert demonstrations with noise injected into what flies, labelled with the
expert's clean sticks) is sim.human.NoisyExpert (bench/bench_train.py --dart flies it too):
train.improve records its flights with this task beside it, so the clean label is the
expert's own on the true pose, the same as on the policy's flights.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from pilot.highlevel.shared import Setpoint, Sticks
from pilot.recorder import messages as m
from train.data import PolicyData
from train.errors import TrainError


INTEGRALS = ("held", "own", "leaky", "twin")


@dataclass(frozen=True)
class ExpertLabelConfig:
    # what the expert's integrators are while the cyber pilot flies. A DAgger label is the
    # expert's action in the student's state; the P and D terms of the cascade are exactly
    # that, the I terms are the expert's memory, which on the student's trajectory is not
    # defined. (They are never seeded from what the policy flies: issue #16's labels,
    # re-seeded from the flown sticks every second, were mostly the policy's own stick plus a
    # correction, label fit R^2 0.66 against 0.90 on DART data, and each round pulled the
    # policy toward itself.)
    # "held": at each hand-over they are seeded from the human's trim and then held there (the
    #   label is that trim plus the cascade's proportional and derivative terms on the true pose;
    #   on a DAgger run the rounds degraded as with the re-seeded labels: 0.50 success after 3);
    # "own": seeded the same, then they integrate on the true pose. Open loop (the expert's
    #   corrections never reach the drone) they wind up on the policy's small steady errors: a
    #   drone 1.5 cm low puts 0.04 stick/s of throttle into them (vertical ki 1.0 stick per
    #   m/s s); on round 1 of a DAgger run the throttle label stood 0.33-0.35 stick (mean) off
    #   what flew (README, #16);
    # "leaky": "own" with the integrators pulled back to the hand-over's trim with time constant
    #   leak_tau_s, so a steady error e adds at most ki * leak_tau_s * e to a label;
    # "twin": the integrators are those of the expert flying a twin of the drone (the same
    #   seed: airframe, battery, start and turbulence) on the flight's own setpoint, closed loop,
    #   from the start: what the expert's memory would be had it flown (trim, battery sag,
    #   steady wind), never wound by the policy's errors. Costs a second simulation per flight.
    #   (train.improve flies "twin"; "own" stays the default of callers that do not choose,
    #   the visual task's DAgger)
    integrals: str = "own"
    # s: time constant of the human's mean sticks that seed the integrators at a hand-over (the
    # mission starts there, in hover, so their mean is the drone's trim: battery, mass, wind;
    # an instant's sticks carry the pilot's oscillation, 0.05-0.1 stick of throttle)
    trim_tau_s: float = 1.0
    # s: "leaky"'s pull back to the trim: 1 / the expert's vertical position gain (2.5 1/s), the
    # time constant with which it removes an altitude error closed loop, so about as long as
    # it would have integrated one; a steady error then adds ki * leak_tau_s * the velocity
    # error (0.015 stick for a drone 1.5 cm low), where "own" adds that every 0.4 s, unbounded
    leak_tau_s: float = 0.4

    def __post_init__(self) -> None:
        if self.integrals not in INTEGRALS:
            raise TrainError(f"ExpertLabelConfig.integrals must be one of {INTEGRALS}, got {self.integrals!r}")
        if not self.trim_tau_s > 0:
            raise TrainError(f"ExpertLabelConfig.trim_tau_s must be > 0 s, got {self.trim_tau_s!r}")
        if not self.leak_tau_s > 0:
            raise TrainError(f"ExpertLabelConfig.leak_tau_s must be > 0 s, got {self.leak_tau_s!r}")


class _TwinExpert:
    """sim.human.ExpertHuman flying the twin, on the real flight's setpoint (setpoint_of():
    the real stack's shared "setpoint" sample, None before its planner runs)."""

    def __init__(self, expert, setpoint_of):
        self.expert, self.setpoint_of = expert, setpoint_of

    def reset(self, rng: np.random.Generator) -> None:
        self.expert.reset(rng)

    def sticks(self, now: float, view) -> Sticks:
        return self.expert.sticks(now, view._replace(setpoint=self.setpoint_of()))


class ExpertLabelTask:
    """The privileged expert's sticks at every tick, written to rec's /expert/sticks. stack: a
    sim.stack.SimStack (its true pose, its shared "setpoint", its human task, its authority);
    rec: a pilot.recorder.Recorder.

    Until the first hand-over to the cyber pilot the expert runs as sim.human.ExpertHuman (a
    flight the cyber pilot never flies, DART, where the expert's clean twin flies as the human,
    keeps it all along: its integrators see their own effect). At each hand-over the label's
    integrators are seeded from the human's mean sticks (CascadePid.engage: bumpless), then
    held, left to integrate, leaked back to that seed, or taken from the twin
    (config.integrals). The human's frames weigh 0 (train.improve), so what the labels do while
    the human flies does not matter. close() frees the twin's simulation."""

    name = "expert_labels"

    def __init__(self, stack, rec, rate_hz: float | None = None, config: ExpertLabelConfig | None = None,
                 expert_config=None):
        from pilot.highlevel.control import CascadeConfig, CascadePid

        self.stack, self.rec = stack, rec
        self.rate_hz = rate_hz or stack.config.control_hz
        self.config = config or ExpertLabelConfig()
        # expert_config: the expert's CascadeConfig (None: CascadePid's own gains, the sim's PID
        # expert; the visual task's DAgger uses sim.human.HUMAN_EXPERT, the demonstrator's own)
        c = self.expert_config = expert_config or CascadeConfig()
        self.pid = CascadePid(c)  # sim.human.ExpertHuman's: no noise, no delay
        if self.config.integrals in ("held", "twin"):  # ki = 0: engage seeds them, only this task moves them
            c = replace(c, velocity_horizontal=replace(c.velocity_horizontal, ki=0.0),
                        velocity_vertical=replace(c.velocity_vertical, ki=0.0))
        self.label_pid = CascadePid(c)  # the labels' while the cyber pilot flies
        self._loops = (self.label_pid.vel_x, self.label_pid.vel_y, self.label_pid.vel_z)
        self._anchor: tuple[float, float, float] | None = None  # "leaky": the integrals engage seeded
        self.twin = None  # "twin": the twin's sim.stack.SimStack, made at the first tick
        self._last_t: float | None = None  # s, the last tick
        self._cyber_before = False  # whether the cyber pilot had the sticks at the last tick
        self._trim: np.ndarray | None = None  # the human's mean sticks (roll, pitch, throttle, yaw)
        self.handovers = 0  # hand-overs seen (each seeded the label's integrators from the human's trim)

    def _make_twin(self):
        """The drone's twin (the same StackConfig: seed, airframe, battery, start, turbulence;
        no camera; channel 8 never high), the expert at its sticks on the real setpoint."""
        from sim.human import ExpertHuman
        from sim.stack import SimStack

        st = self.stack

        def setpoint_of():
            sp = st.state.read("setpoint")
            return sp.value if sp is not None else None

        cfg = replace(st.config, mission="hover", engage_at_s=None, takeback_at_s=None,
                      sim=replace(st.config.sim, camera=None))
        return SimStack(cfg, human=_TwinExpert(ExpertHuman(self.expert_config), setpoint_of))

    def step(self, now: float) -> None:
        from pilot.midlevel.command_link import Authority
        from sim.human import HumanView

        st = self.stack
        sp = st.state.read("setpoint")
        view = HumanView(now, st.truth_pose(), sp.value if sp is not None else None, st.sim.battery.voltage)
        setpoint = view.setpoint or Setpoint.hold(view.pose)
        cyber = st.authority_source() == Authority.CYBER
        human = st.human_task.last_sticks  # the human's sticks at the transmitter, whoever flies
        if self._last_t is None:  # as ExpertHuman starts: at the hover guess
            self.pid.engage(Sticks(throttle=self.pid.config.hover_throttle), view.pose)
            if self.config.integrals == "twin":
                self.twin = self._make_twin()
        dt = 0.01 if self._last_t is None else max(now - self._last_t, 1e-4)  # s
        self._last_t = now
        if self.twin is not None:  # (it reads the setpoint this tick's planner wrote: tasks added run last)
            self.twin.run_until(now)
        if human is not None and not cyber:
            h = np.array([human.roll, human.pitch, human.throttle, human.yaw])
            k = 1.0 - math.exp(-dt / self.config.trim_tau_s)
            self._trim = h if self._trim is None else self._trim + k * (h - self._trim)
        if cyber and not self._cyber_before and self._trim is not None:
            r, p, t, y = (float(v) for v in self._trim)
            self.label_pid.engage(Sticks(roll=r, pitch=p, throttle=t, yaw=y), view.pose)
            self._anchor = tuple(loop.integral for loop in self._loops)
            self.handovers += 1
        self._cyber_before = cyber
        s = self.pid.compute(view.pose, setpoint, dt)  # (always: ExpertHuman's sticks, bit for bit)
        if self.handovers:
            self._set_integrals(dt)
            label = self.label_pid.compute(view.pose, setpoint, dt)
            s = label if cyber else s
        if now >= 0:
            self.rec.write("/expert/sticks", now, m.sticks(m.seconds_to_ns(now), s))

    def _set_integrals(self, dt: float) -> None:
        """The label's integrators before this tick's compute, by config.integrals."""
        if self.config.integrals == "leaky":
            k = math.exp(-dt / self.config.leak_tau_s)
            for loop, a in zip(self._loops, self._anchor):
                loop.seed(a + k * (loop.integral - a))
        elif self.twin is not None:
            twin = self.twin.human.expert.pid
            for loop, other in zip(self._loops, (twin.vel_x, twin.vel_y, twin.vel_z)):
                loop.seed(other.integral)

    def close(self) -> None:
        if self.twin is not None:
            self.twin.close()
            self.twin = None


def relabel(data: PolicyData, expert_action: np.ndarray, known: np.ndarray) -> tuple[PolicyData, np.ndarray]:
    """(data with action = expert_action where known, row weights: 1 where known, else 0).
    expert_action: [N, 4] normalized sticks; known: [N] 0/1."""
    expert_action = np.asarray(expert_action, np.float32).reshape(len(data), 4)
    known = np.asarray(known).reshape(-1) > 0.5
    action = np.where(known[:, None], np.clip(expert_action, -1.0, 1.0), data.action).astype(np.float32)
    return replace(data, action=action), known.astype(np.float64)


def undo_human_delay(data: PolicyData, known: np.ndarray, shift: int) -> tuple[PolicyData, np.ndarray]:
    """For a relabelled dataset that mixes the expert's labels (known: [N] 0/1; the expert has no
    reaction delay) with a human's (delayed by `shift` frames): each human row's action becomes
    the one `shift` frames later in its episode (its reaction undone), the expert's stay; the
    human rows with no such later row get weight 0. Train the result with action_delay_s=0.
    Returns (data, row weights)."""
    known = np.asarray(known).reshape(-1) > 0.5
    if shift < 0:
        raise ValueError(f"shift must be >= 0 frames, got {shift}")
    n = len(data)
    later = np.arange(n) + shift
    ok = later < n
    ok[ok] = data.episode_index[later[ok]] == data.episode_index[ok.nonzero()[0]]
    action = data.action.copy()
    move = ~known & ok
    action[move] = data.action[later[move]]
    weights = np.where(known | ok, 1.0, 0.0)
    return replace(data, action=action), weights
