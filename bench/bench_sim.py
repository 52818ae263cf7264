"""Simulator speed: lockstep sim, Gymnasium env and vector env real-time factors, rendering
cost, and the turbulence calibration figure. Baselines: bare mj_step of the same model and the Python
reference core (both measured in this run, interleaved with the others). Peer simulators
(PyFlyt's QuadX-Hover-v4, RotorPy's QuadrotorEnv alone and batched) are measured after ours in
the same run, each in its own venv (bench/peers.py; scripts/setup_peers.sh installs them from
PyPI), and compared with our bare mj_step, lockstep sim and Hover-v0 env. A peer that is not
installed is a row without a value; no peer figure is ever quoted. gym-pybullet-drones is not
on PyPI, so its row always says it is not installed (an earlier version quoted 19x for its
HoverAviary: that was never a measurement here).

    MUJOCO_GL=egl python -m bench.bench_sim [--quick] [--peers | --no-peers]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import sim  # noqa: F401
from bench import peers
from bench.common import Row, write_result
from pilot import compiled

ROOT = Path(__file__).resolve().parent.parent



VECTOR_ENVS = (1, 8, 64)  # vector env sizes measured


class _Clocks:
    """Wall time and this thread's CPU time over the timed sections. On a shared machine the
    CPU time is what the code itself cost (time slices the scheduler gave to other processes
    are not in it), so ratios in CPU time move less with the load than wall-clock ones."""

    def __init__(self) -> None:
        self.wall = self.cpu = 0.0

    def start(self) -> None:
        self._w, self._c = time.perf_counter(), time.thread_time()

    def stop(self) -> None:
        self.wall += time.perf_counter() - self._w
        self.cpu += time.thread_time() - self._c


def bare_mj_step_clocks(seconds: float) -> tuple[float, float]:
    """Real-time factor of bare mj_step on the same model: (wall clock, thread CPU time)."""
    import mujoco

    from sim.drone import load_model

    m = load_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("hover").id)
    n = int(seconds / m.opt.timestep)
    c = _Clocks()
    c.start()
    for _ in range(n):
        mujoco.mj_step(m, d)
    c.stop()
    return seconds / c.wall, seconds / c.cpu


def _altitude_hold(z: float, vz: float, hover: float) -> float:
    """Throttle stick (normalized) of a P-D altitude hold around 1 m: keeps the drone off the
    floor and ceiling (contacts would change mj_step's cost) and makes every frame new."""
    return hover + 0.5 * (1.0 - z) - 0.3 * vz


def lockstep_rtf(seconds: float, native: bool | None = None) -> float:
    """The whole simulated drone with its default sensors; sticks change at 50 Hz (an
    altitude hold plus slow roll/pitch/yaw waves). Only the sim's time is counted."""
    from sim.simulator import SimConfig, Simulator

    s = Simulator(SimConfig(native=native), seed=0)
    hover = 2 * s.physics.params.hover_command(16.4) - 1
    s.arm(throttle=hover)
    d = s.physics.data
    wall = 0.0
    for k in range(1, int(seconds * 50) + 1):
        z, vz = float(d.qpos[2]), float(d.qvel[2])
        s.source.set_sticks(0.2 * math.sin(k / 10), 0.2 * math.cos(k / 7), _altitude_hold(z, vz, hover),
                            0.1 * math.sin(k / 13))
        t = time.perf_counter()
        s.run_until(k * 0.02)
        wall += time.perf_counter() - t
    if d.ncon:
        raise RuntimeError("the benchmark flight touched something: its figure would not be hover's")
    return seconds / wall


def env_rate(steps: int, camera: bool) -> tuple[float, float, float]:
    """gym.make's env (with its wrappers) flown by an altitude hold on the observation; only
    env.step is timed (resets are counted in when an episode ends). Returns (steps/s,
    real-time factor, real-time factor in thread CPU time)."""
    import gymnasium as gym

    from sim.camera import CameraConfig
    from sim.simulator import SimConfig

    kw = {}
    if camera:
        kw["sim_config"] = SimConfig(imu=None, barometer=None, t265=None, camera=CameraConfig())
    env = gym.make("CyberPilot/Hover-v0", **kw)
    obs, info = env.reset(seed=0)
    hover = 2 * env.unwrapped.sim.physics.params.hover_command(16.4) - 1
    clocks = _Clocks()
    n = 0
    while n < steps:
        # obs: 2 = z, 5 = vz (see sim/envs.py)
        a = np.array([0.0, 0.0, _altitude_hold(float(obs[2]), float(obs[5]), hover), 0.0], dtype=np.float32)
        clocks.start()
        obs, r, term, trunc, info = env.step(a)
        n += 1
        if term or trunc:
            obs, info = env.reset()
        clocks.stop()
    dt = env.unwrapped.control_dt
    env.close()
    return n / clocks.wall, n * dt / clocks.wall, n * dt / clocks.cpu


def vector_env_rate(num_envs: int, steps: int, mode: str | None = None) -> tuple[float, float, float]:
    """gym.make_vec's vector env (sim/vector_env.py: N envs in one process; mode "sync":
    Gymnasium's SyncVectorEnv over gym.make'd envs instead) flown by the same altitude hold
    per env; only step() is timed. Returns (env steps/s summed over the envs, summed
    real-time factor, the same in thread CPU time)."""
    import gymnasium as gym

    envs = gym.make_vec("CyberPilot/Hover-v0", num_envs=num_envs, vectorization_mode=mode)
    control_dt = (envs.envs[0].unwrapped if mode == "sync" else envs.unwrapped.envs[0]).control_dt
    obs, info = envs.reset(seed=0)
    hover = 2 * _hover_command_16v4() - 1
    a = np.zeros((num_envs, 4), dtype=np.float32)
    clocks = _Clocks()
    for _ in range(steps):
        a[:, 2] = hover + 0.5 * (1.0 - obs[:, 2]) - 0.3 * obs[:, 5]  # obs: 2 = z, 5 = vz
        clocks.start()
        obs, r, term, trunc, info = envs.step(a)
        clocks.stop()
    envs.close()
    n = num_envs * steps
    return n / clocks.wall, n * control_dt / clocks.wall, n * control_dt / clocks.cpu


def _hover_command_16v4() -> float:
    """The motor command that hovers at 16.4 V (4S at mid charge)."""
    from sim.drone import AirframeParams, load_model

    return AirframeParams.from_model(load_model()).hover_command(16.4)


def render_ms(frames: int) -> float:
    from sim.camera import CameraConfig, FpvCamera
    from sim.drone import DronePhysics

    ph = DronePhysics()
    ph.reset("hover")
    cam = FpvCamera(ph, CameraConfig())
    cam.step(0.0)
    t = time.perf_counter()
    for i in range(frames):
        cam.step(i / 30)
    ms = (time.perf_counter() - t) / frames * 1e3
    cam.close()
    return ms


def turbulence_std_cm(seconds: float) -> list[float]:
    from sim.frames import euler_from_quat
    from tests.sim.position_hold import PositionHoldPilot
    from sim.simulator import SimConfig, Simulator, hover_collective

    s = Simulator(SimConfig(t265=None, imu=None, barometer=None), seed=1)
    s.arm(throttle=2 * s.physics.params.hover_command() - 1)
    pilot = PositionHoldPilot(math.radians(35), hover_collective(s))
    d = s.physics.data
    log = []
    for k in range(1, int(seconds * 100) + 1):
        yaw = euler_from_quat(*d.qpos[3:7].tolist())[2]
        s.source.set_sticks(*pilot.sticks(d.qpos[:3].tolist(), d.qvel[:3].tolist(), yaw, (0, 0, 1), 0.0,
                                          s.battery.voltage, 0.01))
        s.run_until(k * 0.01)
        if k * 0.01 > 3.0:
            log.append(s.t265.reference.position(d.qpos[:3]) if s.t265 else d.qpos[:3].copy())
    # world -> T265 axes: x lateral = -world y, y up = world z, z longitudinal = -world x
    std = np.array(log).std(0) * 100
    return [float(std[1]), float(std[2]), float(std[0])]  # lateral, altitude, longitudinal


def whole_stack(seconds: float | None) -> tuple[float, float, float]:
    """`cyberpilot sim --mission circle --lockstep`'s flight: SimStack on the circle (the
    receiver, SBUS, the mid-level core, the FC model, the high-level tasks, the command link
    and the flight log), run for `seconds` of sim time (None: the whole mission). Only
    stack.run() is timed. Returns (x real time, task steps per sim s, the mid-level's steps per
    sim s: it is woken, not polled, so it runs at a fraction of its 1 kHz poll grid)."""
    from sim.stack import SimStack, StackConfig

    stack = SimStack(StackConfig(mission="circle", duration_s=seconds))
    t_end = stack.default_duration() if seconds is None else seconds
    mid = stack.midlevel_task
    steps0 = mid.steps  # (arming steps it too)
    t = time.perf_counter()
    stack.run()
    wall = time.perf_counter() - t
    stack.close()
    mid_steps = (mid.steps - steps0) / t_end
    return t_end / wall, sum(task.rate_hz for task in stack.tasks if task is not mid) + mid_steps, mid_steps


def whole_stack_in_a_process(seconds: float | None, compiled: bool) -> tuple[float, float, float, bool]:
    """whole_stack in a fresh process, as `cyberpilot sim` runs it (this one's heap, grown by
    the envs measured before, would slow it: the garbage collector walks every object), with
    the on-board cores compiled where built (pilot.compiled) or from source
    (CYBERPILOT_COMPILED=0). Returns whole_stack's figures and whether the cores ran compiled."""
    code = ("import json; from bench.bench_sim import whole_stack; from pilot import compiled; "
            f"print(json.dumps([*whole_stack({seconds!r}), compiled.active()]))")
    env = {**os.environ, "CYBERPILOT_COMPILED": "1" if compiled else "0"}
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True, env=env)
    rtf, steps, mid_steps, active = json.loads(r.stdout.strip().splitlines()[-1])
    return rtf, steps, mid_steps, active


