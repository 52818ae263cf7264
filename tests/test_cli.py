"""The `cyberpilot` command as a user runs it."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

CAPTURE = Path(__file__).resolve().parents[1] / ".." / "shared" / "captures" / "sbus2_r7008SB.csv"


def cyberpilot(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "pilot.cli", *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.skipif(not CAPTURE.exists(), reason=f"receiver capture not found at {CAPTURE}")
def test_sbus_decode_capture_json():
    out = cyberpilot("sbus", "decode", str(CAPTURE), "--json")
    assert out.returncode == 0, out.stderr
    lines = [json.loads(line) for line in out.stdout.splitlines()]
    frames, summary = lines[:-1], lines[-1]["summary"]
    assert len(frames) == summary["frames"] == 82
    assert summary["dropped"] == 2 and summary["failsafe"] == 0
    assert [f["footer"] for f in frames[:4]] == [0x14, 0x24, 0x34, 0x14]  # the 0x04 frame at 60 ms is broken
    assert all(len(f["channels_us"]) == 16 and bytes.fromhex(f["raw"])[0] == 0x0F for f in frames)


def test_sbus_decode_raw_dump_and_text_output(tmp_path):
    from pilot.rc import sbus
    from pilot.rc.frame import RcFrame

    frame = RcFrame.centered(throttle_index=2, failsafe=True)
    dump = tmp_path / "rx.bin"
    dump.write_bytes(b"\x55\xaa" + sbus.encode_frame(frame) * 3)
    out = cyberpilot("sbus", "decode", str(dump))
    assert out.returncode == 0, out.stderr
    assert "summary: frames 3, dropped 0" in out.stdout and "failsafe 3" in out.stdout
    assert out.stdout.count(" F ") == 3  # the failsafe flag is shown on each frame


def test_sbus_decode_bad_csv_names_file_and_line(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("Time [s],Value\n0.0,0x0F\n0.1,banana\n")
    out = cyberpilot("sbus", "decode", str(bad))
    assert out.returncode == 1
    assert f"{bad}:3:" in out.stderr


def test_midlevel_rejects_a_stick_channel_as_engage_channel():
    out = cyberpilot("midlevel", "--rx", "/dev/null", "--fc", "/dev/null", "--engage-channel", "3")
    assert out.returncode == 2 and "stick channel" in out.stderr


@pytest.mark.timeout(90)
def test_demo_runs_the_relay_end_to_end():
    out = cyberpilot("relay-demo", "--duration", "6", timeout=80)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "demo: OK" in out.stdout
    summary = next(line for line in out.stdout.splitlines() if "reached the flight controller" in line)
    assert "malformed 0" in summary and "pass-through violations 0" in summary


def test_on_board_commands_load_no_simulator_or_torch():
    """`cyberpilot midlevel` must start fast and run without the sim or torch installed:
    package commands are imported only when chosen."""
    code = ("import sys, json, pilot.cli as c; p = c.build_parser(['midlevel', '--rx', 'a', '--fc', 'b']); "
            "p.parse_args(['midlevel', '--rx', 'a', '--fc', 'b']); "
            "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in "
            "{'sim', 'train', 'mujoco', 'torch', 'gymnasium', 'lerobot'})))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == []
    # and a package command still builds its own parser when chosen
    code = "import sys, pilot.cli as c; a = c.build_parser(['sim']).parse_args(['sim', '--lockstep']); print(a.lockstep)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "True"
