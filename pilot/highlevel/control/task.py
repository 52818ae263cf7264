"""`ControlTask`: a Controller at its rate on the shared variables (pilot.highlevel.control's
docstring says what it reads and writes); compiled with the other per-tick cores (pilot.compiled)."""

from __future__ import annotations

from pilot.midlevel.command_link import STICK_MASK
from pilot.highlevel.control.cascade import CascadeConfig
from pilot.highlevel.control.interface import Controller, StickSink
from pilot.rc.channels import AETR, ChannelMap
from pilot.highlevel.shared import Setpoint, SharedState, Stamped, Sticks


class ControlTask:
    """Runs a Controller at rate_hz on the shared variables.

    - not engaged: the controller is idle; the human's sticks (if known) are mirrored to the
      link, so the mid-level always has a fresh command equal to what the human holds;
    - on engage (rising "engaged"): controller.engage(human_sticks, pose);
    - engaged: compute(pose, setpoint, dt). With no setpoint yet it holds the pose. With a pose
      older than max_pose_age_s (or none) it commands level attitude, zero yaw rate and the
      last throttle (counted in stale_pose_steps) rather than fly on a stale pose.
    - the controller yields (compute returns None: deploy's last rung failed): nothing more is
      sent, not even the mirror, until the mid-level reports the engage channel low (shared
      "engage_high" False, from its status: `silent`).
    assume_engaged=True flies from the first pose (lockstep runs without a mid-level).
    """

    def __init__(self, state: SharedState, controller: Controller, rate_hz: float = 100.0, name: str = "control",
                 sink: StickSink | None = None, channel_map: ChannelMap = AETR, max_pose_age_s: float = 0.1,
                 assume_engaged: bool = False, idle_sticks: Sticks | None = None):
        if not max_pose_age_s > 0:
            raise ValueError(f"max_pose_age_s must be > 0 s, got {max_pose_age_s!r}")
        self.state, self.controller, self.rate_hz, self.name = state, controller, rate_hz, name
        self.sink, self.channel_map = sink, channel_map
        self.max_pose_age_s = max_pose_age_s
        self.assume_engaged = assume_engaged
        # s: the longest a setpoint is extrapolated (a stalled planner's must not run away)
        self.max_setpoint_lead_s = 0.2
        # engage seed when the human's sticks are unknown (lockstep without a mid-level)
        self.idle_sticks = idle_sticks or Sticks(throttle=CascadeConfig().hover_throttle)
        self.engaged = False
        self.stale_pose_steps = 0
        self.yielded_steps = 0  # ticks the controller returned None (sent nothing)
        # after the controller yielded (its last rung failed) the task stays silent, not even
        # mirroring the human, until channel 8 is seen low: the mid-level's stale rule then
        # keeps passing the human's own frames, byte for byte, and re-engaging needs a new ch8
        # cycle. "Low" is the mid-level's switch reading (shared "engage_high"), not a threshold here
        self.silent = False
        self.last_sticks: Sticks | None = None
        self._last_t: float | None = None
        self._flown: tuple | None = None  # (setpoint sample, s, flown setpoint): flown_setpoint's last

    def step(self, now: float) -> None:
        if self.silent:
            high = self.state.read("engage_high")
            if high is None or high.value:
                return
            self.silent = False  # the human cycled channel 8
        snap = self.state.snapshot("pose", "setpoint", "engaged", "human_sticks")
        human = snap["human_sticks"].value if snap["human_sticks"] is not None else None
        engaged = self.assume_engaged or (snap["engaged"] is not None and snap["engaged"].value)
        if not engaged:
            self.engaged, self._last_t = False, None
            if human is not None:
                self._emit(human, now)
            return
        pose_s = snap["pose"]
        fresh = pose_s is not None and pose_s.age(now) <= self.max_pose_age_s
        if not self.engaged:
            if not fresh or pose_s is None:  # (fresh implies a pose: said for the type checker)
                return  # never take over without a pose
            self.controller.engage(human or self.idle_sticks, pose_s.value)
            self.engaged = True
        if not fresh or pose_s is None:
            self.stale_pose_steps += 1
            last = self.last_sticks or self.idle_sticks
            self._emit(Sticks(roll=0.0, pitch=0.0, throttle=last.throttle, yaw=0.0), now)
            return
        pose = pose_s.value
        sp_s = snap["setpoint"]
        setpoint = self.flown_setpoint(sp_s, now) if sp_s is not None else Setpoint.hold(pose)
        dt = 1.0 / self.rate_hz if self._last_t is None else min(max(now - self._last_t, 1e-6), 5.0 / self.rate_hz)
        self._last_t = now
        sticks = self.controller.compute(pose, setpoint, dt)
        if sticks is None:  # the controller yields (deploy's human rung): send nothing, so the
            self.yielded_steps += 1  # mid-level's stale-command rule gives the human the sticks
            self.silent = True
            return
        self._emit(sticks, now)

    def flown_setpoint(self, sample: Stamped, now: float) -> Setpoint:
        """The planner's last sample (shared "setpoint") carried to `now` (s) along its
        feed-forward, at most max_setpoint_lead_s ahead: the setpoint the controller flies.
        The last answer is kept: a flight log asks for the same one at the same instant."""
        last = self._flown
        if last is not None and last[0] is sample and last[1] == now:
            return last[2]
        setpoint = sample.value.ahead(min(max(now - sample.t, 0.0), self.max_setpoint_lead_s))
        self._flown = (sample, now, setpoint)
        return setpoint

    def _emit(self, sticks: Sticks, now: float) -> None:
        self.last_sticks = sticks
        self.state.write("sticks", sticks, now)
        if self.sink is not None:
            self.sink.send(sticks.to_channels_us(self.channel_map), t=now, mask=STICK_MASK)
