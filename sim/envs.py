"""Gymnasium environments: the four sticks in, through SBUS and the flight-controller model.

Ids (registered on `import sim`): CyberPilot/Hover-v0 (hold (0, 0, 1) m, yaw 0, 20 s) and
CyberPilot/Circle-v0 (the paper's task: a circle of radius 0.5 m in the vertical plane
orthogonal to the heading (world y-z), centre (0, 0, 1.2) m, at 0.1 m/s, one lap ~31.4 s,
from the drone's left (world +y) going up, laps without end).

Setpoints come from the planner (pilot.highlevel.planner: HoverMission, CircleMission),
anchored at the task's start. The planner works in a T265-style frame (x right, y up, z back
of its anchor heading, pilot.highlevel.frames) and its circle starts at its right going up;
the env's circle starts at the drone's left, so the mission is anchored in the frame of an
observer facing the drone (world -x): x right = world +y, y up = world z, z back = world +x,
an exact permutation of axes. The yaw setpoint is the env's held heading, world yaw 0.

Action: float32[4] in [-1, 1]: (roll, pitch, throttle, yaw) sticks, normalized as
pilot.rc.channels (-1 = 988 us, +1 = 2012 us); the receiver model encodes them into SBUS
frames every 7 ms, the FC model decodes them (Stabilize mode: angles, yaw rate, collective).

Observation: float32[17], world frame (z up, x east = initial heading, y north), from the
ground truth (obs_source="truth") or from the simulated T265 (obs_source="t265", noise and
latency, converted back with sim/frames.py):
    0-2   position, m                 3-5   velocity, m/s
    6-8   roll, pitch, yaw, rad (ZYX; pitch + = nose down)
    9-11  body rates p, q, r, rad/s (FLU)
    12-14 setpoint - position, m      15    yaw setpoint - yaw, rad (wrapped)
    16    battery voltage / (3.7 V * cells) (1.0 = nominal)
Reward: sum of the terms in info["reward_terms"]: alive +1, -|position error| (m),
-0.1 |yaw error| (rad), -0.01 |body rates| (rad/s), -0.05 |action change|.
Termination: crash (below 0.08 m, or tilt over 80 deg), leaving the room, or the FC
disarmed. Truncation: register(max_episode_steps=...).
"""

from __future__ import annotations

import math
from dataclasses import replace

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from pilot.highlevel.planner.missions import CircleMission, HoverMission
from pilot.highlevel.shared import Setpoint
from sim.camera import CameraRenderer
from sim.frames import euler_from_quat
from sim.simulator import SimConfig, Simulator

OBS_SIZE = 17
ROOM_HALF_M = 2.9  # m, inside the walls
_TILT_MAX = math.radians(80)
_SETPOINT_CACHE_MAX = 200_000  # setpoints kept per task (a 32 s episode at 50 Hz samples 1601)

# task -> (mission, start position m world, held yaw rad world)
TASKS = {
    "hover": (HoverMission(), (0.0, 0.0, 1.0), 0.0),
    "circle": (CircleMission(radius_m=0.5, speed_m_s=0.1, laps=None), (0.0, 0.5, 1.2), 0.0),
}
# task -> {t (s): setpoint}: every env of a task plans the same mission from the same start, so
# all of them (a vector env's too) share one table; a circle's sample costs more than a step
_SETPOINTS: dict[str, dict[float, tuple[tuple[float, float, float], float]]] = {task: {} for task in TASKS}


def _to_mission_frame(p_world) -> tuple[float, float, float]:
    """World (m) -> the mission frame (an observer facing world -x): x = y_w, y = z_w, z = x_w."""
    return (p_world[1], p_world[2], p_world[0])


def _from_mission_frame(p) -> tuple[float, float, float]:
    """The mission frame -> world (m)."""
    return (p[2], p[0], p[1])


class CyberPilotEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, task: str = "hover", render_mode: str | None = None, render_camera: str = "chase",
                 control_hz: float = 50.0, sim_config: SimConfig | None = None, obs_source: str = "truth",
                 render_size: tuple[int, int] = (320, 240)):
        if task not in TASKS:
            raise ValueError(f"task must be 'hover' or 'circle', got {task!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if obs_source not in ("truth", "t265"):
            raise ValueError(f"obs_source must be 'truth' or 't265', got {obs_source!r}")
        if control_hz <= 0:
            raise ValueError(f"control_hz must be positive, got {control_hz}")
        self.task, self.render_mode, self.obs_source = task, render_mode, obs_source
        self.control_dt = 1.0 / control_hz
        cfg = sim_config or SimConfig(imu=None, barometer=None, t265=None)
        if obs_source == "t265" and cfg.t265 is None:
            from sim.sensors import T265Config

            cfg = replace(cfg, t265=T265Config())  # the caller's config stays as it was
        self.sim = Simulator(cfg, seed=None)
        self._renderer = CameraRenderer(self.sim.physics.model, render_size[0], render_size[1], render_camera) \
            if render_mode == "rgb_array" else None
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(OBS_SIZE,), dtype=np.float32)
        self._cells = cfg.battery.cells
        self._steps = 0
        self._prev_action = (0.0, 0.0, 0.0, 0.0)
        mission, start, self._yaw_sp = TASKS[task]
        self._segment = mission.build(Setpoint(_to_mission_frame(start), 0.0))
        self._setpoints = _SETPOINTS[task]

    # --- setpoints -------------------------------------------------------------------

    def setpoint(self, t: float) -> tuple[tuple[float, float, float], float]:
        """Position (m, world) and yaw (rad, world) setpoint at time t (s): the planner's."""
        return _from_mission_frame(self._segment.sample(t, None).position), self._yaw_sp

    def _setpoint_cached(self, t: float) -> tuple[tuple[float, float, float], float]:
        sp = self._setpoints.get(t)
        if sp is None:
            sp = self.setpoint(t)
            if len(self._setpoints) < _SETPOINT_CACHE_MAX:
                self._setpoints[t] = sp
        return sp

    # --- gym API -----------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        sim_seed = int(self.np_random.integers(2**63 - 1))
        sp, _ = self.setpoint(0.0)
        qpos = np.array([sp[0], sp[1], sp[2], 1.0, 0.0, 0.0, 0.0])
        qpos[:3] += self.np_random.uniform(-0.05, 0.05, 3)
        self.sim.reset(seed=sim_seed, qpos=qpos)
        p = self.sim.physics.params
        thr = 2.0 * p.hover_command(self.sim.battery.voltage) - 1.0
        self.sim.arm(throttle=thr)
        self._steps = 0
        self.t = 0.0
        self._prev_action = (0.0, 0.0, thr, 0.0)
        return self._obs(), self._info({})

    def step(self, action):
        obs = np.empty(OBS_SIZE, dtype=np.float32)
        reward, terminated, info = self._step_into(np.asarray(action, dtype=np.float64).tolist(), obs)
        return obs, reward, terminated, False, info

    def _step_into(self, action: list[float], obs: np.ndarray) -> tuple[float, bool, dict]:
        """One step; action: the 4 sticks as floats; writes the observation into obs (float32
        [17], e.g. a row of a vector env's batch) and returns (reward, terminated, info)."""
        # np.clip(a, -1, 1) on the 4 floats (NaN passes through, as np.clip)
        roll, pitch, thr, yaw = [(-1.0 if v < -1.0 else (1.0 if v > 1.0 else v)) for v in action]
        sim = self.sim
        sim.source.set_sticks(roll, pitch, thr, yaw)
        self._steps += 1
        self.t = self._steps * self.control_dt
        sim.run_until(self.t)
        qp = sim.physics.data.qpos.tolist()
        obs[:] = self._obs_values(qp)  # float64 -> float32, rounded as np.array(values, float32)
        # the terms from the observation as the agent sees it (float32), in Python floats
        p, q, r, ex, ey, ez, eyaw = obs[9:16].tolist()
        pr, pp, pt, py = self._prev_action
        dr, dp, dt, dy = roll - pr, pitch - pp, thr - pt, yaw - py
        terms = {
            "alive": 1.0,
            "position": -math.sqrt(ex * ex + ey * ey + ez * ez),
            "yaw": -0.1 * abs(eyaw),
            "rates": -0.01 * math.sqrt(p * p + q * q + r * r),
            "action_change": -0.05 * math.sqrt(dr * dr + dp * dp + dt * dt + dy * dy),
        }
        self._prev_action = (roll, pitch, thr, yaw)
        tilt = math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (qp[4] ** 2 + qp[5] ** 2))))
        z = qp[2]
        crashed = z < 0.08 or tilt > _TILT_MAX
        left_room = abs(qp[0]) > ROOM_HALF_M or abs(qp[1]) > ROOM_HALF_M or z > 2.9
        armed = sim.fc.armed
        terminated = bool(crashed or left_room or not armed)
        reward = float(sum(terms.values()))
        info = {
            "reward_terms": terms,
            "t": self.t,
            "armed": armed,
            "failsafe": sim.fc.failsafe,
            "battery_v": sim.battery.voltage,
            "motor_commands": tuple(sim.physics.motor_commands),
            "crashed": bool(crashed),
            "left_room": bool(left_room),
        }  # _info's keys, then the step's own
        return reward, terminated, info

    def _obs(self) -> np.ndarray:
        return np.array(self._obs_values(self.sim.physics.data.qpos.tolist()), dtype=np.float32)

    def _obs_values(self, qp: list[float]) -> tuple[float, ...]:
        """The observation's 17 values in float64 (see the module docstring); qp: qpos as floats."""
        sim = self.sim
        qv = sim.physics.data.qvel.tolist()
        if self.obs_source == "t265" and sim.t265.latest is not None:
            s = sim.t265.latest
            ref = sim.t265.reference
            px, py, pz = ref.position_to_world(s.position).tolist()
            vx, vy, vz = ref.vector_to_world(s.velocity).tolist()
        else:
            px, py, pz = qp[0:3]
            vx, vy, vz = qv[0:3]
        roll, pitch, yaw = euler_from_quat(qp[3], qp[4], qp[5], qp[6])
        sp, yaw_sp = self._setpoint_cached(self.t if hasattr(self, "t") else 0.0)
        eyaw = math.atan2(math.sin(yaw_sp - yaw), math.cos(yaw_sp - yaw))
        return (px, py, pz, vx, vy, vz, roll, pitch, yaw, qv[3], qv[4], qv[5],
                sp[0] - px, sp[1] - py, sp[2] - pz, eyaw, sim.battery.voltage / (3.7 * self._cells))

    def _info(self, terms: dict) -> dict:
        sim = self.sim
        return {
            "reward_terms": terms,
            "t": getattr(self, "t", 0.0),
            "armed": sim.fc.armed,
            "failsafe": sim.fc.failsafe,
            "battery_v": sim.battery.voltage,
            "motor_commands": tuple(sim.physics.motor_commands),
        }

    def render(self):
        if self._renderer is None:
            return None
        return self._renderer.render(self.sim.physics.data)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
        self.sim.close()


