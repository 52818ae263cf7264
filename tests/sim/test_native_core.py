"""The C twin of the simulator's hot path (sim/native/airframe_core.c) against the Python
reference (sim/airframe_core.py, sim/battery.py, sim/disturbances.py): the same flight bit
for bit, clear errors, and a real build wherever a C compiler exists (so CI's speed figures
are the C path's)."""

import math
import shlex
import shutil

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sim.native as native
from sim.airframe_core import PyAirframeCore, make_core
from sim.disturbances import DisturbanceConfig
from sim.drone import load_model
from sim.receiver import ReceiverConfig, ReceiverFault
from sim.simulator import SimConfig, Simulator

HAVE_CC = native._compiler() is not None and shutil.which(shlex.split(native._compiler())[0]) is not None
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler: the native core cannot be built here")


@needs_cc
def test_native_core_builds_and_is_the_default():
    assert native.load(required=True) is not None
    sim = Simulator(SimConfig(), seed=0)
    assert sim.physics.core.kind == "native"
    assert type(sim.battery._s).__name__ == "Battery"  # the battery steps in C too
    assert sim.disturbances._native is not None
    assert type(sim.receiver._s).__name__ == "Receiver" and sim.receiver._s.fast and sim.fc._wire  # the SBUS wire


def test_python_reference_when_disabled(monkeypatch):
    monkeypatch.setenv("CYBERPILOT_NATIVE", "0")
    m = load_model()
    assert make_core(m, mujoco.MjData(m)).kind == "python"
    sim = Simulator(SimConfig(), seed=0)
    assert sim.physics.core.kind == "python" and sim.disturbances._native is None
    assert sim.runner._run_events is None  # the lockstep loop is the Python one too
    assert sim.receiver.step == sim.receiver._step and not sim.fc._wire  # and the SBUS wire


@needs_cc
def test_c_event_loop_runs_the_same_calls_at_the_same_times():
    from sim.lockstep import CompiledLockstep

    class Probe:
        def __init__(self, name, rate_hz, log):
            self.name, self.rate_hz, self.log = name, rate_hz, log

        def step(self, now):
            self.log.append((self.name, now))

    logs = []
    for c_loop in (False, True):
        log = []
        runner = CompiledLockstep([Probe("a", 500.0, log), Probe("b", 200.0, log), Probe("c", 1 / 0.007, log)])
        assert runner._run_events is not None
        if not c_loop:
            runner._run_events = None
        for t_end in (0.0, 0.013, 0.5, 0.5, 1.2345):
            runner.run_until(t_end)
        logs.append(log)
    assert logs[0] == logs[1] and len(logs[0]) > 1000


def _fly(native_core: bool, seed: int, seconds: float, **cfg):
    """A flight that visits every branch of the core: changing sticks, turbulence, gusts and
    wind, ground effect near the floor, battery sag, a link loss (FC failsafe) and recovery,
    then a drop onto the floor (contacts: the culling must let them through)."""
    sim = Simulator(SimConfig(native=native_core, **cfg), seed=seed)
    u = sim.physics.params.hover_command(16.4)
    assert sim.arm(throttle=2 * u - 1)
    rows = []
    contacts = 0
    n = int(seconds * 50)
    for k in range(1, n + 1):
        thr = 2 * u - 1 + 0.08 * math.sin(k / 5) if k < 0.8 * n else -0.6  # the last fifth: down
        sim.source.set_sticks(0.3 * math.sin(k / 10), 0.2 * math.cos(k / 7), thr, 0.1)
        sim.run_until(k * 0.02)
        contacts += sim.physics.data.ncon
        d = sim.physics.data
        rows.append(np.concatenate([d.qpos, d.qvel, d.act, d.ctrl, d.xfrc_applied[sim.physics.body_id],
                                    sim.physics.motor_commands, sim.fc.integrators,
                                    [sim.battery.voltage, sim.battery.soc, sim.battery.current,
                                     sim.battery.polarization_v, float(sim.fc.failsafe), float(sim.fc.armed)]]))
    assert contacts > 0, "the flight never touched the floor"
    return np.array(rows), sim


@needs_cc
@pytest.mark.parametrize("case", ["default", "gusts_and_failsafe"])
def test_same_flight_bit_for_bit(case):
    cfg = {}
    if case == "gusts_and_failsafe":
        cfg = dict(disturbances=DisturbanceConfig(gust_rate_hz=1.0, wind_mean_m_s=(0.5, -0.2, 0.0)),
                   receiver=ReceiverConfig(faults=(ReceiverFault("link_loss", 3.0, 1.0),)))
    a, sim_a = _fly(False, 11, 8.0, **cfg)
    b, sim_b = _fly(True, 11, 8.0, **cfg)
    assert sim_a.physics.core.kind == "python" and sim_b.physics.core.kind == "native"
    assert a.tobytes() == b.tobytes(), f"first difference at row {np.argwhere(a != b)[0]}"
    if case == "gusts_and_failsafe":
        assert sim_b.fc.failsafe_events == 1 and sim_b.fc.armed  # the failsafe branch ran and ended
    assert sim_b.disturbances.turbulence_state == sim_a.disturbances.turbulence_state
    # contact culling ran in the open and stood aside near the floor
    assert 0.3 * sim_b.physics.steps < sim_b.physics.core.culled_steps < sim_b.physics.steps


