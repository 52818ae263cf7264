"""Frame conventions of the high level, in one place. Pure numpy, no simulator.

T265 frame (the paper's, librealsense's pose frame): the frame every high-level interface
uses (Pose, Setpoint, the planner, the controller).
    x: lateral, + to the RIGHT of the initial heading
    y: altitude, + UP (gravity-aligned)
    z: longitudinal, + BACKWARD (opposite the initial heading; forward is -z)
    origin: where the sensor started. yaw psi: rotation about +y, + = nose LEFT (counter-
    clockwise seen from above), 0 = the initial heading. Orientation of the device (its own
    axes x right, y up, z back) as Euler angles: R = Ry(yaw) Rx(pitch) Rz(roll), intrinsic
    y-x'-z'' (t265_attitude_from_quaternion; pitch + = nose up, roll + = right side up). Example: 1 m up is y = +1; 1 m
    ahead of the start is z = -1; 1 m to the right is x = +1.

World frame (the simulator's, MuJoCo; same as sim/frames.py): ENU, z up.
    x: east, y: north, z: up; yaw: about +z, + = counter-clockwise seen from above.
    The T265 started at `origin_world` facing world yaw `yaw0` (0 = facing +x east).

Heading frame: the T265 axes turned about y by the drone's current yaw psi: x right of the
current heading, y up, z back of it. The controller works in it, because roll moves the drone
along its own right axis and pitch along its own forward axis, whatever the yaw.

Mapping at yaw0 = 0: T265 (x, y, z) = (-world y, world z, -world x), i.e. world forward (+x)
is T265 -z, world left (+y) is T265 -x, world up (+z) is T265 +y.
"""

from __future__ import annotations

import math

import numpy as np

# Rows: T265 axes (x right, y up, z back) in forward-left-up axes (x fwd, y left, z up).
T265_FROM_FLU = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])


def wrap_angle(a: float) -> float:
    """Angle (rad) wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def t265_rotation_from_world(yaw0: float = 0.0) -> np.ndarray:
    """3x3 R with v_t265 = R @ v_world, for a T265 that started facing world yaw yaw0 (rad)."""
    return T265_FROM_FLU @ _rz(yaw0).T


def world_to_t265_position(p_world, origin_world=(0.0, 0.0, 0.0), yaw0: float = 0.0) -> np.ndarray:
    """World position (m) -> T265 position (m)."""
    d = np.asarray(p_world, dtype=np.float64) - np.asarray(origin_world, dtype=np.float64)
    return t265_rotation_from_world(yaw0) @ d


def t265_to_world_position(p_t265, origin_world=(0.0, 0.0, 0.0), yaw0: float = 0.0) -> np.ndarray:
    """T265 position (m) -> world position (m)."""
    return t265_rotation_from_world(yaw0).T @ np.asarray(p_t265, dtype=np.float64) + np.asarray(origin_world)


def world_to_t265_vector(v_world, yaw0: float = 0.0) -> np.ndarray:
    """World free vector (velocity m/s, acceleration m/s^2) -> T265 frame."""
    return t265_rotation_from_world(yaw0) @ np.asarray(v_world, dtype=np.float64)


def t265_to_world_vector(v_t265, yaw0: float = 0.0) -> np.ndarray:
    """T265 free vector -> world frame."""
    return t265_rotation_from_world(yaw0).T @ np.asarray(v_t265, dtype=np.float64)


def world_to_t265_yaw(yaw_world: float, yaw0: float = 0.0) -> float:
    """World yaw (rad, CCW about +z) -> T265 yaw (rad, CCW about +y, 0 at start), wrapped."""
    return wrap_angle(yaw_world - yaw0)


def t265_to_world_yaw(psi: float, yaw0: float = 0.0) -> float:
    """T265 yaw (rad) -> world yaw (rad), wrapped."""
    return wrap_angle(psi + yaw0)


def t265_yaw_from_quaternion(q) -> float:
    """Yaw psi (rad) of a T265 orientation quaternion (w, x, y, z) in the T265 frame: the
    heading of the device's forward axis (-z) projected on the horizontal plane."""
    w, x, y, z = q
    if not (type(w) is float and type(x) is float and type(y) is float and type(z) is float):
        w, x, y, z = map(float, q)  # (a float stays itself: the common case skips the calls)
    # third column of the rotation matrix = device +z in the T265 frame; forward = -that
    fx = -(2.0 * (x * z + w * y))
    fz = -(1.0 - 2.0 * (x * x + y * y))
    return math.atan2(-fx, -fz)


