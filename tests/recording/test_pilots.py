"""The sim's manual pilots: the synthetic human flies stably and reproducibly, the joystick's
calibration and channel map, its errors (no joystick, unplugged), and playback."""

from __future__ import annotations

import numpy as np
import pytest

from sim.human import HumanModel, SyntheticHuman
from sim.joystick import (AxisCalibration, Calibration, ChannelMap, JoystickError, calibration_from_samples,
                          check_events)
from sim.stack import SimStack, StackConfig


def _fly(mission, skill, seed, duration):
    cfg = StackConfig(mission=mission, seed=seed, duration_s=duration, engage_at_s=None, plan_from_start=True,
                      randomize=True)
    with SimStack(cfg, human=SyntheticHuman(skill)) as st:
        return st.run()


@pytest.mark.parametrize("mission,skill,seed", [("hover", 0.0, 3), ("circle", 0.5, 5), ("circle", 1.0, 6)])
def test_synthetic_human_flies_stably(mission, skill, seed):
    log = _fly(mission, skill, seed, 12.0)
    assert not log.crashed
    assert (log.authority == 0).all()  # the human flew throughout
    e = log.errors()[log.t > 3.0]
    rmse = np.sqrt(np.mean(np.sum(e[:, :3] ** 2, axis=1)))
    assert rmse < 0.30, rmse  # a clumsy human is tens of cm off, never diverging
    assert log.tilt_deg.max() < 15.0


def test_skill_changes_the_flying_and_the_rng_makes_it_reproducible():
    a, b = _fly("hover", 0.0, 1, 6.0), _fly("hover", 0.0, 1, 6.0)
    assert np.array_equal(a.sticks_fc, b.sticks_fc)
    c = _fly("hover", 1.0, 1, 6.0)
    jitter = lambda log: float(np.std(np.diff(log.sticks_fc[100:, 0])))  # noqa: E731 - tremor shows in the steps
    assert jitter(a) > 2 * jitter(c)


def test_human_model_is_delayed_and_band_limited():
    h = SyntheticHuman(1.0, HumanModel(tremor_std_high_skill=0.0))
    h.reset(np.random.default_rng(0))
    from pilot.highlevel.shared import Pose, Setpoint
    from sim.human import HumanView

    out = []
    for k in range(100):  # 100 Hz; the setpoint jumps 1 m to the right at t = 0
        t = k * 0.01
        out.append(h.sticks(t, HumanView(t, Pose((0.0, 1.0, 0.0)), Setpoint((1.0, 1.0, 0.0)), 16.0)).roll)
    out = np.array(out)
    assert np.all(np.abs(out[:15]) < 0.05)  # nothing before the reaction delay
    assert out[60] > 0.1  # then the pilot rolls right, smoothly (low-passed: no step)
    assert np.max(np.abs(np.diff(out))) < 0.05
    with pytest.raises(ValueError, match="skill"):
        SyntheticHuman(1.5)
    with pytest.raises(ValueError, match="bandwidth_hz"):
        HumanModel(bandwidth_hz=0.0)
    with pytest.raises(RuntimeError, match="reset"):
        SyntheticHuman().sticks(0.0, None)


def test_each_profile_has_its_pilot_and_clean_keeps_the_old_one():
    from sim.human import HUMAN_MODELS, PAPER_HUMAN, human_model_for
    from sim.realism import PROFILES

    assert set(HUMAN_MODELS) == set(PROFILES)
    assert human_model_for("clean") == HumanModel()  # the clean pilot is the one every recording had
    paper = human_model_for("paper")
    assert paper is PAPER_HUMAN and paper.efference_copy and paper.setpoint_preview
    # human-like as before: the same delay, bandwidth and tremor
    assert (paper.delay_s, paper.bandwidth_hz, paper.tremor_hz, paper.tremor_std_low_skill) == \
        (0.2, 2.5, 9.0, HumanModel().tremor_std_low_skill)
    with pytest.raises(KeyError, match="no synthetic-human model for realism profile 'rough'"):
        human_model_for("rough")


def test_efference_copy_predicts_what_the_own_commands_will_do():
    """The pilot pushed the throttle up 0.1 after the moment it sees: it expects the climb
    that push makes (15.7 m/s^2 per stick unit) before seeing it; without the copy it does not."""
    from pilot.highlevel.shared import Pose
    from sim.human import HumanView

    seen = HumanView(0.0, Pose((0.0, 1.0, 0.0)), None, 16.0)
    for copy in (True, False):
        h = SyntheticHuman(1.0, HumanModel(efference_copy=copy))
        h.reset(np.random.default_rng(0))
        base = np.array([0.0, 0.0, -0.2, 0.0])
        h._sent.extend([(0.0, base)] + [(0.01 * k, base + [0.0, 0.0, 0.1, 0.0]) for k in range(1, 21)])
        pose = h._predict(seen, 0.01, 0.2)
        want_vy = 15.7 * 0.1 * 0.19 if copy else 0.0  # 19 periods of the push before now
        assert pose.velocity[1] == pytest.approx(want_vy, abs=1e-9)
        assert pose.position[1] > 1.0 + 0.01 if copy else pose.position[1] == 1.0