class HoverEnv(CyberPilotEnv):
    def __init__(self, **kwargs):
        super().__init__(task="hover", **kwargs)


class CircleEnv(CyberPilotEnv):
    def __init__(self, **kwargs):
        super().__init__(task="circle", **kwargs)


HOVER_ID = "CyberPilot/Hover-v0"
CIRCLE_ID = "CyberPilot/Circle-v0"
HOVER_STEPS = 1000  # 20 s at 50 Hz
CIRCLE_STEPS = 1600  # 32 s at 50 Hz: one lap


def register_envs() -> None:
    """Register the ids (idempotent). gym.make_vec(id, num_envs=N) gives sim/vector_env.py's
    vector env (the vector_entry_point); vectorization_mode="sync"/"async" Gymnasium's own."""
    if HOVER_ID not in gym.registry:
        gym.register(id=HOVER_ID, entry_point="sim.envs:HoverEnv", max_episode_steps=HOVER_STEPS,
                     vector_entry_point="sim.vector_env:hover_vector_env")
    if CIRCLE_ID not in gym.registry:
        gym.register(id=CIRCLE_ID, entry_point="sim.envs:CircleEnv", max_episode_steps=CIRCLE_STEPS,
                     vector_entry_point="sim.vector_env:circle_vector_env")
