"""The communication thread (paper Fig. 6, 100 Hz): the high level's side of the local link
to the mid-level.

Each step it sends the control task's latest sticks s_ll (shared "sticks") as a StickCommand
and reads back the mid-level's status: who has authority, the human's channels (so the
control task can engage bumplessly and mirror the human while not engaged), whether the
switch reads the engage channel high, and the aux channels. The link is a `pilot.midlevel.command_link.CommandSender` (UDP on board and in
real-time SITL) or a `LoopbackLink` (lockstep); both have `send` and `poll_status`.

Shared variables written: "engaged" (the mid-level gives the cyber pilot authority),
"authority", "human_sticks", "aux_us" (16 channels, us), "engage_high" (StatusFlag.ENGAGE_HIGH:
the mid-level's switch config owns the channel and thresholds; the high level has none),
"link" ((link quality %, RSSI dBm) when the receiver reports them).

Read: "sticks" (sent as commands) and "pilot_kind" (which cyber pilot makes them; sent as a
pilot message when it changes and every `pilot_every_s`, so the transmitter can show it).
"""

from __future__ import annotations

from typing import Protocol

from pilot.midlevel.command_link import LINK_QUALITY_UNKNOWN, STICK_MASK, Authority, CyberPilotKind, MidLevelStatus, StatusFlag
from pilot.rc.channels import AETR, ChannelMap
from pilot.highlevel.shared import SharedState, Sticks


_RX_ALIVE, _ENGAGE_HIGH = int(StatusFlag.RX_ALIVE), int(StatusFlag.ENGAGE_HIGH)


class MidLevelLink(Protocol):
    def send(self, channels_us, t: float, mask: int = STICK_MASK) -> None: ...

    def poll_status(self) -> MidLevelStatus | None: ...

    def send_pilot(self, kind: CyberPilotKind, t: float) -> None: ...


class CommunicationTask:
    """max_sticks_age_s: sticks older than this are not sent (a stalled control task must
    let the mid-level's stale-command rule hand the human the sticks, not keep its last
    command alive). status_timeout_s: without a status for this long, "engaged" is False."""

    def __init__(self, state: SharedState, link: MidLevelLink, rate_hz: float = 100.0, name: str = "communication",
                 channel_map: ChannelMap = AETR, max_sticks_age_s: float = 0.05, status_timeout_s: float = 0.2,
                 pilot_every_s: float = 0.5):
        self.state, self.link, self.rate_hz, self.name = state, link, rate_hz, name
        self.channel_map = channel_map
        self.max_sticks_age_s = max_sticks_age_s
        self.status_timeout_s = status_timeout_s
        self.sent = 0
        self.statuses = 0
        self.last_status: MidLevelStatus | None = None
        self._last_status_t: float | None = None
        self._last_sent_seq = -1
        self.pilot_every_s = pilot_every_s
        self._pilot_sent: tuple[int, float] | None = None  # (kind, s) of the last pilot message

    def step(self, now: float) -> None:
        status = self.link.poll_status()
        if status is not None:
            self.statuses += 1
            self.last_status, self._last_status_t = status, now
            flags = int(status.flags)  # (int arithmetic: IntFlag's is slow)
            human = Sticks.from_channels_us(status.channels_us, self.channel_map) if flags & _RX_ALIVE else None
            values = {"authority": int(status.authority), "aux_us": tuple(status.channels_us),
                      "engaged": status.authority == Authority.CYBER,
                      "engage_high": bool(flags & _ENGAGE_HIGH)}
            if human is not None:
                values["human_sticks"] = human
            if status.link_quality_pct != LINK_QUALITY_UNKNOWN:
                values["link"] = (status.link_quality_pct, status.rssi_dbm)
            self.state.write_many(values, now)
        elif self._last_status_t is None or now - self._last_status_t > self.status_timeout_s:
            if self._last_status_t is not None:
                self.state.write("engaged", False, now)  # the mid-level went silent: it is not ours
            hello = getattr(self.link, "hello", None)
            if hello is not None:
                hello(now)  # no status (yet): ask for one, we may have nothing to command
        self._send_pilot(now)
        sticks = self.state.read("sticks")
        if sticks is not None and sticks.seq != self._last_sent_seq and sticks.age(now) <= self.max_sticks_age_s:
            self._last_sent_seq = sticks.seq
            self.link.send(sticks.value.to_channels_us(self.channel_map), t=now, mask=STICK_MASK)
            self.sent += 1

    def _send_pilot(self, now: float) -> None:
        kind = self.state.value("pilot_kind")
        if kind is None:
            return  # a PID-only high level: the mid-level shows "CYBER PID" for any cyber pilot
        last = self._pilot_sent
        if last is None or last[0] != kind or now - last[1] >= self.pilot_every_s:
            self.link.send_pilot(CyberPilotKind(kind), now)
            self._pilot_sent = (kind, now)
