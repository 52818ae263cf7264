"""Small hand-made recordings for the recorder and converter tests (no sim)."""

from __future__ import annotations

import math

from pilot.midlevel.command_link import Authority
from pilot.midlevel.relay import FrameRecord, TelemetryRecord
from pilot.rc import crsf_telemetry as ct
from pilot.midlevel.switch import EventKind, SwitchEvent
from pilot.rc import sbus
from pilot.rc.frame import RcFrame
from pilot.recorder import Recorder
from pilot.highlevel.shared import Attitude, Pose, Setpoint, Sticks


def rc_record(t: float, sticks: Sticks, wire: str = "rx", armed: bool = True, cyber: bool = False,
              seq: int | None = None) -> FrameRecord:
    ch = list(sticks.to_channels_us())
    ch[4] = 2012.0 if armed else 988.0
    ch[7] = 2012.0 if cyber else 988.0
    frame = RcFrame(tuple(ch))
    raw = sbus.encode_frame(frame)
    return FrameRecord(t, wire, "sbus", raw, sbus.decode_frame(raw), Authority.CYBER if cyber else Authority.HUMAN, seq)


def sticks_at(t: float) -> Sticks:
    return Sticks(roll=0.3 * math.sin(2 * t), pitch=0.2 * math.cos(3 * t), throttle=-0.2 + 0.1 * math.sin(t),
                  yaw=0.1 * math.sin(5 * t))


def write_flight(path, duration_s: float = 3.0, *, gap: tuple[float, float] | None = None, armed_until: float | None = None,
                 duplicate_every: int = 0, swap_every: int = 0, skip_topics: tuple[str, ...] = (),
                 engage: tuple[float, float] | None = None, close: bool = True, attitude: bool = False,
                 **rec_kw) -> Recorder:
    """A flight: pose 200 Hz, RC frames 7 ms (rx + fc), setpoint 20 Hz. gap: (t0, t1) with no
    samples at all (a clock jump); armed_until: disarm there; duplicate_every: every n-th
    pose sample written twice; swap_every: every n-th pair of pose samples written out of
    order; engage: (t_on, t_off) the cyber pilot flies (fc frames CYBER, takeover at t_off);
    attitude: the poses carry roll = 0.02 t, pitch = 0.01 - 0.03 t (rad) and those rates (rad/s),
    as the recorder logs them since it logs the attitude (False: a recording made before)."""
    rec = Recorder(path, {"mission": "hover", "task": "fly the hover mission", "controller": "pid"}, **rec_kw)
    todo = []  # (t, order, action): written in time order, as a live recorder gets them
    for k in range(int(duration_s / 0.005) + 1):
        t = k * 0.005
        if gap and gap[0] < t < gap[1]:
            continue
        if "/pose/state" not in skip_topics:
            pose = Pose((0.1 * t, 1.0 + 0.01 * t, -0.05 * t), (0.1, 0.01, -0.05), yaw=3.0 + 0.5 * t, yaw_rate=0.5,
                        attitude=Attitude(0.02 * t, 0.01 - 0.03 * t, 0.02, -0.03) if attitude else None)
            if swap_every and k % swap_every == 1:
                nxt = Pose((0.1 * (t + 0.005), 1.0, 0.0))
                todo.append((t, 0, lambda t=t, p=nxt: rec.log_pose(t + 0.005, p)))  # the next sample first
            todo.append((t, 1, lambda t=t, p=pose: rec.log_pose(t, p)))
            if duplicate_every and k % duplicate_every == 0:
                todo.append((t, 2, lambda t=t, p=pose: rec.log_pose(t, p)))
        if k % 10 == 0 and "/setpoint" not in skip_topics:
            todo.append((t, 3, lambda t=t: rec.log_variable("setpoint", t, Setpoint((0.0, 1.0, 0.0), 0.0))))
    k = 0
    while k * 0.007 <= duration_s:
        t = k * 0.007
        k += 1
        if gap and gap[0] < t < gap[1]:
            continue
        armed = armed_until is None or t < armed_until
        cyber = bool(engage and engage[0] <= t < engage[1])
        s = sticks_at(t)
        fc = Sticks(roll=-0.5, pitch=0.5, throttle=0.1, yaw=0.0) if cyber else s
        todo.append((t, 4, lambda t=t, s=s, a=armed: rec.relay_hook(rc_record(t, s, "rx", a))))
        todo.append((t, 5, lambda t=t, s=fc, a=armed, c=cyber: rec.relay_hook(rc_record(t, s, "fc", a, cyber=c))))
        if engage and abs(t - engage[1]) < 0.0035:
            todo.append((t, 6, lambda t=t: rec.relay_hook(SwitchEvent(t, EventKind.TAKEOVER, "channel 8 low"))))
    for _, _, action in sorted(todo, key=lambda x: (x[0], x[1])):
        action()
    if close:
        rec.close()
    return rec


