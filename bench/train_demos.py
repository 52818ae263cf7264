"""Demonstrations for the training benchmark, until `cyberpilot record` + `convert` (issue 5) are
wired: the synthetic human (sim.human.SyntheticHuman) flies a mission through the whole stack
(sim.stack.SimStack, planner from the first pose, channel 8 never high) with randomized start,
battery and turbulence; a 50 Hz task writes the estimated pose (T265), the planner's setpoint
and the human's sticks as one LeRobot episode per flight (LeRobotDataset.create / add_frame /
save_episode / finalize)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from deploy.contract import setpoint_vector, state_vector, sticks_to_action
from sim.human import NoisyExpert
from train.features import CONTROL_SOURCES, DEFAULT_FPS, dataset_features


class _Tap:
    """Samples (state, setpoint, human sticks) at the dataset rate."""

    name = "demo_tap"

    def __init__(self, stack, rate_hz: float, start_s: float):
        self.stack, self.rate_hz, self.start_s = stack, rate_hz, start_s
        self.rows: list[tuple] = []

    def step(self, now: float) -> None:
        st = self.stack
        pose, sp = st.state.read("pose"), st.state.read("setpoint")
        sticks = getattr(st.human, "clean", None) or st.human_task.last_sticks  # DART: the clean label
        if now < self.start_s or pose is None or sp is None or sticks is None:
            return
        self.rows.append((state_vector(pose.value), setpoint_vector(sp.value), sticks_to_action(sticks)))


def record_demonstrations(root: Path, episodes: int, seed: int = 1000, mission: str = "circle", skill: float = 0.7,
                          fps: int = DEFAULT_FPS, start_s: float = 1.0, repo_id: str = "local/demos",
                          pilot: str = "synthetic") -> Path:
    """pilot: "synthetic" (sim.human.SyntheticHuman at `skill`), "expert" (sim.human.ExpertHuman:
    the PID expert on the true pose, no delay, no noise) or "dart" (NoisyExpert)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from sim.human import ExpertHuman, SyntheticHuman
    from sim.stack import SimStack, StackConfig

    if pilot not in ("synthetic", "expert", "dart"):
        raise ValueError(f"pilot must be 'synthetic', 'expert' or 'dart', got {pilot!r}")
    humans = {"synthetic": lambda: SyntheticHuman(skill), "expert": ExpertHuman, "dart": NoisyExpert}

    ds = LeRobotDataset.create(repo_id, fps, dataset_features(with_video=False), root=root, use_videos=False)
    try:
        for k in range(episodes):
            cfg = StackConfig(mission=mission, seed=seed + k, randomize=True, engage_at_s=None, plan_from_start=True)
            stack = SimStack(cfg, human=humans[pilot]())
            tap = _Tap(stack, fps, start_s)
            stack.add_task(tap)
            log = stack.run()
            stack.close()
            if log.crashed:
                print(f"demo {k}: crashed, skipped", file=sys.stderr)
                continue
            for s, p, a in tap.rows:
                ds.add_frame({"observation.state": s, "observation.setpoint": p, "action": a,
                              "control_source": np.array([CONTROL_SOURCES.index("human")]),
                              "takeover": np.array([0]), "task": mission})
            ds.save_episode()
            print(f"demo {k + 1}/{episodes}: {len(tap.rows)} frames", file=sys.stderr, flush=True)
    finally:
        ds.finalize()
    return root
