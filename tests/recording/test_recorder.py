"""The recorder's files: structure (the official mcap reader, and `mcap doctor` when the
binary is on PATH), recovery of unfinished files, the background writer. Crash safety
(write-out rules, fsync, power cuts, SIGKILL): test_durability.py."""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from pilot.recorder import Recorder, RecordingError, read_recording, recover, scan
from pilot.recorder.messages import decode_image
from pilot.highlevel.shared import GnssFix, Inertial, Pose, Sticks, high_level_state
from tests.recording.synth import write_flight



def _full_recording(path: Path) -> None:
    state = high_level_state()
    rng = np.random.default_rng(0)
    with Recorder(path, {"mission": "circle", "nested": {"a": [1, 2]}}) as rec:
        task = rec.task(state)
        for k in range(400):
            t = k / 200
            state.write("pose", Pose((t, 1.0, 0.0), (1.0, 0.0, 0.0), 0.1, 0.0), t)
            state.write("inertial", Inertial((0.0, 0.0, 0.1), (0.0, 0.0, 9.81)), t)  # baro NaN -> null
            if k % 2 == 0:
                state.write_many({"sticks": Sticks(), "human_sticks": Sticks(roll=0.5), "authority": 0,
                                  "engaged": False}, t)  # fmt: skip
            if k % 11 == 0:
                state.write("gnss", GnssFix(False), t)
            if k % 7 == 0:
                state.write("image", rng.integers(0, 255, (24, 32, 3), dtype=np.uint8), t)
            task.step(t)
    write_flight(path.with_name("flight.mcap"), 1.0)


def test_file_is_valid_for_the_official_reader_and_doctor(tmp_path):
    path = tmp_path / "full.mcap"
    _full_recording(path)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count > 1500
        topics = {c.topic for c in summary.channels.values()}
        assert {"/pose", "/pose/state", "/inertial", "/gnss", "/camera/fpv", "/sticks/command", "/sticks/human",
                "/authority"} <= topics
        for schema in summary.schemas.values():
            assert schema.encoding == "jsonschema"
            assert json.loads(schema.data)["title"] == schema.name
        names = {summary.channels[cid].topic: summary.schemas[c.schema_id].name for cid, c in summary.channels.items()}
        assert names["/pose"] == "foxglove.PoseInFrame" and names["/camera/fpv"] == "foxglove.CompressedImage"
        n = 0
        last = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            d = json.loads(message.data)  # strict JSON (no NaN)
            ts = d["timestamp"]
            assert ts["sec"] * 10**9 + ts["nsec"] == message.log_time
            assert message.log_time >= last.get(channel.topic, 0)
            last[channel.topic] = message.log_time
            n += 1
        assert n == summary.statistics.message_count
        md = {r.name: r.metadata for r in reader.iter_metadata()}
    assert md["cyberpilot"]["clock"] == "sim" and int(md["cyberpilot"]["wall_clock_start_unix_ns"]) > 0
    assert json.loads(md["cyberpilot"]["config"]) == {"mission": "circle", "nested": {"a": [1, 2]}}
    # what `mcap doctor` also checks: every record parses, chunk and data-section CRCs hold,
    # the chunk indexes point at chunks whose time ranges cover their messages
    from mcap.records import Chunk, ChunkIndex
    from mcap.stream_reader import StreamReader, breakup_chunk

    records = list(StreamReader(str(path), validate_crcs=True, emit_chunks=True).records)
    chunks = [r for r in records if isinstance(r, Chunk)]
    indexes = [r for r in records if isinstance(r, ChunkIndex)]
    assert len(chunks) == len(indexes) == summary.statistics.chunk_count >= 2
    data = path.read_bytes()
    for ix, chunk in zip(indexes, chunks):
        assert data[ix.chunk_start_offset] == 0x06  # a Chunk record's opcode
        times = [r.log_time for r in breakup_chunk(chunk, validate_crc=True) if hasattr(r, "log_time")]
        assert (ix.message_start_time, ix.message_end_time) == (min(times), max(times))
    list(StreamReader(str(path), validate_crcs=True).records)  # inner records, uncompressed CRCs checked
    rec = read_recording(path)
    assert len(rec.topic("/pose/state")) == 400  # every 200 Hz pose, none missed
    assert len(rec.topic("/authority")) == 1  # unchanged values are logged once
    assert "baro_altitude" not in rec.topic("/inertial")[0][1]  # no barometer: left out, not null
    img = decode_image(rec.topic("/camera/fpv")[0][1])
    assert img.shape == (24, 32, 3) and img.dtype == np.uint8
    # the mcap CLI's structural check, where it is installed (go install
    # github.com/foxglove/mcap/go/cli/mcap@latest); the Python reader check above runs always
    doctor = shutil.which("mcap")
    if doctor:
        for p in (path, tmp_path / "flight.mcap"):
            out = subprocess.run([doctor, "doctor", str(p)], capture_output=True, text=True, timeout=60)
            assert out.returncode == 0, out.stdout + out.stderr


