"""The guard around a learned pilot, and the fallback ladder policy -> PID -> human.

`Guard` is the pure per-tick check of a policy's raw action (normalized sticks, ACTION_NAMES
order) against `GuardConfig`: finite values, range clamps (and how long the raw output stays
beyond them), the inference deadline, the commanded tilt, and the flight envelope (tilt
estimated from the pose, distance to the setpoint, a geofence box in the T265 frame), then a
per-stick rate limit. It returns the sticks to fly or the reason of a breach.

`GuardedController(policy, pid)` is the pilot.highlevel.control.Controller the control task runs:

- the PID computes on every tick with the same pose and setpoint, also while the policy
  flies, and is seeded from the human's sticks on engage, so it is warm when it takes over;
- the policy flies while the pilot selects it (deploy.cyber_pilot.PilotSelector: an aux
  channel) and every check passes (an image policy's camera image too: missing, stale or
  frozen is a breach, "image stale: ...", deploy.runtime.ImageInputError); the first breach hands the sticks to the PID on that same
  tick for the rest of the engagement (until channel 8 is cycled: `engage` is called again);
- the PID's own watchdog: compute raising (a non-Sticks or non-finite output makes Sticks
  raise) drops to the human rung: compute returns None, the control task sends nothing, and
  the mid-level's stale-command rule gives the human the sticks within its stale limit
  (100 ms). If the mid-level re-engages without channel 8 having been low (commands fresh
  again: the control task mirrors the human while disengaged), the human rung stays and
  mirrors the human's sticks (shared "human_sticks") until channel 8 is cycled;
- every transition is a `GuardEvent` (t, from_, to, reason) in `events` and, if given, passed
  to `on_event` (the recorder's hook).

Units: sticks normalized [-1, 1] (pilot.highlevel.shared.Sticks); rates in stick units per second; times
in s; angles in deg in the config, rad inside; positions in m, T265 frame (pilot.highlevel.frames).
"""

from __future__ import annotations

import enum
import math
import threading
import time
from dataclasses import dataclass
from typing import Callable, Protocol, Sequence

import numpy as np

from deploy.contract import ACTION_NAMES, action_is_finite
from deploy.runtime import ImageInputError
from deploy.watchdog import InferenceDeadline, InferenceTiming, PolicyWatchdog
from pilot.checks import require_positive
from pilot.highlevel.control import Controller
from pilot.highlevel.shared import Pose, Setpoint, SharedState, Sticks

G = 9.81  # m/s^2


class Rung(enum.Enum):
    """Who makes the sticks, from the most to the least trusted-by-default fallback."""

    POLICY = "policy"
    PID = "pid"
    HUMAN = "human"


@dataclass(frozen=True)
class GuardEvent:
    """A change of who flies."""

    # s, the control task's clock (the scheduler's: sim time in lockstep, monotonic on board)
    t: float
    # rung before and after (Rung values: "policy", "pid", "human")
    from_: str
    to: str
    # why: "engage", "aux: PID selected", "breach: non-finite output [...]", "ch8 low", ...
    reason: str

    def as_dict(self) -> dict:
        return {"t": self.t, "from": self.from_, "to": self.to, "reason": self.reason}


def _four(v, what: str) -> tuple[float, float, float, float]:
    t = tuple(float(x) for x in v)
    if len(t) != len(ACTION_NAMES):
        raise ValueError(f"GuardConfig.{what} needs {len(ACTION_NAMES)} values ({', '.join(ACTION_NAMES)}), got {v!r}")
    return t  # type: ignore[return-value]