def task_costs(seconds: float | None) -> tuple[list[tuple[str, str, float, float]], float, float]:
    """Where the whole stack's time goes: the same flight as whole_stack with each task's step
    timed (perf_counter around every call). Returns ([(task, side, steps per sim s, wall us per
    step)], the instrumented flight's wall ms per sim s, the timer's own cost in us per step,
    measured on an empty step: included in every task's figure). side: "on board" for the code
    that flies on the drone (pilot's tasks, and the mid-level task around pilot's MidLevel core),
    "sim" for the rest. (pose and inertial read the sim's sensor models through
    sim.sensor_sources, whose first read of a new sample converts it: that share is the sim's.)
    Each task is wrapped (_Timed), not patched: a compiled task's step is read-only."""
    from sim.lockstep import CompiledLockstep
    from sim.stack import SimStack, StackConfig

    stack = SimStack(StackConfig(mission="circle", duration_s=seconds))
    clock = time.perf_counter
    spent: list[tuple[str, str, list]] = []
    timed = []
    for task in stack.tasks:
        on_board = type(task).__module__.startswith("pilot.") or task is stack.midlevel_task
        acc = [0.0, 0]
        spent.append((task.name, "on board" if on_board else "sim", acc))
        timed.append(_Timed(task, acc, clock))
    stack._runner = CompiledLockstep(timed)  # (what SimStack.run builds from stack.tasks, with the wrappers)
    t_end = stack.default_duration() if seconds is None else seconds
    before = [(a[0], a[1]) for _, _, a in spent]  # (arming stepped the mid-level)
    t = clock()
    stack.run()
    wall = clock() - t
    stack.close()
    acc = [0.0, 0]

    def empty(now: float) -> None:
        pass

    for _ in range(20000):  # the same wrapper around a step that does nothing
        t0 = clock()
        empty(0.0)
        acc[0] += clock() - t0
        acc[1] += 1
    rows = [(name, side, (a[1] - n0) / t_end, 1e6 * (a[0] - w0) / max(1, a[1] - n0))
            for (name, side, a), (w0, n0) in zip(spent, before)]
    return rows, 1e3 * wall / t_end, 1e6 * acc[0] / acc[1]


