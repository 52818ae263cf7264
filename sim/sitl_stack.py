"""Real-time SITL: the whole stack on the wall clock, with the mid-level as its own process.

    simulated receiver --pty A--> `cyberpilot midlevel` (its own process) --pty B--> FC model
                                         ^ UDP commands / status
    high level on real threads (pilot.highlevel.scheduler.ThreadedScheduler): pose, inertial, GNSS,
    planner, control, communication (a CommandSender on loopback)

The sim (human, receiver, FC, physics, sensors) runs in one thread paced to the wall clock
(sim time = wall time since start, `speed` 1). The FC reads whatever bytes the mid-level
wrote, stamped on arrival; killing the high level (or the mid-level) here is as on the drone.
"""

from __future__ import annotations

import os
import threading
import time
from collections import deque

from pilot.midlevel.command_link import Authority, CommandSender
from sim.relay_sitl import PtyPair, start_midlevel
from pilot.rc import sbus
from pilot.highlevel.scheduler import SchedulerConfig, ThreadedScheduler
from pilot.highlevel.shared import high_level_state
from sim.lockstep import CompiledLockstep
from sim.realtime import PtyReader
from sim.stack import SimStack, StackConfig


class _RxToPty:
    """Moves the receiver model's bytes onto pty A's master when they have 'arrived'."""

    name = "rx_to_pty"

    def __init__(self, link, fd: int, rate_hz: float = 1000.0):
        self.link, self.fd, self.rate_hz = link, fd, rate_hz
        self.dropped = 0
        self.recent: deque[bytes] = deque(maxlen=4)  # the last frames put on the wire

    def step(self, now: float) -> None:
        for _, data in self.link.read_until(now):
            self.recent.append(data)
            try:
                os.write(self.fd, data)
            except BlockingIOError:
                self.dropped += 1  # nobody reads the slave: lost, as on a real wire


class RealtimeStack:
    """Builds the SimStack's parts and runs them on real threads around a real mid-level."""

    def __init__(self, config: StackConfig, controller=None, human=None, midlevel_args: list[str] | None = None,
                 scheduler_config: SchedulerConfig | None = None, high_level_tasks=None, state=None):
        # arm through the in-process core (the physics paused), then switch the wires over
        # the high level runs on real threads: its shared state takes the RW lock
        self.stack = st = SimStack(config, controller=controller, human=human,
                                   state=state if state is not None else high_level_state())
        self.rx_pty, self.fc_pty = PtyPair(), PtyPair()
        self.fc_reader = PtyReader(self.fc_pty.master, self.fc_pty.slave_path)  # reads pty B's master
        st.sim.fc.input = self.fc_reader
        self.sender: CommandSender | None = None  # once the mid-level has named its command port
        self.midlevel_args = midlevel_args or []
        self.proc = None
        self.scheduler = ThreadedScheduler(
            [t for t in (st.pose_task, st.inertial_task, st.gnss_task, st.camera_task, st.planner, st.control,
                         st.communication, *(high_level_tasks(st) if high_level_tasks else ())) if t is not None],
            scheduler_config or SchedulerConfig(stagger_s=0.0005))  # fmt: skip
        st.authority_source = self._authority_at_fc
        self.rx_to_pty = _RxToPty(st.sim.link, self.rx_pty.master)
        self.sim_tasks = [st.human_task, st.sim.receiver, self.rx_to_pty,
                          *[t for t in st.sim.tasks if t is not st.sim.receiver], st.log_task, *st.extra_tasks]
        self._stop = threading.Event()
        self.overruns = 0

    def _authority_at_fc(self) -> int:
        """Who flies, judged where it matters: the FC's last frame carries the human's
        sticks (the receiver's last frame) or not. The mid-level's own view is in its process."""
        sim = self.stack.sim
        fc_frame = sim.fc.last_frame
        if fc_frame is None:
            return int(Authority.HUMAN)
        sticks = sim.config.flight_controller.channel_map.stick_indices
        for raw in reversed(self.rx_to_pty.recent):  # the frame in flight may be an older one
            try:
                rx_frame = sbus.decode_frame(raw)
            except ValueError:
                continue
            if all(fc_frame.channels_us[i] == rx_frame.channels_us[i] for i in sticks):
                return int(Authority.HUMAN)
        return int(Authority.CYBER)

    def start_midlevel(self, timeout_s: float = 10.0) -> None:
        self.proc = start_midlevel(self.rx_pty.slave_path, self.fc_pty.slave_path, self.midlevel_args, timeout_s)
        self.sender = CommandSender(self.proc.command_port)
        self.stack.communication.link = self.sender
        # wait until frames flow through it (the sim is paused, so the FC cannot time out)
        t_end = time.monotonic() + timeout_s
        runner = CompiledLockstep([self.stack.sim.receiver, _RxToPty(self.stack.sim.link, self.rx_pty.master)])
        t = 0.0
        while time.monotonic() < t_end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the mid-level exited with {self.proc.returncode}: {self.proc.stderr.read()[-500:]}")
            t += 0.007
            runner.run_until(t)
            time.sleep(0.007)
            if self.fc_reader.read_all():
                self.stack.sim.receiver.reset(self.stack.sim.receiver.rng)
                self.stack.sim.link.read_all()
                return
        raise RuntimeError("no frame came through the mid-level within {timeout_s} s")

    def run(self, duration_s: float, progress=None) -> None:
        """Run for duration_s of wall time (= sim time)."""
        sim = self.stack.sim
        runner = CompiledLockstep(self.sim_tasks)
        self.scheduler.start()
        t0 = time.monotonic()
        next_report = 1.0
        try:
            while not self._stop.is_set():
                now = time.monotonic() - t0
                if now >= duration_s:
                    break
                if now > runner.now + 0.25:
                    self.overruns += 1  # CPU starved: skip ahead rather than run the physics late
                runner.run_until(min(now, runner.now + 0.25))
                sim.time = runner.now
                if progress and now >= next_report:
                    next_report += 1.0
                    progress(now)
                if self.stack.log_task.crash_t is not None:
                    break
                time.sleep(0.001)
        finally:
            self.scheduler.stop()

    def kill_high_level(self) -> None:
        """What a crashed high level looks like to the mid-level: no more commands."""
        self.scheduler.stop()
        self.sender.close()

    def close(self) -> None:
        self.scheduler.stop()
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(3.0)
            except Exception:  # noqa: BLE001
                self.proc.kill()
        if self.sender is not None:
            self.sender.close()
        self.rx_pty.close()
        self.fc_pty.close()
        self.stack.close()
