"""Recorder and conversion benchmark.

1. One 30 s synthetic circle flight through the full SimStack (FPV camera 128x96 at 30 Hz)
   is captured in memory: every RC frame in and out, switch event, and every shared-variable
   write the 200 Hz log task sees. That trace is then written
   - by the Recorder to an MCAP file (zstd, 128 KiB chunks, flush + fsync every 0.5 s), and
   - baseline: the same messages as JSON lines to /dev/null (serialization alone, no file
     format, no compression, no image encoding).
   CPU share of one core = CPU s spent per s of flight (on board the recorder runs in real
   time); messages/s = what it sustains flat out.
2. Conversion of that MCAP to a LeRobot dataset (50 fps) with and without video, as a
   multiple of real time (flight s / wall s).
3. File size per minute of flight, with and without camera.

Run: .venv/bin/python -m bench.bench_recorder
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from bench.common import Row, write_result  # noqa: E402

DURATION_S = 30.0


class _Capture:
    """Stands in for the Recorder under RecorderTask: keeps what it would have logged."""

    def __init__(self):
        from pilot.recorder.writer import RecorderStats

        self.stats = RecorderStats()
        self.items: list[tuple] = []

    def log_variable(self, name, t, value):
        self.items.append(("var", name, t, value))

    def log_authority(self, t, authority, engaged):
        self.items.append(("auth", t, authority, engaged))

    def write(self, topic, t, message):
        self.items.append(("write", topic, t, message))

    def hook(self, record):
        if record.t >= 0:  # the arming frames (t < 0) are not recorded either
            self.items.append(("hook", record))


def capture_flight():
    from pilot.recorder.writer import RecorderTask, DEFAULT_VARIABLES
    from sim.camera import CameraConfig
    from sim.human import SyntheticHuman
    from sim.simulator import SimConfig
    from sim.stack import SimStack, StackConfig

    cap = _Capture()
    cfg = StackConfig(mission="circle", seed=11, duration_s=DURATION_S, engage_at_s=10.0, takeback_at_s=20.0,
                      sim=SimConfig(camera=CameraConfig(width=128, height=96, rate_hz=30.0)), randomize=True,
                      plan_from_start=True)
    with SimStack(cfg, human=SyntheticHuman(0.7), hook=cap.hook) as st:
        st.add_task(RecorderTask(cap, st.state, 200.0, tuple(DEFAULT_VARIABLES), "log"))
        st.run()
    return cap.items


def replay(items, rec, images: bool = True) -> int:
    n = 0
    for it in items:
        if it[0] == "hook":
            rec.relay_hook(it[1])
        elif it[0] == "auth":
            rec.log_authority(*it[1:])
        elif it[0] == "write":
            rec.write(*it[1:])
        else:
            if it[1] == "image" and not images:
                continue
            rec.log_variable(it[1], it[2], it[3])
        n += 1
    return n


class _JsonLines:
    """Baseline: the same messages, serialized with the same encoders, as JSON lines to
    /dev/null (images as raw base64: no JPEG, no MCAP, no compression)."""

    def __init__(self, f):
        from pilot.recorder import messages as m
        from pilot.recorder.writer import Recorder

        self.f, self.m = f, m
        self._dispatch = Recorder.log_variable
        self.stats = None

    def _write(self, topic, t_ns, message):
        self.f.write(json.dumps(message, separators=(",", ":")) + "\n")

    def relay_hook(self, record):
        from pilot.recorder.writer import Recorder

        Recorder.relay_hook(self, record)

    def write(self, topic, t, message):
        self._write(topic, self.m.seconds_to_ns(t), message)

    def log_authority(self, t, a, e):
        from pilot.recorder.writer import Recorder

        Recorder.log_authority(self, t, a, e)

    def log_pose(self, t, pose, topic="/pose"):
        from pilot.recorder.writer import Recorder

        Recorder.log_pose(self, t, pose, topic)

    def log_image(self, t, image):
        t_ns = self.m.seconds_to_ns(t)
        self._write("/camera/fpv/raw", t_ns, self.m.raw_image(t_ns, image))

    def log_variable(self, name, t, value):
        self._dispatch(self, name, t, value)


def _timed(fn):
    c0, w0 = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - c0, time.perf_counter() - w0


def main() -> None:
    from pilot.recorder import Recorder
    from train.convert import ConvertConfig, convert

    print("bench_recorder: flying 30 s in the sim to capture the message trace ...", file=sys.stderr, flush=True)
    items = capture_flight()
    tmp = Path(tempfile.mkdtemp(prefix="bench_recorder_"))
    try:
        meta = {"mission": "circle", "task": "fly the circle mission", "controller": "pid"}
        path = tmp / "flight.mcap"

        def rec_run(p, images=True):
            with Recorder(p, meta, clock="sim") as rec:
                n = replay(items, rec, images)
            return n, sum(rec.stats.messages.values())

        (_, n_msgs), cpu_rec, wall_rec = _timed(lambda: rec_run(path))
        size_cam = path.stat().st_size
        (_, n_nocam), _, _ = _timed(lambda: rec_run(tmp / "nocam.mcap", images=False))
        size_nocam = (tmp / "nocam.mcap").stat().st_size
        with open(os.devnull, "w") as f:
            _, cpu_base, wall_base = _timed(lambda: replay(items, _JsonLines(f)))
        print(f"bench_recorder: {n_msgs} messages; recorder {cpu_rec:.2f} s CPU, JSON lines {cpu_base:.2f} s CPU",
              file=sys.stderr, flush=True)

        def conv(video):
            out = tmp / ("ds_video" if video else "ds_novideo")
            return convert([path], out, ConvertConfig(video=video), overwrite=True, progress=lambda m: None)

        conv(False)  # warm-up: imports lerobot, torch
        rep, _, wall_nov = _timed(lambda: conv(False))
        shutil.rmtree(tmp / "ds_novideo")
        rep_v, _, wall_vid = _timed(lambda: conv(True))
        flight_s = rep.duration_s
        rows = [
            Row("recorder CPU share of one core at full rates", 100 * cpu_rec / DURATION_S, "% core",
                baseline=100 * cpu_base / DURATION_S, baseline_name="same messages as JSON lines to /dev/null",
                higher_is_better=False, goal="< 10 % of one core (2-core companion computer)",
                goal_met=100 * cpu_rec / DURATION_S < 10.0,
                notes=f"{n_msgs} messages in {DURATION_S:.0f} s of flight (pose 200 Hz, RC in+out 2x143 Hz, "
                      f"IMU 200 Hz, camera 30 Hz JPEG), zstd, fsync every 0.5 s"),
            Row("recorder sustained throughput", n_msgs / wall_rec, "messages/s",
                baseline=n_msgs / wall_base, baseline_name="JSON lines to /dev/null",
                goal=f"> {n_msgs / DURATION_S:.0f} messages/s (the flight's rate)",
                goal_met=n_msgs / wall_rec > n_msgs / DURATION_S),
            Row("conversion speed, no video", flight_s / wall_nov, "x real time", goal="> 10x",
                goal_met=flight_s / wall_nov > 10, notes=f"{rep.frames} frames at 50 fps"),
            Row("conversion speed, with video", flight_s / wall_vid, "x real time",
                baseline=flight_s / wall_nov, baseline_name="no video", goal="> 1x",
                goal_met=flight_s / wall_vid > 1, notes="AV1 via lerobot's encoder, 128x96"),
            Row("file size per minute of flight, with camera", size_cam / DURATION_S * 60 / 1e6, "MB/min",
                baseline=size_nocam / DURATION_S * 60 / 1e6, baseline_name="without camera",
                higher_is_better=False, goal="< 50 MB/min", goal_met=size_cam / DURATION_S * 60 / 1e6 < 50),
            Row("file size per minute of flight, no camera", size_nocam / DURATION_S * 60 / 1e6, "MB/min",
                notes=f"{n_nocam} messages"),
        ]
        write_result("recorder", rows, {"flight_s": DURATION_S, "messages": n_msgs, "chunk_size": 128 * 1024,
                                        "flush_interval_s": 0.5, "compression": "zstd",
                                        "camera": "128x96 @ 30 Hz JPEG q85"})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