class _Timed:
    """A task with its step timed (perf_counter around every call, summed into acc: [s, steps]);
    the mid-level's wake rule is kept, so it is woken as in the real flight."""

    def __init__(self, task, acc: list, clock):
        self.name, self.rate_hz = task.name, task.rate_hz
        wake = getattr(task, "wake", None)
        if wake is not None:
            self.wake = wake

        def step(now: float, _step=task.step, _acc=acc, _clock=clock) -> None:
            t0 = _clock()
            _step(now)
            _acc[0] += _clock() - t0
            _acc[1] += 1

        self.step = step


class _Idle:
    """A task that does nothing: the dispatch floor's stand-in for a real one."""

    def __init__(self, name: str, rate_hz: float):
        self.name, self.rate_hz = name, rate_hz

    def step(self, now: float) -> None:
        pass


def dispatch_floor(seconds: float) -> tuple[float, float]:
    """The whole stack's schedule (the same tasks' names, rates and order, the same lockstep
    runner and its C event loop) with every task's body doing nothing and every task polled
    (the mid-level too, at its 1 kHz): what one Python call per task step costs. Returns
    (x real time, task steps per sim s)."""
    from sim.lockstep import CompiledLockstep
    from sim.stack import SimStack, StackConfig

    stack = SimStack(StackConfig(mission="circle"))
    runner = CompiledLockstep([_Idle(task.name, task.rate_hz) for task in stack.tasks])
    stack.close()
    t = time.perf_counter()
    for k in range(1, int(seconds) + 1):  # in 1 s slices, as SimStack.run
        runner.run_until(float(k))
    return int(seconds) / (time.perf_counter() - t), sum(task.rate_hz for task in runner.tasks)