@dataclass(frozen=True)
class GuardConfig:
    # s: time the policy's inference may take (deploy.watchdog: wall time on board, a modelled
    # latency in lockstep); past it the PID flies on that tick
    deadline_s: float = 5e-3
    # normalized sticks: allowed range per stick (roll, pitch, throttle, yaw)
    stick_min: tuple[float, float, float, float] = (-1.0, -1.0, -1.0, -1.0)
    stick_max: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    # stick units per second, per stick: fastest the flown stick may move (2.0 = full travel
    # in 1 s; 8.0 roll/pitch = full travel in 0.25 s, quicker than human pilots' 2-3 Hz)
    rate_limit_per_s: tuple[float, float, float, float] = (8.0, 8.0, 4.0, 8.0)
    # ticks in a row the raw output may lie outside the range (clamped) before it is a breach
    max_saturated_ticks: int = 10
    # deg: attitude the FC gives at full roll / pitch stick (stabilize mode; as CascadeConfig)
    stick_max_angle_deg: float = 35.0
    # deg: largest tilt the policy may command (roll and pitch sticks combined)
    max_command_tilt_deg: float = 30.0
    # deg: largest tilt estimated from the pose (thrust is along body z for a multirotor, so
    # the specific force a - g, from the pose's velocity, is along body z)
    max_tilt_deg: float = 45.0
    # s: time constant of the low-pass on the pose-derived acceleration
    tilt_filter_s: float = 0.05
    # m: largest distance between the pose and the setpoint
    max_position_error_m: float = 1.5
    # m, T265 frame: geofence box (min corner, max corner); None = no fence
    geofence_min: tuple[float, float, float] | None = None
    geofence_max: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        for name in ("stick_min", "stick_max", "rate_limit_per_s"):
            object.__setattr__(self, name, _four(getattr(self, name), name))
        for i, n in enumerate(ACTION_NAMES):
            if not -1.0 <= self.stick_min[i] < self.stick_max[i] <= 1.0:
                raise ValueError(f"GuardConfig: {n} range [{self.stick_min[i]}, {self.stick_max[i]}] must be "
                                 "increasing and within [-1, 1] (normalized sticks)")
            if not self.rate_limit_per_s[i] > 0:
                raise ValueError(f"GuardConfig.rate_limit_per_s[{n}] must be > 0 stick/s, got {self.rate_limit_per_s[i]}")
        require_positive(self, "deadline_s", "stick_max_angle_deg", "max_command_tilt_deg", "max_tilt_deg",
                         "max_position_error_m")
        if not (isinstance(self.max_saturated_ticks, int) and self.max_saturated_ticks >= 0):
            raise ValueError(f"GuardConfig.max_saturated_ticks must be an integer >= 0, got {self.max_saturated_ticks!r}")
        if not self.tilt_filter_s >= 0:
            raise ValueError(f"GuardConfig.tilt_filter_s must be >= 0 s, got {self.tilt_filter_s!r}")
        if (self.geofence_min is None) != (self.geofence_max is None):
            raise ValueError("GuardConfig: give both geofence_min and geofence_max (m, T265) or neither")
        if self.geofence_min is not None:
            lo = tuple(float(x) for x in self.geofence_min)
            hi = tuple(float(x) for x in self.geofence_max)
            if len(lo) != 3 or len(hi) != 3 or not all(a < b for a, b in zip(lo, hi)):
                raise ValueError(f"GuardConfig geofence min {self.geofence_min} / max {self.geofence_max} must be "
                                 "3 numbers each (m, T265 x, y, z) with min < max")
            object.__setattr__(self, "geofence_min", lo)
            object.__setattr__(self, "geofence_max", hi)


class TiltEstimator:
    """Tilt (rad) of a multirotor from its velocity: the specific force a - g lies along the
    thrust axis, so tilt = angle between (a_x, a_y + g, a_z) and up (T265 y). a is the
    low-passed difference of the pose's velocity (m/s^2)."""

    def __init__(self, tau_s: float = 0.05):
        self.tau = tau_s
        self.reset()

    def reset(self) -> None:
        self._v: tuple[float, float, float] | None = None
        self._a = [0.0, 0.0, 0.0]
        self.tilt_rad = 0.0

    def update(self, velocity: Sequence[float], dt: float) -> float:
        v = (float(velocity[0]), float(velocity[1]), float(velocity[2]))
        if self._v is not None and dt > 0:
            alpha = 1.0 if self.tau <= 0 else dt / (self.tau + dt)
            for i in range(3):
                self._a[i] += alpha * ((v[i] - self._v[i]) / dt - self._a[i])
        self._v = v
        ax, ay, az = self._a
        self.tilt_rad = math.atan2(math.hypot(ax, az), max(ay + G, 1e-6))
        return self.tilt_rad


