"""For the planner: where a detected marker is, and a mission that flies to it.

`marker_fix(marker, pose)` puts a detection into the T265 frame (where the marker is, which
way it faces), `approach_setpoint(fix, standoff_m)` is the setpoint in front of it, facing it,
and `MarkerApproachMission(marker_id=0).bind(state)` is a mission the `PlannerTask` flies as it
flies any other (it re-aims at each fresh detection). Frames: pilot.highlevel.frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pilot.checks import require_positive
from pilot.highlevel.frames import heading_axes, t265_to_heading, wrap_angle
from pilot.highlevel.shared import Pose, Setpoint, SharedState
from pilot.highlevel.vision.detection import QUAD330_FPV_MOUNT, CameraMount, Marker, Vec3, VisionError


@dataclass(frozen=True)
class MarkerFix:
    """A marker located in the T265 frame (pilot.highlevel.frames: x right, y up, z back of the start
    heading) from one detection and the pose at that time."""

    id: int
    # m, T265
    position: Vec3
    # unit vector, T265, horizontal: out of the marker's face (towards the room)
    normal: Vec3
    # rad, T265 yaw (+ = nose left) of a drone facing the marker squarely
    facing_yaw: float
    # s: time of the detection
    t: float


def marker_fix(marker: Marker, pose: Pose, mount: CameraMount = QUAD330_FPV_MOUNT) -> MarkerFix:
    """Where a detected marker is, in the T265 frame. The drone's roll and pitch are taken as
    zero (the yaw alone is used, even where the pose has its attitude: the paper's pipeline as
    measured): at hover tilts of a few degrees the error is about tilt(rad) x distance, e.g.
    2 deg at 2 m = 7 cm; re-aiming as the drone approaches removes it."""
    if not math.isfinite(marker.distance_m):
        raise VisionError(f"marker {marker.id} has no pose (its size is unknown to the detector)")
    r = mount.rotation_body_from_optical()
    p_body = np.asarray(mount.position_body) + r @ np.asarray(marker.position_cam)
    n_body = r @ np.asarray(marker.normal_cam)
    right, forward = heading_axes(pose.yaw)
    up = np.array([0.0, 1.0, 0.0])

    def to_t265(v_flu: np.ndarray) -> np.ndarray:  # FLU (yaw only) -> T265
        return forward * v_flu[0] - right * v_flu[1] + up * v_flu[2]

    p = np.asarray(pose.position) + to_t265(p_body)
    n = to_t265(n_body)
    n[1] = 0.0  # horizontal: the drone faces the marker in yaw only
    norm = float(np.linalg.norm(n))
    if norm < 1e-6:
        raise VisionError(f"marker {marker.id} faces straight up or down; no heading to face it")
    n /= norm
    # facing the marker = forward along -n; forward(psi) = (-sin psi, 0, -cos psi)
    facing = math.atan2(n[0], n[2])
    return MarkerFix(marker.id, tuple(float(v) for v in p), tuple(float(v) for v in n), facing, marker.t)


def approach_setpoint(fix: MarkerFix, standoff_m: float = 1.5, altitude_m: float | None = None) -> Setpoint:
    """The setpoint standoff_m (m) in front of the marker's face, facing it; at the marker's
    height, or at T265 altitude altitude_m (m) if given."""
    if not (math.isfinite(standoff_m) and standoff_m > 0):
        raise ValueError(f"standoff_m must be positive (m), got {standoff_m}")
    p = np.asarray(fix.position) + standoff_m * np.asarray(fix.normal)
    if altitude_m is not None:
        p[1] = altitude_m
    return Setpoint(tuple(float(v) for v in p), fix.facing_yaw)


def marker_offset(fix: MarkerFix, pose: Pose, standoff_m: float = 1.5) -> tuple[Vec3, float]:
    """How far the approach setpoint is from the pose, in the drone's heading frame (right,
    up, back; m) and in yaw (rad, wrapped, + = turn left)."""
    sp = approach_setpoint(fix, standoff_m)
    d = t265_to_heading(np.asarray(sp.position) - np.asarray(pose.position), pose.yaw)
    return tuple(float(v) for v in d), wrap_angle(sp.yaw - pose.yaw)


@dataclass(frozen=True)
class MarkerApproachMission:
    """Fly to standoff_m in front of marker marker_id and face it, at speed_m_s (setpoint
    speed limit, m/s) and yaw_rate_rad_s. Re-aims at each fresh detection (smoothed by
    smoothing in [0, 1): 0 = take each new fix as is); while the marker is out of view, flies
    to the last fix; with no fix yet, turns in place at search_yaw_rate_rad_s (+ = left; 0 =
    hold) until it sees it. hold_altitude keeps the start altitude.
    The planner needs the detections: `PlannerTask(state, MarkerApproachMission(...).bind(state))`."""

    marker_id: int = 0
    # m in front of the marker's face
    standoff_m: float = 1.5
    # m/s
    speed_m_s: float = 0.3
    # rad/s
    yaw_rate_rad_s: float = 0.5
    # keep the altitude the mission started at instead of the marker's height
    hold_altitude: bool = True
    # weight of the previous fix when a new one arrives
    smoothing: float = 0.5
    # s: done once within 0.1 m and 3 deg of the target for this long (None: never done)
    settle_s: float | None = 2.0
    # rad/s: yaw rate of the search before the first fix (+ = left, 0 = hold still)
    search_yaw_rate_rad_s: float = 0.3

    def __post_init__(self) -> None:
        require_positive(self, "standoff_m", "speed_m_s", "yaw_rate_rad_s")
        if not 0.0 <= self.smoothing < 1.0:
            raise ValueError(f"MarkerApproachMission.smoothing must be in [0, 1), got {self.smoothing}")
        if not math.isfinite(self.search_yaw_rate_rad_s):
            raise ValueError(f"MarkerApproachMission.search_yaw_rate_rad_s must be finite, got {self.search_yaw_rate_rad_s!r}")

    def bind(self, state: SharedState, mount: CameraMount = QUAD330_FPV_MOUNT) -> "_BoundMarkerMission":
        """The mission reading detections from state's "markers" and the pose from "pose"."""
        return _BoundMarkerMission(self, state, mount)


