"""`cyberpilot fly` against the real mid-level process: poses from a tracker over UDP, the
receiver and flight-controller wires on pty pairs. No sim: what the FC receives is checked."""

import socket
import subprocess
import sys
import threading
import time

import pytest

from pilot.highlevel.fly import POSE_DATAGRAM
from sim.relay_sitl import (FcPortSim, PtyPair, ReceiverSim, ScriptedHuman, classify, free_udp_port, passthrough_ok,
                            start_midlevel)


@pytest.mark.realtime
def test_fly_commands_the_midlevel_from_tracker_poses():
    pose_port = free_udp_port()
    human = ScriptedHuman(engage_windows=((1.0, 1e9),))
    with PtyPair() as rx, PtyPair() as fc:
        mid = start_midlevel(rx.slave_path, fc.slave_path)
        cmd_port = mid.command_port
        fly = subprocess.Popen([sys.executable, "-m", "pilot.cli", "fly", "--pose", f"udp:{pose_port}",
                                "--command-port", str(cmd_port), "--duration", "5", "--displaySampleTime"],
                               stderr=subprocess.PIPE, text=True)
        stop = threading.Event()

        def tracker():  # the drone hovering 1 m up, drifting 1 cm/s to the right
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                t0 = time.monotonic()
                while not stop.is_set():
                    t = time.monotonic() - t0
                    s.sendto(POSE_DATAGRAM.pack(0.01 * t, 1.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0), ("127.0.0.1", pose_port))
                    time.sleep(0.005)

        threading.Thread(target=tracker, daemon=True).start()
        time.sleep(1.0)  # fly is up and has poses
        receiver = ReceiverSim(rx.master, human, 0.007, time.monotonic(), 3.5)
        reader = FcPortSim(fc.master, receiver)
        reader.start()
        receiver.start()
        receiver.join()
        time.sleep(0.1)
        reader.stop.set()
        stop.set()
        err = fly.communicate(timeout=10)[1]
        mid.terminate()
        mid.wait(5)
    obs = reader.observed
    assert fly.returncode == 0, err
    assert len(obs) > 0.9 * receiver.count
    kinds = [classify(o) for o in obs]
    # after the 0.2 s debounce the cyber pilot flies (most frames: a starved fly process may
    # let a command go stale now and then, and the human has the sticks for that frame)
    late = [k for o, k in zip(obs, kinds) if o.t - o.latency_s - receiver.t0 > 1.6]
    assert late and late.count("cyber") / len(late) > 0.8
    assert all(passthrough_ok(o) for o in obs)
    assert "authority cyber" in err and "expected Hz" in err  # its once-a-second lines
