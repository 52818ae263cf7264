"""The SBUS wire in C (sim/native: the receiver's step and the FC's intake of lone whole
frames) against the Python reference (sim/receiver.py, sim/flight_controller.py and pilot's
SbusParser): the same bytes, times, frames and parser state, in the steady state and in
every case C hands back to Python (faults added mid-flight, random frame loss, a frame
split across reads, SBUS2 footers). Also: whole env episodes, unchanged bit for bit."""

import math
import shlex
from dataclasses import replace
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sim  # noqa: F401  (registers the ids)
import sim.native as native
from pilot.rc import sbus
from pilot.rc.frame import RcFrame
from sim.link import TimedByteChannel
from sim.receiver import Receiver, ReceiverConfig, ReceiverFault, StickSource
from sim.simulator import SimConfig, Simulator

HAVE_CC = native._compiler() is not None and shutil.which(shlex.split(native._compiler())[0]) is not None
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler: the native core cannot be built here")


def _fields(obj) -> dict:
    """An object's attributes: its __dict__, or compiled (pilot.compiled, a native class without
    one) the attributes mypyc lists for it."""
    if hasattr(obj, "__dict__"):
        return dict(vars(obj))
    return {k: getattr(obj, k) for k in type(obj).__mypyc_attrs__ if hasattr(obj, k)}


def _parser_state(p: sbus.SbusParser) -> dict:
    state = {k: v for k, v in _fields(p).items() if k not in ("_clock", "_timing", "_last_frame", "stats", "_gaps")}
    state["_gaps"] = list(p._gaps)
    state["stats"] = _fields(p.stats)
    state["clock"] = vars(p._clock).copy() if hasattr(p._clock, "__dict__") else None
    state["last_frame"] = p._last_frame
    return state


def test_parser_sync_matches_feeding_the_parser():
    """SbusParser.took_lone_frames leaves a parser as feeding it those frames does."""
    rng = np.random.default_rng(4)
    frames = [sbus.encode_frame(RcFrame(tuple(rng.uniform(900, 2100, 16).tolist())), footer)
              for footer in (0x00, 0x00, 0x14, 0x00, 0x24, 0x00)]
    fed, synced = sbus.SbusParser(), sbus.SbusParser()
    t = 0.0
    for data in frames[:2]:  # lock both the same way
        for p in (fed, synced):
            p.feed(data, t)
        t += 0.007
    for p in (fed, synced):
        p.line_idle(t)
    assert fed.idle and _parser_state(fed) == _parser_state(synced)
    for data in frames[2:]:
        assert len(fed.feed(data, t)) == 1
        last_t = t
        t += 0.007
        assert fed.idle
    frame = sbus.decode_frame(frames[-1])
    synced.took_lone_frames(len(frames) - 2, last_t + (sbus.FRAME_LEN - 1) * sbus.BYTE_TIME_S, 0,
                             frames[-1], frame)
    assert _parser_state(fed) == _parser_state(synced)


def _wire_flight(native_core: bool, seconds: float, cfg: SimConfig, events=()):
    """A flight with changing sticks; events: (t, fn(sim)) run between control steps. Rows of
    everything the wire touches, read at every control step."""
    s = Simulator(replace(cfg, native=native_core), seed=5)
    assert s.physics.core.kind == ("native" if native_core else "python")
    u = s.physics.params.hover_command(16.4)
    assert s.arm(throttle=2 * u - 1)
    rows, frames = [], []
    pending = sorted(events, key=lambda e: e[0])
    for k in range(1, int(seconds * 50) + 1):
        while pending and pending[0][0] <= k * 0.02:
            pending.pop(0)[1](s)
        s.source.set_sticks(0.3 * math.sin(k / 10), 0.2 * math.cos(k / 7), 2 * u - 1 + 0.05 * math.sin(k / 5), 0.1)
        s.run_until(k * 0.02)
        rx, fc = s.receiver, s.fc
        rows.append([*s.physics.data.qpos, *s.physics.motor_commands, fc.roll_sp, fc.pitch_sp, fc.yaw_rate_sp,
                     fc.throttle, float(fc.armed), float(fc.failsafe), fc.failsafe_events,
                     -1.0 if fc.last_valid_t is None else fc.last_valid_t, fc.frames, rx.frames_sent, rx.frames_lost,
                     float(rx.in_failsafe), s.link.bytes_written, *_fields(fc.parser.stats).values()])
        frames.append(fc.last_frame)
    return np.array(rows), frames, s


