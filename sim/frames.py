"""Frames, in one place: the MuJoCo world, the drone body, and the Intel T265's frame.

World (MuJoCo): z up; x east, y north (ENU). The room of scene.xml is centred on the origin.
Body: FLU, origin at the centre of mass: x forward, y left, z up. Quaternions are (w, x, y, z)
as in MuJoCo; roll, pitch, yaw are ZYX Euler angles of the body in the world, so in FLU
positive roll = right side down, positive pitch = nose DOWN, positive yaw = nose left (CCW
seen from above).

T265 (librealsense pose frame, the paper's convention): y up (altitude), x lateral (+x to the
right of the initial heading), z longitudinal (+z BACKWARD, opposite the initial heading). The
origin is where the sensor started (position and heading at reset; roll and pitch are taken
from gravity, so the reference is gravity-aligned). The device's own axes follow the same
rule (x right, y up, z back of the lens), so a drone sitting as it started reads identity.

    world_to_t265: T265 x = -(body-left at start),  y = world z,  z = -(heading at start)

`world_to_t265_position` and `world_to_t265_quaternion` are the one conversion; everything
else (sensors, envs, tests) calls them.
"""

from __future__ import annotations

import math

import numpy as np

# Rows: T265 axes (x right, y up, z back) expressed in FLU / heading-aligned world axes.
C_T265_FROM_FLU = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])


def quat_from_matrix(r: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix -> unit quaternion (w, x, y, z), w >= 0."""
    q = np.empty(4)
    import mujoco  # local: frames stays importable without MuJoCo for the pure parts

    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r, dtype=np.float64).ravel())
    if q[0] < 0:
        q = -q
    return tuple(float(v) for v in q)


Q_T265_FROM_FLU = quat_from_matrix(C_T265_FROM_FLU)  # (0.5, -0.5, 0.5, 0.5)


def quat_mul(a, b) -> tuple[float, float, float, float]:
    """Hamilton product a * b of (w, x, y, z) quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conj(q) -> tuple[float, float, float, float]:
    return (q[0], -q[1], -q[2], -q[3])


def euler_from_quat(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """(w, x, y, z) -> ZYX Euler (roll, pitch, yaw), rad."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(1.0 if s > 1.0 else (-1.0 if s < -1.0 else s))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0))


class T265Reference:
    """The T265's reference frame: anchored at the sensor's world position and heading at start.

    origin_world: m, where the sensor was at start; yaw0: rad, its heading then.
    """

    def __init__(self, origin_world=(0.0, 0.0, 0.0), yaw0: float = 0.0):
        self.origin = tuple(float(v) for v in origin_world)
        self.yaw0 = float(yaw0)
        c, s = math.cos(yaw0), math.sin(yaw0)
        # world -> heading-aligned world (rotate by -yaw0 about z), then FLU axes -> T265 axes
        rz_inv = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        self.rotation = C_T265_FROM_FLU @ rz_inv  # maps world vectors to T265 vectors
        self._q_ref = quat_mul(Q_T265_FROM_FLU, quat_conj(yaw_quat(yaw0)))

    def position(self, p_world) -> np.ndarray:
        """World position (m) -> T265 position (m)."""
        return self.rotation @ (np.asarray(p_world, dtype=np.float64) - self.origin)

    def vector(self, v_world) -> np.ndarray:
        """World free vector (velocity m/s, angular velocity rad/s) -> T265 frame."""
        return self.rotation @ np.asarray(v_world, dtype=np.float64)

    def quaternion(self, q_world_body) -> tuple[float, float, float, float]:
        """Body (FLU) orientation in the world -> T265 device orientation in the T265 frame."""
        # R_dev = R_ref * R_wb * C^T, with R_ref = C * Rz(-yaw0)
        q = quat_mul(quat_mul(self._q_ref, tuple(q_world_body)), quat_conj(Q_T265_FROM_FLU))
        return q if q[0] >= 0 else tuple(-v for v in q)

    def position_to_world(self, p_t265) -> np.ndarray:
        """Inverse of position(): T265 position (m) -> world position (m)."""
        return self.rotation.T @ np.asarray(p_t265, dtype=np.float64) + self.origin

    def vector_to_world(self, v_t265) -> np.ndarray:
        return self.rotation.T @ np.asarray(v_t265, dtype=np.float64)


def world_to_t265_position(p_world, origin_world=(0.0, 0.0, 0.0), yaw0: float = 0.0) -> np.ndarray:
    """World position -> T265 position (origin and heading of the sensor at start)."""
    return T265Reference(origin_world, yaw0).position(p_world)


def world_to_t265_quaternion(q_world_body, yaw0: float = 0.0) -> tuple[float, float, float, float]:
    """Body orientation in the world -> T265 device orientation in the T265 frame."""
    return T265Reference((0.0, 0.0, 0.0), yaw0).quaternion(q_world_body)
