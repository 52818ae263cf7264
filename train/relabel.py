"""Expert relabelling (DAgger, Ross et al. 2011) where a privileged expert exists: the sim's PID
on the true pose labels the states the policy visits.

Two halves:
- flying (`ExpertLabelTask`): a task beside the stack's control task, at its rate, running
  the sim's PID expert (pilot.highlevel.control.CascadePid, sim.human.ExpertHuman's) on the true
  pose and the mission's setpoint, never flying, its integrators its own, and recording its
  sticks on /expert/sticks; train.convert turns them into `complementary_info.expert_action`;
- training (`relabel`): a dataset's rows with the action replaced by the expert's where it is
  known, and the rows without a label weighted 0 (train.trainer's row weights).

The DART half (expert demonstrations with noise injected into what flies, labelled with the
expert's clean sticks) is sim.human.NoisyExpert (bench/bench_train.py --dart flies it too):
train.improve records its flights with this task beside it, so the clean label is the
expert's own on the true pose, the same as on the policy's flights.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from pilot.highlevel.shared import Setpoint, Sticks
from pilot.recorder import messages as m
from train.data import PolicyData


class ExpertLabelTask:
    """The privileged expert's sticks at every tick, written to rec's /expert/sticks. stack: a
    sim.stack.SimStack (its true pose, its shared "setpoint", its human task, its authority);
    rec: a pilot.recorder.Recorder.

    The expert's integrators are its own: they are seeded only from the human's sticks, at each
    hand-over from the human to the cyber pilot (CascadePid.engage: bumpless; in the sim the
    mission starts there, in hover, so the human's sticks then hold the drone's trim: battery,
    mass, wind), never from what the policy flies, and run on the true pose from there. Re-seeding
    them from the flown sticks every second made a label the policy's own stick plus a
    correction (issue #16: label fit R^2 0.66 against 0.90 on DART data, and each round pulled
    the policy toward itself). The human's frames weigh 0 (train.improve), so the open-loop
    windup while the human flies does not matter: the next hand-over re-seeds. A flight the
    cyber pilot never flies (DART: the expert's clean twin flies as the human) is never seeded,
    so its integrators see their own effect from the start."""

    name = "expert_labels"

    def __init__(self, stack, rec, rate_hz: float | None = None):
        from pilot.highlevel.control import CascadePid

        self.stack, self.rec = stack, rec
        self.rate_hz = rate_hz or stack.config.control_hz
        self.pid = CascadePid()  # the sim's PID expert (sim.human.ExpertHuman's): no noise, no delay
        self._last_t: float | None = None  # s, the last tick
        self._cyber_before = False  # whether the cyber pilot had the sticks at the last tick
        self.handovers = 0  # hand-overs seen (each seeded the integrators from the human's sticks)

    def step(self, now: float) -> None:
        from pilot.midlevel.command_link import Authority
        from sim.human import HumanView

        st = self.stack
        sp = st.state.read("setpoint")
        view = HumanView(now, st.truth_pose(), sp.value if sp is not None else None, st.sim.battery.voltage)
        cyber = st.authority_source() == Authority.CYBER
        human = st.human_task.last_sticks  # the human's sticks at the transmitter, whoever flies
        if self._last_t is None:  # as ExpertHuman starts: at the hover guess
            self.pid.engage(Sticks(throttle=self.pid.config.hover_throttle), view.pose)
        if cyber and not self._cyber_before and human is not None:
            self.pid.engage(human, view.pose)
            self.handovers += 1
        self._cyber_before = cyber
        dt = 0.01 if self._last_t is None else max(now - self._last_t, 1e-4)  # s
        self._last_t = now
        s = self.pid.compute(view.pose, view.setpoint or Setpoint.hold(view.pose), dt)
        if now >= 0:
            self.rec.write("/expert/sticks", now, m.sticks(m.seconds_to_ns(now), s))


def relabel(data: PolicyData, expert_action: np.ndarray, known: np.ndarray) -> tuple[PolicyData, np.ndarray]:
    """(data with action = expert_action where known, row weights: 1 where known, else 0).
    expert_action: [N, 4] normalized sticks; known: [N] 0/1."""
    expert_action = np.asarray(expert_action, np.float32).reshape(len(data), 4)
    known = np.asarray(known).reshape(-1) > 0.5
    action = np.where(known[:, None], np.clip(expert_action, -1.0, 1.0), data.action).astype(np.float32)
    return replace(data, action=action), known.astype(np.float64)
