"""The whole cyber-pilot stack against the simulated drone, in lockstep on sim time.

    human (100 Hz) -> receiver -> SBUS -> mid-level (pilot.midlevel.MidLevel, the real core)
        -> SBUS -> flight controller -> physics, battery, disturbances, sensors, camera
        -> high level: pose 200 Hz, inertial 200 Hz, GNSS 18 Hz, planner 20 Hz,
           control 100 Hz, communication 100 Hz (-> 90-byte commands -> the mid-level)

Everything between the human's sticks and the motors is the code that flies on the drone:
the same MidLevel core, the same CommandGate and datagram encoding (over an in-memory
`LoopbackLink` instead of UDP), the same high-level tasks; only the clock is simulated. The
simulated human holds channel 8 on a schedule (`engage_at_s`, `takeback_at_s`), or by its
own rule (sim.supervisor.Supervisor: takeover and hand-back), and flies the drone whenever
the mid-level gives it the sticks.

    stack = SimStack(StackConfig(mission="circle", seed=0))
    log = stack.run()          # FlightLog: truth, estimate, setpoints, sticks, authority
    print(log.summary())

Its parts by concept: the simulated humans (HumanPilot, HumanView, ExpertHuman) in sim.human,
the sensor models as the high level's sources in sim.sensor_sources, the flight log
(FlightLog, FlightLogTask, PAPER_AXES) in sim.flight_log; here the config, the mid-level and
human tasks, and the stack that wires them.

Same config and seed: the same flight, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from pilot.checks import require_positive
from pilot.highlevel.communication import CommunicationTask
from pilot.highlevel.control import CascadeConfig, CascadePid, Controller, ControlTask
from pilot.highlevel.frames import wrap_angle
from pilot.highlevel.inertial import GnssTask, InertialTask
from pilot.highlevel.planner.mission_config import mission_by_name
from pilot.highlevel.planner.missions import Mission
from pilot.highlevel.planner.task import PlannerTask
from pilot.highlevel.pose import PoseTask
from pilot.highlevel.shared import Pose, SharedState, Sticks, high_level_state
from pilot.midlevel.command_link import CommandGate, LoopbackLink
from pilot.midlevel.relay import MidLevel
from pilot.midlevel.switch import MidLevelSwitch, SwitchConfig, SwitchEvent
from pilot.rc.sbus import FRAME_WIRE_TIME_S
from sim.flight_log import FlightLog, FlightLogTask
from sim.frames import T265Reference, euler_from_quat
from sim.human import ExpertHuman, HumanPilot, HumanView
from sim.lockstep import CompiledLockstep, Wake
from sim.sensor_sources import CameraImageTask, GnssSource, InertialSource, T265Source
from sim.simulator import SimConfig, Simulator


# --- config -------------------------------------------------------------------------------


@dataclass(frozen=True)
class StackConfig:
    # mission name (pilot.highlevel.planner.mission_config.mission_by_name) or a Mission
    mission: str | Mission = "hover"
    seed: int = 0
    # s of sim time to run; None = until the mission is done + `settle_s`
    duration_s: float | None = None
    settle_s: float = 2.0
    # s: the human switches channel 8 high (None: never, the human flies throughout)
    engage_at_s: float | None = 1.0
    # s: the human switches channel 8 low again, taking back the sticks (None: never)
    takeback_at_s: float | None = None
    sim: SimConfig = field(default_factory=SimConfig)
    switch: SwitchConfig = field(default_factory=SwitchConfig)
    # randomize the start from the seed: position +-0.3 m horizontally and 0.8..1.2 m up,
    # heading +-0.5 rad, battery 0.55..1.0 charge, turbulence 0.7..1.3x
    randomize: bool = False
    # Hz of the tasks (the paper's Fig. 6)
    pose_hz: float = 200.0
    inertial_hz: float = 200.0
    gnss_hz: float = 18.0
    planner_hz: float = 20.0
    control_hz: float = 100.0
    communication_hz: float = 100.0
    human_hz: float = 100.0
    # Hz: the mid-level's poll grid: it acts at the first poll instant after bytes or a
    # command arrive or its timeout is due (the idle polls are skipped: MidLevelTask)
    midlevel_poll_hz: float = 1000.0
    # s: the mid-level's processing time before its output frame starts on the wire
    midlevel_latency_s: float = 100e-6
    # the planner starts at the first pose instead of at engage (the human flies the
    # mission too: demonstrations)
    plan_from_start: bool = False
    # us on other channels of the human's transmitter, by 1-based channel (e.g. {9: 2012.0}:
    # the aux switch that selects the policy over the PID, deploy.cyber_pilot)
    aux_channels_us: dict = field(default_factory=dict)
    # crash: tilt above this (deg), or the drone below this height (m) after t = 0.5 s
    crash_tilt_deg: float = 75.0
    crash_height_m: float = 0.08

    def __post_init__(self) -> None:
        if self.duration_s is not None and not self.duration_s > 0:
            raise ValueError(f"StackConfig.duration_s must be > 0 s or None, got {self.duration_s!r}")
        if self.engage_at_s is not None and self.engage_at_s < 0:
            raise ValueError(f"StackConfig.engage_at_s must be >= 0 s or None, got {self.engage_at_s!r}")
        if self.takeback_at_s is not None and self.engage_at_s is not None and self.takeback_at_s <= self.engage_at_s:
            raise ValueError(f"StackConfig.takeback_at_s ({self.takeback_at_s}) must come after engage_at_s ({self.engage_at_s})")
        require_positive(self, "pose_hz", "inertial_hz", "gnss_hz", "planner_hz", "control_hz", "communication_hz",
                         "human_hz", "midlevel_poll_hz")

    def get_mission(self) -> Mission:
        return mission_by_name(self.mission) if isinstance(self.mission, str) else self.mission


# --- tasks that join the sim to the pilot ---------------------------------------------------


class MidLevelTask:
    """The mid-level core between the receiver's wire and the flight controller's wire.

    Polls the receiver link; every chunk that has arrived is fed to MidLevel.on_rx_bytes with
    the newest accepted command; output frames go on the FC link `latency_s` later, taking
    the SBUS wire time to arrive. Replies with a status after each frame, like SerialRelay.

    Woken, not polled, in the C lockstep loop (`wake`, sim.lockstep.Wake): a poll acts only
    when receiver bytes have arrived, a datagram waits, or the receiver-silence timeout is
    due (MidLevel.rx_timeout_after_s); the step's first lines are that same test, so the polls
    skipped are the ones that do nothing. Nothing else here depends on the time of a poll:
    status replies follow frames, and commands are judged fresh when a frame is decided."""

    name = "midlevel"

    def __init__(self, core: MidLevel, rx_link, fc_link, link: LoopbackLink, rate_hz: float, latency_s: float):
        self.core, self.rx, self.fc, self.link = core, rx_link, fc_link, link
        self.rate_hz, self.latency_s = rate_hz, latency_s
        # the two inboxes, looked at on every poll the runner makes
        self._q = rx_link._timed
        self._datagrams = link._to_mid
        self.wake = Wake(timed=(self._q,), inboxes=(self._datagrams,))
        self._timer = self.wake.timer_s
        self.command = None
        self._status_seq = 0
        self.steps = 0  # steps run (woken: far fewer than rate_hz per sim s)

    def step(self, now: float) -> None:
        self.steps += 1
        if self._datagrams:  # (drain with nothing waiting does nothing)
            cmd = self.link.drain(now)
            if cmd is not None:
                self.command = cmd
        q = self._q
        if not q or q[0][0] > now:
            self.core.check_rx_timeout(now)  # (does nothing before its deadline)
            self._timer[0] = self.core.rx_timeout_after_s()
            return
        data = b"".join([d for _, d in self.rx.read_until(now)])
        out = self.core.on_rx_bytes(data, now, self.command)
        self._timer[0] = self.core.rx_timeout_after_s()
        if out:
            t0 = now + self.latency_s
            self.fc.write_at(out, t0 + FRAME_WIRE_TIME_S * (len(out) / 25.0), t0)
        self._status_seq += 1
        self.link.reply(self.core.status(now, self._status_seq, self.link.gate.stats.rejected, self.command))


class _HumanTask:
    """The human at the transmitter: ch8 on the schedule, or decided by the HumanPilot when it
    has `engage_high(now, view) -> bool` (sim.supervisor.Supervisor); sticks from the HumanPilot."""

    name = "human"

    def __init__(self, stack: "SimStack", human: HumanPilot, rate_hz: float):
        self.stack, self.human, self.rate_hz = stack, human, rate_hz
        self.last_sticks: Sticks | None = None
        self._decide_ch8 = getattr(human, "engage_high", None)

    def step(self, now: float) -> None:
        st, cfg = self.stack, self.stack.config
        sp = st.state.read("setpoint")
        view = HumanView(now, st.truth_pose(), sp.value if sp is not None else None, st.sim.battery.voltage)
        if self._decide_ch8 is not None:
            high = bool(self._decide_ch8(now, view))
        else:
            high = cfg.engage_at_s is not None and now >= cfg.engage_at_s and (cfg.takeback_at_s is None or now < cfg.takeback_at_s)
        sw = cfg.switch  # the mid-level's own switch config: its channel, its switch positions
        st.sim.source.set_channel(sw.engage_channel - 1, sw.switch_us(high))
        s = self.human.sticks(now, view)
        self.last_sticks = s
        st.sim.source.set_sticks(s.roll, s.pitch, s.throttle, s.yaw)


class _TruthTask:
    name = "truth"

    def __init__(self, stack: "SimStack", rate_hz: float):
        self.stack, self.rate_hz = stack, rate_hz

    def step(self, now: float) -> None:
        self.stack.state.write("truth", self.stack.truth_pose(), now)


# --- the stack ----------------------------------------------------------------------------


class SimStack:
    """controller: the cyber pilot (default the PID expert, pilot.highlevel.control.CascadePid).
    human: who holds the transmitter (default ExpertHuman). hook: the mid-level's record hook
    (FrameRecords and switch events; a recorder). Tasks added with add_task run after the
    high-level tasks at their own rates."""

    def __init__(self, config: StackConfig | None = None, controller: Controller | None = None,
                 human: HumanPilot | None = None, hook: Callable | None = None,
                 state: SharedState | None = None):
        self.config = cfg = config or StackConfig()
        self.rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0x5717]))
        self._truth_cache: tuple[float, Pose] | None = None
        self._truth_views: tuple | None = None  # truth_pose's views into MjData (_views_for)
        sim_cfg = cfg.sim
        qpos = None
        if cfg.randomize:
            sim_cfg, qpos = self._randomized(sim_cfg)
        self.sim = Simulator(sim_cfg, seed=cfg.seed, fc_input=None)
        self.fc_link = type(self.sim.link)()  # a TimedByteChannel: mid-level -> FC
        self.sim.fc.input = self.fc_link
        self.sim.reset(cfg.seed, qpos=qpos)
        self._t265_site = self.sim.physics.model.site("t265").id  # truth_pose's site and body
        self._body = self.sim.physics.body_id
        # lockstep: one thread steps every task, so its state needs no lock (a caller whose tasks
        # run on threads passes a locked one: sim.sitl_stack)
        self.state = state if state is not None else high_level_state(threaded=False)
        self.events: list = []
        self.link = LoopbackLink(CommandGate(max_age_s=cfg.switch.stale_after_s))
        self._user_hook = hook
        # FrameRecords are built only for a user hook (the stack itself keeps the switch events)
        self.midlevel = MidLevel(MidLevelSwitch(cfg.switch), hook=self._on_record, frame_records=hook is not None)
        self.mission = cfg.get_mission()
        self.controller = controller or CascadePid()
        self.human = human or ExpertHuman()
        self.human.reset(np.random.default_rng(np.random.SeedSequence([cfg.seed, 0x4855])))

        sim = self.sim
        self.human_task = _HumanTask(self, self.human, cfg.human_hz)
        self.midlevel_task = MidLevelTask(self.midlevel, sim.link, self.fc_link, self.link, cfg.midlevel_poll_hz,
                                          cfg.midlevel_latency_s)
        self.pose_task = PoseTask(self.state, T265Source(sim.t265), cfg.pose_hz) if sim.t265 else None
        self.inertial_task = InertialTask(self.state, InertialSource(sim.imu, sim.barometer), cfg.inertial_hz) \
            if sim.imu else None
        self.gnss_task = GnssTask(self.state, GnssSource(sim.gnss), cfg.gnss_hz) if sim.gnss else None
        self.camera_task = CameraImageTask(self.state, sim.camera, sim.camera.rate_hz) if sim.camera else None
        self.planner = PlannerTask(self.state, self.mission, cfg.planner_hz, wait_for_engage=not cfg.plan_from_start)
        fcc = sim.config.flight_controller
        self.control = ControlTask(self.state, self.controller, cfg.control_hz, channel_map=fcc.channel_map)
        self.communication = CommunicationTask(self.state, self.link, cfg.communication_hz, channel_map=fcc.channel_map)
        self.truth_task = _TruthTask(self, cfg.control_hz)
        self.log_task = FlightLogTask(self, cfg.control_hz)
        self.extra_tasks: list = []
        # who has authority, for the flight log (real-time SITL: from the mid-level's status)
        self.authority_source: Callable[[], int] = lambda: self.midlevel.switch.authority
        self._runner: CompiledLockstep | None = None
        self.armed = self._arm()

    # -- setup -------------------------------------------------------------------------------

    def _randomized(self, sim_cfg: SimConfig):
        r = self.rng
        battery = replace(sim_cfg.battery, initial_soc=float(r.uniform(0.55, 1.0)))
        k = float(r.uniform(0.7, 1.3))
        d = sim_cfg.disturbances
        fy = None if d.turbulence_force_y_n is None else d.turbulence_force_y_n * k
        dist = replace(d, turbulence_force_xy_n=d.turbulence_force_xy_n * k, turbulence_force_y_n=fy,
                       turbulence_force_z_n=d.turbulence_force_z_n * k,
                       turbulence_torque_rp_n_m=d.turbulence_torque_rp_n_m * k,
                       turbulence_torque_yaw_n_m=d.turbulence_torque_yaw_n_m * k)  # fmt: skip
        x, y = r.uniform(-0.3, 0.3, 2)
        z = r.uniform(0.8, 1.2)
        yaw = r.uniform(-0.5, 0.5)
        qpos = np.array([x, y, z, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
        return replace(sim_cfg, battery=battery, disturbances=dist), qpos

    def _arm(self) -> bool:
        """Arm through the whole RC path (receiver -> mid-level -> FC) with the physics
        paused, as Simulator.arm does; the human holds hover throttle afterwards."""
        sim = self.sim
        src = sim.source
        sw = self.config.switch
        for ch, us in self.config.aux_channels_us.items():
            if not 1 <= int(ch) <= 16 or int(ch) in (sw.engage_channel, src.arm_channel + 1):
                raise ValueError(f"StackConfig.aux_channels_us: channel {ch} is not a free aux channel (1..16, "
                                 f"not the engage or arm channel)")
            src.set_channel(int(ch) - 1, float(us))
        src.set_channel(sw.engage_channel - 1, sw.switch_us(False))
        ok = sim.arm(throttle=CascadeConfig().hover_throttle, relay=self.midlevel_task.step)
        self.fc_link.read_all()
        self.midlevel.last_rx_t = None
        return ok

    def add_task(self, task) -> None:
        if self._runner is not None:
            raise RuntimeError("add tasks before the first run")
        self.extra_tasks.append(task)

    @property
    def tasks(self) -> list:
        """Every task, in the order they run at equal times."""
        sim = self.sim
        sim_tasks = [t for t in sim.tasks if t is not sim.receiver]
        hl = [self.pose_task, self.inertial_task, self.gnss_task, self.camera_task, self.truth_task, self.planner,
              self.control, self.communication]
        return [self.human_task, sim.receiver, self.midlevel_task, *sim_tasks,
                *[t for t in hl if t is not None], self.log_task, *self.extra_tasks]

    # -- running -----------------------------------------------------------------------------

    def truth_pose(self) -> Pose:
        """The true pose of the T265 (its site), in the T265 frame."""
        sim = self.sim
        d = sim.physics.data
        cache = self._truth_cache
        if cache is not None and cache[0] == d.time:
            return cache[1]  # the truth and log tasks ask at the same instant
        ref = sim.t265.reference if sim.t265 else None
        if ref is None:
            ref = T265Reference()  # no T265 model: its frame as it would be at the origin
        views = self._truth_views
        if views is None or views[0] is not d or views[1] is not ref:
            views = self._truth_views = self._views_for(d, ref)
        _, _, rotation, origin, site_xpos, lin_vel, quat, xmat_z, ang_vel = views
        # ref.position and ref.vector's operations, on views made once; ndarray.dot is the same
        # matrix-vector product as @ (BLAS's, bit for bit: tests/sim/test_stack.py) at half the call cost
        p = rotation.dot(site_xpos - origin)
        v = rotation.dot(lin_vel)
        _, _, yaw_w = euler_from_quat(*quat.tolist())
        # a free joint's angular velocity is in the body frame: yaw rate = its world z component
        x6, x7, x8 = xmat_z.tolist()
        w0, w1, w2 = ang_vel.tolist()
        yaw_rate = x6 * w0 + x7 * w1 + x8 * w2
        pose = Pose(tuple(p.tolist()), tuple(v.tolist()), wrap_angle(yaw_w - ref.yaw0), yaw_rate)
        self._truth_cache = (d.time, pose)
        return pose

    def _views_for(self, d, ref: T265Reference) -> tuple:
        """truth_pose's inputs as views into MjData `d` (they follow every step) and the
        reference's rotation and origin as arrays (what ref.position makes of them per call)."""
        return (d, ref, ref.rotation, np.asarray(ref.origin, dtype=np.float64), d.site_xpos[self._t265_site],
                d.qvel[0:3], d.qpos[3:7], d.xmat[self._body][6:9], d.qvel[3:6])

    def default_duration(self) -> float:
        return self.default_duration_for(self.config)

    @staticmethod
    def default_duration_for(config: StackConfig) -> float:
        """s: engage + debounce + the mission's length (10 s if open-ended) + settle_s."""
        m = config.get_mission()
        dur = getattr(m, "duration_s", None)
        if dur is None and hasattr(m, "period_s"):
            dur = m.period_s * (getattr(m, "laps", 1) or 1)
        start = config.engage_at_s or 0.0
        return start + config.switch.debounce_s + (dur if dur else 10.0) + config.settle_s

    def run(self, duration_s: float | None = None, stop_on_crash: bool = True,
            progress: Callable[[float, float], None] | None = None) -> FlightLog:
        """Run until duration_s (default: config.duration_s, or the mission's length) of sim
        time; stop early on a crash. progress(t, t_end) is called about once per sim second."""
        if self._runner is None:
            self._runner = CompiledLockstep(self.tasks)
        t_end = duration_s or self.config.duration_s or self.default_duration()
        t = self._runner.now
        while t < t_end - 1e-9:
            t = min(t + 1.0, t_end)
            self._runner.run_until(t)
            self.sim.time = t
            if progress is not None:
                progress(t, t_end)
            if stop_on_crash and self.log_task.crash_t is not None:
                break
        return self.log_task.flight_log(self.events, self.planner.done)

    def run_until(self, t_s: float) -> None:
        """Step every task due up to sim time t_s (s), with no crash stop and no flight log: a
        stack stepped tick by tick from another's task (train.relabel's twin)."""
        if self._runner is None:
            self._runner = CompiledLockstep(self.tasks)
        self._runner.run_until(t_s)
        self.sim.time = t_s

    def _on_record(self, record) -> None:
        if isinstance(record, SwitchEvent):
            self.events.append(record)
        if self._user_hook is not None:
            self._user_hook(record)

    @property
    def hook(self):
        return self._user_hook

    @hook.setter
    def hook(self, fn) -> None:
        self._user_hook = fn
        self.midlevel.frame_records = fn is not None

    def close(self) -> None:
        self.sim.close()
        close_controller = getattr(self.controller, "close", None)  # a guarded policy's inference worker
        if close_controller is not None:
            close_controller()

    def __enter__(self) -> "SimStack":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