def write_every_topic(path, duration_s: float = 1.0, **rec_kw) -> set[str]:
    """A recording with a message on every topic the recorder knows (pilot.recorder.schemas.TOPICS),
    unknown values included (no barometer, no GNSS fix, a CRSF link-statistics frame, engaged
    not known yet, a policy output that came out NaN): the shared variables through the
    recorder's task at 200 Hz, RC frames and switch events through the relay hook, the deploy
    topics and raw images as prepared messages. Returns the topics written."""
    import numpy as np

    from pilot.highlevel.shared import GnssFix, Inertial, high_level_state
    from pilot.recorder import messages as m

    rng = np.random.default_rng(3)
    state = high_level_state()
    with Recorder(path, {"mission": "hover", "task": "every topic"}, **rec_kw) as rec:
        task = rec.task(state)
        for k in range(int(duration_s * 200) + 1):
            t = k / 200
            truth = Pose((0.1 * t, 1.0, -0.05 * t), (0.1, 0.0, -0.05), yaw=0.2 * t, yaw_rate=0.2)  # no attitude
            pose = Pose(truth.position, truth.velocity, truth.yaw, truth.yaw_rate, Attitude(0.01 * t, -0.02, 0.01, 0.0))
            state.write_many({"pose": pose, "truth": truth, "inertial": Inertial(
                (0.0, 0.01, 0.0), (0.0, 0.0, 9.81), *((1.0 + t, t) if k % 2 else ()))}, t)  # fmt: skip
            if k % 2 == 0:
                s = sticks_at(t)
                state.write_many({"sticks": s, "human_sticks": s}, t)
            if k == 0:
                state.write("authority", int(Authority.HUMAN), t)  # engaged not known yet
            if k in (40, 120):
                state.write("engaged", k == 40, t)
            if k % 10 == 0:
                state.write("setpoint", Setpoint((0.0, 1.0, 0.0), 0.0), t)
            if k % 11 == 0:
                state.write("gnss", GnssFix(True, 48.1, 11.5, 520.0) if k % 22 else GnssFix(False), t)
            if k % 7 == 0:
                img = rng.integers(0, 255, (24, 32, 3), dtype=np.uint8)
                state.write("image", img, t)
                rec.write("/camera/fpv/raw", t, m.raw_image(m.seconds_to_ns(t), img))
            if k % 2 == 1:
                rec.relay_hook(rc_record(t, sticks_at(t), "rx", seq=k))
                rec.relay_hook(rc_record(t, sticks_at(t), "fc", cyber=40 <= k < 120, seq=k))
            if k % 50 == 25:  # a CRSF link-statistics frame: no channels
                rec.relay_hook(FrameRecord(t, "rx", "crsf", bytes([0xC8, 12, 0x14]) + bytes(11), None, Authority.HUMAN))
                ls = ct.encode_link_statistics(-60, -62, 98, 9)
                rec.relay_hook(TelemetryRecord(t, "rx_to_fc", ls, False, ct.decode_telemetry(ls)))
            if k % 50 == 30:  # FC telemetry towards the transmitter: a battery frame, an MSP reply, our flight mode
                bat = ct.encode_battery(15.1, 4.2, 120, 77)
                rec.relay_hook(TelemetryRecord(t, "fc_to_rx", bat, False, ct.decode_telemetry(bat)))
                msp = ct.encode_packet(ct.TYPE_MSP_RESP, bytes((0xEA, 0xC8)) + bytes(8))
                rec.relay_hook(TelemetryRecord(t, "fc_to_rx", msp, False, None))
                fm = ct.encode_flight_mode("CYBER PID")
                rec.relay_hook(TelemetryRecord(t, "fc_to_rx", fm, True, ct.decode_telemetry(fm)))
            if k in (40, 120):
                rec.relay_hook(SwitchEvent(t, EventKind.ENGAGE if k == 40 else EventKind.TAKEOVER, "channel 8"))
                rec.write("/guard/events", t, {"from": "human" if k == 40 else "policy",
                                               "to": "policy" if k == 40 else "human", "reason": "channel 8"})
            if k in (40, 100, 120):  # a supervised flight: the first hand-over, a takeover, a hand-back
                kind = {40: "engage", 100: "takeover", 120: "handback"}[k]
                rec.write("/intervention/events", t, {"kind": kind, "reason": "rule", "noticed_t": t - 0.25 * (k == 100)})
            if k % 2 == 0:
                rec.write("/expert/sticks", t, m.sticks(m.seconds_to_ns(t), sticks_at(t)))
            if 40 <= k < 120 and k % 2 == 0:  # at k = 60 the policy gives NaN, at k = 62 it raises
                nan = float("nan")
                would = [nan] * 4 if k in (60, 62) else [0.1, 0.0, -0.1, 0.0]
                rec.write("/policy/shadow", t, {"flying": "pid", "would_be": would, "actual": [0.0, 0.0, -0.1, 0.0],
                                                "diff": [w - a for w, a in zip(would, [0.0, 0.0, -0.1, 0.0])],
                                                "infer_s": nan if k == 62 else 0.0004})
            task.step(t)
    return set(rec.stats.messages)
