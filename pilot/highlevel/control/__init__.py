"""Control: from the planner's setpoint s_hl and the pose to the sticks s_ll.

`Controller` is the one interface a pilot implements (the cascade PID here, an ONNX policy
later): `reset(pose)`, `engage(human_sticks, pose)`, `compute(pose, setpoint, dt) -> Sticks`.
Pose and setpoint are in the T265 frame (pilot.highlevel.frames); Sticks are normalized [-1, 1] with
the flight controller's signs (pilot.highlevel.shared.Sticks).

`ControlTask` (100 Hz, as in the paper) reads the shared "pose", "setpoint", "engaged" and
"human_sticks", writes "sticks", and sends them to the mid-level as 16 RC channels in us
(through a `pilot.midlevel.command_link.CommandSender` or anything with the same `send`).
"""

from __future__ import annotations

from pilot.highlevel.control.cascade import CascadeConfig, CascadePid
from pilot.highlevel.control.interface import Controller, StickSink
from pilot.highlevel.control.pid import Pid, PidConfig
from pilot.highlevel.control.task import ControlTask

__all__ = ["CascadeConfig", "CascadePid", "ControlTask", "Controller", "Pid", "PidConfig", "StickSink"]
