"""The whole stack in lockstep: the PID expert flies the sim through the real mid-level core and
SBUS path; the human's channel 8 and a dead high level behave as on the drone."""

import numpy as np
import pytest

from pilot.midlevel.command_link import Authority
from pilot.midlevel.switch import EventKind
from pilot.highlevel.planner.missions import CircleMission
from pilot.midlevel.switch import SwitchConfig
from pilot.highlevel.shared import Pose
from sim.stack import SimStack, StackConfig

STICK_CHANNELS = range(4)


class Records:
    """Collects the mid-level's FrameRecords and events."""

    def __init__(self):
        self.rx, self.fc, self.events = [], [], []

    def __call__(self, r):
        if hasattr(r, "wire"):
            (self.rx if r.wire == "rx" else self.fc).append(r)
        else:
            self.events.append(r)


def fly(**kw):
    rec = Records()
    stack = SimStack(StackConfig(**kw), hook=rec)
    log = stack.run()
    stack.close()
    return stack, log, rec


def test_pid_hover_holds_position_through_the_whole_path():
    stack, log, rec = fly(mission="hover", duration_s=8.0, engage_at_s=1.0)
    assert stack.armed and not log.crashed
    s = log.summary(skip_s=1.0)
    assert s["duration_s"] > 5.5  # engaged after the 0.2 s debounce, from ~1.2 s
    assert s["max_error_3d_cm"] < 8.0 and s["rmse_3d_cm"] < 3.0
    assert [e.kind for e in log.events] == [EventKind.ENGAGE]
    # every frame the FC got is one the mid-level encoded (the sticks differ from the human's)
    assert len(rec.fc) == len(rec.rx) > 1000


def test_pid_circle_tracks_the_papers_figures():
    _, log, _ = fly(mission="circle", engage_at_s=1.0)
    s = log.summary(skip_s=2.0)
    assert not log.crashed and log.mission_done
    # the paper's table (std of the error, cm / deg): x 1.36, y 2.20, z 0.42, yaw 0.22
    assert s["std_x_estimate_cm"] < 1.36 and s["std_y_estimate_cm"] < 2.20 and s["std_yaw_estimate_deg"] < 0.22
    assert s["std_z_estimate_cm"] < 0.8
    # the circle really was flown: the setpoint spans the 1 m diameter laterally and vertically
    sp = log.setpoint_position[log.engaged_mask()]
    assert np.ptp(sp[:, 0]) == pytest.approx(1.0, abs=0.02) and np.ptp(sp[:, 1]) == pytest.approx(1.0, abs=0.02)


def test_lockstep_runs_are_deterministic():
    kw = dict(mission=CircleMission(laps=0.2), seed=7, randomize=True, engage_at_s=0.5)
    _, a, _ = fly(**kw)
    _, b, _ = fly(**kw)
    assert np.array_equal(a.truth_position, b.truth_position) and np.array_equal(a.sticks_fc, b.sticks_fc)
    _, c, _ = fly(**{**kw, "seed": 8})
    assert not np.array_equal(a.truth_position, c.truth_position)


def test_channel_8_low_gives_the_human_the_sticks_on_the_next_frame():
    _, log, rec = fly(mission="circle", duration_s=6.0, engage_at_s=0.5, takeback_at_s=4.0)
    # the first receiver frame with ch8 low after engagement, and the FC frame made from it
    i = next(k for k, r in enumerate(rec.rx) if r.t > 1.0 and not SwitchConfig().reads_high(r.frame.channels_us, engaged=True))
    before = rec.fc[i - 1]
    assert before.authority == Authority.CYBER
    assert any(before.frame.channels_us[c] != rec.rx[i - 1].frame.channels_us[c] for c in STICK_CHANNELS)
    # from that very frame on, the FC gets the human's bytes unchanged
    for r_in, r_out in zip(rec.rx[i:], rec.fc[i:]):
        assert r_out.raw == r_in.raw and r_out.authority == Authority.HUMAN
    assert [e.kind for e in rec.events] == [EventKind.ENGAGE, EventKind.TAKEOVER]
    assert not log.crashed  # and the (ideal) human flies on


