"""Simulator speed: lockstep sim and Gymnasium env real-time factors, rendering cost, and the
turbulence calibration figure. Baselines: bare mj_step of the same model (measured in this
run) and gym-pybullet-drones (QUOTED from the issue, not measured here).

    MUJOCO_GL=egl python -m bench.bench_sim [--quick]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np

import sim  # noqa: F401
from bench.common import Row, write_result

PYBULLET_HOVER_RTF = 19.0  # quoted: HoverAviary RL env, 30 Hz control, 240 Hz physics
PYBULLET_HOVER_SPS = 577.0  # quoted env steps/s
PYBULLET_CTRL_RTF = 12.0  # quoted: CtrlAviary with its PID


def bare_mj_step(seconds: float) -> float:
    import mujoco

    from sim.drone import load_model

    m = load_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("hover").id)
    n = int(seconds / m.opt.timestep)
    t = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step(m, d)
    return seconds / (time.perf_counter() - t)


def lockstep_rtf(seconds: float) -> float:
    from sim.simulator import SimConfig, Simulator

    s = Simulator(SimConfig(), seed=0)
    u = s.physics.params.hover_command(15.9)
    s.arm(throttle=2 * u - 1)
    t = time.perf_counter()
    s.run_until(seconds)
    wall = time.perf_counter() - t
    return seconds / wall


def env_rate(steps: int, camera: bool) -> tuple[float, float]:
    import gymnasium as gym

    from sim.camera import CameraConfig
    from sim.simulator import SimConfig

    kw = {}
    if camera:
        kw["sim_config"] = SimConfig(imu=None, barometer=None, t265=None, camera=CameraConfig())
    env = gym.make("CyberPilot/Hover-v0", **kw)
    obs, info = env.reset(seed=0)
    a = np.array([0, 0, 2 * env.unwrapped.sim.physics.params.hover_command(15.9) - 1, 0], dtype=np.float32)
    t = time.perf_counter()
    n = 0
    while n < steps:
        obs, r, term, trunc, info = env.step(a)
        n += 1
        if term or trunc:
            env.reset()
    wall = time.perf_counter() - t
    dt = env.unwrapped.control_dt
    env.close()
    return n / wall, n * dt / wall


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
    from sim.pilots import PositionHoldPilot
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="shorter runs (noisier)")
    args = ap.parse_args()
    k = 0.3 if args.quick else 1.0
    bare = bare_mj_step(20 * k)
    # the CPUs are shared: each figure is the median of several short runs
    lock = statistics.median(lockstep_rtf(10 * k) for _ in range(5))
    sps, rtf = sorted((env_rate(int(1500 * k), camera=False) for _ in range(3)), key=lambda r: r[1])[1]
    sps_c, rtf_c = env_rate(int(300 * k), camera=True)
    ms = render_ms(int(100 * k))
    lat, alt, lon = turbulence_std_cm(15 * k)
    rows = [
        Row("bare mj_step, same model", bare, "x real time", notes="no FC, sensors or SBUS: the floor of our cost"),
        Row("lockstep sim (FC 500 Hz, SBUS 7 ms, battery, disturbances, T265+IMU+baro), no camera", lock,
            "x real time", baseline=bare, baseline_name="bare mj_step (measured)", goal=">= 200x", goal_met=lock >= 200, notes="median of 5 runs of 10 s"),
        Row("Hover-v0 env steps/s (50 Hz control), no camera", sps, "steps/s", baseline=PYBULLET_HOVER_SPS,
            baseline_name="gym-pybullet-drones HoverAviary, QUOTED"),
        Row("Hover-v0 env real-time factor, no camera", rtf, "x real time", baseline=PYBULLET_HOVER_RTF,
            baseline_name="gym-pybullet-drones HoverAviary, QUOTED", goal=">= 190x (10x pybullet)", goal_met=rtf >= 190),
        Row("Hover-v0 env real-time factor, FPV camera 30 Hz 320x240", rtf_c, "x real time", baseline=PYBULLET_HOVER_RTF,
            baseline_name="gym-pybullet-drones HoverAviary, QUOTED"),
        Row("Hover-v0 env steps/s, FPV camera", sps_c, "steps/s", baseline=PYBULLET_HOVER_SPS,
            baseline_name="gym-pybullet-drones HoverAviary, QUOTED"),
        Row("FPV render 320x240 (EGL, CPU machine)", ms, "ms/frame", higher_is_better=False),
        Row("turbulence calibration: hover error std, lateral (T265 x)", lat, "cm", baseline=1.36,
            baseline_name="paper circle, x", notes="PositionHoldPilot at 100 Hz; paper: circle with its PID"),
        Row("turbulence calibration: hover error std, altitude (T265 y)", alt, "cm", baseline=2.20,
            baseline_name="paper circle, altitude"),
        Row("turbulence calibration: hover error std, longitudinal (T265 z)", lon, "cm", baseline=0.42,
            baseline_name="paper circle, z"),
    ]
    # ratio for calibration rows is not "better": keep it as a plain comparison
    write_result("sim", rows, {"quick": args.quick, "physics_hz": 500, "fc_hz": 500, "sbus_period_s": 0.007,
                               "env_control_hz": 50, "pybullet_ctrl_rtf_quoted": PYBULLET_CTRL_RTF})


if __name__ == "__main__":
    main()
