"""The missions: frozen, validated configs, each building a `Segment` anchored at a start
setpoint (`sample(t, pose) -> Setpoint`, t in s since the segment began; `done(t, pose)`).
T265 frame (pilot.highlevel.frames): x right, y up, z back; yaw + = nose left."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, Sequence

import numpy as np

from pilot.frozen import Frozen
from pilot.errors import HighLevelError
from pilot.highlevel.frames import heading_axes
from pilot.highlevel.planner.profiles import trapezoid, trapezoid_duration
from pilot.highlevel.shared import Pose, Setpoint

UP = np.array([0.0, 1.0, 0.0])  # T265 +y


class MissionError(HighLevelError, ValueError):
    """A mission config, table or file that does not describe a mission."""


class Segment(Protocol):
    def sample(self, t: float, pose: Pose | None) -> Setpoint:
        """The setpoint t s after the segment began (pose: latest measurement, or None)."""
        ...

    def done(self, t: float, pose: Pose | None) -> bool: ...


def _positive(name: str, value: float, allow_zero: bool = False) -> None:
    ok = value >= 0 if allow_zero else value > 0
    if not (isinstance(value, (int, float)) and math.isfinite(value) and ok):
        raise MissionError(f"{name} must be a finite number {'>= 0' if allow_zero else '> 0'}, got {value!r}")


def _optional_positive(name: str, value: float | None) -> None:
    if value is not None:
        _positive(name, value)


@dataclass(frozen=True)
class HoverMission(Frozen):
    """Hold the start position and heading."""

    # s: how long (None: forever)
    duration_s: float | None = None

    def __post_init__(self) -> None:
        _optional_positive("HoverMission.duration_s", self.duration_s)

    def build(self, start: Setpoint) -> Segment:
        return _Hover(Setpoint(start.position, start.yaw), self.duration_s)


@dataclass
class _Hover:
    hold: Setpoint
    duration_s: float | None

    def sample(self, t: float, pose: Pose | None) -> Setpoint:
        return self.hold

    def done(self, t: float, pose: Pose | None) -> bool:
        return self.duration_s is not None and t >= self.duration_s


@dataclass(frozen=True)
class CircleMission(Frozen):
    """The paper's circle: in the vertical plane orthogonal to the start heading (lateral x,
    altitude y of the T265 at yaw 0), through the start position, heading held fixed.
    The centre is radius_m to the LEFT of the start, so the circle begins at its rightmost
    point going up; counter-clockwise as seen from behind the drone (clockwise=False)."""

    # m
    radius_m: float = 0.5
    # m/s: speed along the circle (period = 2 pi radius / speed: 31.4 s by default)
    speed_m_s: float = 0.1
    # laps to fly, then hold at the start (None: forever)
    laps: float | None = 1.0
    # direction as seen from behind the drone
    clockwise: bool = False
    # s: speed ramp at the start and at the end (0: the paper's constant speed from t = 0)
    ramp_s: float = 0.0

    def __post_init__(self) -> None:
        _positive("CircleMission.radius_m", self.radius_m)
        _positive("CircleMission.speed_m_s", self.speed_m_s)
        _optional_positive("CircleMission.laps", self.laps)
        _positive("CircleMission.ramp_s", self.ramp_s, allow_zero=True)

    @property
    def period_s(self) -> float:
        """s per lap at cruise speed."""
        return 2.0 * math.pi * self.radius_m / self.speed_m_s

    def build(self, start: Setpoint) -> Segment:
        return _Circle(self, np.array(start.position), start.yaw)


class _Circle:
    def __init__(self, m: CircleMission, start: np.ndarray, yaw: float):
        self.m, self.yaw = m, yaw
        self.right = heading_axes(yaw)[0]
        self.center = start - m.radius_m * self.right
        self.angle_total = math.inf if m.laps is None else 2.0 * math.pi * m.laps
        self.omega = m.speed_m_s / m.radius_m  # rad/s
        self.sign = -1.0 if m.clockwise else 1.0
        self.t_end = trapezoid_duration(self.angle_total, self.omega, m.ramp_s)

    def sample(self, t: float, pose: Pose | None) -> Setpoint:
        theta, rate = trapezoid(t, self.angle_total, self.omega, self.m.ramp_s)
        theta, rate = self.sign * theta, self.sign * rate
        r = self.m.radius_m
        p = self.center + r * (math.cos(theta) * self.right + math.sin(theta) * UP)
        v = r * rate * (-math.sin(theta) * self.right + math.cos(theta) * UP)
        a = -r * rate * rate * (math.cos(theta) * self.right + math.sin(theta) * UP)  # centripetal
        return Setpoint(tuple(p), self.yaw, tuple(v), acceleration=tuple(a))

    def done(self, t: float, pose: Pose | None) -> bool:
        return t >= self.t_end


@dataclass(frozen=True)
class FigureEightMission(Frozen):
    """A figure eight (Lissajous 1:2) in the same vertical plane as the circle, centred on the
    start: lateral = width/2 sin(theta), altitude = height/2 sin(2 theta), theta = w t at
    cruise (w = 2 pi / period_s); heading held. With ramp_s > 0 theta follows a trapezoidal
    rate profile (speed up from rest and stop again, like the circle's ramp)."""

    # m: lateral extent (right-left of the start heading)
    width_m: float = 1.0
    # m: vertical extent
    height_m: float = 0.5
    # s per figure eight (at cruise)
    period_s: float = 30.0
    # eights to fly, then hold at the start (None: forever)
    laps: float | None = 1.0
    # s: phase-rate ramp at the start and at the end (0: full speed from t = 0)
    ramp_s: float = 0.0

    def __post_init__(self) -> None:
        _positive("FigureEightMission.width_m", self.width_m)
        _positive("FigureEightMission.height_m", self.height_m)
        _positive("FigureEightMission.period_s", self.period_s)
        _optional_positive("FigureEightMission.laps", self.laps)
        _positive("FigureEightMission.ramp_s", self.ramp_s, allow_zero=True)

    @property
    def path_length_m(self) -> float:
        """m: length of one figure eight (numerically, 4096 chords: to 1e-6 relative)."""
        th = np.linspace(0.0, 2.0 * math.pi, 4097)
        x, y = self.width_m / 2.0 * np.sin(th), self.height_m / 2.0 * np.sin(2.0 * th)
        return float(np.sum(np.hypot(np.diff(x), np.diff(y))))

    @classmethod
    def at_mean_speed(cls, speed_m_s: float, width_m: float = 1.0, height_m: float = 0.5, laps: float | None = 1.0,
                      ramp_s: float = 0.0) -> "FigureEightMission":
        """The figure eight whose period makes its mean speed along the path speed_m_s (m/s)."""
        _positive("FigureEightMission.at_mean_speed speed_m_s", speed_m_s)
        shape = cls(width_m=width_m, height_m=height_m)
        return cls(width_m, height_m, shape.path_length_m / speed_m_s, laps, ramp_s)

    def build(self, start: Setpoint) -> Segment:
        return _FigureEight(self, np.array(start.position), start.yaw)


class _FigureEight:
    def __init__(self, m: FigureEightMission, start: np.ndarray, yaw: float):
        self.m, self.start, self.yaw = m, start, yaw
        self.right = heading_axes(yaw)[0]
        self.w = 2.0 * math.pi / m.period_s  # rad/s at cruise
        self.phase_total = math.inf if m.laps is None else 2.0 * math.pi * m.laps
        if m.ramp_s > 0:
            self.t_end = trapezoid_duration(self.phase_total, self.w, m.ramp_s)
        else:
            self.t_end = math.inf if m.laps is None else m.laps * m.period_s

    def _phase(self, t: float) -> tuple[float, float, float]:
        """theta (rad), its rate (rad/s) and its rate's rate (rad/s^2) on the ramped profile."""
        theta, rate = trapezoid(t, self.phase_total, self.w, self.m.ramp_s)
        accel = self.w / self.m.ramp_s  # the profile's constant rate change in its ramps
        if t <= 0.0 or t >= self.t_end:
            return theta, 0.0, 0.0
        if rate < self.w and t < self.t_end / 2.0:
            return theta, rate, accel
        if rate < self.w:
            return theta, rate, -accel
        return theta, rate, 0.0

    def sample(self, t: float, pose: Pose | None) -> Setpoint:
        a, b = self.m.width_m / 2.0, self.m.height_m / 2.0
        if self.m.ramp_s > 0:
            th, rate, rate_dot = self._phase(t)
            dir1 = a * math.cos(th) * self.right + 2 * b * math.cos(2 * th) * UP  # d position / d theta
            dir2 = -a * math.sin(th) * self.right - 4 * b * math.sin(2 * th) * UP  # d2 position / d theta2
            p = self.start + a * math.sin(th) * self.right + b * math.sin(2 * th) * UP
            return Setpoint(tuple(p), self.yaw, tuple(rate * dir1), acceleration=tuple(rate * rate * dir2 + rate_dot * dir1))
        t = min(max(t, 0.0), self.t_end)
        w = self.w
        p = self.start + a * math.sin(w * t) * self.right + b * math.sin(2 * w * t) * UP
        moving = t < self.t_end
        v = (a * w * math.cos(w * t) * self.right + 2 * b * w * math.cos(2 * w * t) * UP) if moving else np.zeros(3)
        acc = (-a * w * w * math.sin(w * t) * self.right - 4 * b * w * w * math.sin(2 * w * t) * UP) if moving \
            else np.zeros(3)
        return Setpoint(tuple(p), self.yaw, tuple(v), acceleration=tuple(acc))

    def done(self, t: float, pose: Pose | None) -> bool:
        return t >= self.t_end


@dataclass(frozen=True)
class WaypointsMission(Frozen):
    """Fly through waypoints in order: the setpoint slides along each leg at speed_m_s; the
    next leg starts when the drone is within acceptance_radius_m of the waypoint.

    Each waypoint is (x, y, z) in m, or (x, y, z, yaw_deg), T265 axes; relative to the start
    position (frame="start") or absolute T265 coordinates (frame="t265"). yaw_deg is absolute
    T265 yaw (deg, + = nose left); without it the heading stays as it is.
    """

    waypoints: Sequence[Sequence[float]] = ()  # stored as a tuple of float tuples (__post_init__)
    # m/s: speed limit of the setpoint along a leg
    speed_m_s: float = 0.3
    # m: distance from a waypoint that counts as reached
    acceptance_radius_m: float = 0.1
    # "start": offsets from the start position; "t265": absolute T265 coordinates
    frame: str = "start"
    # s: hold at the last waypoint before done
    hold_s: float = 0.0

    def __post_init__(self) -> None:
        wps = tuple(tuple(float(v) for v in wp) for wp in self.waypoints)
        object.__setattr__(self, "waypoints", wps)
        if not wps:
            raise MissionError("WaypointsMission.waypoints is empty; give at least one (x, y, z[, yaw_deg])")
        for i, wp in enumerate(wps):
            if len(wp) not in (3, 4) or not all(math.isfinite(v) for v in wp):
                raise MissionError(f"WaypointsMission.waypoints[{i}] = {wp}: need 3 or 4 finite numbers (x, y, z[, yaw_deg])")
        _positive("WaypointsMission.speed_m_s", self.speed_m_s)
        _positive("WaypointsMission.acceptance_radius_m", self.acceptance_radius_m)
        _positive("WaypointsMission.hold_s", self.hold_s, allow_zero=True)
        if self.frame not in ("start", "t265"):
            raise MissionError(f"WaypointsMission.frame must be 'start' or 't265', got {self.frame!r}")

    def build(self, start: Setpoint) -> Segment:
        return _Waypoints(self, start)


class _Waypoints:
    def __init__(self, m: WaypointsMission, start: Setpoint):
        self.m = m
        origin = np.array(start.position) if m.frame == "start" else np.zeros(3)
        self.points = [origin + np.array(wp[:3]) for wp in m.waypoints]
        self.yaws = [math.radians(wp[3]) if len(wp) == 4 else None for wp in m.waypoints]
        self.carrot = np.array(start.position)
        self.yaw = start.yaw
        self.index = 0  # waypoint being flown to
        self.reached: list[tuple[int, float]] = []  # (waypoint index, t when reached)
        self.t_last: float | None = None
        self.t_done: float | None = None

    def sample(self, t: float, pose: Pose | None) -> Setpoint:
        dt = 0.0 if self.t_last is None else max(0.0, t - self.t_last)
        self.t_last = t
        velocity = np.zeros(3)
        if self.index < len(self.points):
            target = self.points[self.index]
            yaw = self.yaws[self.index]
            if yaw is not None:
                self.yaw = yaw
            gap = target - self.carrot
            dist = float(np.linalg.norm(gap))
            step = self.m.speed_m_s * dt
            if dist > step:
                direction = gap / dist
                self.carrot = self.carrot + step * direction
                velocity = self.m.speed_m_s * direction
            else:
                self.carrot = target.copy()
            here = self.carrot if pose is None else np.array(pose.position)
            if np.array_equal(self.carrot, target) and np.linalg.norm(here - target) <= self.m.acceptance_radius_m:
                self.reached.append((self.index, t))
                self.index += 1
                if self.index == len(self.points):
                    self.t_done = t
        x, y, z = self.carrot.tolist()
        vx, vy, vz = velocity.tolist()
        return Setpoint((x, y, z), self.yaw, (vx, vy, vz))

    def done(self, t: float, pose: Pose | None) -> bool:
        return self.t_done is not None and t >= self.t_done + self.m.hold_s


@dataclass(frozen=True)
class TakeoffMission(Frozen):
    """Climb height_m straight up from the start (trapezoidal speed), then hold."""

    # m: climb above the start altitude
    height_m: float = 1.0
    # m/s: climb speed
    climb_speed_m_s: float = 0.3
    # s: to reach the climb speed, and to stop
    ramp_s: float = 1.0
    # m: done once the drone is this close to the target altitude (after the profile ends)
    tolerance_m: float = 0.1

    def __post_init__(self) -> None:
        _positive("TakeoffMission.height_m", self.height_m)
        _positive("TakeoffMission.climb_speed_m_s", self.climb_speed_m_s)
        _positive("TakeoffMission.ramp_s", self.ramp_s, allow_zero=True)
        _positive("TakeoffMission.tolerance_m", self.tolerance_m)

    def build(self, start: Setpoint) -> Segment:
        return _Vertical(np.array(start.position), start.yaw, [(self.height_m, self.climb_speed_m_s)],
                         self.ramp_s, self.tolerance_m)  # fmt: skip


@dataclass(frozen=True)
class LandingMission(Frozen):
    """Descend to the ground: descent_speed_m_s down to flare_height_m above the ground, then
    touchdown_speed_m_s to overshoot_m below it (so the drone settles on the ground and the
    thrust integrator winds down), then done."""

    # m: T265 altitude (y) of the ground; 0 when the sensor started on the ground
    ground_y_m: float = 0.0
    # m/s
    descent_speed_m_s: float = 0.3
    # m above the ground where the slow final descent begins
    flare_height_m: float = 0.3
    # m/s: final descent speed
    touchdown_speed_m_s: float = 0.1
    # m: the last setpoint is this far below the ground
    overshoot_m: float = 0.05
    # s: to change speed
    ramp_s: float = 0.5

    def __post_init__(self) -> None:
        if not math.isfinite(self.ground_y_m):
            raise MissionError(f"LandingMission.ground_y_m must be finite, got {self.ground_y_m!r}")
        _positive("LandingMission.descent_speed_m_s", self.descent_speed_m_s)
        _positive("LandingMission.flare_height_m", self.flare_height_m, allow_zero=True)
        _positive("LandingMission.touchdown_speed_m_s", self.touchdown_speed_m_s)
        _positive("LandingMission.overshoot_m", self.overshoot_m, allow_zero=True)
        _positive("LandingMission.ramp_s", self.ramp_s, allow_zero=True)
        if self.touchdown_speed_m_s > self.descent_speed_m_s:
            raise MissionError(f"LandingMission.touchdown_speed_m_s ({self.touchdown_speed_m_s}) must not exceed "
                             f"descent_speed_m_s ({self.descent_speed_m_s})")

    def build(self, start: Setpoint) -> Segment:
        y0 = start.position[1]
        flare_y = self.ground_y_m + self.flare_height_m
        legs = []
        if y0 > flare_y:
            legs.append((flare_y - y0, self.descent_speed_m_s))
        end_y = self.ground_y_m - self.overshoot_m
        if min(y0, flare_y) > end_y:
            legs.append((end_y - min(y0, flare_y), self.touchdown_speed_m_s))
        return _Vertical(np.array(start.position), start.yaw, legs, self.ramp_s, None)


class _Vertical:
    """Vertical legs (dy m, speed m/s), each a trapezoid, flown one after the other."""

    def __init__(self, start: np.ndarray, yaw: float, legs: list[tuple[float, float]], ramp_s: float,
                 tolerance_m: float | None):
        self.start, self.yaw, self.legs, self.ramp_s, self.tolerance_m = start, yaw, legs, ramp_s, tolerance_m
        self.durations = [trapezoid_duration(abs(dy), v, ramp_s) for dy, v in legs]
        self.t_end = sum(self.durations)
        self.target_y = start[1] + sum(dy for dy, _ in legs)

    def sample(self, t: float, pose: Pose | None) -> Setpoint:
        y, vy, t_leg = self.start[1], 0.0, t
        for (dy, v), dur in zip(self.legs, self.durations):
            s, rate = trapezoid(t_leg, abs(dy), v, self.ramp_s)
            sign = 1.0 if dy >= 0 else -1.0
            y += sign * s
            if t_leg < dur:
                vy = sign * rate
                break
            t_leg -= dur
        return Setpoint((self.start[0], y, self.start[2]), self.yaw, (0.0, vy, 0.0))

    def done(self, t: float, pose: Pose | None) -> bool:
        if t < self.t_end:
            return False
        if self.tolerance_m is None or pose is None:
            return True
        return bool(abs(pose.position[1] - self.target_y) <= self.tolerance_m)  # (target_y may be numpy's)


@dataclass(frozen=True)
class SequenceMission(Frozen):
    """Missions one after the other; each starts at the previous one's last setpoint."""

    steps: tuple[Any, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "steps", tuple(self.steps))
        if not self.steps:
            raise MissionError("SequenceMission.steps is empty; give at least one mission")
        for i, s in enumerate(self.steps):
            if not hasattr(s, "build"):
                raise MissionError(f"SequenceMission.steps[{i}] = {s!r} is not a mission")

    def build(self, start: Setpoint) -> Segment:
        return _Sequence(self.steps, start)


class _Sequence:
    def __init__(self, steps: tuple, start: Setpoint):
        self.steps = steps
        self.index = 0
        self.t0 = 0.0
        self.current = steps[0].build(start)
        self.last = start

    def sample(self, t: float, pose: Pose | None) -> Setpoint:
        sp = self.current.sample(t - self.t0, pose)
        while self.index < len(self.steps) - 1 and self.current.done(t - self.t0, pose):
            self.index += 1
            self.t0 = t
            self.current = self.steps[self.index].build(Setpoint(sp.position, sp.yaw))
            sp = self.current.sample(0.0, pose)
        self.last = sp
        return sp

    def done(self, t: float, pose: Pose | None) -> bool:
        return self.index == len(self.steps) - 1 and self.current.done(t - self.t0, pose)


Mission = HoverMission | CircleMission | FigureEightMission | WaypointsMission | TakeoffMission | LandingMission | SequenceMission


class Plan(Protocol):
    """What the planner task flies: a Mission, or any object that builds a Segment from the hold
    setpoint where it starts (the vision task's marker missions, the supervisor's hand-over
    missions); one with `bind(state)` is bound to the shared state first."""

    def build(self, start: Setpoint) -> Segment: ...