FAILSAFE, FRAMES = 16, 19  # columns of _wire_flight's rows: fc.failsafe, fc.frames
CASES = {
    "steady": (SimConfig(), ()),
    # faults added while C runs: the receiver's step hands over to the reference and back
    "faults_mid_flight": (SimConfig(), (
        (1.0, lambda s: s.receiver.add_fault(ReceiverFault("frame_lost", 1.2, 0.1))),
        (2.0, lambda s: s.receiver.add_fault(ReceiverFault("link_loss", 2.1, 0.8))),
        (4.0, lambda s: setattr(s.receiver, "faults", [])),
        (4.5, lambda s: s.receiver.add_fault(ReceiverFault("unplugged", 4.6, 0.3))),
    )),
    "random_loss_hold_sbus2": (SimConfig(receiver=ReceiverConfig(frame_lost_probability=0.05, footer=0x14)), ()),
    "no_pulses_failsafe": (SimConfig(receiver=ReceiverConfig(failsafe_mode="no_pulses", jitter_s=0.0,
                                                            faults=(ReceiverFault("link_loss", 1.0, 1.0),))), ()),
}


@needs_cc
@pytest.mark.parametrize("case", sorted(CASES))
def test_wire_same_as_the_python_path(case):
    cfg, events = CASES[case]
    a, fa, sim_a = _wire_flight(False, 6.0, cfg, events)
    b, fb, sim_b = _wire_flight(True, 6.0, cfg, events)
    assert a.tobytes() == b.tobytes(), f"first difference at {np.argwhere(a != b)[0]}"
    assert fa == fb
    assert _parser_state(sim_a.fc.parser) == _parser_state(sim_b.fc.parser)
    assert sim_a.receiver._last_good == sim_b.receiver._last_good
    if case == "steady":
        assert sim_b.receiver._s.fast and b[-1][FRAMES] > 800
        sim_b.run_until(7.0)  # with nothing reading the FC meanwhile, C took every frame of that second
        took = sim_b.physics.core.wire_take()
        assert took is not None and 142 <= took[0] <= 143
        assert took[3] == sbus.encode_frame(sim_b.source.rc_frame(7.0))
    if case == "faults_mid_flight":
        assert b[:, FAILSAFE].max() == 1.0 and sim_b.fc.failsafe_events == 2  # link loss and unplugged reached the FC


@needs_cc
def test_wire_hands_a_split_frame_to_the_parser():
    """Bytes C cannot take as one frame (a frame split across two chunks, noise) go to the
    Python parser with everything C took folded in first, the same as the Python path."""
    out = []
    for native_core in (False, True):
        s = Simulator(SimConfig(native=native_core), seed=2, fc_input=TimedByteChannel())
        link = s.fc.input
        frame = sbus.encode_frame(RcFrame.centered(throttle_index=2))
        t = 0.0
        log = []
        for k in range(60):
            t = k * 0.007
            if k % 13 == 5:
                link.write_at(frame[:10], t + 0.0012, t)
                link.write_at(frame[10:], t + 0.003, t + 0.0012)
            elif k % 17 == 8:
                link.write_at(b"\x0f\x01\x02", t + 0.0004, t)  # a stray header and noise
            else:
                link.write_at(frame, t + 0.003, t)
            s.fc.step(t + 0.0035)
            log.append((s.fc.frames, _fields(s.fc.parser.stats), s.fc.last_valid_t))
        out.append((log, _parser_state(s.fc.parser)))
    assert out[0] == out[1]
    assert out[1][0][-1][1]["dropped"] + out[1][0][-1][1]["skipped_bytes"] > 0


