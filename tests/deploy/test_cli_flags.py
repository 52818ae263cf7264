"""`cyberpilot policy check` and `cyberpilot fly`: every option changes what it says it changes,
or is refused (exit 2, named) where it does not apply."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time

import pytest

from pilot.cli import main


def check(capsys, *argv):
    rc = main(["policy", "check", *argv])
    out = capsys.readouterr()
    return rc, out


def test_policy_check_options(models, capsys):
    rc, out = check(capsys, str(models["mlp"]), "--json", "--ticks", "7", "--deadline-ms", "250")
    r = json.loads(out.out)
    assert rc == 0 and r["ticks"] == 7 and r["policy_ticks"] == 7  # --ticks
    assert r["guard"]["deadline_s"] == 0.25  # --deadline-ms
    rc, out = check(capsys, str(models["mlp"]), "--json", "--ticks", "7", "--deadline-ms", "250", "--seed", "3")
    assert json.loads(out.out)["action_min"] != r["action_min"]  # --seed: other synthetic ticks
    rc, out = check(capsys, str(models["mlp"]), "--ticks", "7", "--deadline-ms", "250")
    assert rc == 0 and out.out.startswith("model: ") and "result: ok" in out.out  # without --json: text
    rc, out = check(capsys, str(models["mlp"]), "--ticks", "7", "--channel-map", "TAER")  # the contract says AETR
    assert rc == 2 and "channel map AETR, the drone uses TAER" in out.err
    rc, out = check(capsys, str(models["mlp"]), "--ticks", "0")
    assert rc == 2 and "--ticks must be >= 1" in out.err


FLY_REFUSED = [
    (("--shadow",), "--shadow applies only with --policy"),
    (("--interventions",), "--interventions applies only with --policy"),
    (("--aux-channel", "10", "--deadline-ms", "3"), "--aux-channel, --deadline-ms apply only with --policy"),
    (("--mission-name", "b"), "--mission-name 'b' picks a mission of a .json/.toml file"),
    (("--pose", "udp:banana"), "expected udp:PORT"),
    (("--policy", "{pilot}", "--aux-channel", "3"), "aux_channel 3 is a stick channel"),
]


@pytest.mark.parametrize("argv, words", FLY_REFUSED, ids=[a[0] for a, _ in FLY_REFUSED])
def test_fly_refuses_options_that_do_not_apply(argv, words, models, capsys):
    rc = main(["fly", "--pose", "udp:0", "--duration", "0.1", *(a.format(pilot=models["pilot"]) for a in argv)])
    err = capsys.readouterr().err
    assert rc == 2 and words in err


def test_fly_has_no_modelled_latency_it_always_flies_on_the_wall_clock(capsys):
    with pytest.raises(SystemExit) as e:
        main(["fly", "--modelled-latency-ms", "2"])
    assert e.value.code == 2 and "unrecognized arguments: --modelled-latency-ms" in capsys.readouterr().err


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.realtime
def test_fly_options_on_a_short_flight(models, tmp_path):
    """One 2 s flight: poses from a tracker on --pose, commands on --command-port, the mission
    and the policy in the --log, rates with --displaySampleTime; then --channel-map."""
    from pilot.highlevel.fly import POSE_DATAGRAM
    from pilot.recorder import read_recording

    pose_port = _free_port()
    commands = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    commands.bind(("127.0.0.1", 0))
    commands.settimeout(0.2)
    stop, received = threading.Event(), []

    def tracker():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while not stop.is_set():
                s.sendto(POSE_DATAGRAM.pack(0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), ("127.0.0.1", pose_port))
                time.sleep(0.005)

    def listener():
        while not stop.is_set():
            try:
                received.append(commands.recv(512))
            except OSError:
                pass

    threads = [threading.Thread(target=f, daemon=True) for f in (tracker, listener)]
    for t in threads:
        t.start()
    log = tmp_path / "fly.mcap"
    try:
        out = subprocess.run([sys.executable, "-m", "pilot.cli", "fly", "--pose", f"udp:{pose_port}", "--command-port",
                              str(commands.getsockname()[1]), "--duration", "2", "--mission", "circle", "--log", str(log),
                              "--displaySampleTime", "--policy", str(models["pilot"]), "--shadow"],
                             capture_output=True, text=True, timeout=60)
    finally:
        stop.set()
        for t in threads:
            t.join(2)
        commands.close()
    assert out.returncode == 0, out.stderr
    assert len(received) > 10  # --command-port: with no mid-level yet, fly asks it for a status there (hello)
    assert "expected Hz" in out.stderr  # --displaySampleTime
    rec = read_recording(log)  # --log
    assert "CircleMission" in json.loads(rec.metadata["cyberpilot"]["config"])["mission"]  # --mission
    assert len(rec.topic("/pose")) > 100  # --pose: the tracker's poses
    shadow = [m for _, m in rec.topic("/policy/shadow")]  # --policy --shadow: run beside, recorded
    assert len(shadow) > 100 and all(m["flying"] == "human" for m in shadow)
    assert "actual" not in shadow[-1]  # no receiver, so no human sticks: not known, left out
    assert "the policy did not load" not in out.stderr
    out = subprocess.run([sys.executable, "-m", "pilot.cli", "fly", "--pose", f"udp:{_free_port()}", "--duration", "0.3",
                          "--policy", str(models["pilot"]), "--channel-map", "TAER"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0 and "the policy did not load" in out.stderr and "the drone uses TAER" in out.stderr
