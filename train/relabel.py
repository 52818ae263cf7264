"""Expert relabelling (DAgger, Ross et al. 2011) where a privileged expert exists: the sim's PID
on the true pose labels the states the policy visits.

Two halves:
- flying (`ExpertLabelTask`): a task beside the stack's control task, at its rate, running
  sim.human.ExpertHuman (pilot.highlevel.control.CascadePid on the true pose and the mission's
  setpoint, its integrators warm the whole flight, never flying) and recording its sticks on
  /expert/sticks; train.convert turns them into `complementary_info.expert_action`;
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

from pilot.recorder import messages as m
from train.data import PolicyData


class ExpertLabelTask:
    """The privileged expert's sticks at every tick, written to rec's /expert/sticks. stack: a
    sim.stack.SimStack (its true pose, its shared "setpoint"); rec: a pilot.recorder.Recorder.

    resync_s: while someone else flies, the expert's integrators would wind up open loop (its
    corrections never reach the drone: on a policy flight its throttle integral reached its
    -0.5 limit in 8 s while the drone held height), so every resync_s they are re-seeded from
    the sticks flown then (CascadePid.engage: bumpless), and a label is what flew plus the
    expert's correction for the state, with at most resync_s of its own memory. None: never
    (DART: the expert's clean twin flies the drone, so its integrators see their own effect)."""

    name = "expert_labels"

    def __init__(self, stack, rec, rate_hz: float | None = None, resync_s: float | None = 1.0, expert_config=None):
        from sim.human import ExpertHuman

        self.stack, self.rec = stack, rec
        self.rate_hz = rate_hz or stack.config.control_hz
        self.resync_s = resync_s
        # expert_config: the expert's CascadeConfig (None: CascadePid's own gains)
        self.expert = ExpertHuman(expert_config)
        self.expert.reset(np.random.default_rng(0))  # it draws nothing: no noise, no delay
        self._next_sync: float | None = None

    def step(self, now: float) -> None:
        from sim.human import HumanView

        st = self.stack
        sp = st.state.read("setpoint")
        view = HumanView(now, st.truth_pose(), sp.value if sp is not None else None, st.sim.battery.voltage)
        if self._next_sync is not None and now >= self._next_sync - 1e-9:
            flown = st.control.last_sticks  # what the control task sent: the cyber pilot's, or the human's mirrored
            if flown is not None:
                self.expert.pid.engage(flown, view.pose)
            self._next_sync = now + self.resync_s
        s = self.expert.sticks(now, view)
        if self._next_sync is None and self.resync_s is not None:
            self._next_sync = now + self.resync_s
        if now >= 0:
            self.rec.write("/expert/sticks", now, m.sticks(m.seconds_to_ns(now), s))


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