@needs_cc
@settings(max_examples=300, deadline=None)
@given(ch=st.lists(st.one_of(st.floats(700.0, 2300.0), st.sampled_from([880.3125, 1500.3125, 988.0, 2012.0, 0.0, 1e9])),
                   min_size=16, max_size=16),
       footer=st.sampled_from(sorted(sbus.VALID_FOOTERS)), jitter=st.sampled_from([0.0, 50e-6]))
def test_receiver_c_step_writes_the_reference_bytes(ch, footer, jitter):
    """Any channel values (ties at half a count included: x.3125 us), any footer: the same
    bytes at the same times as the reference step and pilot's encode_frame."""
    cfg = ReceiverConfig(footer=footer, jitter_s=jitter)
    outs = []
    for native_rx in (False, True):
        src = StickSource()
        for i, v in enumerate(ch):
            src.set_channel(i, v)
        rx = Receiver(src, cfg, rng=np.random.default_rng(1), native=native_rx)
        assert hasattr(rx._s, "fast") == native_rx
        for k in range(3):
            rx.step(k * 0.007)
        outs.append(list(rx.out._timed))
    assert outs[0] == outs[1]
    assert outs[1][0][2] == sbus.encode_frame(RcFrame(tuple(float(v) for v in ch)), footer)


@needs_cc
def test_receiver_c_step_rejects_a_non_finite_channel_as_the_reference_does():
    src = StickSource()
    src.set_channel(6, float("nan"))
    rx = Receiver(src, native=True)
    with pytest.raises(ValueError, match="finite"):
        rx.step(0.0)


# --- whole episodes --------------------------------------------------------------------

REFERENCE = Path(__file__).parent / "data" / "env_episodes_reference.npz"


def _episodes(**make_kw):
    """Hover (truth) and Circle (T265) episodes with jittered actions, a NaN and an
    out-of-range action, and for hover a throttle cut: terminations and resets without a
    seed. tests/sim/data/env_episodes_reference.npz holds what the code before the C wire
    (commit 2e08f9b) gave."""
    out = {}
    for env_id, name, obs_source, seed, steps in (("CyberPilot/Hover-v0", "hover", "truth", 7, 420),
                                                  ("CyberPilot/Circle-v0", "circle", "t265", 8, 260)):
        env = gym.make(env_id, obs_source=obs_source, **make_kw)
        obs, info = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        hover = 2 * env.unwrapped.sim.physics.params.hover_command(info["battery_v"]) - 1
        o, r, flags, extra = [obs], [], [], []
        for k in range(steps):
            a = np.array([0.1 * np.sin(k / 9), -0.1 * np.cos(k / 7), hover + 0.5 * (1.0 - obs[2]) - 0.3 * obs[5], 0.05],
                         dtype=np.float32) + rng.uniform(-0.05, 0.05, 4).astype(np.float32)
            if k == 40:
                a[0] = np.nan  # NaN passes the clip: the stick goes low (988 us)
            if k == 41:
                a[:] = (3.0, -3.0, hover, 2.0)  # out of range: clipped
            if 200 <= k < 260 and name == "hover":
                a[2] = -1.0  # throttle cut: it falls and the episode ends; then a reset without a seed
            obs, rew, term, trunc, info = env.step(a)
            o.append(obs)
            r.append(rew)
            flags.append((term, trunc))
            extra.append([info["battery_v"], *info["motor_commands"], float(info["armed"]), float(info["failsafe"])])
            if term or trunc:
                obs, info = env.reset()
                o.append(obs)
        env.close()
        out[f"{name}_obs"] = np.array(o, np.float32)
        out[f"{name}_reward"] = np.array(r, np.float64)
        out[f"{name}_flags"] = np.array(flags, bool)
        out[f"{name}_info"] = np.array(extra, np.float64)
    return out


@pytest.mark.parametrize("native_core", [None, False])
def test_env_episodes_unchanged_bit_for_bit(native_core):
    from sim.envs import SimConfig as EnvSimConfig

    ref = np.load(REFERENCE)
    got = _episodes(sim_config=EnvSimConfig(imu=None, barometer=None, t265=None, native=native_core))
    assert ref["hover_flags"][:, 0].sum() == 2  # the throttle cut ended an episode, twice
    for key in ref.files:
        assert got[key].tobytes() == ref[key].tobytes(), key