def test_raw_images_without_jpeg(tmp_path):
    with Recorder(tmp_path / "raw.mcap", jpeg=False) as rec:
        img = np.arange(6 * 8 * 3, dtype=np.uint8).reshape(6, 8, 3)
        rec.log_image(0.0, img)
    (t, msg), = read_recording(tmp_path / "raw.mcap").topic("/camera/fpv/raw")
    assert msg["encoding"] == "rgb8" and np.array_equal(decode_image(msg), img)


def test_bad_arguments_and_files(tmp_path):
    with pytest.raises(ValueError, match="clock"):
        Recorder(tmp_path / "a.mcap", clock="wall")
    with pytest.raises(ValueError, match="JSON-serializable"):
        Recorder(tmp_path / "b.mcap", {"x": float("nan")})
    (tmp_path / "not.mcap").write_bytes(b"hello world, not an mcap")
    with pytest.raises(RecordingError, match=r"not\.mcap.*no MCAP magic at offset 0"):
        scan(tmp_path / "not.mcap")
    with pytest.raises(RecordingError, match="cannot read"):
        scan(tmp_path / "missing.mcap")
    with Recorder(tmp_path / "c.mcap") as rec:
        with pytest.raises(KeyError, match="unknown recording topic"):
            rec.write("/nope", 0.0, {})
        with pytest.raises(ValueError, match="negative"):
            rec.log_pose(-1.0, Pose((0, 0, 0)))


def test_truncated_file_error_and_recovery(tmp_path):
    path = tmp_path / "flight.mcap"
    write_flight(path, 4.0, chunk_size=8 * 1024)
    data = path.read_bytes()
    full = read_recording(path)
    n_full = sum(len(v) for v in full.topics.values())
    rng = np.random.default_rng(1)
    for cut in sorted(rng.integers(2000, len(data) - 100, 8)):
        p = tmp_path / f"cut_{cut}.mcap"
        p.write_bytes(data[:cut])
        with pytest.raises(RecordingError, match=rf"cut_{cut}\.mcap: recording was never finished.*at offset \d+"):
            read_recording(p)
        rep = recover(p)
        assert not rep.was_finished and rep.lost_bytes > 0 and rep.truncated_at <= cut
        assert str(rep.truncated_at) in rep.describe()
        with open(rep.out, "rb") as f:  # a finished file for the official reader
            msgs = list(make_reader(f).iter_messages())
        assert len(msgs) == rep.messages
        assert 0 < rep.messages <= n_full  # a cut in the summary section loses no message
        # everything kept is exactly what the full file has at those times
        r = read_recording(rep.out)
        pose = r.topic("/pose/state")
        assert pose == full.topic("/pose/state")[: len(pose)]
        assert json.loads(r.metadata["cyberpilot"]["config"])["mission"] == "hover"
        assert int(r.metadata["cyberpilot.recovery"]["lost_bytes"]) == rep.lost_bytes
    rep = recover(path, tmp_path / "copy.mcap")
    assert rep.was_finished and rep.messages == n_full and "nothing to recover" in rep.describe()


