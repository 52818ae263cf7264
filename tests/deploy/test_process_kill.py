"""The high-level process killed, with real processes: the real mid-level (`cyberpilot
midlevel`) relays a simulated receiver to a simulated FC port over two pty pairs; the on-board
high level (pilot.highlevel.fly on real threads, torch unimportable) flies the guarded ONNX policy and
sends its commands over UDP. SIGKILL the high level: the FC gets the human's frames once the
commands go stale (100 ms), the relay never stops."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from sim.relay_sitl import FcPortSim, PtyPair, ReceiverSim, ScriptedHuman, classify, passthrough_ok, seq_of, start_midlevel
from tests.deploy.test_onboard import BLOCKER

HIGH_LEVEL = BLOCKER + '''
import threading
from deploy.cyber_pilot import CyberPilotConfig, build_cyber_pilot
from deploy.guard import GuardConfig
from pilot.highlevel.control import CascadePid
from pilot.highlevel.fly import build_high_level, run_until_stopped
from pilot.highlevel.planner.mission_config import mission_by_name
from pilot.highlevel.shared import Pose, high_level_state


class Still:
    """A pose source: the drone hovering 1 m up (no T265 here)."""

    def read(self):
        return Pose((0.0, 1.0, 0.0))


port, model = int(sys.argv[1]), sys.argv[2]
state = high_level_state()
cp = build_cyber_pilot(model, CascadePid(), state, CyberPilotConfig(guard=GuardConfig(deadline_s=0.25)))
assert cp.error is None, cp.error
hl = build_high_level(mission_by_name("hover"), Still(), controller=cp.controller, command_port=port,
                      extra_tasks=cp.tasks, state=state)
print("ready", flush=True)
run_until_stopped(hl, threading.Event(), 60.0)
'''


class PolicyHuman(ScriptedHuman):
    """The scripted human with channel 9 high: the policy is selected."""

    def channels_us(self, t, seq):
        ch = super().channels_us(t, seq)
        ch[8] = 2000.0
        return ch


@pytest.mark.realtime
def test_kill_the_high_level_process(models):
    human = PolicyHuman(engage_windows=((0.5, 1e9),))
    duration, kill_at = 4.5, 2.5
    with PtyPair() as rx, PtyPair() as fc:
        mid = start_midlevel(rx.slave_path, fc.slave_path)
        high = subprocess.Popen([sys.executable, "-c", HIGH_LEVEL, str(mid.command_port), str(models["pilot"])],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert high.stdout.readline().strip() == "ready", high.stderr.read()
            assert mid.poll() is None, mid.stderr.read()
            t0 = time.monotonic()
            receiver = ReceiverSim(rx.master, human, 7e-3, t0, duration)
            reader = FcPortSim(fc.master, receiver)
            reader.start()
            receiver.start()
            time.sleep(kill_at)
            high.send_signal(signal.SIGKILL)
            t_kill = time.monotonic()
            high.wait(5)
            receiver.join()
            time.sleep(0.1)
            reader.stop.set()
            reader.join()
            assert mid.poll() is None, "the mid-level died with the high level"
        finally:
            high.kill()
            mid.terminate()
            mid.wait(5)
    obs = reader.observed
    # what matters on a loaded machine, not timing figures (those are the benches'): the relay
    # kept relaying (nearly every frame sent came through, in order) ...
    assert len(obs) >= 0.97 * receiver.count
    seqs = [seq_of(o.frame) for o in obs]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert all(passthrough_ok(o) for o in obs)  # aux channels bit-exact, no malformed frame
    engaged = [classify(o) for o in obs if t0 + 1.2 < o.t < t_kill - 0.05]
    assert engaged and engaged.count("cyber") > 0.9 * len(engaged), "the policy never had the sticks"
    # the policy flew: at the still hover pose its sticks are level, hover throttle (-0.2 -> 1397.6 us)
    cyber = [o.frame.channels_us for o in obs if t0 + 1.2 < o.t < t_kill - 0.05 and classify(o) == "cyber"]
    assert all(abs(c[2] - 1397.6) < 2.0 and abs(c[0] - 1500.0) < 2.0 for c in cyber)
    # ... and every frame the receiver sent once the last command was stale (100 ms after the
    # kill, + 20 ms of slack for a datagram in flight) carries the human's sticks, however late
    # a starved process relayed or read it
    after = [classify(o) for o in obs if o.t - o.latency_s > t_kill + 0.1 + 0.02]
    assert after and set(after) == {"human"}
