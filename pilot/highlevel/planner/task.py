"""The planner thread (paper Fig. 6, 20 Hz): the mission anchored at the drone's pose when
the cyber pilot is engaged, written as s_hl = [x_d, y_d, z_d, psi_d] (plus velocity
feed-forward) to the shared "setpoint". While not engaged it writes a hold-here setpoint, so
the setpoint follows the human and the engage is bumpless."""

from __future__ import annotations

from pilot.highlevel.frames import wrap_angle
from pilot.highlevel.planner.missions import Plan, Segment
from pilot.highlevel.shared import Setpoint, SharedState


class PlannerTask:
    """Writes the shared "setpoint" at rate_hz from the mission, anchored at the pose the
    drone had when "engaged" went true (restarted at each engage). Reads "pose", "engaged".

    wait_for_engage=False starts the mission at the first pose (lockstep runs without a
    mid-level). `done` says the mission has finished (the last setpoint is held)."""

    def __init__(self, state: SharedState, mission: Plan, rate_hz: float = 20.0, name: str = "planner",
                 wait_for_engage: bool = True):
        if hasattr(mission, "bind"):
            mission = mission.bind(state)  # it reads shared variables (marker detections)
        self.state, self.mission, self.rate_hz, self.name = state, mission, rate_hz, name
        self.wait_for_engage = wait_for_engage
        self.segment: Segment | None = None
        self.t_start = 0.0
        self.done = False

    def step(self, now: float) -> None:
        snap = self.state.snapshot("pose", "engaged")
        pose_s, engaged_s = snap["pose"], snap["engaged"]
        if pose_s is None:
            return  # nothing to anchor to yet
        pose = pose_s.value
        engaged = (not self.wait_for_engage) or (engaged_s is not None and engaged_s.value)
        if not engaged:
            self.segment, self.done = None, False
            self.state.write("setpoint", Setpoint.hold(pose), now)
            return
        if self.segment is None:
            self.segment = self.mission.build(Setpoint.hold(pose))
            self.t_start = now
        t = now - self.t_start
        sp = self.segment.sample(t, pose)
        self.done = self.segment.done(t, pose)
        self.state.write("setpoint", Setpoint(sp.position, wrap_angle(sp.yaw), sp.velocity, sp.yaw_rate,
                                              sp.acceleration), now)