def test_background_writer_gives_the_same_file_content(tmp_path):
    def fill(rec):
        state = high_level_state()
        task = rec.task(state)
        img = np.full((24, 32, 3), 77, np.uint8)
        for k in range(300):
            t = k / 200
            state.write("pose", Pose((t, 1.0, 0.0)), t)
            if k % 7 == 0:
                state.write("image", img, t)
            task.step(t)

    with Recorder(tmp_path / "fg.mcap") as rec:
        fill(rec)
    with Recorder(tmp_path / "bg.mcap", background=True, flush_wall_s=0.05) as rec:
        fill(rec)
        time.sleep(0.2)  # idle: the writer thread writes the open chunk out on time
        assert rec.stats.chunks_flushed >= 2 and scan(tmp_path / "bg.mcap").messages
    a, b = read_recording(tmp_path / "fg.mcap"), read_recording(tmp_path / "bg.mcap")
    assert a.topics == b.topics and len(b.topic("/camera/fpv")) == 43
    rec.log_pose(1.0, Pose((0, 0, 0)))  # after close: counted, not written
    assert rec.stats.dropped_after_close == 2


def test_background_writer_error_is_reported(tmp_path):
    rec = Recorder(tmp_path / "e.mcap", background=True)
    rec.write("/pose/state", 0.0, {"bad": {"x": float("nan")}})  # nested NaN, not JSON: fails on the writer thread
    deadline = time.monotonic() + 5
    while rec.error is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert "ValueError" in rec.error
    with pytest.raises(RuntimeError, match="e.mcap stopped: ValueError"):
        rec.log_pose(0.1, Pose((0, 0, 0)))
    with pytest.raises(RuntimeError, match="writer thread failed"):
        rec.close()


def test_frame_transform_puts_t265_in_a_z_up_world(tmp_path):
    from pilot.recorder.messages import T265_IN_WORLD

    x, y, z, w = (T265_IN_WORLD[k] for k in "xyzw")
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])  # fmt: skip
    # T265 up (+y) is world up (+z); T265 back (+z) is world -x (x forward); T265 right is world -y (y left)
    assert np.allclose(r @ [0, 1, 0], [0, 0, 1]) and np.allclose(r @ [0, 0, 1], [-1, 0, 0])
    assert np.allclose(r @ [1, 0, 0], [0, -1, 0])
    state = high_level_state()
    with Recorder(tmp_path / "tf.mcap") as rec:
        task = rec.task(state)
        for k in range(500):
            task.step(k / 200)
    tf = read_recording(tmp_path / "tf.mcap").topic("/tf")
    assert [t for t, _ in tf] == [0, 1_000_000_000, 2_000_000_000]
    assert tf[0][1]["child_frame_id"] == "t265" and tf[0][1]["parent_frame_id"] == "world"


def test_pose_carries_the_t265s_full_orientation_and_the_state_its_attitude():
    """/pose's quaternion is the T265's own (up to sign) for tilted attitudes, built here from
    rotation matrices by hand; /pose/state carries roll, pitch and their rates; a pose without
    an attitude (the sim's truth, older sources) gives the yaw-only quaternion and no fields."""
    import math

    from pilot.highlevel.pose import pose_from_t265
    from pilot.recorder import messages as m

    def rot(axis, a):
        c, s = math.cos(a), math.sin(a)
        i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
        r = np.eye(3)
        r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
        return r

    rng = np.random.default_rng(4)
    for _ in range(50):
        yaw, pitch, roll = rng.uniform(-3, 3), rng.uniform(-1.2, 1.2), rng.uniform(-3, 3)
        r = rot("y", yaw) @ rot("x", pitch) @ rot("z", roll)
        # the quaternion of r (w >= 0; r is never a half-turn here with probability 1)
        w = math.sqrt(max(0.0, 1 + np.trace(r))) / 2
        q = (w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w))
        if w < 0.1:
            continue  # numerically poor branch of this textbook formula: skip rather than trust
        pose = pose_from_t265((0.1, 1.0, -0.2), q, (0.0, 0.0, 0.0), (0.3, -0.2, 0.1))
        o = m.orientation(pose)
        got = np.array([o["w"], o["x"], o["y"], o["z"]])
        assert abs(abs(float(got @ np.array(q))) - 1.0) < 1e-9  # the same rotation
        st = m.pose_state(0, pose)
        assert (st["roll"], st["pitch"]) == (pytest.approx(roll), pytest.approx(pitch))
        assert {"roll_rate", "pitch_rate"} <= set(st)
    flat = Pose((0.0, 1.0, 0.0), yaw=0.4)
    o = m.orientation(flat)
    assert (o["x"], o["z"]) == (0.0, 0.0) and o["y"] == pytest.approx(math.sin(0.2))
    assert not {"roll", "pitch", "roll_rate", "pitch_rate"} & set(m.pose_state(0, flat))