def _cost_rows(costs: list[tuple[str, str, float, float]], total_ms: float, timer_us: float) -> list[Row]:
    """task_costs as rows, the costliest first: wall ms per sim s of each task (its share of the
    instrumented flight in the notes), then the on-board and sim sums."""
    costs = sorted(costs, key=lambda c: -c[2] * c[3])
    rows = []
    sums = {"on board": 0.0, "sim": 0.0}
    for name, side, per_s, us in costs:
        ms = per_s * us * 1e-3
        sums[side] += ms
        rows.append(Row(f"where the whole stack's time goes: {name} ({side})", ms, "ms per sim s",
                        higher_is_better=False,
                        notes=f"{per_s:.0f} steps per sim s x {us:.2f} us; {100 * ms / total_ms:.1f}% of the timed flight"))
    for side, ms in sums.items():
        rows.append(Row(f"where the whole stack's time goes: every {side} task", ms, "ms per sim s",
                        higher_is_better=False,
                        notes=f"{100 * ms / total_ms:.1f}% of the timed flight ({total_ms:.2f} ms per sim s, every "
                              f"step timed; the timer itself {timer_us:.2f} us per step, in each figure)"))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="shorter runs (noisier)")
    ap.add_argument("--peers", action=argparse.BooleanOptionalAction, default=None,
                    help="measure the peer simulators too (bench/peers.py; default: when scripts/setup_peers.sh "
                         "has installed one)")
    args = ap.parse_args()
    if args.peers is None:
        args.peers = peers.any_installed()
    k = 0.3 if args.quick else 1.0
    # the CPUs are shared and their speed drifts: the runs are interleaved, bare mj_step with
    # the others, and each figure is the median of its runs
    bares, bares_cpu, locks, pys, envs = [], [], [], [], []
    for _ in range(5):
        b_wall, b_cpu = bare_mj_step_clocks(4 * k)
        bares.append(b_wall)
        bares_cpu.append(b_cpu)
        locks.append(lockstep_rtf(6 * k))
        envs.append(env_rate(int(600 * k), camera=False))
        pys.append(lockstep_rtf(3 * k, native=False))
    bare, bare_cpu, lock, py = (statistics.median(v) for v in (bares, bares_cpu, locks, pys))
    sps, rtf, _ = sorted(envs, key=lambda r: r[1])[len(envs) // 2]
    env_rtfs = [r[1] for r in envs]
    rtf_cpu = statistics.median(r[2] for r in envs)
    # the env against bare mj_step run by run (each pair measured back to back), in CPU time
    env_ratios_cpu = [r[2] / b for r, b in zip(envs, bares_cpu)]

    def spread(v: list[float]) -> str:
        return f"runs {min(v):.0f}..{max(v):.0f}"

    vec = {}
    for n_envs in VECTOR_ENVS:  # (bare mj_step right before each, so each ratio has its own baseline)
        vec[n_envs] = (*bare_mj_step_clocks(4 * k), *vector_env_rate(n_envs, max(10, int(6400 * k) // n_envs)))
    sync_bare, sync_bare_cpu = bare_mj_step_clocks(4 * k)
    sync_n = 8
    _, sync_rtf, sync_rtf_cpu = vector_env_rate(sync_n, max(10, int(6400 * k) // sync_n), mode="sync")
    sps_c, rtf_c, _ = env_rate(int(300 * k), camera=True)
    ms = render_ms(int(100 * k))
    lat, alt, lon = turbulence_std_cm(15 * k)
    # the whole stack and its dispatch floor (ratios against this run's bare mj_step)
    stacks, sources, floors = [], [], []
    for _ in range(3):
        stack_rtf, steps_per_s, mid_steps_per_s, was_compiled = whole_stack_in_a_process(
            10.0 if args.quick else None, compiled=True)
        stacks.append(stack_rtf)
        sources.append(whole_stack_in_a_process(10.0 if args.quick else None, compiled=False)[0])
        floor_rtf, floor_steps = dispatch_floor(30 * k)
        floors.append(floor_rtf)
    stack, source, floor = statistics.median(stacks), statistics.median(sources), statistics.median(floors)
    cores = "the on-board cores compiled (pilot.compiled)" if was_compiled else \
        f"the on-board cores from source: {compiled.status()['reason']}"
    costs, costs_ms, timer_us = task_costs(10.0 if args.quick else None)
    cost_rows = _cost_rows(costs, costs_ms, timer_us)
    rows = [
        Row("bare mj_step, same model", bare, "x real time",
            notes=f"no FC, sensors or SBUS: the floor of our cost; {spread(bares)} (the shared CPU's speed drifts)"),
        Row("lockstep sim (FC 500 Hz, SBUS 7 ms, battery, disturbances, T265+IMU+baro), no camera", lock,
            "x real time", baseline=bare, baseline_name="bare mj_step (measured)", goal=">= 200x", goal_met=lock >= 200,
            notes=f"C core; median of 5 runs of 6 s, {spread(locks)}; sticks change at 50 Hz"),
        Row("lockstep sim, Python reference core (same flight, bit for bit)", py, "x real time", baseline=lock,
            baseline_name="C core (measured)", notes="CYBERPILOT_NATIVE=0, or no C compiler"),
        Row("the whole stack in lockstep (cyberpilot sim --mission circle --lockstep)", stack, "x real time",
            baseline=bare, baseline_name="bare mj_step (measured)", goal=">= 200x and >= 0.3x bare mj_step",
            goal_met=stack >= 200 and stack >= 0.3 * bare,
            notes=f"{cores}; median of 3 {'10 s' if args.quick else 'whole-mission'} flights, each in its own "
                  f"process, {spread(stacks)}; "
                  f"{steps_per_s:.0f} task steps per sim s (the mid-level woken {mid_steps_per_s:.0f} times of its "
                  f"1000 polls), {1e6 / (stack * steps_per_s):.2f} us per step"),
        Row("the whole stack in lockstep, the on-board cores from source (CYBERPILOT_COMPILED=0)", source,
            "x real time", baseline=stack, baseline_name="the same flights, the cores compiled (measured)",
            notes=f"the same flights bit for bit (tests/test_compiled.py); median of 3, {spread(sources)}, "
                  "each in its own process, interleaved with the compiled ones"),
        Row("Python dispatch floor: the whole stack's schedule, every task's body empty", floor, "x real time",
            baseline=stack, baseline_name="the whole stack (measured)",
            notes=f"every task polled at its rate ({floor_steps:.0f} steps per sim s) through the same runner: "
                  f"{1e6 / (floor * floor_steps):.3f} us per step; {spread(floors)}"),
        *cost_rows,
        Row("Hover-v0 env steps/s (50 Hz control, gym.make wrappers), no camera", sps, "steps/s"),
        Row("Hover-v0 env real-time factor, no camera", rtf, "x real time", baseline=bare,
            baseline_name="bare mj_step (measured)", goal=">= 0.6x bare mj_step", goal_met=rtf >= 0.6 * bare,
            notes=f"median of 5 runs of 600 steps, {spread(env_rtfs)}"),
        Row("Hover-v0 env real-time factor, no camera, thread CPU time", rtf_cpu, "x real time", baseline=bare_cpu,
            baseline_name="bare mj_step, thread CPU time (measured)", goal=">= 0.6x bare mj_step",
            goal_met=rtf_cpu >= 0.6 * bare_cpu,
            notes="the same runs timed in this thread's CPU time (robust to the shared CPU's time slicing); "
                  f"run-by-run ratios {min(env_ratios_cpu):.2f}..{max(env_ratios_cpu):.2f}"),
        *[row for n_envs, (vbare, vbare_cpu, vsps, vrtf, vrtf_cpu) in vec.items() for row in (
            Row(f"vector env (gym.make_vec Hover-v0, one process), {n_envs} envs: env steps/s summed", vsps, "steps/s"),
            Row(f"vector env (gym.make_vec Hover-v0, one process), {n_envs} envs: summed real-time factor", vrtf,
                "x real time", baseline=vbare, baseline_name="bare mj_step (measured just before)",
                notes="sim/vector_env.py: the envs step one after another on one core (summed = per env x N)"
                if n_envs == VECTOR_ENVS[0] else ""),
            Row(f"vector env, {n_envs} envs: summed real-time factor, thread CPU time", vrtf_cpu, "x real time",
                baseline=vbare_cpu, baseline_name="bare mj_step, thread CPU time (measured just before)"),
        )],
        Row(f"Gymnasium SyncVectorEnv over gym.make Hover-v0, {sync_n} envs: summed real-time factor", sync_rtf,
            "x real time", baseline=sync_bare, baseline_name="bare mj_step (measured just before)",
            notes="gym.make_vec(..., vectorization_mode='sync'): the baseline for the vector env of the same size"),
        Row(f"vector env vs SyncVectorEnv, {sync_n} envs, thread CPU time", vec[sync_n][4], "x real time",
            baseline=sync_rtf_cpu, baseline_name="SyncVectorEnv, thread CPU time (measured)")
        if sync_n in vec else None,
        Row("Hover-v0 env real-time factor, FPV camera 30 Hz 320x240", rtf_c, "x real time", baseline=bare,
            baseline_name="bare mj_step (measured)"),
        Row("Hover-v0 env steps/s, FPV camera", sps_c, "steps/s"),
        Row("FPV render 320x240 (EGL, CPU machine)", ms, "ms/frame", higher_is_better=False),
        Row("turbulence calibration: hover error std, lateral (T265 x)", lat, "cm", baseline=1.36,
            baseline_name="paper circle, x", notes="PositionHoldPilot at 100 Hz; paper: circle with its PID"),
        Row("turbulence calibration: hover error std, altitude (T265 y)", alt, "cm", baseline=2.20,
            baseline_name="paper circle, altitude"),
        Row("turbulence calibration: hover error std, longitudinal (T265 z)", lon, "cm", baseline=0.42,
            baseline_name="paper circle, z"),
    ]
    rows = [r for r in rows if r is not None]
    report = peers.peer_rows(bare, lock, rtf, scale=k) if args.peers else peers.PeerReport([], [])
    rows += report.rows
    # ratio for calibration rows is not "better": keep it as a plain comparison
    write_result("sim", rows, {"quick": args.quick, "physics_hz": 500, "fc_hz": 500, "sbus_period_s": 0.007,
                               "env_control_hz": 50, "vector_envs": list(VECTOR_ENVS), "peers": args.peers})
    if report.failures:
        sys.exit("bench_sim: peer measurements failed: " + "; ".join(report.failures))


if __name__ == "__main__":
    main()