def test_channels_the_cyber_pilot_does_not_own_pass_bit_exact():
    _, _, rec = fly(mission="circle", duration_s=3.0, engage_at_s=0.3)
    engaged = [(a, b) for a, b in zip(rec.rx, rec.fc) if b.authority == Authority.CYBER]
    assert len(engaged) > 300
    for a, b in engaged:
        assert a.frame.channels_us[4:] == b.frame.channels_us[4:]
        assert (a.frame.ch17, a.frame.ch18, a.frame.frame_lost, a.frame.failsafe) == \
               (b.frame.ch17, b.frame.ch18, b.frame.frame_lost, b.frame.failsafe)


def test_a_dead_high_level_leaves_the_human_flying():
    rec = Records()
    stack = SimStack(StackConfig(mission="hover", duration_s=6.0, engage_at_s=0.5), hook=rec)
    stack.run(3.0)
    stack.link.connected = False  # the high-level process is gone: no more commands, no status
    log = stack.run(6.0)
    stack.close()
    stale = [e for e in rec.events if e.kind == EventKind.STALE_COMMAND]
    assert len(stale) == 1 and 3.0 < stale[0].t <= 3.0 + 0.1 + 0.01  # stale_after_s + one frame
    after = [(a, b) for a, b in zip(rec.rx, rec.fc) if a.t > stale[0].t]
    assert after and all(b.raw == a.raw for a, b in after)  # the human's frames, byte for byte
    assert not log.crashed and np.all(log.authority[log.t > 3.2] == int(Authority.HUMAN))


def test_the_simulated_human_flips_the_switch_the_mid_level_is_configured_with():
    """The engage channel and the switch positions come from the stack's SwitchConfig, the
    same object the mid-level's switch runs on: move the switch to channel 7 and both follow."""
    sw = SwitchConfig(engage_channel=7, switch_high_us=1900.0, switch_low_us=1100.0)
    _, log, rec = fly(mission="hover", duration_s=2.0, engage_at_s=0.5, takeback_at_s=1.5, switch=sw)
    assert [e.kind for e in rec.events] == [EventKind.ENGAGE, EventKind.TAKEOVER]
    assert "channel 7" in rec.events[1].detail
    ch7 = {r.frame.channels_us[6] for r in rec.rx}
    assert sorted(ch7) == pytest.approx([1100.0, 1900.0], abs=0.7)  # SBUS counts round by < 0.63 us
    with pytest.raises(ValueError, match="not a free aux channel"):
        SimStack(StackConfig(switch=sw, aux_channels_us={7: 2012.0}))


def test_the_truth_pose_is_the_t265_references_to_the_bit():
    """SimStack.truth_pose (views into MjData, ndarray.dot) gives what T265Reference.position and
    .vector give (matmul), through a flight and after a reset with a randomized heading."""
    import math as _math

    from pilot.highlevel.frames import wrap_angle
    from sim.frames import euler_from_quat

    for cfg in (StackConfig(mission="circle", duration_s=3.0), StackConfig(mission="hover", duration_s=2.0,
                                                                          randomize=True, seed=4)):
        stack = SimStack(cfg)
        d, ref = stack.sim.physics.data, stack.sim.t265.reference
        for t in (0.3, 1.1, 1.9):
            stack.run(t)
            got = stack.truth_pose()
            _, _, yaw_w = euler_from_quat(*d.qpos[3:7].tolist())
            x6, x7, x8 = d.xmat[stack._body][6:9].tolist()
            w0, w1, w2 = d.qvel[3:6].tolist()
            want = Pose(tuple(ref.position(d.site_xpos[stack._t265_site]).tolist()), tuple(ref.vector(d.qvel[0:3]).tolist()),
                        wrap_angle(yaw_w - ref.yaw0), x6 * w0 + x7 * w1 + x8 * w2)
            assert got == want and _math.isfinite(got.yaw)
        stack.close()
