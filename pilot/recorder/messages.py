"""Pure encoders: the stack's records -> the JSON messages of pilot.recorder.schemas.

Each function returns the message as a dict (JSON-ready: bytes become base64). A value that is
not known (NaN, None) is left out of the message, never written as null: Foxglove refuses
schemas whose fields may be null (see pilot.recorder.schemas). `t_ns` is the message's time
(ns, the recording's clock); it is repeated inside as `timestamp` {sec, nsec} because
Foxglove's schemas carry it there.
"""

from __future__ import annotations

import base64
import math
from typing import Any

import numpy as np

from pilot.highlevel.shared import GnssFix, Inertial, Pose, Setpoint, Sticks


def stamp(t_ns: int) -> dict:
    if t_ns < 0:
        raise ValueError(f"message time {t_ns} ns is negative; the recording clock starts at 0 or later")
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def seconds_to_ns(t: float) -> int:
    """s -> ns, rounded (sim times like 0.005 are not exact in binary)."""
    return int(round(t * 1e9))


def _unknown(v) -> bool:
    """None, NaN or an infinity, or a list holding one (a policy output that came out NaN)."""
    if isinstance(v, (list, tuple)):
        return any(_unknown(x) for x in v)
    return v is None or (isinstance(v, float) and not math.isfinite(v))


def _known(**fields) -> dict:
    """The fields whose value is known (see _unknown)."""
    return {k: v for k, v in fields.items() if not _unknown(v)}


def known_fields(message: dict) -> dict:
    """A prepared message without its top-level fields whose value is unknown (see _unknown),
    so that what a caller could not measure is left out instead of breaking the JSON."""
    return _known(**message) if any(_unknown(v) for v in message.values()) else message


def _v(v) -> dict:
    return {"x": v[0], "y": v[1], "z": v[2]}


def orientation(pose: Pose) -> dict:
    """The device's orientation in the T265 frame as a quaternion {x, y, z, w}: the full one
    q = qy(yaw) qx(pitch) qz(roll) (pilot.highlevel.frames' convention) where the pose has its
    attitude, the yaw alone (about +y, up) where it has none."""
    h = 0.5 * pose.yaw
    cy, sy = math.cos(h), math.sin(h)
    a = pose.attitude
    if a is None:
        return {"x": 0.0, "y": sy, "z": 0.0, "w": cy}
    cp, sp = math.cos(0.5 * a.pitch), math.sin(0.5 * a.pitch)
    cr, sr = math.cos(0.5 * a.roll), math.sin(0.5 * a.roll)
    # qy * qx = (cy cp, cy sp, sy cp, -sy sp) as (w, x, y, z); then * qz(roll)
    w, x, y, z = cy * cp, cy * sp, sy * cp, -sy * sp
    return {"x": x * cr + y * sr, "y": y * cr - x * sr, "z": z * cr + w * sr, "w": w * cr - z * sr}


def pose_in_frame(t_ns: int, pose: Pose, frame_id: str = "t265") -> dict:
    """foxglove.PoseInFrame: position and orientation (see `orientation`) in the T265 frame."""
    return {"timestamp": stamp(t_ns), "frame_id": frame_id,
            "pose": {"position": _v(pose.position), "orientation": orientation(pose)}}


# world (x forward, y left, z up: what Foxglove's 3D panel expects) <- T265 (x right, y up,
# z back): T265 x -> world -y, y -> z, z -> -x
T265_IN_WORLD = {"x": 0.5, "y": -0.5, "z": -0.5, "w": 0.5}


def world_to_t265(t_ns: int) -> dict:
    """foxglove.FrameTransform placing the T265 frame in a z-up "world" frame."""
    return {"timestamp": stamp(t_ns), "parent_frame_id": "world", "child_frame_id": "t265",
            "translation": {"x": 0.0, "y": 0.0, "z": 0.0}, "rotation": dict(T265_IN_WORLD)}


def pose_state(t_ns: int, pose: Pose) -> dict:
    """cyberpilot.PoseState; roll, pitch and their rates only where the pose has its attitude."""
    msg = {"timestamp": stamp(t_ns), "position": _v(pose.position), "velocity": _v(pose.velocity),
           "yaw": pose.yaw, "yaw_rate": pose.yaw_rate}  # fmt: skip
    a = pose.attitude
    if a is not None:
        msg["roll"], msg["pitch"], msg["roll_rate"], msg["pitch_rate"] = a.roll, a.pitch, a.roll_rate, a.pitch_rate
    return msg


