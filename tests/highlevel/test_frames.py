"""Frames: the T265 convention (x right, y up, z back), world ENU, the heading frame."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pilot.highlevel import frames as f

finite = st.floats(-100, 100, allow_nan=False)
angle = st.floats(-10, 10, allow_nan=False)
vec = st.tuples(finite, finite, finite)


def test_concrete_axes_at_zero_heading():
    # 1 m up is y = +1; 1 m ahead (world +x, the initial heading) is z = -1; 1 m to the
    # right (world -y, since world +y is left of a drone facing east) is x = +1
    np.testing.assert_allclose(f.world_to_t265_position((0, 0, 1)), (0, 1, 0))
    np.testing.assert_allclose(f.world_to_t265_position((1, 0, 0)), (0, 0, -1))
    np.testing.assert_allclose(f.world_to_t265_position((0, -1, 0)), (1, 0, 0))


def test_origin_and_initial_heading():
    # sensor started at (2, 3, 0) facing north (world yaw 90 deg): north is now "ahead"
    origin, yaw0 = (2.0, 3.0, 0.0), math.pi / 2
    np.testing.assert_allclose(f.world_to_t265_position((2, 4, 0.5), origin, yaw0), (0, 0.5, -1), atol=1e-12)
    np.testing.assert_allclose(f.world_to_t265_position((3, 3, 0), origin, yaw0), (1, 0, 0), atol=1e-12)  # east = right
    np.testing.assert_allclose(f.world_to_t265_vector((0, 1, 0), yaw0), (0, 0, -1), atol=1e-12)
    assert f.world_to_t265_yaw(math.pi / 2, yaw0) == pytest.approx(0.0)
    assert f.world_to_t265_yaw(math.pi, yaw0) == pytest.approx(math.pi / 2)  # turned left


@settings(max_examples=200, deadline=None)
@given(p=vec, origin=vec, yaw0=angle, psi=angle)
def test_round_trips(p, origin, yaw0, psi):
    np.testing.assert_allclose(f.t265_to_world_position(f.world_to_t265_position(p, origin, yaw0), origin, yaw0), p, atol=1e-9)
    np.testing.assert_allclose(f.t265_to_world_vector(f.world_to_t265_vector(p, yaw0), yaw0), p, atol=1e-9)
    np.testing.assert_allclose(f.heading_to_t265(f.t265_to_heading(p, psi), psi), p, atol=1e-9)
    assert math.cos(f.t265_to_world_yaw(f.world_to_t265_yaw(psi, yaw0), yaw0) - psi) == pytest.approx(1.0)
    assert -math.pi <= f.wrap_angle(psi) < math.pi
    # rotations keep lengths; altitude is untouched by any yaw
    assert np.linalg.norm(f.world_to_t265_vector(p, yaw0)) == pytest.approx(np.linalg.norm(p), abs=1e-9)
    assert f.world_to_t265_position(p, origin, yaw0)[1] == pytest.approx(p[2] - origin[2])


@settings(max_examples=100, deadline=None)
@given(yaw0=angle, psi=angle)
def test_heading_axes_match_the_world_heading(yaw0, psi):
    # a drone at T265 yaw psi faces world yaw yaw0 + psi: its forward axis in T265 is the world
    # forward vector mapped into T265, and its right axis is forward turned clockwise
    right, forward = f.heading_axes(psi)
    yaw_w = yaw0 + psi
    fwd_world = (math.cos(yaw_w), math.sin(yaw_w), 0.0)
    right_world = (math.sin(yaw_w), -math.cos(yaw_w), 0.0)
    np.testing.assert_allclose(f.world_to_t265_vector(fwd_world, yaw0), forward, atol=1e-9)
    np.testing.assert_allclose(f.world_to_t265_vector(right_world, yaw0), right, atol=1e-9)
    np.testing.assert_allclose(f.t265_to_heading(right, psi), (1, 0, 0), atol=1e-9)
    np.testing.assert_allclose(f.t265_to_heading(forward, psi), (0, 0, -1), atol=1e-9)


def test_heading_frame_example():
    # a drone turned 90 deg left: its right is the start's forward (T265 -z)
    np.testing.assert_allclose(f.heading_to_t265((1, 0, 0), math.pi / 2), (0, 0, -1), atol=1e-12)
    np.testing.assert_allclose(f.t265_to_heading((0, 2, 0), 1.0), (0, 2, 0))  # up stays up


@pytest.mark.parametrize("psi", [0.0, 0.3, -1.2, math.pi / 2, 3.0])
def test_yaw_from_quaternion(psi):
    # rotation about T265 +y (up) by psi, optionally with a small pitch that must not change yaw
    q = (math.cos(psi / 2), 0.0, math.sin(psi / 2), 0.0)
    assert f.wrap_angle(f.t265_yaw_from_quaternion(q) - psi) == pytest.approx(0.0, abs=1e-12)
    tilt = (math.cos(0.1), math.sin(0.1), 0.0, 0.0)  # 0.2 rad about device x (nose up/down)
    w1, x1, y1, z1 = q
    w2, x2, y2, z2 = tilt
    q_tilted = (w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2)  # fmt: skip
    assert f.wrap_angle(f.t265_yaw_from_quaternion(q_tilted) - psi) == pytest.approx(0.0, abs=1e-9)


def test_agrees_with_the_simulator_frames():
    sim_frames = pytest.importorskip("sim.frames")  # needs mujoco; pilot itself never imports sim
    for origin, yaw0, p in [((0, 0, 0), 0.0, (1, 2, 3)), ((1, -2, 0.5), 0.7, (-3, 0.4, 2)), ((0, 0, 0), -2.0, (0, 1, 0))]:
        ref = sim_frames.T265Reference(origin, yaw0)
        np.testing.assert_allclose(f.world_to_t265_position(p, origin, yaw0), ref.position(p), atol=1e-12)
        np.testing.assert_allclose(f.world_to_t265_vector(p, yaw0), ref.vector(p), atol=1e-12)
        # a body at world yaw yaw0 + a reads T265 yaw a through the sim's quaternion conversion
        a = 0.4
        q = ref.quaternion(sim_frames.yaw_quat(yaw0 + a))
        assert f.wrap_angle(f.t265_yaw_from_quaternion(q) - a) == pytest.approx(0.0, abs=1e-9)


# --- attitude: roll, pitch and their rates (independent computation: rotation matrices built by hand) ---


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _quat_of_matrix(r):
    """(w, x, y, z) of a rotation matrix (Shepperd's method, the largest pivot), w >= 0."""
    t = np.trace(r)
    cands = [1 + t, 1 + 2 * r[0, 0] - t, 1 + 2 * r[1, 1] - t, 1 + 2 * r[2, 2] - t]
    k = int(np.argmax(cands))
    if k == 0:
        w = math.sqrt(cands[0]) / 2
        q = (w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w))
    elif k == 1:
        x = math.sqrt(cands[1]) / 2
        q = ((r[2, 1] - r[1, 2]) / (4 * x), x, (r[0, 1] + r[1, 0]) / (4 * x), (r[0, 2] + r[2, 0]) / (4 * x))
    elif k == 2:
        y = math.sqrt(cands[2]) / 2
        q = ((r[0, 2] - r[2, 0]) / (4 * y), (r[0, 1] + r[1, 0]) / (4 * y), y, (r[1, 2] + r[2, 1]) / (4 * y))
    else:
        z = math.sqrt(cands[3]) / 2
        q = ((r[1, 0] - r[0, 1]) / (4 * z), (r[0, 2] + r[2, 0]) / (4 * z), (r[1, 2] + r[2, 1]) / (4 * z), z)
    q = np.array(q)
    return tuple(float(v) for v in (q if q[0] >= 0 else -q))


