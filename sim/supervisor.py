"""A synthetic supervisor: the pilot who lets the cyber pilot fly and takes the sticks back
when it goes wrong (HG-DAgger, Kelly et al. 2019), as a sim.human.HumanPilot that owns
channel 8.

    sup = Supervisor(SyntheticHuman(0.7), SupervisorConfig(engage_at_s=2.0))
    stack = SimStack(StackConfig(mission="circle", plan_from_start=True, ...), controller=cp.controller, human=sup)
    log = stack.run()
    sup.events      # [InterventionEvent(t, "engage" | "takeover" | "handback", reason)]

The rule (SupervisorConfig; every quantity from what a pilot sees: the true pose and the
mission's setpoint, sim.human.HumanView):

- the first hand-over (channel 8 high, kind "engage") comes at `engage_at_s` or later, once
  the drone is steady (the hand-back rule below: error, speed and tilt under the hand-back
  bounds for `handback_hold_s`), and from `engage_by_s` on at the first tick the error and the
  speed are under those bounds (the hold waived: the synthetic pilot's vertical swing rarely
  holds still for it). Not at any error: a hand-over at 16-40 cm off, or at 11 cm and
  swinging through the setpoint, was taken back within 0.3-0.6 s with the PID expert itself
  in the seat (10 of 72 supervised flights of a 24-flight round, README #16), so it measured
  the pilot, not the policy. Why steady: the takeovers of the first
  rounds clustered 0-10 s after a hand-over at a fixed 2 s, where the policy inherited the
  human's post-arm sag (0.5-0.6 m below the setpoint at 0.8 s, climbing back at 1 m/s at
  1.2 s) and, with the mission planned from the first pose, a circle already under way: a
  drone it was never handed in training or evaluation; a pilot hands over a settled drone. With `MissionAtHandover` the mission also starts
  at that hand-over, in hover, as it starts at the engage in every evaluation
  (train.evaluate);
- while the cyber pilot flies, the supervisor *notices* the first tick at which
    |pose - setpoint| (3-D)           > takeover_error_m,   or
    tilt (from the pose's velocity)   > takeover_tilt_deg,  or
    distance to a geofence wall       < geofence_margin_m   (when a fence is given),
  and switches channel 8 low `reaction_s` later (a person's reaction time: the decision is
  not revisited inside it). The mid-level then gives the human the sticks on its next frame
  (after its own ch8 debounce). Event "takeover", reason = the condition noticed;
- while the human flies, it hands back (channel 8 high, event "handback") once the error has
  stayed below `handback_error_m`, the speed relative to the setpoint's below
  `handback_speed_m_s` and the tilt below `handback_tilt_deg` for
  `handback_hold_s`, and at least `min_human_s` after the takeover.

The sticks are always the wrapped human's (it flies whenever the mid-level gives it the
sticks; its own state keeps tracking the flight while the cyber pilot flies, as a pilot's
thumbs follow the drone). The tilt is the thrust axis's angle from up, from the low-passed
derivative of the seen velocity (a pilot reads the attitude off the drone's motion).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pilot.checks import require_non_negative, require_positive
from pilot.highlevel.shared import Setpoint, Sticks
from sim.human import HumanPilot, HumanView

G = 9.81  # m/s^2

ENGAGE, TAKEOVER, HANDBACK = "engage", "takeover", "handback"


@dataclass(frozen=True)
class SupervisorConfig:
    # s: the first hand-over to the cyber pilot (channel 8 high): not before engage_at_s, then
    # once steady (the hand-back rule), from engage_by_s on once the error and speed are under
    # the hand-back bounds, held or not (None: at engage_at_s, steady or not)
    engage_at_s: float = 2.0
    engage_by_s: float | None = 6.0
    # m: 3-D |true position - setpoint| above which the supervisor takes over. The bounds are
    # set for the pilot the supervisor is: under "paper" the synthetic human's own error is
    # 20 cm at the median and 36 cm at the 90th percentile (a supervised circle), so a 20 cm
    # takeover fired on human-level flying and a 10 cm / 1 s hand-back almost never came (one
    # flight: taken over at 5.3 s, flown by the human to the end, 33 s). 25 cm is before the
    # suite's 30 cm success bound; 15 cm for 0.5 s is what that pilot holds (first at 2.8 s).
    takeover_error_m: float = 0.25
    # deg: tilt above which it takes over
    takeover_tilt_deg: float = 35.0
    # m, T265 frame: geofence box (min corner, max corner); None = no fence
    geofence_min: tuple[float, float, float] | None = None
    geofence_max: tuple[float, float, float] | None = None
    # m: take over when the drone comes closer than this to a fence wall
    geofence_margin_m: float = 0.3
    # s: between noticing and switching channel 8 low (a person's reaction time)
    reaction_s: float = 0.25
    # m and deg: recovered (and, before the first hand-over, steady) = error and tilt below these ...
    handback_error_m: float = 0.15
    handback_tilt_deg: float = 15.0
    # m/s: ... and |velocity - the setpoint's velocity| below this: the first rounds handed back
    # while the drone crossed the setpoint in its vertical oscillation at 0.5-0.8 m/s, and the
    # policy overshot to a takeover ~1 s later (median 0.95 s; 15 of 19 takeovers within 2 s of
    # a hand-over)
    handback_speed_m_s: float = 0.3
    # s: ... for this long, and at least min_human_s after the takeover
    handback_hold_s: float = 0.5
    min_human_s: float = 1.0
    # s: time constant of the low-pass on the velocity's derivative (the tilt estimate)
    tilt_filter_s: float = 0.1

    def __post_init__(self) -> None:
        require_non_negative(self, "engage_at_s", "reaction_s", "handback_hold_s", "min_human_s", "tilt_filter_s",
                             "geofence_margin_m")
        if self.engage_by_s is not None and not self.engage_by_s >= self.engage_at_s:
            raise ValueError(f"SupervisorConfig.engage_by_s ({self.engage_by_s} s) must be >= engage_at_s "
                             f"({self.engage_at_s} s) or None")
        require_positive(self, "takeover_error_m", "takeover_tilt_deg", "handback_error_m", "handback_tilt_deg",
                         "handback_speed_m_s")
        if self.handback_error_m >= self.takeover_error_m:
            raise ValueError(f"SupervisorConfig.handback_error_m ({self.handback_error_m} m) must be below "
                             f"takeover_error_m ({self.takeover_error_m} m), or it would hand back a failing flight")
        if (self.geofence_min is None) != (self.geofence_max is None):
            raise ValueError("SupervisorConfig: give both geofence_min and geofence_max (m, T265) or neither")
        if self.geofence_min is not None:
            lo, hi = tuple(map(float, self.geofence_min)), tuple(map(float, self.geofence_max))
            if len(lo) != 3 or len(hi) != 3 or not all(a < b for a, b in zip(lo, hi)):
                raise ValueError(f"SupervisorConfig geofence min {self.geofence_min} / max {self.geofence_max} must "
                                 "be 3 numbers each (m, T265 x, y, z) with min < max")
            object.__setattr__(self, "geofence_min", lo)
            object.__setattr__(self, "geofence_max", hi)


@dataclass(frozen=True)
class InterventionEvent:
    # s, sim clock: when channel 8 changed
    t: float
    # ENGAGE, TAKEOVER or HANDBACK
    kind: str
    # why (the condition noticed, or the recovery)
    reason: str
    # s, sim clock: when the condition was noticed (takeover: t - noticed_t = reaction_s)
    noticed_t: float

    def as_dict(self) -> dict:
        return {"t": self.t, "kind": self.kind, "reason": self.reason, "noticed_t": self.noticed_t}


@dataclass
class SupervisorStats:
    # s of the flight with channel 8 low after the first engage (the human flying to recover)
    human_s: float = 0.0
    # s with channel 8 high
    cyber_s: float = 0.0
    takeovers: int = 0
    handbacks: int = 0


class Supervisor:
    """A HumanPilot that decides channel 8 (see the module doc). human: who flies when the
    supervisor has the sticks (a sim.human.HumanPilot, e.g. SyntheticHuman). on_event: called
    with each InterventionEvent as it happens (a recorder's /intervention/events)."""

    def __init__(self, human: HumanPilot, config: SupervisorConfig | None = None,
                 on_event: Callable[[InterventionEvent], None] | None = None):
        self.human, self.config, self.on_event = human, config or SupervisorConfig(), on_event
        self.skill = getattr(human, "skill", None)
        self.reset_state()

    def reset_state(self) -> None:
        self.high = False
        self.events: list[InterventionEvent] = []
        self.stats = SupervisorStats()
        self._pending: tuple[float, str] | None = None  # (noticed at s, reason)
        self._recovered_since: float | None = None
        self._last_t: float | None = None
        self._v: np.ndarray | None = None
        self._acc = np.zeros(3)
        self.tilt_deg = 0.0
        self.error_m = math.nan
        self.speed_error_m_s = math.nan

    # -- HumanPilot --

    def reset(self, rng: np.random.Generator) -> None:
        self.human.reset(rng)
        self.reset_state()

    def sticks(self, now: float, view: HumanView) -> Sticks:
        return self.human.sticks(now, view)

    # -- channel 8 --

    def engage_high(self, now: float, view: HumanView) -> bool:
        """Channel 8 this tick (sim.stack's human task asks before it reads the sticks)."""
        c = self.config
        dt = 0.0 if self._last_t is None else now - self._last_t
        self._observe(view, dt)
        if self._last_t is not None and now > c.engage_at_s and self.events:
            if self.high:
                self.stats.cyber_s += dt
            else:
                self.stats.human_s += dt
        self._last_t = now
        if not self.events:
            if now >= c.engage_at_s - 1e-9:
                steady = self._steady(now)
                if c.engage_by_s is None:
                    self._switch(now, True, ENGAGE, "first hand-over to the cyber pilot", now)
                elif steady:
                    self._switch(now, True, ENGAGE, f"first hand-over, steady: error < "
                                 f"{100 * c.handback_error_m:.0f} cm and speed < {c.handback_speed_m_s:g} m/s for "
                                 f"{c.handback_hold_s:g} s", self._recovered_since)
                elif now >= c.engage_by_s - 1e-9 and self._recovered_since is not None:
                    self._switch(now, True, ENGAGE, f"first hand-over after {c.engage_by_s:g} s, unheld: error "
                                 f"{100 * self.error_m:.0f} cm, speed {self.speed_error_m_s:.2f} m/s", now)
            elif c.engage_by_s is not None:
                self._steady(now)  # the steady stretch may begin before engage_at_s
            return self.high
        if self.high:
            if self._pending is None:
                why = self.takeover_reason(view)
                if why:
                    self._pending = (now, why)
            if self._pending is not None and now >= self._pending[0] + c.reaction_s - 1e-9:
                noticed, why = self._pending
                self._pending = None
                self._switch(now, False, TAKEOVER, why, noticed)
        else:
            steady = self._steady(now)
            took = self.events[-1].t
            if steady and now - took >= c.min_human_s - 1e-9:
                self._switch(now, True, HANDBACK, f"recovered: error < {100 * c.handback_error_m:.0f} cm and speed "
                             f"< {c.handback_speed_m_s:g} m/s for {c.handback_hold_s:g} s", self._recovered_since)
        return self.high

    def _steady(self, now: float) -> bool:
        """The hand-back rule: error, speed error and tilt under the hand-back bounds for handback_hold_s
        (call after _observe, once per tick)."""
        c = self.config
        if not (self.error_m < c.handback_error_m and self.speed_error_m_s < c.handback_speed_m_s
                and self.tilt_deg < c.handback_tilt_deg):
            self._recovered_since = None
        elif self._recovered_since is None:
            self._recovered_since = now
        return self._recovered_since is not None and now - self._recovered_since >= c.handback_hold_s - 1e-9

    @property
    def engaged_at(self) -> float | None:
        """s, sim clock: the first hand-over (None: not yet)."""
        return self.events[0].t if self.events else None

    def takeover_reason(self, view: HumanView) -> str:
        """Why the supervisor would take over now ("" = it would not): the rule's conditions
        on what it sees (call after _observe)."""
        c = self.config
        if math.isfinite(self.error_m) and self.error_m > c.takeover_error_m:
            return f"position error {100 * self.error_m:.0f} cm > {100 * c.takeover_error_m:.0f} cm"
        if self.tilt_deg > c.takeover_tilt_deg:
            return f"tilt {self.tilt_deg:.0f} deg > {c.takeover_tilt_deg:.0f} deg"
        if c.geofence_min is not None:
            p = view.pose.position
            margin = min(min(p[i] - c.geofence_min[i], c.geofence_max[i] - p[i]) for i in range(3))
            if margin < c.geofence_margin_m:
                return f"{100 * margin:.0f} cm from the geofence (< {100 * c.geofence_margin_m:.0f} cm)"
        return ""

    def _observe(self, view: HumanView, dt: float) -> None:
        p = view.pose
        sp = view.setpoint
        self.error_m = math.dist(p.position, sp.position) if sp is not None else 0.0
        self.speed_error_m_s = math.dist(p.velocity, sp.velocity) if sp is not None else math.hypot(*p.velocity)
        v = np.asarray(p.velocity, float)
        if self._v is not None and dt > 0:
            a = dt / (self.config.tilt_filter_s + dt)
            self._acc += a * ((v - self._v) / dt - self._acc)
        self._v = v
        ax, ay, az = self._acc  # T265: y up; thrust along body z carries the specific force a + g
        self.tilt_deg = math.degrees(math.atan2(math.hypot(ax, az), max(ay + G, 1e-6)))

    def _switch(self, now: float, high: bool, kind: str, reason: str, noticed: float) -> None:
        self.high = high
        self._recovered_since = None
        self.events.append(InterventionEvent(now, kind, reason, noticed))
        if kind == TAKEOVER:
            self.stats.takeovers += 1
        elif kind == HANDBACK:
            self.stats.handbacks += 1
        if self.on_event is not None:
            self.on_event(self.events[-1])

    def summary(self) -> dict:
        s = self.stats
        return {"takeovers": s.takeovers, "handbacks": s.handbacks, "human_s": s.human_s, "cyber_s": s.cyber_s,
                "intervention_rate": s.human_s / (s.human_s + s.cyber_s) if s.human_s + s.cyber_s > 0 else 0.0,
                "events": [e.as_dict() for e in self.events]}


@dataclass(frozen=True)
class MissionAtHandover:
    """A planner mission (pilot.highlevel.planner) that starts at the supervisor's first
    hand-over: until then the setpoint holds the start (the human recovers the post-arm sag in
    hover), from then the mission runs from that hold, and it goes on through takeovers and
    hand-backs (the planner runs from the first pose: StackConfig.plan_from_start), so an
    intervention's labels are the human's on the mission's own path. The evaluation's missions
    start the same way: in hover, at the engage (train.evaluate)."""

    mission: object
    supervisor: Supervisor

    def build(self, start):
        return _AtHandover(self.mission, self.supervisor, start)


class _AtHandover:
    def __init__(self, mission, supervisor: Supervisor, start: Setpoint):
        self.mission, self.supervisor = mission, supervisor
        self.hold = Setpoint(start.position, start.yaw)
        self.inner = None
        self.t0 = 0.0

    def sample(self, t: float, pose):
        if self.inner is None:
            if self.supervisor.engaged_at is None:
                return self.hold
            self.inner, self.t0 = self.mission.build(self.hold), t
        return self.inner.sample(t - self.t0, pose)

    def done(self, t: float, pose) -> bool:
        return self.inner is not None and self.inner.done(t - self.t0, pose)
