import mujoco
import numpy as np
import pytest

from sim.drone import DRONE_XML, SCENE_XML, AirframeParams, DronePhysics, load_model


@pytest.mark.parametrize("path", [SCENE_XML, DRONE_XML])
@pytest.mark.parametrize("key", ["hover", None])
def test_every_scene_steps_without_warnings(path, key):
    ph = DronePhysics(load_model(path))
    ph.reset(key)
    ph.motor_commands = [0.3, 0.35, 0.3, 0.35]  # uneven: it tumbles, lands, hits things
    for _ in range(1500):
        ph.step(ph.time + ph.dt)
    assert ph.warnings() == {}
    assert np.all(np.isfinite(ph.data.qpos))


def test_airframe_figures_match_the_brief():
    p = AirframeParams.from_model(load_model())
    assert 3.0 <= p.thrust_to_weight <= 4.0
    assert p.hover_command() < 0.5  # hover stick below centre, as in the paper
    assert p.hover_command(14.8) < 0.5
    assert p.hover_command(14.0) > p.hover_command(16.8)  # sag: more throttle
    wheelbase = np.hypot(*np.subtract(p.motor_positions_m[0][:2], p.motor_positions_m[1][:2]))
    assert wheelbase == pytest.approx(0.330, abs=0.001)
    assert p.propeller_radius_m == pytest.approx(7 * 0.0254 / 2)
    assert 1.0 < p.mass_kg < 1.4


def test_hover_keyframe_is_an_equilibrium():
    m = load_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("hover").id)
    mujoco.mj_forward(m, d)
    assert abs(d.qacc[2]) < 1e-3


def test_motor_mixer_signs():
    """More thrust on motors 2+3 (left) rolls right (+x); 2+4 (rear) pitches nose down (+y);
    3+4 (CW) yaws left (+z): the FC's mixer table relies on these."""
    for cmd, axis in (([0.4, 0.45, 0.45, 0.4], 3), ([0.4, 0.45, 0.4, 0.45], 4), ([0.4, 0.4, 0.45, 0.45], 5)):
        ph = DronePhysics()
        ph.reset("hover")
        ph.motor_commands = cmd
        for _ in range(25):
            ph.step(ph.time + ph.dt)
        w = ph.data.qvel[3:6]
        assert w[axis - 3] > 0.01 and np.argmax(np.abs(w)) == axis - 3, (cmd, w)
