"""PyFlyt's QuadX-Hover-v4 flown with one fixed action for N agent steps; prints one JSON object.

Runs in the peer's own venv (.venv-peers/pyflyt, scripts/setup_peers.sh), so it imports only the
standard library, numpy and the peer. bench/peers.py reads the JSON (its fields are listed there).
Only env.step and the resets that episode ends force are timed, as bench_sim times our Hover-v0.

    .venv-peers/pyflyt/bin/python bench/peer_scripts/pyflyt_hover.py --steps 2000 --repeats 3
"""

from __future__ import annotations

import argparse
import importlib.metadata
import time

from peer_report import emit, take_stdout

ENV_ID = "PyFlyt/QuadX-Hover-v4"
# PyFlyt flight mode 3: [roll, pitch, yaw (rad), height (m)], its own angle and height PIDs. Level
# at 0.8 m (the env's action bound for the 4th entry) holds the drone, as our altitude hold does
# ours: a fixed thrust in the default rate mode (0) drifts out of the 3 m dome within a few
# seconds, and each reset rebuilds the pybullet world, which would be timed instead of flight.
FLIGHT_MODE = 3
FIXED_ACTION = (0.0, 0.0, 0.0, 0.8)


def run(gym, steps: int):
    """Wall and process CPU seconds of `steps` env steps (resets included), the number of
    resets, and the env."""
    import numpy as np

    env = gym.make(ENV_ID, flight_mode=FLIGHT_MODE)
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
    report = take_stdout()  # before pybullet is imported: it prints its banner on fd 1
    import gymnasium as gym
    import PyFlyt.gym_envs  # noqa: F401  (registers the PyFlyt/ env ids)

    walls, cpus, resets = [], [], []
    for _ in range(args.repeats):
        wall, cpu, n_resets, env = run(gym, args.steps)
        walls.append(wall)
        cpus.append(cpu)
        resets.append(n_resets)
    base = env.unwrapped
    aviary = base.env
    emit(report, {
        "peer": "PyFlyt",
        "version": importlib.metadata.version("PyFlyt"),
        "env": f"{ENV_ID} (flight mode {FLIGHT_MODE})",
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
    })
    env.close()


if __name__ == "__main__":
    main()
