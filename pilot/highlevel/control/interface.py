"""The one interface a pilot implements (`Controller`: the cascade PID, an ONNX policy), and
where the control task's sticks go (`StickSink`); pilot.highlevel.control re-exports both."""

from __future__ import annotations

from typing import Protocol, Sequence, runtime_checkable

from pilot.midlevel.command_link import STICK_MASK
from pilot.highlevel.shared import Pose, Setpoint, Sticks


@runtime_checkable
class Controller(Protocol):
    def reset(self, pose: Pose | None = None) -> None:
        """Forget all state (integrators, filters)."""
        ...

    def engage(self, human_sticks: Sticks, pose: Pose | None = None) -> None:
        """The cyber pilot takes over now from a human holding human_sticks at pose."""
        ...

    def compute(self, pose: Pose, setpoint: Setpoint, dt: float) -> Sticks | None:
        """Sticks for this period (dt: s since the last call). None = send nothing this period
        (the mid-level's stale-command rule then gives the human the sticks)."""
        ...


class StickSink(Protocol):
    """Where the sticks go: `pilot.midlevel.command_link.CommandSender`, or an in-memory link in sim."""

    def send(self, channels_us: Sequence[float], t: float, mask: int = STICK_MASK) -> None: ...
