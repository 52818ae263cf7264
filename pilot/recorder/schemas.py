"""The MCAP channels of a cyberpilot recording: topic -> (schema name, JSON schema).

Foxglove's own schemas (foxglove.PoseInFrame, foxglove.CompressedImage, foxglove.RawImage,
foxglove.FrameTransform), embedded whole from pilot.recorder.foxglove_schemas, where one exists,
so Foxglove shows the file as it is; cyberpilot.* JSON schemas otherwise. All messages are JSON
(message encoding "json", schema encoding "jsonschema"). Every message carries `timestamp`
{sec, nsec} equal to its MCAP log time (ns on the recording's clock, see Recorder). Units: m,
m/s, rad, rad/s, us, V; frames: T265 (pilot.highlevel.frames) unless said.

One type per field: Foxglove's schema parser drops a whole topic ("Unsupported type") when a
field's `type` is a list such as ["number", "null"]. A value that is unknown (no barometer, no
GNSS fix, no RC frame in a CRSF link-statistics frame) is therefore left out of the message;
such fields are the ones missing from the schema's `required` list, and readers take an
absent field as unknown (`msg.get(name)`). Recordings made before this rule hold null there
instead, which `msg.get` reads the same way.
"""

from __future__ import annotations

import json

from pilot.midlevel.command_link import Authority
from pilot.rc.crsf_telemetry import DECODED_FIELDS
from pilot.recorder.foxglove_schemas import FOXGLOVE_SCHEMAS

_TIME = {"type": "object", "title": "time", "description": "recording clock (ns since its origin)",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
         "required": ["sec", "nsec"]}  # fmt: skip


def _num(desc: str) -> dict:
    return {"type": "number", "description": desc}


def _vec3(desc: str) -> dict:
    return {"type": "object", "description": desc, "properties": {k: {"type": "number"} for k in ("x", "y", "z")},
            "required": ["x", "y", "z"]}  # fmt: skip


def _obj(title: str, desc: str, props: dict, optional: tuple[str, ...] = ()) -> dict:
    """A cyberpilot message schema: `timestamp` plus props, every one required but `optional`
    (the fields left out when their value is unknown)."""
    unknown = set(optional) - set(props)
    if unknown:
        raise ValueError(f"schema {title}: optional fields {sorted(unknown)} are not among its properties")
    return {"title": title, "description": desc, "type": "object",
            "properties": {"timestamp": _TIME, **props},
            "required": ["timestamp", *(k for k in props if k not in optional)]}  # fmt: skip


_B64 = {"type": "string", "contentEncoding": "base64"}
_NUMBERS = {"type": "array", "items": {"type": "number"}}

POSE_IN_FRAME = FOXGLOVE_SCHEMAS["foxglove.PoseInFrame"]
COMPRESSED_IMAGE = FOXGLOVE_SCHEMAS["foxglove.CompressedImage"]
RAW_IMAGE = FOXGLOVE_SCHEMAS["foxglove.RawImage"]
FRAME_TRANSFORM = FOXGLOVE_SCHEMAS["foxglove.FrameTransform"]

POSE_STATE = _obj("cyberpilot.PoseState", "Pose with rates, T265 frame (x right, y up, z back); orientation "
                  "R = Ry(yaw) Rx(pitch) Rz(roll), intrinsic y-x'-z'' (pilot.highlevel.frames)", {
    "position": _vec3("m"), "velocity": _vec3("m/s"),
    "yaw": _num("rad about +y, + = nose left"), "yaw_rate": _num("rad/s, same sign"),
    "roll": _num("rad about the device's +z (back) axis, + = right side up; absent where the pose has no "
                 "attitude (the sim's truth, recordings made before it was logged)"),
    "pitch": _num("rad about the device's +x (right) axis, + = nose up; absent with roll"),
    "roll_rate": _num("rad/s, d roll / dt; absent with roll"),
    "pitch_rate": _num("rad/s, d pitch / dt; absent with roll")},
    optional=("roll", "pitch", "roll_rate", "pitch_rate"))  # fmt: skip
SETPOINT = _obj("cyberpilot.Setpoint", "Planner output s_hl with feed-forward, T265 frame", {
    "position": _vec3("m"), "yaw": _num("rad"), "velocity": _vec3("m/s feed-forward"),
    "yaw_rate": _num("rad/s feed-forward")})
STICKS = _obj("cyberpilot.Sticks", "Normalized sticks in [-1, 1] (-1 = 988 us, +1 = 2012 us), FC signs", {
    k: _num("normalized") for k in ("roll", "pitch", "throttle", "yaw")})
RC_FRAME = _obj("cyberpilot.RcFrame", "One RC frame on one wire: raw bytes and decoded channels", {
    "wire": {"type": "string", "enum": ["rx", "fc"]},
    "protocol": {"type": "string", "enum": ["sbus", "crsf"]},
    "raw": _B64,
    "channels_us": {**_NUMBERS, "minItems": 16, "maxItems": 16,
                    "description": "channels 1..16 at index 0..15, us; absent for frames that carry no "
                                   "channels (CRSF link statistics)"},
    "ch17": {"type": "boolean"}, "ch18": {"type": "boolean"},
    "frame_lost": {"type": "boolean"}, "failsafe": {"type": "boolean"},
    "authority": {"type": "string", "enum": [a.name.lower() for a in Authority], "description": "who flew this frame"},
    "seq": {"type": "integer", "description": "the receiver frame's number (1, 2, ...): an /rc/fc frame carries the "
                                             "seq of the /rc/rx frame it was made from; absent for CRSF frames "
                                             "that carry no channels"}},
    optional=("channels_us", "seq"))  # fmt: skip