def _skew_exp(w, dt):
    """Rodrigues: the rotation matrix of angular velocity w (rad/s) held for dt (s)."""
    th = np.linalg.norm(w) * dt
    if th == 0:
        return np.eye(3)
    k = np.asarray(w) / np.linalg.norm(w)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * kx + (1 - math.cos(th)) * kx @ kx


def test_attitude_signs_on_the_t265_axes():
    # nose up: the device's forward axis (-z) points up (+y) -> pitch > 0
    q = _quat_of_matrix(_rx(0.3))
    assert (_rx(0.3) @ np.array([0, 0, -1.0]))[1] > 0
    roll, pitch, _, _ = f.t265_attitude_from_quaternion(q, (0.0, 0.0, 0.0))
    assert pitch == pytest.approx(0.3) and roll == pytest.approx(0.0, abs=1e-12)
    # right side up: the device's right axis (+x) points up -> roll > 0
    q = _quat_of_matrix(_rz(0.2))
    assert (_rz(0.2) @ np.array([1.0, 0, 0]))[1] > 0
    roll, pitch, _, _ = f.t265_attitude_from_quaternion(q, (0.0, 0.0, 0.0))
    assert roll == pytest.approx(0.2) and pitch == pytest.approx(0.0, abs=1e-12)


@settings(max_examples=300, deadline=None)
@given(yaw=st.floats(-3.1, 3.1), pitch=st.floats(-1.3, 1.3), roll=st.floats(-3.1, 3.1),
       w=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3)))
def test_attitude_against_hand_built_rotations(yaw, pitch, roll, w):
    r = _ry(yaw) @ _rx(pitch) @ _rz(roll)  # the documented convention, intrinsic y-x'-z''
    q = _quat_of_matrix(r)
    got_roll, got_pitch, roll_rate, pitch_rate = f.t265_attitude_from_quaternion(q, w)
    assert f.wrap_angle(got_roll - roll) == pytest.approx(0.0, abs=1e-9)
    assert got_pitch == pytest.approx(pitch, abs=1e-9)
    assert f.wrap_angle(f.t265_yaw_from_quaternion(q) - yaw) == pytest.approx(0.0, abs=1e-9)
    # the rates: the angles' central difference while the device turns at w (T265 frame: R' = [w]x R)
    dt = 1e-6
    a = f.t265_attitude_from_quaternion(_quat_of_matrix(_skew_exp(w, -dt) @ r), w)
    b = f.t265_attitude_from_quaternion(_quat_of_matrix(_skew_exp(w, dt) @ r), w)
    assert roll_rate == pytest.approx(f.wrap_angle(b[0] - a[0]) / (2 * dt), abs=2e-4)
    assert pitch_rate == pytest.approx((b[1] - a[1]) / (2 * dt), abs=2e-4)


def test_pose_from_t265_fills_the_attitude_from_the_same_quaternion():
    from pilot.highlevel.pose import pose_from_t265
    from pilot.highlevel.shared import Attitude

    r = _ry(0.7) @ _rx(-0.2) @ _rz(0.15)
    q, w = _quat_of_matrix(r), (0.1, -0.4, 0.25)
    pose = pose_from_t265((1.0, 2.0, 3.0), q, (0.5, 0.0, -0.5), w)
    assert type(pose.attitude) is Attitude
    assert (pose.attitude.roll, pose.attitude.pitch) == (pytest.approx(0.15), pytest.approx(-0.2))
    assert (pose.attitude.roll, pose.attitude.pitch, pose.attitude.roll_rate, pose.attitude.pitch_rate) == \
        f.t265_attitude_from_quaternion(q, w)
    assert pose.yaw == pytest.approx(0.7) and pose.yaw_rate == -0.4  # as before: the y component