def t265_attitude_from_quaternion(q, angular_velocity) -> tuple[float, float, float, float]:
    """(roll, pitch, roll_rate, pitch_rate) of a T265 orientation quaternion q (w, x, y, z; the
    device in the T265 frame) and its angular velocity (rad/s, T265 frame).

    Convention: R = Ry(yaw) Rx(pitch) Rz(roll), intrinsic y-x'-z'' (yaw about up, as
    t265_yaw_from_quaternion gives it; pitch about the device's right axis, + = nose up; roll
    about its back axis, + = right side up), rad. The rates are the Euler angles' time
    derivatives (rad/s): with w_h the angular velocity in the heading frame (turned by -yaw
    about up), w_h = (pitch', yaw' - roll' sin(pitch), roll' cos(pitch)). Singular at pitch
    +-90 deg (roll_rate divides by cos(pitch)), which a flying multirotor never reaches."""
    w, x, y, z = q
    wx, wy, wz = angular_velocity
    if not (type(w) is float and type(x) is float and type(y) is float and type(z) is float):
        w, x, y, z = map(float, q)
    # rotation-matrix entries (device axes -> T265 frame) the angles are read from
    r02 = 2.0 * (x * z + w * y)
    r22 = 1.0 - 2.0 * (x * x + y * y)
    r12 = 2.0 * (y * z - w * x)  # = -sin(pitch)
    r10 = 2.0 * (x * y + w * z)  # = cos(pitch) sin(roll)
    r11 = 1.0 - 2.0 * (x * x + z * z)  # = cos(pitch) cos(roll)
    s = -r12
    pitch = math.asin(1.0 if s > 1.0 else (-1.0 if s < -1.0 else s))
    roll = math.atan2(r10, r11)
    # the angular velocity in the heading frame: (cos, sin) of yaw from the same column, whose
    # length is cos(pitch) (the pose task runs this at 200 Hz: plain float arithmetic)
    n = math.sqrt(r02 * r02 + r22 * r22)
    if n == 0.0:  # pitch +-90 deg: yaw and roll are one axis, their rates undefined
        return roll, pitch, 0.0, 0.0
    c, sn = r22 / n, r02 / n
    return roll, pitch, (sn * wx + c * wz) / n, c * wx - sn * wz


def heading_axes(psi: float) -> tuple[np.ndarray, np.ndarray]:
    """(right, forward) unit vectors (T265 frame, horizontal) of a drone at yaw psi (rad)."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([c, 0.0, -s]), np.array([-s, 0.0, -c])


def t265_to_heading(v_t265, psi: float) -> np.ndarray:
    """T265 vector -> heading frame at yaw psi: (right, up, back) components."""
    v = np.asarray(v_t265, dtype=np.float64)
    c, s = math.cos(psi), math.sin(psi)
    return np.array([c * v[0] - s * v[2], v[1], s * v[0] + c * v[2]])


def heading_to_t265(v_heading, psi: float) -> np.ndarray:
    """Heading-frame vector (right, up, back) at yaw psi -> T265 frame."""
    v = np.asarray(v_heading, dtype=np.float64)
    c, s = math.cos(psi), math.sin(psi)
    return np.array([c * v[0] + s * v[2], v[1], -s * v[0] + c * v[2]])