class Guard:
    """The policy's per-tick checks (pure: numbers in, sticks or a breach reason out)."""

    def __init__(self, config: GuardConfig | None = None):
        self.config = c = config or GuardConfig()
        self._lo = c.stick_min
        self._hi = c.stick_max
        self._max_angle = math.radians(c.stick_max_angle_deg)
        self._cos_cmd_tilt = math.cos(math.radians(c.max_command_tilt_deg))
        self._max_tilt = math.radians(c.max_tilt_deg)
        self.tilt = TiltEstimator(c.tilt_filter_s)
        self.prev: list[float] = [0.0, 0.0, -1.0, 0.0]  # the sticks flown last tick
        self.saturated_ticks = 0
        self.clamped_ticks = 0  # ticks with any stick clamped (statistics)

    def start(self, sticks: Sticks) -> None:
        """A new stretch of policy flight, starting from the sticks flown now (rate limits
        start there: the policy's first output cannot jump)."""
        self.prev = [sticks.roll, sticks.pitch, sticks.throttle, sticks.yaw]
        self.saturated_ticks = 0

    def observe(self, pose: Pose, dt: float) -> float:
        """Every tick, whoever flies: keep the tilt estimate current. Returns tilt (rad)."""
        return self.tilt.update(pose.velocity, dt)

    def check(self, action, infer_s: float, pose: Pose, setpoint: Setpoint, dt: float) -> tuple[Sticks | None, str]:
        """(sticks to fly, "") or (None, reason of the breach). action: 4 raw values;
        infer_s: s the inference took; dt: s since the last tick."""
        c = self.config
        a0, a1, a2, a3 = float(action[0]), float(action[1]), float(action[2]), float(action[3])
        if not action_is_finite((a0, a1, a2, a3)):
            return None, f"non-finite output [{a0}, {a1}, {a2}, {a3}]"
        if not infer_s <= c.deadline_s:
            return None, f"inference took {infer_s * 1e3:.2f} ms > deadline {c.deadline_s * 1e3:.2f} ms"
        lo, hi = self._lo, self._hi
        raw = (a0, a1, a2, a3)
        clamped = [min(hi[i], max(lo[i], raw[i])) for i in range(4)]
        if clamped[0] != a0 or clamped[1] != a1 or clamped[2] != a2 or clamped[3] != a3:
            self.saturated_ticks += 1
            self.clamped_ticks += 1
            if self.saturated_ticks > c.max_saturated_ticks:
                return None, (f"output saturated for {self.saturated_ticks} ticks "
                              f"(raw [{a0:.3g}, {a1:.3g}, {a2:.3g}, {a3:.3g}])")
        else:
            self.saturated_ticks = 0
        # commanded tilt: the FC holds roll = r * A, pitch = p * A; cos(tilt) = cos(roll) cos(pitch)
        if math.cos(clamped[0] * self._max_angle) * math.cos(clamped[1] * self._max_angle) < self._cos_cmd_tilt:
            tilt = math.degrees(math.acos(math.cos(clamped[0] * self._max_angle) * math.cos(clamped[1] * self._max_angle)))
            return None, f"commanded tilt {tilt:.1f} deg > {c.max_command_tilt_deg:g} deg"
        env = self.envelope(pose, setpoint)
        if env:
            return None, env
        prev, rate = self.prev, c.rate_limit_per_s
        out = [0.0, 0.0, 0.0, 0.0]
        for i in range(4):
            step = rate[i] * dt
            out[i] = prev[i] + min(step, max(-step, clamped[i] - prev[i]))
        self.prev = out
        # validated construction: the values are finite and within [-1, 1] (each lies between
        # the previous flown stick and a clamped target), so Sticks keeps them exactly
        return Sticks(out[0], out[1], out[2], out[3]), ""

    def envelope(self, pose: Pose, setpoint: Setpoint) -> str:
        """"" inside the envelope, else what was left (tilt, distance to setpoint, geofence)."""
        c = self.config
        if self.tilt.tilt_rad > self._max_tilt:
            return f"tilt {math.degrees(self.tilt.tilt_rad):.1f} deg > {c.max_tilt_deg:g} deg"
        p, s = pose.position, setpoint.position
        err = math.sqrt((p[0] - s[0]) ** 2 + (p[1] - s[1]) ** 2 + (p[2] - s[2]) ** 2)
        if err > c.max_position_error_m:
            return f"position error {err:.2f} m > {c.max_position_error_m:g} m"
        if c.geofence_min is not None:
            lo, hi = c.geofence_min, c.geofence_max
            for i, axis in enumerate("xyz"):
                if not lo[i] <= p[i] <= hi[i]:
                    return f"geofence: {axis} = {p[i]:.2f} m outside [{lo[i]:g}, {hi[i]:g}] m (T265)"
        return ""


class Selector(Protocol):
    """Which pilot the human selected: True = policy, False = PID."""

    def wants_policy(self) -> bool: ...


class _AlwaysPolicy:
    def wants_policy(self) -> bool:
        return True