@dataclass(frozen=True)
class _BoundMarkerMission:
    mission: MarkerApproachMission
    state: SharedState
    mount: CameraMount = field(default=QUAD330_FPV_MOUNT)

    def build(self, start: Setpoint) -> "_MarkerApproach":
        return _MarkerApproach(self.mission, self.state, self.mount, start)


class _MarkerApproach:
    def __init__(self, m: MarkerApproachMission, state: SharedState, mount: CameraMount, start: Setpoint):
        self.m, self.state, self.mount = m, state, mount
        self.carrot = np.array(start.position)
        self.yaw = start.yaw
        self.altitude = start.position[1]
        self.target: Setpoint | None = None
        self.fixes = 0
        self._seen_seq = -1
        self.t_last: float | None = None
        self.t_settled: float | None = None
        self._done = False

    def _update_target(self, pose: Pose | None) -> None:
        s = self.state.read("markers")
        if s is None or s.seq == self._seen_seq or pose is None:
            return
        self._seen_seq = s.seq
        for mk in s.value:
            if mk.id == self.m.marker_id and math.isfinite(mk.distance_m):
                sp = approach_setpoint(marker_fix(mk, pose, self.mount), self.m.standoff_m,
                                       self.altitude if self.m.hold_altitude else None)  # fmt: skip
                if self.target is None or self.m.smoothing == 0.0:
                    self.target = sp
                else:
                    a = self.m.smoothing
                    p = a * np.asarray(self.target.position) + (1 - a) * np.asarray(sp.position)
                    y = self.target.yaw + (1 - a) * wrap_angle(sp.yaw - self.target.yaw)
                    self.target = Setpoint(tuple(p), wrap_angle(y))
                self.fixes += 1
                return

    def sample(self, t: float, pose: Pose | None) -> Setpoint:
        dt = 0.0 if self.t_last is None else max(0.0, t - self.t_last)
        self.t_last = t
        self._update_target(pose)
        if self.target is None:  # not seen yet: search by turning in place
            self.yaw = wrap_angle(self.yaw + self.m.search_yaw_rate_rad_s * dt)
            return Setpoint(tuple(float(v) for v in self.carrot), self.yaw, yaw_rate=self.m.search_yaw_rate_rad_s)
        velocity = np.zeros(3)
        gap = np.asarray(self.target.position) - self.carrot
        dist = float(np.linalg.norm(gap))
        step = self.m.speed_m_s * dt
        if dist > step:  # slide the setpoint toward the target at speed_m_s
            velocity = self.m.speed_m_s * gap / dist
            self.carrot = self.carrot + step * gap / dist
        else:
            self.carrot = np.asarray(self.target.position, dtype=float).copy()
        dyaw = wrap_angle(self.target.yaw - self.yaw)
        max_dyaw = self.m.yaw_rate_rad_s * dt
        self.yaw = wrap_angle(self.yaw + max(-max_dyaw, min(max_dyaw, dyaw)))
        if pose is not None and self.m.settle_s is not None:
            close = (np.linalg.norm(np.asarray(pose.position) - np.asarray(self.target.position)) <= 0.1
                     and abs(wrap_angle(pose.yaw - self.target.yaw)) <= math.radians(3.0))  # fmt: skip
            if not close:
                self.t_settled = None
            elif self.t_settled is None:
                self.t_settled = t
            elif t - self.t_settled >= self.m.settle_s:
                self._done = True
        return Setpoint(tuple(float(v) for v in self.carrot), self.yaw, tuple(float(v) for v in velocity))

    def done(self, t: float, pose: Pose | None) -> bool:
        return self._done
