"""Who flies, wired: the guarded ONNX policy, the PID, the human's switches, shadow mode.

    channel 8 low   -> the human (the mid-level does this, frame by frame)
    channel 8 high  -> the cyber pilot; the aux channel (default channel 9) picks which:
                       high (> 1800 us) = the policy (under its guard), otherwise the PID

`build_cyber_pilot(model_path, pid, state, config)` is the one call the `sim` and `fly`
commands make. It never raises for a bad model: the error comes back as a message, and the
controller flies the PID alone (an event records why).

    cp = build_cyber_pilot("model.onnx", CascadePid(), state, CyberPilotConfig(shadow=False))
    if cp.error: print(cp.error)                  # the drone flies PID-only
    control = ControlTask(state, cp.controller, ...)
    for task in cp.tasks: scheduler.add(task)     # after the control task (CyberPilotTask)

`CyberPilotTask` (control rate, after the control task) watches the mid-level's reading of
the engage channel (shared "engage_high", from its status: the thresholds belong to its
`pilot.midlevel.switch.SwitchConfig`) and the shared "engaged" (events when the human takes
the sticks; a channel 8 cycle forgives a PID fault) and, in shadow mode, runs the policy without authority: each tick its would-be sticks
(through its own guard), the sticks actually flown (the cyber pilot's "sticks" when engaged,
the human's "human_sticks" otherwise) and the difference go to `shadow` (a list of
`ShadowSample`) and to `on_shadow` if given.

With `shadow_when_not_flying` (interventions: the pilot lets the policy fly and takes over
when it goes wrong) the policy flies as usual when engaged and selected, and whenever it does
not fly (channel 8 low: the human has the sticks; or the guard handed them to the PID) it runs
in shadow as above, so every tick has a ShadowSample: the policy's would-be sticks beside what
flew. On the ticks it flies the sample is what it flew (would_be = actual, flying "policy").
The shadow run never overlaps the guarded one (it waits while the guard's inference worker is
busy), and its output goes only to the sample: nothing it computes reaches the command link.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import numpy as np

from deploy.guard import Guard, GuardConfig, GuardedController, GuardEvent, Rung
from deploy.watchdog import InferenceTiming
from pilot.highlevel.control import Controller
from pilot.midlevel.command_link import CyberPilotKind
from pilot.midlevel.switch import SwitchConfig
from pilot.rc.frame import NUM_CHANNELS
from pilot.highlevel.shared import Setpoint, SharedState, Sticks

AUX_HIGH_US = 1800.0  # us: aux "high" (ArduPilot's aux switch threshold)


@dataclass(frozen=True)
class CyberPilotConfig:
    guard: GuardConfig = field(default_factory=GuardConfig)
    # how the guard's deadline is timed: wall clock (on board, real time) or a modelled
    # on-board latency on the sim clock (lockstep: the same flight on any machine)
    inference: InferenceTiming = field(default_factory=InferenceTiming)
    # 1-based channel choosing policy (high) or PID (low) while the engage channel is high;
    # None: the policy whenever one is loaded. Must not be the mid-level's engage channel
    aux_channel: int | None = 9
    # us: the aux channel selects the policy above this
    policy_above_us: float = AUX_HIGH_US
    # what to fly when no "aux_us" is known yet (no mid-level status): "policy" or "pid"
    aux_unknown: str = "policy"
    # the mid-level's switch config (engage channel, thresholds): only its channel is used
    # here, to keep the aux channel off it; engagement itself comes from the mid-level's status
    switch: SwitchConfig = field(default_factory=SwitchConfig)
    # the policy runs and is recorded but never flies
    shadow: bool = False
    # the policy flies when selected; while it does not fly it runs in shadow (recorded, never flown)
    shadow_when_not_flying: bool = False
    # the drone's channel map (the model's contract must match): a name or a pilot.rc.channels.ChannelMap
    channel_map: object = "AETR"
    # Hz: rate of CyberPilotTask (the control task's)
    rate_hz: float = 100.0

    @property
    def channel_map_name(self) -> str:
        return getattr(self.channel_map, "name", self.channel_map)

    def __post_init__(self) -> None:
        if self.aux_channel is not None and not 1 <= self.aux_channel <= NUM_CHANNELS:
            raise ValueError(f"CyberPilotConfig.aux_channel must be 1..{NUM_CHANNELS} or None, got {self.aux_channel!r}")
        if self.aux_channel is not None and self.aux_channel <= 4:
            raise ValueError(f"CyberPilotConfig.aux_channel {self.aux_channel} is a stick channel (1-4)")
        if self.aux_channel == self.switch.engage_channel:
            raise ValueError(f"CyberPilotConfig.aux_channel {self.aux_channel} is the engage channel")
        if self.aux_unknown not in ("policy", "pid"):
            raise ValueError(f"CyberPilotConfig.aux_unknown must be 'policy' or 'pid', got {self.aux_unknown!r}")
        if not self.rate_hz > 0:
            raise ValueError(f"CyberPilotConfig.rate_hz must be > 0 Hz, got {self.rate_hz!r}")
        if self.shadow and self.shadow_when_not_flying:
            raise ValueError("CyberPilotConfig: shadow (the policy never flies) and shadow_when_not_flying (it flies "
                             "when selected) exclude each other")


class PilotSelector:
    """The aux channel in shared "aux_us" (16 channels, us): high = policy, else PID."""

    def __init__(self, state: SharedState | None, config: CyberPilotConfig):
        self.state, self.config = state, config

    def wants_policy(self) -> bool:
        c = self.config
        if c.aux_channel is None:
            return True
        aux = self.state.value("aux_us") if self.state is not None else None
        if aux is None:
            return c.aux_unknown == "policy"
        return float(aux[c.aux_channel - 1]) > c.policy_above_us


@dataclass(frozen=True)
class ShadowSample:
    """One tick of the policy flying without authority."""

    # s, scheduler clock
    t: float
    # who really flew: "human" (channel 8 low) or the cyber pilot's rung ("pid", "human")
    flying: str
    # the model's raw output (normalized sticks, may be non-finite)
    action: tuple[float, float, float, float]
    # what the policy would have flown after its guard (NaN where the guard would have breached)
    would_be: tuple[float, float, float, float]
    # the sticks actually flown (normalized)
    actual: tuple[float, float, float, float]
    # would_be - actual per stick
    diff: tuple[float, float, float, float]
    # s of inference (wall)
    infer_s: float
    # why the guard would have handed over ("" = it would have flown)
    breach: str = ""


def _t4(s: Sticks) -> tuple[float, float, float, float]:
    return (s.roll, s.pitch, s.throttle, s.yaw)


_NAN4 = (math.nan,) * 4


class CyberPilotTask:
    """After the control task, at its rate: channel-8 watch, and shadow inference."""

    name = "cyber_pilot"

    def __init__(self, state: SharedState, controller: GuardedController, config: CyberPilotConfig,
                 policy=None, on_shadow: Callable[[ShadowSample], None] | None = None):
        self.state, self.controller, self.config = state, controller, config
        self.rate_hz = config.rate_hz
        self.policy = policy if (config.shadow or config.shadow_when_not_flying) else None
        self.guard = Guard(config.guard)
        self.on_shadow = on_shadow
        self.shadow: list[ShadowSample] = []
        self._last_t: float | None = None
        self._was_engaged = False
        self._shadow_started = False

    def step(self, now: float) -> None:
        snap = self.state.snapshot("pose", "setpoint", "engaged", "engage_high", "sticks", "human_sticks")
        engaged = snap["engaged"] is not None and bool(snap["engaged"].value)
        # the policy's rung now means it flew this tick (the control task ran first), even when
        # the mid-level's status that arrived since says the human took the sticks
        policy_flew = self.controller.rung == Rung.POLICY
        # the mid-level's switch reads the engage channel low (unknown before its first status)
        low = snap["engage_high"] is not None and not snap["engage_high"].value
        if low:
            self.controller.note_ch8_low()
        if self._was_engaged and not engaged:
            self.controller.disengaged("ch8 low" if low else "mid-level gave the human the sticks")
        self._was_engaged = engaged
        kind = self.pilot_kind()
        if self.state.value("pilot_kind") != int(kind):
            self.state.write("pilot_kind", int(kind), now)  # the communication task tells the mid-level
        dt = 1.0 / self.rate_hz if self._last_t is None else min(max(now - self._last_t, 1e-6), 5.0 / self.rate_hz)
        self._last_t = now
        if self.policy is None:
            return
        if not self.config.shadow_when_not_flying:
            self._shadow_tick(now, dt, snap, engaged)
        elif policy_flew:
            self._flown_tick(now, dt, snap)
        elif not self.controller.watchdog.busy:  # never beside a guarded run still in flight
            self._shadow_tick(now, dt, snap, engaged)

    def pilot_kind(self) -> CyberPilotKind:
        """Which cyber pilot makes the commands now (for the transmitter's flight-mode display):
        the policy on its rung; the PID otherwise, "shadow" when a policy runs beside it."""
        if self.controller.rung == Rung.POLICY:
            return CyberPilotKind.POLICY
        return CyberPilotKind.SHADOW if self.policy is not None and self.config.shadow else CyberPilotKind.PID

    def _flown_tick(self, now: float, dt: float, snap: dict) -> None:
        """The policy flies this tick (shadow_when_not_flying): the sample is what it flew."""
        self._shadow_started = False  # the next shadow stretch restarts from what flies then
        if snap["pose"] is not None:  # the shadow guard's tilt estimate stays current (no stale jump)
            self.guard.observe(snap["pose"].value, dt)
        flown = snap["sticks"]
        act = _t4(flown.value) if flown is not None else _NAN4
        raw = tuple(float(x) for x in self.controller.last_policy_action)
        self._emit(ShadowSample(now, Rung.POLICY.value, raw, act, act, (0.0,) * 4 if flown is not None else _NAN4,
                                float(getattr(self.policy, "last_infer_s", math.nan))))

    def _emit(self, sample: ShadowSample) -> None:
        self.shadow.append(sample)
        if self.on_shadow is not None:
            self.on_shadow(sample)

    def _shadow_tick(self, now: float, dt: float, snap: dict, engaged: bool) -> None:
        pose_s = snap["pose"]
        if pose_s is None:
            return
        pose = pose_s.value
        setpoint = snap["setpoint"].value if snap["setpoint"] is not None else Setpoint.hold(pose)
        flown = snap["sticks"] if engaged else snap["human_sticks"]
        actual = flown.value if flown is not None else None
        self.guard.observe(pose, dt)
        if not self._shadow_started:
            self.policy.engage(actual or Sticks(), pose)
            self.guard.start(actual or Sticks())
            self._shadow_started = True
        try:
            action = self.policy.infer(pose, setpoint, dt)
            infer_s = self.policy.last_infer_s
            a = tuple(float(x) for x in action)
            # the deadline on the clock the guarded run uses (lockstep: the modelled latency, so a
            # busy machine's slow tick is no breach and the same flight records the same samples)
            timed_s = infer_s if self.config.inference.clock == "wall" else self.config.inference.modelled_latency_s
            sticks, breach = self.guard.check(action, timed_s, pose, setpoint, dt)
        except Exception as e:  # noqa: BLE001 - recorded, never raised: the policy has no authority
            a, infer_s, sticks, breach = _NAN4, math.nan, None, f"policy raised {type(e).__name__}: {e}"
        if sticks is None:
            self.guard.start(actual or Sticks())  # the would-be sticks restart from what flies
        would = _t4(sticks) if sticks is not None else _NAN4
        act = _t4(actual) if actual is not None else _NAN4
        self._emit(ShadowSample(now, self.controller.rung.value if engaged else Rung.HUMAN.value, a, would, act,
                                tuple(w - x for w, x in zip(would, act)), infer_s, breach))  # type: ignore[arg-type]

    def shadow_summary(self) -> dict:
        """Ticks, breaches, RMS and max |would-be - actual| per stick, inference p50/p99 (us)."""
        n = len(self.shadow)
        if not n:
            return {"ticks": 0}
        d = np.array([s.diff for s in self.shadow], float)
        ok = np.all(np.isfinite(d), axis=1)
        inf = np.array([s.infer_s for s in self.shadow], float)
        inf = inf[np.isfinite(inf)] * 1e6
        out = {"ticks": n, "breach_ticks": int(sum(1 for s in self.shadow if s.breach)),
               "first_breach": next((f"t={s.t:.2f} s: {s.breach}" for s in self.shadow if s.breach), "")}
        for i, name in enumerate(("roll", "pitch", "throttle", "yaw")):
            col = d[ok, i]
            out[f"rms_diff_{name}"] = float(np.sqrt(np.mean(col**2))) if len(col) else math.nan
            out[f"max_abs_diff_{name}"] = float(np.max(np.abs(col))) if len(col) else math.nan
        if len(inf):
            out["infer_p50_us"], out["infer_p99_us"] = float(np.percentile(inf, 50)), float(np.percentile(inf, 99))
        return out


class CyberPilot(NamedTuple):
    """What build_cyber_pilot returns. controller: give it to the ControlTask. events: the
    GuardEvent list (the same list the controller appends to). error: why the model did not
    load (None = the policy is loaded). tasks: add them after the control task. policy: the
    OnnxPolicy (None without one)."""

    controller: GuardedController
    events: list
    error: str | None
    tasks: list
    policy: object | None

    @property
    def shadow(self) -> CyberPilotTask | None:
        return next((t for t in self.tasks if isinstance(t, CyberPilotTask) and t.policy is not None), None)


def build_cyber_pilot(model_path: str | None, pid: Controller, state: SharedState,
                      config: CyberPilotConfig | None = None, on_event: Callable[[GuardEvent], None] | None = None,
                      on_shadow: Callable[[ShadowSample], None] | None = None,
                      clock: Callable[[], float] | None = None) -> CyberPilot:
    """The cyber pilot for the control task: the ONNX policy at model_path (None: PID only)
    guarded, with pid as its fallback. Never raises for a bad model file: error says why it
    did not load, and the controller flies the PID (an event records it)."""
    from deploy.contract import ContractError
    from deploy.runtime import OnnxPolicy, PolicyLoadError
    from deploy.trim import HumanThrottleTask, IntegralTrim, trim_from_contract

    config = config or CyberPilotConfig()
    policy, error = None, None
    if model_path is not None:
        try:
            policy = OnnxPolicy(model_path, state=state, channel_map=config.channel_map_name)
            # the integral trim the model was validated with (its contract), around it
            policy = trim_from_contract(policy, policy.contract.trim)
        except (PolicyLoadError, ContractError) as e:
            policy, error = None, str(e)
    controller = GuardedController(policy, pid, config.guard, state=state, selector=PilotSelector(state, config),
                                   shadow=config.shadow, on_event=on_event, clock=clock, timing=config.inference)
    if error is not None:
        ev = GuardEvent(controller.now(), Rung.POLICY.value, Rung.PID.value, f"policy not loaded: {error}")
        controller.events.append(ev)
        if on_event is not None:
            on_event(ev)
    tasks = [CyberPilotTask(state, controller, config, policy=policy, on_shadow=on_shadow)]
    if isinstance(policy, IntegralTrim) and policy.seed_from_human and policy.seed_window_s > 0:
        tasks.append(HumanThrottleTask(state, policy, config.rate_hz))  # the trim's seed: the human's mean throttle
    return CyberPilot(controller, controller.events, error, tasks, policy)