class GuardedController:
    """Controller: the policy under its Guard, the PID warm beside it, the human below both.

    policy: a deploy.runtime.OnnxPolicy (or None: PID only, e.g. after a load error).
    pid: the fallback Controller (pilot.highlevel.control.CascadePid).
    selector: who the human selected (default: the policy whenever there is one).
    shadow: the policy never flies (deploy.cyber_pilot.CyberPilotTask records it instead).
    state: shared variables ("human_sticks" for the human rung; "pose" stamps for event times).
    clock: () -> s for event times (default: the stamp of the latest "pose", else the sum of dt).
    """

    def __init__(self, policy, pid: Controller, config: GuardConfig | None = None, state: SharedState | None = None,
                 selector: Selector | None = None, shadow: bool = False,
                 on_event: Callable[[GuardEvent], None] | None = None, clock: Callable[[], float] | None = None,
                 timing: InferenceTiming | None = None):
        self.policy, self.pid = policy, pid
        self.guard = Guard(config)
        # inference on a worker, waited for at most the deadline (wall clock on board; a
        # modelled latency in lockstep): a hung model never stalls the control thread
        self.watchdog = None if policy is None else PolicyWatchdog(policy, self.guard.config.deadline_s, timing)
        self.state = state
        self.selector = selector or _AlwaysPolicy()
        self.shadow = shadow
        self.on_event = on_event
        self.clock = clock
        self.events: list[GuardEvent] = []
        self.rung = Rung.HUMAN  # until engaged
        self.engaged = False
        self.policy_blocked = ""  # why the policy may not fly again this engagement ("" = it may)
        self.pid_fault = ""  # why the PID failed; cleared only by channel 8 going low
        self.ch8_low_seen = True  # channel 8 was low since the last PID fault (note_ch8_low)
        self.yielded_ticks = 0  # ticks compute returned None (human rung, nothing sent)
        self._mirror = False  # human rung re-engaged without a ch8 cycle: send the human's sticks
        self.last_sticks: Sticks | None = None
        self.last_pid_sticks: Sticks | None = None
        self.last_policy_action = np.full(4, np.nan, np.float32)
        self.last_tick_s = math.nan  # s of wall time of the last compute (policy + guard + PID)
        self.ticks = {r: 0 for r in Rung}
        self._tsum = 0.0
        self._human = Sticks()
        # the control thread calls compute/engage; CyberPilotTask (maybe another thread) calls
        # disengaged/note_ch8_low: one lock keeps the rung and the events consistent
        self._lock = threading.RLock()

    def attach(self, state: SharedState) -> None:
        self.state = state
        if self.policy is not None and hasattr(self.policy, "attach"):
            self.policy.attach(state)

    # -- events --

    def now(self) -> float:
        if self.clock is not None:
            return self.clock()
        if self.state is not None:
            s = self.state.read("pose")
            if s is not None:
                return s.t
        return self._tsum

    def _to(self, rung: Rung, reason: str) -> None:
        ev = GuardEvent(self.now(), self.rung.value, rung.value, reason)
        self.rung = rung
        self.events.append(ev)
        if self.on_event is not None:
            self.on_event(ev)

    def disengaged(self, reason: str = "ch8 low") -> None:
        """The cyber pilot lost authority (channel 8 low, or the mid-level took it): record it."""
        with self._lock:
            if self.engaged:
                self.engaged = False
                if self.rung != Rung.HUMAN:
                    self._to(Rung.HUMAN, reason)

    def note_ch8_low(self) -> None:
        """Channel 8 read low (the human cycled the switch): a PID fault is forgiven."""
        with self._lock:
            self.ch8_low_seen = True

    # -- Controller --

    def reset(self, pose: Pose | None = None) -> None:
        self.pid.reset(pose)
        if self.policy is not None:
            self.policy.reset(pose)
        self.guard.tilt.reset()

    def engage(self, human_sticks: Sticks, pose: Pose | None = None) -> None:
        """Channel 8 went high: a new engagement (a breach of the last one is forgiven)."""
        with self._lock:
            self._engage(human_sticks, pose)

    def _engage(self, human_sticks: Sticks, pose: Pose | None) -> None:
        self.engaged = True
        self._human = human_sticks
        self.pid.engage(human_sticks, pose)  # seeded: bumpless if it flies
        self.policy_blocked = ""
        self.last_sticks = human_sticks
        if self.rung != Rung.HUMAN:  # engaged again without a recorded release
            self._to(Rung.HUMAN, "re-engage")
        if self.pid_fault and not self.ch8_low_seen:
            self._to(Rung.HUMAN, f"re-engage without a channel 8 cycle after PID fault ({self.pid_fault}): "
                                 "mirroring the human")
            self._mirror = True
            return
        self.pid_fault, self._mirror = "", False
        if self._policy_may_fly():
            self._start_policy(human_sticks, pose)
            self._to(Rung.POLICY, "engage: policy selected")
        else:
            self._to(Rung.PID, "engage: " + self._why_pid())

    def _policy_may_fly(self) -> bool:
        return (self.policy is not None and not self.shadow and not self.policy_blocked and not self.watchdog.busy
                and self.selector.wants_policy())

    def _why_pid(self) -> str:
        if self.policy is None:
            return "no policy loaded"
        if self.shadow:
            return "shadow mode (policy without authority)"
        if self.policy_blocked:
            return f"policy blocked ({self.policy_blocked})"
        if self.watchdog.busy:
            return "policy blocked (its last inference is still running past the deadline)"
        return "PID selected"

    def _start_policy(self, sticks: Sticks, pose: Pose | None) -> None:
        self.policy.engage(sticks, pose)
        self.guard.start(sticks)

    def compute(self, pose: Pose, setpoint: Setpoint, dt: float) -> Sticks | None:
        """The sticks of this tick, or None: send nothing (the human rung)."""
        with self._lock:
            return self._compute(pose, setpoint, dt)

    def _compute(self, pose: Pose, setpoint: Setpoint, dt: float) -> Sticks | None:
        t0 = time.perf_counter()
        self._tsum += dt
        self.guard.observe(pose, dt)
        # the PID steps every tick (warm), whoever flies; its watchdog catches what it raises
        pid_sticks, pid_fault = None, ""
        try:
            pid_sticks = self.pid.compute(pose, setpoint, dt)
            if not isinstance(pid_sticks, Sticks):
                pid_fault = f"PID returned {type(pid_sticks).__name__}, not Sticks"
        except Exception as e:  # noqa: BLE001 - any failure of the rung is the watchdog's case
            pid_fault = f"PID compute raised {type(e).__name__}: {e}"
        self.last_pid_sticks = pid_sticks if not pid_fault else None
        # the human's selector: PID <-> policy while engaged
        if self.rung == Rung.POLICY and not self.selector.wants_policy():
            self._to(Rung.PID, "aux: PID selected")
        elif self.rung == Rung.PID and self._policy_may_fly():
            self._start_policy(self.last_sticks or pid_sticks or self._human, pose)
            self._to(Rung.POLICY, "aux: policy selected")
        out = None
        if self.rung == Rung.POLICY:
            out = self._policy_tick(pose, setpoint, dt)
        if out is None and self.rung == Rung.PID:
            if pid_fault:
                self.pid_fault, self.ch8_low_seen = pid_fault, False
                self._to(Rung.HUMAN, f"PID watchdog: {pid_fault}")
            else:
                out = pid_sticks
        self.ticks[self.rung] += 1
        if out is None:
            if self._mirror:
                out = self._human_sticks()  # commands fresh again anyway: make them the human's
            else:
                self.yielded_ticks += 1  # send nothing: the mid-level hands the human the sticks
                self.last_tick_s = time.perf_counter() - t0
                return None
        self.last_sticks = out
        self.last_tick_s = time.perf_counter() - t0
        return out

    def _policy_tick(self, pose: Pose, setpoint: Setpoint, dt: float) -> Sticks | None:
        try:
            action, infer_s = self.watchdog.infer(pose, setpoint, dt)
        except InferenceDeadline as e:  # the PID flies on this very tick
            return self._breach(str(e))
        except ImageInputError as e:  # stale, frozen or missing camera: the image policy is blind
            return self._breach(f"image {e.kind}: {e}")
        except Exception as e:  # noqa: BLE001 - a failing policy is a breach like any other
            return self._breach(f"policy raised {type(e).__name__}: {e}")
        self.last_policy_action[:] = action
        sticks, reason = self.guard.check(action, infer_s, pose, setpoint, dt)
        if sticks is None:
            return self._breach(reason)
        return sticks

    def _breach(self, reason: str) -> None:
        self.policy_blocked = reason
        self._to(Rung.PID, f"breach: {reason}")
        return None

    def _human_sticks(self) -> Sticks:
        if self.state is not None:
            h = self.state.value("human_sticks")
            if h is not None:
                return h
        return self._human

    def close(self) -> None:
        """Stop the inference worker (a run still in flight is terminated)."""
        if self.watchdog is not None:
            self.watchdog.close()

    # -- statistics for reports --

    def summary(self) -> dict:
        return {"rung": self.rung.value, "ticks": {r.value: n for r, n in self.ticks.items()},
                "clamped_ticks": self.guard.clamped_ticks, "events": [e.as_dict() for e in self.events]}