def test_the_paper_pilot_flies_the_rough_drone_where_the_clean_one_crashed():
    """Seed 6: the clean pilot under "paper" hit the floor 20 s into the circle."""
    from sim.human import human_model_for
    from sim.realism import apply_profile

    def fly(model):
        cfg = apply_profile(StackConfig(mission="circle", seed=6, engage_at_s=None, plan_from_start=True,
                                        randomize=True), "paper")
        with SimStack(cfg, human=SyntheticHuman(0.7, model)) as st:
            return st.run()

    assert fly(HumanModel()).crashed
    log = fly(human_model_for("paper"))
    assert not log.crashed and log.t[-1] > 33.0 and (log.authority == 0).all()


def test_calibration_and_channel_map(tmp_path):
    cmap = ChannelMap(roll=3, pitch=2, throttle=1, yaw=0, invert=("pitch", "yaw"))
    center = [0.05, -0.9, -0.1, 0.02]  # throttle rests low
    sweep = [[-0.95, -0.9, -1.0, -0.8], [0.9, 0.95, 1.0, 0.85], [0.0, 0.0, 0.0, 0.0]]
    cal = calibration_from_samples(center, sweep, cmap, device="Radiomaster TX16S")
    assert cal.sticks(center).roll == 0.0 and cal.sticks(center).throttle == -1.0
    s = cal.sticks([0.9, 0.95, 1.0, 0.85])  # every axis at its max
    assert (s.roll, s.pitch, s.throttle, s.yaw) == (1.0, -1.0, 1.0, -1.0)  # pitch and yaw inverted
    s = cal.sticks([-0.95 / 2 + 0.05 / 2, -0.9, -0.1, 0.02])  # yaw half way to its minimum
    assert s.yaw == pytest.approx(0.5, abs=1e-9)
    cal.save(tmp_path / "js.json")
    again = Calibration.load(tmp_path / "js.json")
    assert again.channel_map == cmap and again.axes == cal.axes and again.device == "Radiomaster TX16S"
    with pytest.raises(JoystickError, match="roll stick \\(axis 3\\) moved only"):
        calibration_from_samples(center, [[0.0, 0.0, 0.0, 0.0]], cmap)
    with pytest.raises(JoystickError, match="four different axis"):
        ChannelMap(roll=0, pitch=0)
    with pytest.raises(JoystickError, match="minimum < center < maximum"):
        AxisCalibration(center=1.0, minimum=-1.0, maximum=1.0)
    with pytest.raises(JoystickError, match="no joystick calibration"):
        Calibration.load(tmp_path / "none.json")
    (tmp_path / "bad.json").write_text("[1, 2]")
    with pytest.raises(JoystickError, match="bad.json: not a joystick calibration"):
        Calibration.load(tmp_path / "bad.json")


@pytest.fixture
def sdl_dummy(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("SDL_JOYSTICK_DRIVER", "dummy")
    monkeypatch.setenv("SDL_AUDIODRIVER", "dummy")
    import pygame

    yield pygame
    pygame.quit()


def test_no_joystick_is_a_clear_error(sdl_dummy):
    from sim.joystick import JoystickDevice

    with pytest.raises(JoystickError, match="no joystick found.*--pilot synthetic"):
        JoystickDevice()


def test_unplugged_mid_flight_is_a_clear_error(sdl_dummy):
    pg = sdl_dummy
    pg.display.init()
    pg.event.post(pg.event.Event(pg.JOYDEVICEREMOVED, instance_id=7))
    check_events(pg, pg.event.get(), instance_id=3, name="other")  # another device: fine
    pg.event.post(pg.event.Event(pg.JOYDEVICEREMOVED, instance_id=3))
    with pytest.raises(JoystickError, match="'TX16S' was unplugged mid-flight"):
        check_events(pg, pg.event.get(), instance_id=3, name="TX16S")


def test_record_cli_joystick_without_device_exits_cleanly(sdl_dummy, tmp_path, capsys):
    from pilot.cli import main

    assert main(["record", "--pilot", "joystick", "--out", str(tmp_path), "--no-camera",
                 "--calibration", str(tmp_path / "js.json")]) == 2
    assert "no joystick found" in capsys.readouterr().err


def test_playback_replays_the_recorded_sticks(tmp_path):
    from sim.playback import PlaybackPilot
    from tests.recording.synth import sticks_at, write_flight

    write_flight(tmp_path / "a.mcap", 2.0)
    p = PlaybackPilot(tmp_path / "a.mcap")
    for t in (0.0, 0.5, 1.234, 1.99):
        held = int(t / 0.007 + 1e-9) * 0.007  # the newest frame at or before t
        want, got = sticks_at(held), p.sticks(t, None)
        assert abs(got.roll - want.roll) < 2e-3 and abs(got.yaw - want.yaw) < 2e-3
    assert p.duration_s == pytest.approx(285 * 0.007)


@pytest.mark.realtime
def test_live_view_keeps_real_time_and_shows_the_fpv(sdl_dummy):
    import time

    from sim.camera import CameraConfig
    from sim.joystick import LiveView
    from sim.simulator import SimConfig

    cfg = StackConfig(mission="hover", seed=0, duration_s=0.4, engage_at_s=None,
                      sim=SimConfig(camera=CameraConfig(width=64, height=48, rate_hz=30.0)))
    with SimStack(cfg) as st:
        view = LiveView(st.state, speed=2.0)
        st.add_task(view)
        t0 = time.monotonic()
        st.run()
        wall = time.monotonic() - t0
    assert wall >= 0.4 / 2.0 - 0.02  # never faster than `speed` x real time
    assert view.frames_shown >= 10 and view._screen.get_size() == (256, 192)
