"""RotorPy's batched QuadrotorEnv (torch, CPU) flown with one fixed hover action for N steps of
every env; prints one JSON object.

Runs in the peer's own venv (.venv-peers/rotorpy, scripts/setup_peers.sh), so it imports only the
standard library, numpy, torch and the peer. bench/peers.py reads the JSON (its fields are listed
there). Only env.step is timed; the resets it does itself (episode ends) are inside it.

    .venv-peers/rotorpy/bin/python bench/peer_scripts/rotorpy_batched.py --num-envs 64 --steps 200
"""

from __future__ import annotations

import argparse
import importlib.metadata
import time

from peer_report import emit, take_stdout

CONTROL_MODE = "cmd_ctbr"  # collective thrust (N) and body rates (rad/s), each scaled to -1..1


def hover_action(env):
    """(num_envs, 4) action: the collective thrust that holds m*g, zero body rates. The env maps
    action[0] in -1..1 linearly onto 4*min_thrust..4*max_thrust (N)."""
    import numpy as np

    p = env.quad_params
    weight_n = (p.mass * p.g).cpu().numpy().reshape(-1)
    lo, hi = 4 * env.min_thrust.reshape(-1), 4 * env.max_thrust.reshape(-1)
    a = np.zeros((env.num_envs, 4), dtype=np.float32)
    a[:, 0] = 2 * (weight_n - lo) / (hi - lo) - 1
    return a


def run(num_envs: int, steps: int):
    """Wall and process CPU seconds of `steps` batched steps, the number of env resets (episode
    ends), the env and its action."""
    import numpy as np
    import torch
    from rotorpy.learning.quadrotor_environments import make_default_vec_env
    from rotorpy.vehicles.crazyflie_params import quad_params

    env = make_default_vec_env(num_envs, quad_params, CONTROL_MODE, torch.device("cpu"))
    env.reset(seed=0)
    action = hover_action(env)
    resets = 0
    t, cpu = time.perf_counter(), time.process_time()
    for _ in range(steps):
        _, _, dones, _ = env.step(action)
        resets += int(np.count_nonzero(dones))
    wall, cpu = time.perf_counter() - t, time.process_time() - cpu
    return wall, cpu, resets, env, action


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-envs", type=int, default=64, help="envs in the batch")
    ap.add_argument("--steps", type=int, default=200, help="batched steps per timed run")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs (a fresh env each)")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch CPU threads (1: one core, as our simulator uses)")
    args = ap.parse_args()
    report = take_stdout()  # before the peer is imported, so nothing it prints mixes with the report
    import torch

    torch.set_num_threads(args.threads)
    walls, cpus, resets = [], [], []
    for _ in range(args.repeats):
        wall, cpu, n_resets, env, action = run(args.num_envs, args.steps)
        walls.append(wall)
        cpus.append(cpu)
        resets.append(n_resets)
    emit(report, {
        "peer": "RotorPy",
        "version": importlib.metadata.version("rotorpy"),
        "env": f"rotorpy.learning.quadrotor_environments.QuadrotorEnv ({CONTROL_MODE}, batched, torch CPU)",
        "num_envs": args.num_envs,
        "steps": args.steps,
        # one env step = one RK4 step of t_step s (sim_rate Hz) for every env
        "control_dt_s": float(env.t_step),
        "physics_dt_s": float(env.t_step),
        "inner_loop_dt_s": float(env.t_step),
        "wall_s": walls,
        "cpu_s": cpus,
        "resets": resets,
        "action": [float(x) for x in action[0]],
        "threads": args.threads,
    })
    env.close()


if __name__ == "__main__":
    main()
