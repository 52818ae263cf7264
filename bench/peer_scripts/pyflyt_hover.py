"""PyFlyt's QuadX-Hover-v4 flown with one fixed action for N agent steps; prints one JSON object.

Runs in the peer's own venv (.venv-peers/pyflyt, scripts/setup_peers.sh), so it imports only the
standard library, numpy and the peer. bench/peers.py reads the JSON (its fields are listed there).
Only env.step and the resets that episode ends force are timed, as bench_sim times our Hover-v0.

    .venv-peers/pyflyt/bin/python bench/peer_scripts/pyflyt_hover.py --steps 2000 --repeats 3
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import time

import gymnasium as gym
import numpy as np
import PyFlyt.gym_envs  # noqa: F401  (registers the PyFlyt/ env ids)

ENV_ID = "PyFlyt/QuadX-Hover-v4"
# flight mode 0 (the env's default): [roll rate, pitch rate, yaw rate (rad/s), thrust (0..0.8)].
# Zero rates and a thrust near hover keep the drone in its 3 m flight dome for most of an episode.
FIXED_ACTION = (0.0, 0.0, 0.0, 0.6)


def run(steps: int) -> tuple[float, float, int, gym.Env]:
    """Wall and process CPU seconds of `steps` env steps (resets included), the number of resets."""
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    action = np.array(FIXED_ACTION, dtype=np.float64)
    resets = 0
    t, cpu = time.perf_counter(), time.process_time()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(action)
        if term or trunc:
            env.reset()
            resets += 1
    wall, cpu = time.perf_counter() - t, time.process_time() - cpu
    return wall, cpu, resets, env


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000, help="agent steps per timed run")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs (a fresh env each)")
    args = ap.parse_args()
    walls, cpus, resets = [], [], []
    for _ in range(args.repeats):
        wall, cpu, n_resets, env = run(args.steps)
        walls.append(wall)
        cpus.append(cpu)
        resets.append(n_resets)
    base = env.unwrapped
    aviary = base.env
    print(json.dumps({
        "peer": "PyFlyt",
        "version": importlib.metadata.version("PyFlyt"),
        "env": ENV_ID,
        "num_envs": 1,
        "steps": args.steps,
        # one agent step = env_step_ratio aviary steps, each one period of the drone's control loop
        "control_dt_s": base.env_step_ratio * float(aviary.step_period),
        "physics_dt_s": aviary.physics_period,
        "inner_loop_dt_s": float(aviary.drones[0].control_period),
        "wall_s": walls,
        "cpu_s": cpus,
        "resets": resets,
        "action": list(FIXED_ACTION),
    }))
    env.close()


if __name__ == "__main__":
    main()
