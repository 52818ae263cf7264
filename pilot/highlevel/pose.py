"""The pose thread (paper Fig. 6: SLAM, 200 Hz): the tracking camera's pose into the shared
"pose" variable, in the T265 frame (pilot.highlevel.frames).

A `PoseSource` is the one interface: `read() -> Pose | None` returns the newest pose, or
None while tracking is lost. In the sim it wraps the T265 model (sim.stack); on board it is
`RealsensePoseSource` (librealsense's `pyrealsense2`, an optional install). A pose that stops
updating is not rewritten, so its age tells the control task it is stale.
"""

from __future__ import annotations

import math
from typing import Protocol

from pilot.highlevel.frames import t265_attitude_from_quaternion, t265_yaw_from_quaternion
from pilot.highlevel.shared import Attitude, Pose, SharedState


class PoseSource(Protocol):
    def read(self) -> Pose | None:
        """The newest pose (T265 frame), or None if there is none (tracking lost)."""
        ...


def pose_from_t265(position, quaternion, velocity, angular_velocity) -> Pose:
    """A T265 pose record -> Pose. position m, velocity m/s, T265 frame; quaternion (w, x, y, z)
    of the device in the T265 frame; angular_velocity rad/s in the T265 frame: its y component
    is the yaw rate (+ = nose left). The attitude (roll, pitch and their rates, rad and rad/s)
    comes from the same quaternion and angular velocity (frames.t265_attitude_from_quaternion)."""
    return Pose(position=position, velocity=velocity, yaw=t265_yaw_from_quaternion(quaternion),
                yaw_rate=float(angular_velocity[1]),
                attitude=Attitude(*t265_attitude_from_quaternion(quaternion, angular_velocity)))


class PoseTask:
    """Reads the source at rate_hz and writes "pose" when a new one is there.

    Counts: `updates` (poses written), `lost` (reads with no pose)."""

    def __init__(self, state: SharedState, source: PoseSource, rate_hz: float = 200.0, name: str = "pose"):
        self.state, self.source, self.rate_hz, self.name = state, source, rate_hz, name
        self.updates = 0
        self.lost = 0
        self._last: Pose | None = None

    def step(self, now: float) -> None:
        pose = self.source.read()
        if pose is None:
            self.lost += 1
            return
        if pose is self._last:
            return  # the source has nothing newer: keep the old stamp, so staleness shows
        self._last = pose
        self.updates += 1
        self.state.write("pose", pose, now)


class RealsensePoseSource:
    """Intel T265 through librealsense (`pip install pyrealsense2`; not part of the base
    install). Untested here (no device); kept small so the whole hardware edge is visible.
    librealsense's pose frame is the T265 frame of pilot.highlevel.frames (x right, y up, z back)."""

    def __init__(self, serial: str | None = None):
        try:
            import pyrealsense2 as rs  # noqa: PLC0415 - optional hardware dependency
        except ImportError as e:
            raise RuntimeError("the T265 needs librealsense's Python bindings: pip install pyrealsense2") from e
        self._rs = rs
        self.pipeline = rs.pipeline()
        cfg = rs.config()
        if serial:
            cfg.enable_device(serial)
        cfg.enable_stream(rs.stream.pose)
        self.pipeline.start(cfg)

    def read(self) -> Pose | None:
        frames = self.pipeline.poll_for_frames()
        if not frames:
            return None
        pose_frame = frames.get_pose_frame()
        if not pose_frame:
            return None
        d = pose_frame.get_pose_data()
        if d.tracker_confidence == 0:
            return None
        q = (d.rotation.w, d.rotation.x, d.rotation.y, d.rotation.z)
        p = (d.translation.x, d.translation.y, d.translation.z)
        v = (d.velocity.x, d.velocity.y, d.velocity.z)
        w = (d.angular_velocity.x, d.angular_velocity.y, d.angular_velocity.z)
        if not all(math.isfinite(x) for x in (*q, *p, *v, *w)):
            return None
        return pose_from_t265(p, q, v, w)

    def close(self) -> None:
        self.pipeline.stop()
