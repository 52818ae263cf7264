"""The inertial and GNSS threads (paper Fig. 6: 200 Hz and 18 Hz).

Sources are small interfaces, so the sim's sensor models and on-board drivers plug in alike:
- `InertialSource.read() -> Inertial | None` (body FLU: gyro rad/s, accel m/s^2, baro m);
- `GnssSource.read() -> GnssFix | None`.
Each task writes its shared variable ("inertial", "gnss") when the source has a new reading.
"""

from __future__ import annotations

from typing import Protocol

from pilot.highlevel.shared import GnssFix, Inertial, SharedState


class InertialSource(Protocol):
    def read(self) -> Inertial | None: ...


class GnssSource(Protocol):
    def read(self) -> GnssFix | None: ...


class _SourceTask:
    variable = ""

    def __init__(self, state: SharedState, source, rate_hz: float, name: str):
        self.state, self.source, self.rate_hz, self.name = state, source, rate_hz, name
        self.updates = 0
        self._last: object = None  # the source's last reading (written once)

    def step(self, now: float) -> None:
        value = self.source.read()
        if value is None or value is self._last:
            return
        self._last = value
        self.updates += 1
        self.state.write(self.variable, value, now)


class InertialTask(_SourceTask):
    variable = "inertial"

    def __init__(self, state: SharedState, source: InertialSource, rate_hz: float = 200.0, name: str = "inertial"):
        super().__init__(state, source, rate_hz, name)


class GnssTask(_SourceTask):
    variable = "gnss"

    def __init__(self, state: SharedState, source: GnssSource, rate_hz: float = 18.0, name: str = "gnss"):
        super().__init__(state, source, rate_hz, name)