TELEMETRY = _obj("cyberpilot.CrsfTelemetry", "A CRSF frame that is not RC channels, on the telemetry path: "
                 "FC -> receiver (battery, attitude, flight mode, MSP, parameters ...) or receiver -> FC "
                 "(link statistics), decoded where the type is known", {
    "direction": {"type": "string", "enum": ["fc_to_rx", "rx_to_fc"]},
    "type": {"type": "integer", "description": "CRSF frame type (0x14 link statistics, 0x21 flight mode, ...)"},
    "raw": _B64,
    "injected": {"type": "boolean", "description": "the mid-level's own frame (the who-flies flight mode)"},
    "decoded": {"type": "object", "description": "the payload's fields, units in their names "
                                                 "(pilot.rc.crsf_telemetry.decode_telemetry); absent for other types",
                "properties": {k: {"type": t} for k, t in DECODED_FIELDS.items()}, "required": ["kind"]}},
    optional=("decoded",))  # fmt: skip
SWITCH_EVENT = _obj("cyberpilot.SwitchEvent", "A mid-level switch event (engage, takeover, stale command, ...)", {
    "kind": {"type": "string"}, "detail": {"type": "string"}})
AUTHORITY = _obj("cyberpilot.Authority", "Who flies, as the high level sees it", {
    "authority": {"type": "string", "enum": ["", *(a.name.lower() for a in Authority)],
                  "description": "pilot.midlevel.command_link.Authority in lower case; \"\" = not known yet"},
    "engaged": {"type": "boolean", "description": "channel 8 (the engage switch) high; absent while not known"}},
    optional=("engaged",))  # fmt: skip
INERTIAL = _obj("cyberpilot.Inertial", "IMU (and baro), body frame FLU", {
    "gyro": _vec3("rad/s"), "accel": _vec3("m/s^2 specific force"),
    "baro_altitude": _num("m above start; absent without a barometer"),
    "t_sample": _num("s, sensor clock; absent when the sensor gives none")},
    optional=("baro_altitude", "t_sample"))  # fmt: skip
GNSS = _obj("cyberpilot.GnssFix", "GNSS fix, WGS84", {
    "fix": {"type": "boolean"}, "lat_deg": _num("deg north; absent without a fix"),
    "lon_deg": _num("deg east; absent without a fix"), "alt_m": _num("m; absent without a fix")},
    optional=("lat_deg", "lon_deg", "alt_m"))  # fmt: skip
GUARD_EVENT = _obj("cyberpilot.GuardEvent", "A change of who flies in the cyber pilot's fallback ladder "
                   "(policy -> PID -> human), deploy.guard", {
    "from": {"type": "string"}, "to": {"type": "string"}, "reason": {"type": "string"}})
SHADOW = _obj("cyberpilot.ShadowSample", "The policy's would-be sticks beside the sticks actually flown "
              "(shadow mode: the policy has no authority), normalized [-1, 1]", {
    "flying": {"type": "string"},
    "would_be": {**_NUMBERS, "description": "roll, pitch, throttle, yaw; absent when the policy gave no finite output"},
    "actual": _NUMBERS, "diff": {**_NUMBERS, "description": "would_be - actual; absent with would_be"},
    "infer_s": {"type": "number", "description": "s of inference; absent when the policy raised"}},
    optional=("would_be", "diff", "infer_s"))  # fmt: skip
INTERVENTION_EVENT = _obj("cyberpilot.InterventionEvent", "The supervising pilot's channel-8 decisions while a "
                          "policy flies (sim.supervisor): the first hand-over, each takeover and hand-back", {
    "kind": {"type": "string", "enum": ["engage", "takeover", "handback"]},
    "reason": {"type": "string", "description": "the condition noticed (takeover) or the recovery (handback)"},
    "noticed_t": _num("s, recording clock: when the condition was noticed (takeover: the reaction time before)")})

# topic -> (schema name, schema); the recorder registers a channel when it first writes one
TOPICS: dict[str, dict] = {
    "/tf": FRAME_TRANSFORM,  # "world" (z up, x forward) -> "t265", once a second, for Foxglove's 3D panel
    "/rc/rx": RC_FRAME,  # receiver -> mid-level, every frame
    "/rc/fc": RC_FRAME,  # mid-level -> flight controller, every frame
    "/switch/events": SWITCH_EVENT,
    "/crsf/telemetry": TELEMETRY,  # CRSF telemetry in both directions (FC -> receiver, link statistics)
    "/pose": POSE_IN_FRAME,  # estimate (T265), 200 Hz, for Foxglove's 3D panel
    "/pose/state": POSE_STATE,  # the same samples with velocity, yaw rate and attitude (what training reads)
    "/truth/state": POSE_STATE,  # sim only: true pose
    "/setpoint": SETPOINT,
    "/sticks/command": STICKS,  # the control task's output (what it sends to the mid-level)
    "/sticks/human": STICKS,  # the human's sticks as the high level sees them
    "/authority": AUTHORITY,
    "/inertial": INERTIAL,
    "/gnss": GNSS,
    "/camera/fpv": COMPRESSED_IMAGE,  # JPEG (or /camera/fpv/raw without opencv)
    "/camera/fpv/raw": RAW_IMAGE,
    "/guard/events": GUARD_EVENT,  # deploy: every change of rung, with its reason
    "/policy/shadow": SHADOW,  # deploy: shadow mode, each control tick
    "/intervention/events": INTERVENTION_EVENT,  # a supervised policy flight: takeover and hand-back
    "/expert/sticks": STICKS,  # sim only: the privileged expert (PID on the true pose) at every control tick
}


def schema_name(topic: str) -> str:
    return TOPICS[topic]["title"]


def schema_bytes(topic: str) -> bytes:
    return json.dumps(TOPICS[topic], separators=(",", ":")).encode()