@needs_cc
def test_contact_culling_geometry_of_the_room():
    from sim.drone import contact_culling_geometry

    m = load_model()
    radius, planes, boxes = contact_culling_geometry(m, m.body("drone").id)
    assert 0.15 < radius < 0.3  # 330 mm frame: its colliders reach ~0.17 m from the centre
    assert planes == [(0.0, 0.0, 1.0, 0.0)] and len(boxes) == 4  # the floor and the four walls
    lone = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><geom type="sphere" size="1"/><body><freejoint/><geom size=".1"/></body></worldbody></mujoco>')
    assert contact_culling_geometry(lone, 1)[0] == 0.0  # a shape it does not model: culling off


@needs_cc
@settings(max_examples=200, deadline=None)
@given(q=st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda v: sum(x * x for x in v) > 1e-3),
       rates=st.lists(st.floats(-20, 20), min_size=3, max_size=3),
       sp=st.lists(st.floats(-1, 1), min_size=4, max_size=4),
       dt=st.sampled_from([0.002, 0.001, 0.0, 0.0021]))
def test_rate_loop_same_motors_for_any_state(q, rates, sp, dt):
    m = load_model()
    cores = []
    for make in (lambda d: PyAirframeCore(m, d), lambda d: native.NativeAirframeCore(native.load(True), m, d)):
        d = mujoco.MjData(m)
        n = math.sqrt(sum(x * x for x in q))
        d.qpos[3:7] = [x / n for x in q]
        d.qvel[3:6] = rates
        c = make(d)
        c.configure_rate_loop(7.0, math.radians(300), 0.045, 0.15, 0.0012, 0.3, 0.3, 0.1, 0.05)
        for _ in range(3):  # integrators and the rate derivative carry over
            c.rate_loop(dt, sp[0] * 0.6, sp[1] * 0.6, sp[2] * 3.0, 0.5 + 0.5 * sp[3])
        cores.append(c)
    assert cores[0].get_motor() == cores[1].get_motor()
    assert cores[0].integrators == cores[1].integrators


@needs_cc
def test_native_core_rejects_bad_input():
    mod = native.load(required=True)
    m = load_model()
    d = mujoco.MjData(m)
    with pytest.raises(ValueError, match="null pointer"):
        mod.Core(m, d, 0, d._address, d.qpos.ctypes.data, d.qvel.ctypes.data, d.ctrl.ctypes.data, 1, 0.002)
    with pytest.raises(ValueError, match="timestep must be positive"):
        mod.Core(m, d, m._address, d._address, d.qpos.ctypes.data, d.qvel.ctypes.data, d.ctrl.ctypes.data, 1, 0.0)
    core = native.NativeAirframeCore(mod, m, d)
    with pytest.raises(ValueError, match="exactly 4 values"):
        core.set_motor([0.1, 0.2])
    with pytest.raises(TypeError, match="takes 5 arguments"):
        core.rate_loop(0.002, 0.0)
    with pytest.raises(TypeError):
        core.physics_step("soon")


def test_build_failure_says_why(tmp_path, monkeypatch):
    broken = tmp_path / "airframe_core.c"
    broken.write_text("this is not C;\n")
    monkeypatch.setattr(native, "SOURCE", broken)
    monkeypatch.setattr(native, "_cache_dirs", lambda: [tmp_path / "build"])
    if not HAVE_CC:
        pytest.skip("no C compiler")
    with pytest.raises(native.NativeBuildError, match="failed"):
        native._build(native._compiler())
    assert not list((tmp_path / "build").glob("airframe_core-*"))  # no half-written module left


def test_no_compiler_falls_back_with_a_warning(monkeypatch):
    monkeypatch.setattr(native, "_loaded", None)
    monkeypatch.setattr(native, "_failure", None)
    monkeypatch.setattr(native, "_compiler", lambda: None)
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        assert native.load() is None
    with pytest.raises(native.NativeBuildError, match="required but unavailable"):
        native.load(required=True)
    m = load_model()
    assert make_core(m, mujoco.MjData(m)).kind == "python"


@needs_cc
def test_c_event_loop_lets_a_task_error_through():
    from sim.lockstep import CompiledLockstep

    class Failing:
        name, rate_hz = "failing", 100.0

        def step(self, now):
            if now > 0.05:
                raise ValueError(f"broke at {now}")

    runner = CompiledLockstep([Failing()])
    assert runner._run_events is not None
    runner.run_until(0.05)
    with pytest.raises(ValueError, match="broke at 0.06"):
        runner.run_until(1.0)
