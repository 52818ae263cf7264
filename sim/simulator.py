"""The whole simulated drone: receiver -> SBUS link -> flight controller -> physics, with the
battery, disturbances and sensors, as Tasks in one deterministic lockstep.

    sim = Simulator(SimConfig(), seed=0)
    sim.source.set_arm(True); ...; sim.run_until(10.0)

`sim.tasks` is the ordered task list for any scheduler (sim.lockstep.CompiledLockstep, which
`sim.run_until` uses, or pilot.highlevel.scheduler.ThreadedScheduler); order at equal times:
receiver, flight controller, physics, battery, disturbances, sensors, camera. To put the
mid-level between receiver and FC, build with `fc_input=<your channel>` and read
`sim.receiver.out` yourself.
The same seed gives the same trajectory, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim.battery import Battery, BatteryConfig
from sim.camera import CameraConfig, FpvCamera
from sim.disturbances import DisturbanceConfig, Disturbances
from sim.drone import SCENE_XML, DronePhysics, MotorSpreadConfig, load_model
from sim.flight_controller import FlightController, FlightControllerConfig
from sim.link import TimedByteChannel
from sim.lockstep import CompiledLockstep
from sim.receiver import Receiver, ReceiverConfig, StickSource
from sim.sensors import (Barometer, BarometerConfig, Gnss, GnssConfig, Imu, ImuConfig, T265,
                         T265Config)


@dataclass(frozen=True)
class SimConfig:
    # MJCF scene file
    scene: str = str(SCENE_XML)
    flight_controller: FlightControllerConfig = field(default_factory=FlightControllerConfig)
    receiver: ReceiverConfig = field(default_factory=ReceiverConfig)
    battery: BatteryConfig = field(default_factory=BatteryConfig)
    disturbances: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    # unit-to-unit spread of the motors and propellers, drawn per reset (none by default)
    motor_spread: MotorSpreadConfig = field(default_factory=MotorSpreadConfig)
    # sensors: a config, or None to leave the sensor out
    t265: T265Config | None = field(default_factory=T265Config)
    imu: ImuConfig | None = field(default_factory=ImuConfig)
    barometer: BarometerConfig | None = field(default_factory=BarometerConfig)
    gnss: GnssConfig | None = None
    camera: CameraConfig | None = None
    # the hot path in C (sim/airframe_core.py): None = when it builds, True = required,
    # False = the Python reference (same flight bit for bit, slower)
    native: bool | None = None

    def __post_init__(self) -> None:
        if not str(self.scene).endswith(".xml"):
            raise ValueError(f"SimConfig.scene must be an MJCF .xml file, got {self.scene!r}")


class Simulator:
    """seed: one integer; every random part gets its own stream spawned from it."""

    def __init__(self, config: SimConfig | None = None, seed: int | None = 0, source=None, fc_input=None,
                 model=None, with_receiver: bool = True):
        self.config = c = config or SimConfig()
        self.physics = DronePhysics(model if model is not None else load_model(c.scene), native=c.native)
        fcc = c.flight_controller
        self.source = source if source is not None else StickSource(fcc.channel_map, fcc.arm_channel)
        self.link = TimedByteChannel()
        self.receiver = Receiver(self.source, c.receiver, out=self.link, native=self.physics.core.kind == "native")
        self.fc = FlightController(self.physics, fcc, input=self.link if fc_input is None else fc_input)
        self.battery = Battery(c.battery, load=self.physics)
        self.disturbances = Disturbances(self.physics, c.disturbances)
        self.t265 = T265(self.physics, c.t265) if c.t265 else None
        self.imu = Imu(self.physics, c.imu) if c.imu else None
        self.barometer = Barometer(self.physics, c.barometer) if c.barometer else None
        self.gnss = Gnss(self.physics, c.gnss) if c.gnss else None
        self.camera = FpvCamera(self.physics, c.camera) if c.camera else None
        self.tasks = [t for t in (self.receiver if with_receiver else None, self.fc, self.physics, self.battery, self.disturbances,
                                  self.t265, self.imu, self.barometer, self.gnss, self.camera) if t is not None]
        self.reset(seed)

    def reset(self, seed: int | None = None, keyframe: str | None = "hover", qpos=None, qvel=None,
              hover_motors: bool = True) -> None:
        """Reset every part. keyframe: MJCF key ("hover": 1 m up, motors at hover thrust; None:
        on the floor, motors stopped). The FC starts disarmed; see `arm()`."""
        ss = np.random.SeedSequence(seed)
        # the motor spread's and the FC loop's streams come 7th and 8th: spawning more children
        # leaves the first six as they were
        rngs = [np.random.default_rng(s) for s in ss.spawn(8)]
        spread = self.config.motor_spread
        self.physics.set_motor_scales(*(spread.draw(rngs[6]) if spread.enabled else ((1.0,) * 4, (1.0,) * 4)))
        self.physics.reset(keyframe, qpos, qvel)
        if keyframe is None or not hover_motors:
            self.physics.set_motor_thrust_state(0.0)
        self.link.read_all()
        self.receiver.reset(rngs[0])
        self.fc.reset(rngs[7])
        self.battery.reset()
        self.disturbances.reset(rngs[1])
        for sensor, rng in ((self.t265, rngs[2]), (self.imu, rngs[3]), (self.barometer, rngs[4]), (self.gnss, rngs[5])):
            if sensor is not None:
                sensor.reset(rng)
        if self.camera is not None:
            self.camera.reset()
        self.runner = CompiledLockstep(self.tasks)
        self.time = 0.0

    def arm(self, throttle: float = -1.0, settle_s: float = 0.1, relay=None, relay_polls: int = 7) -> bool:
        """Arm through the RC path, with the physics paused: send frames with the arm switch
        low, then high with throttle low, then set the throttle (normalized) and return
        whether the FC armed. Sim time does not advance; the link's times restart after.
        relay: a step(t) between the receiver and the FC (the mid-level), run with the FC
        relay_polls times per frame period."""
        src = self.source
        rx, fc = self.receiver, self.fc
        src.set_sticks(0.0, 0.0, -1.0, 0.0)
        t = -2.0 * settle_s - 0.05
        period = rx.config.period_s
        for armed in (False, True):
            src.set_arm(armed)
            end = t + settle_s
            while t < end:
                rx.step(t)
                if relay is None:
                    t += period
                    fc.step(t)
                    continue
                for k in range(1, relay_polls + 1):  # the relay and the FC poll within the period
                    tk = t + k * period / relay_polls
                    relay(tk)
                    fc.step(tk)
                t += period
        src.set_sticks(0.0, 0.0, throttle, 0.0)
        fc._last_t = None
        rx.reset(rx.rng)  # failsafe timers start afresh at t = 0 (rng stream continues)
        fc.last_valid_t = 0.0
        fc.feed_sbus(b"", None)
        self.link.read_all()
        return fc.armed

    def run_until(self, t_end: float) -> None:
        self.runner.run_until(t_end)
        self.time = t_end

    def warnings(self) -> dict[str, int]:
        return self.physics.warnings()

    def close(self) -> None:
        if self.camera is not None:
            self.camera.close()


def hover_collective(sim: Simulator):
    """A function voltage -> collective (0..1) that hovers the sim's drone level."""
    params = sim.physics.params
    return params.hover_command