def setpoint(t_ns: int, sp: Setpoint) -> dict:
    return {"timestamp": stamp(t_ns), "position": _v(sp.position), "yaw": sp.yaw,
            "velocity": _v(sp.velocity), "yaw_rate": sp.yaw_rate}  # fmt: skip


def sticks(t_ns: int, s: Sticks) -> dict:
    return {"timestamp": stamp(t_ns), "roll": s.roll, "pitch": s.pitch, "throttle": s.throttle, "yaw": s.yaw}


def rc_frame(t_ns: int, wire: str, protocol: str, raw: bytes, frame, authority: str, seq: int | None = None) -> dict:
    """frame: a pilot.rc.frame.RcFrame, or None for non-RC frames (CRSF link statistics: no
    `channels_us`, flags False). seq: the receiver frame's number (None: left out)."""
    msg = {"timestamp": stamp(t_ns), "wire": wire, "protocol": protocol,
           "raw": base64.b64encode(raw).decode("ascii")}  # fmt: skip
    if frame is not None:
        msg["channels_us"] = list(frame.channels_us)
    msg.update({"ch17": bool(frame and frame.ch17), "ch18": bool(frame and frame.ch18),
                "frame_lost": bool(frame and frame.frame_lost), "failsafe": bool(frame and frame.failsafe),
                "authority": authority})  # fmt: skip
    if seq is not None:
        msg["seq"] = int(seq)
    return msg


def crsf_telemetry(t_ns: int, direction: str, raw: bytes, injected: bool, decoded: dict | None) -> dict:
    msg = {"timestamp": stamp(t_ns), "direction": direction, "type": raw[2],
           "raw": base64.b64encode(raw).decode("ascii"), "injected": bool(injected)}  # fmt: skip
    if decoded is not None:
        msg["decoded"] = decoded
    return msg


def switch_event(t_ns: int, kind: str, detail: str) -> dict:
    return {"timestamp": stamp(t_ns), "kind": kind, "detail": detail}


def authority(t_ns: int, name: str, engaged: bool | None) -> dict:
    """name: "human", "cyber", or "" while not known; engaged: None (left out) while not known."""
    return {"timestamp": stamp(t_ns), "authority": name, **_known(engaged=engaged)}


def inertial(t_ns: int, i: Inertial) -> dict:
    return {"timestamp": stamp(t_ns), "gyro": _v(i.gyro), "accel": _v(i.accel),
            **_known(baro_altitude=i.baro_altitude, t_sample=i.t_sample)}  # fmt: skip


def gnss(t_ns: int, g: GnssFix) -> dict:
    return {"timestamp": stamp(t_ns), "fix": bool(g.fix), **_known(lat_deg=g.lat_deg, lon_deg=g.lon_deg, alt_m=g.alt_m)}


def compressed_image(t_ns: int, data: bytes, fmt: str = "jpeg", frame_id: str = "fpv") -> dict:
    return {"timestamp": stamp(t_ns), "frame_id": frame_id, "data": base64.b64encode(data).decode("ascii"),
            "format": fmt}


def raw_image(t_ns: int, image: np.ndarray, frame_id: str = "fpv") -> dict:
    """image: H x W x 3 uint8 RGB."""
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must be H x W x 3 uint8 RGB, got {image.dtype} {image.shape}")
    h, w, _ = image.shape
    return {"timestamp": stamp(t_ns), "frame_id": frame_id, "width": w, "height": h, "encoding": "rgb8",
            "step": 3 * w, "data": base64.b64encode(np.ascontiguousarray(image).tobytes()).decode("ascii")}


def decode_image(msg: dict[str, Any]) -> np.ndarray:
    """A foxglove.CompressedImage (JPEG/PNG, needs opencv) or foxglove.RawImage (rgb8) message
    -> H x W x 3 uint8 RGB."""
    data = base64.b64decode(msg["data"])
    if "format" in msg:
        try:
            import cv2
        except ImportError:
            raise RuntimeError("decoding a compressed image needs opencv (pip install opencv-python-headless)") from None
        bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"image data ({len(data)} bytes, format {msg['format']!r}) does not decode")
        return bgr[:, :, ::-1].copy()
    if msg.get("encoding") != "rgb8":
        raise ValueError(f"raw image encoding {msg.get('encoding')!r} is not supported (rgb8 only)")
    h, w = int(msg["height"]), int(msg["width"])
    if len(data) != h * w * 3:
        raise ValueError(f"raw image holds {len(data)} bytes, {h}x{w} rgb8 needs {h * w * 3}")
    return np.frombuffer(data, np.uint8).reshape(h, w, 3).copy()
