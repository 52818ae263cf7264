"""The flight log of a simulated flight: what the paper's experiment measures.

`FlightLog` holds a flight sampled at the control rate (truth and estimate, setpoints,
sticks at the FC, authority, voltage, tilt) and summarizes the tracking error per paper axis
(`PAPER_AXES`); `FlightLogTask` samples it from a running sim.stack.SimStack.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pilot.highlevel.shared import Setpoint, Sticks
from pilot.midlevel.command_link import Authority
from sim.frames import euler_from_quat

PAPER_AXES = ("x", "y", "z", "yaw")  # x horizontal (lateral), y altitude, z longitudinal, yaw


@dataclass
class FlightLog:
    """A flight sampled at the control rate. Positions m and yaw rad in the T265 frame;
    sticks normalized (roll, pitch, throttle, yaw) as the FC decoded them; voltage V."""

    t: np.ndarray
    truth_position: np.ndarray
    estimate_position: np.ndarray
    truth_yaw: np.ndarray
    estimate_yaw: np.ndarray
    setpoint_position: np.ndarray
    setpoint_yaw: np.ndarray
    sticks_fc: np.ndarray
    authority: np.ndarray
    voltage: np.ndarray
    tilt_deg: np.ndarray
    crashed: bool
    crash_t: float | None
    events: list = field(default_factory=list)
    mission_done: bool = False

    def engaged_mask(self) -> np.ndarray:
        return self.authority == int(Authority.CYBER)

    def errors(self, kind: str = "truth") -> np.ndarray:
        """(N, 4) errors position - setpoint (m) and yaw (rad), paper axes."""
        if kind not in ("truth", "estimate"):
            raise ValueError(f"kind must be 'truth' or 'estimate', got {kind!r}")
        pos = self.truth_position if kind == "truth" else self.estimate_position
        yaw = self.truth_yaw if kind == "truth" else self.estimate_yaw
        e = np.empty((len(self.t), 4))
        e[:, :3] = pos - self.setpoint_position
        e[:, 3] = np.arctan2(np.sin(yaw - self.setpoint_yaw), np.cos(yaw - self.setpoint_yaw))
        return e

    def summary(self, mask: np.ndarray | None = None, skip_s: float = 0.0) -> dict:
        """Per-axis std and RMSE of the error over `mask` (default: while the cyber pilot had
        authority, after `skip_s` of it): std against the estimate (the paper's measure,
        what the T265 saw) and against the truth; RMSE against the truth. cm and deg."""
        if mask is None:
            mask = self.engaged_mask()
        if skip_s > 0 and mask.any():
            mask = mask & (self.t >= self.t[np.argmax(mask)] + skip_s)
        out: dict = {"samples": int(mask.sum()), "duration_s": float(mask.sum() * self._dt()),
                     "crashed": self.crashed, "crash_t": self.crash_t, "mission_done": self.mission_done}
        scale = np.array([100.0, 100.0, 100.0, 180.0 / math.pi])
        units = ("cm", "cm", "cm", "deg")
        for kind in ("estimate", "truth"):
            e = self.errors(kind)[mask] * scale if mask.any() else np.full((0, 4), np.nan)
            for i, ax in enumerate(PAPER_AXES):
                col = e[:, i]
                out[f"std_{ax}_{kind}_{units[i]}"] = float(np.std(col)) if len(col) else math.nan
                if kind == "truth":
                    out[f"rmse_{ax}_{units[i]}"] = float(np.sqrt(np.mean(col**2))) if len(col) else math.nan
                    out[f"max_abs_{ax}_{units[i]}"] = float(np.max(np.abs(col))) if len(col) else math.nan
        if mask.any():
            d = (self.truth_position - self.setpoint_position)[mask]
            out["rmse_3d_cm"] = float(100.0 * np.sqrt(np.mean(np.sum(d**2, axis=1))))
            out["max_error_3d_cm"] = float(100.0 * np.max(np.linalg.norm(d, axis=1)))
        return out

    def _dt(self) -> float:
        return float(np.median(np.diff(self.t))) if len(self.t) > 1 else 0.0

    def to_npz(self, path) -> None:
        np.savez_compressed(path, **{k: getattr(self, k) for k in ("t", "truth_position", "estimate_position",
                            "truth_yaw", "estimate_yaw", "setpoint_position", "setpoint_yaw", "sticks_fc",
                            "authority", "voltage", "tilt_deg")})  # fmt: skip


class FlightLogTask:
    """At the control rate: one FlightLog row from the stack (sim.stack.SimStack: its truth
    pose, shared state, control task, flight controller and authority), and the crash time
    (tilt above, or height below, the stack config's limits after t = 0.5 s)."""

    name = "flight_log"

    def __init__(self, stack: "SimStack", rate_hz: float):  # noqa: F821 - sim.stack.SimStack; importing it would be a cycle
        self.stack, self.rate_hz = stack, rate_hz
        self.rows: list[tuple] = []
        self.crash_t: float | None = None
        self._data = self._qpos = None  # the MjData whose qpos[0:7] view is kept

    def step(self, now: float) -> None:
        st = self.stack
        truth = st.truth_pose()
        pose_s = st.state.read("pose")
        est = pose_s.value if pose_s is not None else truth
        sp_s = st.state.read("setpoint")
        # the setpoint as the control task flies it: the planner's sample carried to now
        sp = st.control.flown_setpoint(sp_s, now) if sp_s is not None else Setpoint.hold(truth)
        f = st.sim.fc.last_frame
        if f is not None:
            sticks = Sticks.from_channels_us(f.channels_us, st.sim.config.flight_controller.channel_map)
            stick_row = (sticks.roll, sticks.pitch, sticks.throttle, sticks.yaw)
        else:
            stick_row = (math.nan,) * 4
        d = st.sim.physics.data
        if d is not self._data:  # a view into MjData's qpos follows every step (one made per MjData)
            self._data, self._qpos = d, d.qpos[0:7]
        _, _, z, qw, qx, qy, qz = self._qpos.tolist()
        roll, pitch, _ = euler_from_quat(qw, qx, qy, qz)
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(roll) * math.cos(pitch)))))
        self.rows.append((now, *truth.position, *est.position, truth.yaw, est.yaw, *sp.position, sp.yaw,
                          *stick_row, int(st.authority_source()), st.sim.battery.voltage, tilt))
        cfg = st.config
        if self.crash_t is None and (tilt > cfg.crash_tilt_deg or (now > 0.5 and z < cfg.crash_height_m)):
            self.crash_t = now

    def flight_log(self, events: list, mission_done: bool) -> FlightLog:
        a = np.array(self.rows, dtype=np.float64).reshape(-1, 20)
        return FlightLog(
            t=a[:, 0], truth_position=a[:, 1:4], estimate_position=a[:, 4:7], truth_yaw=a[:, 7],
            estimate_yaw=a[:, 8], setpoint_position=a[:, 9:12], setpoint_yaw=a[:, 12], sticks_fc=a[:, 13:17],
            authority=a[:, 17].astype(np.int64), voltage=a[:, 18], tilt_deg=a[:, 19],
            crashed=self.crash_t is not None, crash_t=self.crash_t, events=events, mission_done=mission_done,
        )  # fmt: skip
