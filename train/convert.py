"""MCAP recordings -> a LeRobot v3 dataset, through lerobot's own LeRobotDataset API.

    report = convert(["runs/episode_000.mcap", ...], "datasets/circle", ConvertConfig(fps=50))

Resampling (all streams are on the recorder's one clock, so no offsets are estimated):
- frame k of an episode is at t_k = t_start + k / fps;
- pose (/pose/state, 200 Hz): linear interpolation of position, velocity, yaw rate and the
  unwrapped yaw (then wrapped to (-pi, pi]); the attitude (observation.attitude: roll, pitch,
  their rates) likewise, roll and pitch unwrapped, where the recording has it (ConvertConfig.attitude);
- sticks, authority (/rc/fc, every RC frame, 7-14 ms), setpoint (/setpoint, 20 Hz), FPV
  frame (/camera/fpv, 30 Hz): zero-order hold, the newest sample at or before t_k: what the
  flight controller had at that instant. `action` is the sticks of the frames the mid-level
  sent to the FC: the human's sticks when the human flew, the cyber pilot's when it flew.
- Clock-alignment tolerance (documented in ConvertConfig): a held sample is at most
  `max_gap_s` old and pose samples are at most `max_gap_s` apart; a longer gap in a stream
  (dropout, clock jump) ends the episode there and a new one starts after it (counted).
  Against the FC's own view the action lags by at most one RC frame period plus the
  wire time (about 10 ms at 7 ms SBUS): the round-trip test checks exactly this.

Episodes: one per armed flight segment (the arm channel of /rc/rx high), cut at gaps;
segments shorter than `min_episode_s` are skipped and counted. Task string: the recording's
config "task" (e.g. "fly the circle mission"). control_source: 0 human, 1 pid, 2 policy
(train.features.CONTROL_SOURCES; the cyber pilot's kind is the config's "controller");
takeover: 1 at the first frame at or after each takeover event.

Video: each episode's FPV frames go to lerobot's streaming encoder as they are added (no PNG
file per frame written and read back), H.264 at crf 18 by default: about a tenth of the CPU
of lerobot's default AV1 per frame here, at a higher PSNR against the recorded frames
(bench/bench_mainjob.py measures both).

In parallel (`workers`): the flights are cut, in order, into shards balanced by file size;
worker processes (sim.parallel.process_map) convert one shard each into its own dataset and
lerobot's aggregate merges them in shard order into `root`: the same episodes, frames and
videos as one process writes (tests/train/test_convert.py compares them).

Interventions (ConvertConfig.interventions: train.features' `complementary_info.*` columns):
is_intervention is 1 on the frames the human flew (control_source 0) inside an intervention,
from a takeover switch event (channel 8 low while engaged) to the next engage (the hand-back;
`handback` is 1 at its first frame, as `takeover`); teleop_action is the receiver frames'
sticks (the human's transmitter, zero-order hold, whoever flew); policy_action is
/policy/shadow's would_be (deploy.cyber_pilot: what the policy flew or would have flown),
expert_action /expert/sticks (the sim's privileged expert), each held at most max_gap_s and
marked unknown (value 0, *_known 0) where older, missing or non-finite.

Bad input never passes silently: unfinished files are recovered (or refused with
allow_unfinished=False) and their losses reported; duplicate and out-of-order timestamps
are dropped/sorted and counted per stream; missing channels are errors naming the file.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from pilot.rc.channels import ChannelMap
from pilot.recorder import Recording, RecordingError, read_recording
from train.features import (ATTITUDE_KEY, CONTROL_SOURCES, DEFAULT_FPS, IMAGE_KEY, REPO_ID_FILE, VIDEO_BACKEND,
                            dataset_features)
from train.errors import TrainError
from train.quiet import library_output_hidden

ARM_ON_US = 1500.0  # the arm switch counts as on above this (us)
# the recording's topics the dataset is made of (the others are for Foxglove and analysis)
CONVERTED_TOPICS = ("/pose/state", "/setpoint", "/rc/fc", "/rc/rx", "/switch/events", "/camera/fpv", "/camera/fpv/raw",
                    "/sticks/human", "/sticks/command", "/authority",  # the last three: fallback without RC frames
                    "/policy/shadow", "/expert/sticks")  # interventions
# video codecs the converter offers (lerobot encoder names): H.264 (libx264) and AV1 (lerobot's default)
VIDEO_CODECS = ("h264", "libsvtav1")
# bytes of recordings from which ConvertConfig(workers=None) converts in parallel: a worker's
# imports (torch, lerobot) cost ~20 s of CPU here (no bytecode cache), ~8000 video frames' work
PARALLEL_MIN_BYTES = 40_000_000
# shards per worker process: small enough that the last ones even out the workers' finish
SHARDS_PER_WORKER = 4


class ConversionError(TrainError, ValueError):
    """A recording that cannot be converted (the text names the file and what is wrong)."""


@dataclass(frozen=True)
class ConvertConfig:
    # frames per second of the dataset
    fps: int = DEFAULT_FPS
    # write observation.images.fpv (needs /camera/fpv in every recording)
    video: bool = True
    # (height, width) of the dataset's images; recorded frames are resized to it
    image_size: tuple[int, int] = (96, 128)
    # s: shortest episode kept
    min_episode_s: float = 1.0
    # s: the clock-alignment tolerance: the oldest a held sample may be, and the largest gap
    # between pose samples; longer gaps split the episode
    max_gap_s: float = 0.1
    # split episodes at arm/disarm ("armed") or one episode per file ("file")
    split: str = "armed"
    # recover recordings that were never finished (else refuse them)
    allow_unfinished: bool = True
    # dataset's robot type (LeRobot metadata)
    robot_type: str = "cyberpilot_quad330"
    # the FPV video's encoder (lerobot's RGBEncoderConfig vcodec): "h264" or "libsvtav1" (AV1,
    # lerobot's default, ~10x the encoding CPU per frame here)
    video_codec: str = "h264"
    # constant rate factor (lower: better and bigger); h264 18: ~37.7 dB PSNR against the
    # recorded frames, above AV1 at lerobot's crf 30 (~36.8 dB)
    video_crf: int = 18
    # encoder speed preset: "ultrafast".."veryslow" (h264), 0..13 (AV1); None: the codec's default
    video_preset: str | int | None = "ultrafast"
    # frames from one keyframe to the next (lerobot's default 2: every frame decodes fast)
    video_gop: int = 2
    # frames go to lerobot's streaming encoder as they are added; False: lerobot writes a PNG
    # per frame and encodes them at the end of the episode (its default path)
    video_streaming: bool = True
    # processes converting side by side (the dataset is the same for any number); None: one
    # per core when the recordings hold PARALLEL_MIN_BYTES or more, else 1
    workers: int | None = 1
    # write the intervention features (train.features: is_intervention, teleop/policy/expert actions)
    interventions: bool = False
    # write observation.attitude (roll, pitch and their rates from /pose/state): True = every
    # recording must have it, False = never, None = when the recordings have it (recordings made
    # before the recorder logged it have not: the dataset then has no such feature, and a policy
    # that reads it refuses the dataset); recordings with and without it are never mixed
    attitude: bool | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.fps, int) and 1 <= self.fps <= 1000):
            raise ValueError(f"fps must be an integer in 1..1000, got {self.fps!r}")
        if not self.min_episode_s > 0 or not self.max_gap_s > 0:
            raise ValueError(f"min_episode_s and max_gap_s must be > 0 s, got {self.min_episode_s}, {self.max_gap_s}")
        if self.max_gap_s < 1.0 / self.fps:
            raise ValueError(f"max_gap_s ({self.max_gap_s} s) must be at least one frame (1/{self.fps} s)")
        if self.split not in ("armed", "file"):
            raise ValueError(f"split must be 'armed' or 'file', got {self.split!r}")
        if self.video_codec not in VIDEO_CODECS:
            raise ValueError(f"video_codec must be one of {VIDEO_CODECS}, got {self.video_codec!r}")
        if not (isinstance(self.video_crf, int) and 0 <= self.video_crf <= 63):
            raise ValueError(f"video_crf must be an integer in 0..63, got {self.video_crf!r}")
        if not (isinstance(self.video_gop, int) and self.video_gop >= 1):
            raise ValueError(f"video_gop must be an integer >= 1 frame, got {self.video_gop!r}")
        if self.workers is not None and not (isinstance(self.workers, int) and self.workers >= 1):
            raise ValueError(f"workers must be None (auto) or an integer >= 1, got {self.workers!r}")


@dataclass
class ConversionReport:
    files: int = 0
    episodes: int = 0
    frames: int = 0
    # s of flight converted, and per control source (frames / fps)
    duration_s: float = 0.0
    frames_by_source: dict[str, int] = field(default_factory=dict)
    takeovers: int = 0
    # (file, start s, end s) of each episode written, on the recording's clock
    spans: list[tuple[str, float, float]] = field(default_factory=list)
    skipped_short: list[str] = field(default_factory=list)
    recovered: list[str] = field(default_factory=list)  # unfinished files and what they lost
    duplicates: dict[str, int] = field(default_factory=dict)  # per stream, dropped
    out_of_order: dict[str, int] = field(default_factory=dict)  # per stream, sorted back
    gaps: list[str] = field(default_factory=list)  # gaps/clock jumps that split episodes
    warnings: list[str] = field(default_factory=list)
    # s of wall time: "convert" (read, resample, write; in parallel: all shards), "merge"
    # (lerobot's aggregate of the shards; 0 in one process); workers: processes used
    wall_s: dict[str, float] = field(default_factory=dict)
    workers: int = 1
    # s of CPU the writers used (all their threads; summed over the workers)
    cpu_s: float = 0.0

    def lines(self) -> list[str]:
        out = [f"{self.files} file(s) -> {self.episodes} episode(s), {self.frames} frames, {self.duration_s:.1f} s "
               f"(by source: {self.frames_by_source}), {self.takeovers} takeover(s)"]
        out += [f"recovered: {r}" for r in self.recovered]
        out += [f"skipped: {s}" for s in self.skipped_short]
        out += [f"gap: {g}" for g in self.gaps]
        if self.duplicates:
            out.append(f"duplicate timestamps dropped: {self.duplicates}")
        if self.out_of_order:
            out.append(f"out-of-order timestamps sorted: {self.out_of_order}")
        out += [f"warning: {w}" for w in self.warnings]
        return out


# --- pure core: streams and resampling -------------------------------------------------------


@dataclass
class Stream:
    """Samples of one recorded quantity: t (s, recording clock, sorted, unique), values (N, ...)."""

    t: np.ndarray
    values: np.ndarray


def clean_stream(t_ns: np.ndarray, values: np.ndarray, name: str, report: ConversionReport) -> Stream:
    """Sort by time (stable) and drop exact duplicate timestamps (keeping the first), counting both."""
    t_ns = np.asarray(t_ns, np.int64)
    back = int(np.sum(np.diff(t_ns) < 0)) if len(t_ns) > 1 else 0
    if back:
        report.out_of_order[name] = report.out_of_order.get(name, 0) + back
        order = np.argsort(t_ns, kind="stable")
        t_ns, values = t_ns[order], values[order]
    dup = np.zeros(len(t_ns), bool)
    if len(t_ns) > 1:
        dup[1:] = np.diff(t_ns) == 0
    if dup.any():
        report.duplicates[name] = report.duplicates.get(name, 0) + int(dup.sum())
        t_ns, values = t_ns[~dup], values[~dup]
    return Stream(t_ns.astype(np.float64) / 1e9, values)


def gap_segments(t: np.ndarray, max_gap_s: float) -> list[tuple[float, float]]:
    """[start, end] spans of t without a step longer than max_gap_s."""
    if len(t) == 0:
        return []
    cut = np.nonzero(np.diff(t) > max_gap_s)[0]
    starts = np.concatenate([[0], cut + 1])
    ends = np.concatenate([cut, [len(t) - 1]])
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, ends)]


def intersect(a: list[tuple[float, float]], b: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out = []
    for s0, e0 in a:
        for s1, e1 in b:
            s, e = max(s0, s1), min(e0, e1)
            if e > s:
                out.append((s, e))
    return sorted(out)


def hold_index(t: np.ndarray, tk: np.ndarray) -> np.ndarray:
    """Index of the newest sample at or before each tk (-1 if none)."""
    return np.searchsorted(t, tk, side="right") - 1


def interp_pose(pose: Stream, tk: np.ndarray) -> np.ndarray:
    """(K, 8) observation.state at tk: linear in position, velocity, yaw rate and unwrapped yaw."""
    v = pose.values
    out = np.empty((len(tk), 8))
    for j in (0, 1, 2, 3, 4, 5, 7):
        out[:, j] = np.interp(tk, pose.t, v[:, j])
    yaw = np.interp(tk, pose.t, np.unwrap(v[:, 6]))
    out[:, 6] = np.arctan2(np.sin(yaw), np.cos(yaw))
    return out


# --- reading a recording into streams --------------------------------------------------------


def _xyz(d: dict) -> list[float]:
    return [d["x"], d["y"], d["z"]]


# /pose/state's attitude fields, in ATTITUDE_NAMES order (pilot.recorder.schemas.POSE_STATE)
_ATTITUDE_FIELDS = ("roll", "pitch", "roll_rate", "pitch_rate")


def interp_attitude(att: Stream, tk: np.ndarray) -> np.ndarray:
    """(K, 4) observation.attitude at tk: linear in the rates and the unwrapped roll and pitch."""
    v = att.values
    out = np.empty((len(tk), 4))
    for j in (0, 1):
        a = np.interp(tk, att.t, np.unwrap(v[:, j]))
        out[:, j] = np.arctan2(np.sin(a), np.cos(a))
    for j in (2, 3):
        out[:, j] = np.interp(tk, att.t, v[:, j])
    return out


def _attitude_stream(msgs, name: str, report: ConversionReport) -> Stream | None:
    """/pose/state's attitude as a stream, or None where its messages do not all carry it."""
    have = sum(1 for _, m in msgs if "roll" in m)
    if have == 0:
        return None
    if have < len(msgs):
        report.warnings.append(f"{name}: /pose/state has the attitude in {have} of {len(msgs)} messages: "
                               "taken as a recording without it")
        return None
    return clean_stream(np.array([t for t, _ in msgs]), np.array([[m[k] for k in _ATTITUDE_FIELDS] for _, m in msgs]),
                        "attitude", report)


@dataclass
class FlightStreams:
    path: Path
    pose: Stream  # (N, 8) STATE_NAMES order
    sticks: Stream  # (N, 4) action, from the FC-side frames
    authority: Stream  # (N,) 0 human, 1 cyber
    armed: Stream  # (N,) bool, from the receiver's arm channel
    setpoint: Stream  # (N, 8) SETPOINT_NAMES order
    takeovers: np.ndarray  # s, times of takeover events
    images: list  # [(t_s, message dict)] or []
    task: str
    cyber_source: int  # CONTROL_SOURCES index of the cyber pilot
    interventions: "InterventionStreams | None" = None
    # (N, 4) ATTITUDE_NAMES order, on the pose's clock; None: /pose/state has no attitude
    attitude: Stream | None = None


@dataclass
class InterventionStreams:
    teleop: Stream  # (N, 4) the human's sticks (receiver frames, or /sticks/human without them)
    policy: Stream | None  # (N, 4) the policy's would-be sticks, NaN where it gave none
    expert: Stream | None  # (N, 4) the privileged expert's sticks (sim)
    takeovers: np.ndarray  # s: switch events "takeover"
    engages: np.ndarray  # s: switch events "engage"


def _sticks_of(msgs) -> np.ndarray:
    return np.array([[m.get("roll", math.nan), m.get("pitch", math.nan), m.get("throttle", math.nan),
                      m.get("yaw", math.nan)] for _, m in msgs], np.float64).reshape(-1, 4)


def intervention_streams(rec: Recording, report: ConversionReport, cmap: ChannelMap) -> InterventionStreams:
    rx = [(t, m) for t, m in rec.topic("/rc/rx") if m.get("channels_us")]
    if rx:
        ch = np.array([m["channels_us"] for _, m in rx], np.float64).reshape(-1, 16)
        teleop = clean_stream(np.array([t for t, _ in rx]), np.clip((ch[:, list(cmap.stick_indices)] - 1500.0) / 512.0,
                                                                    -1.0, 1.0), "teleop", report)
    elif rec.topic("/sticks/human"):
        msgs = rec.topic("/sticks/human")
        teleop = clean_stream(np.array([t for t, _ in msgs]), _sticks_of(msgs), "teleop", report)
    else:
        raise ConversionError(f"{rec.path}: interventions need the human's sticks (/rc/rx or /sticks/human)")
    shadow = rec.topic("/policy/shadow")
    policy = None
    if shadow:
        would = np.array([(m.get("would_be") or [math.nan] * 4) for _, m in shadow], np.float64).reshape(-1, 4)
        policy = clean_stream(np.array([t for t, _ in shadow]), would, "policy_action", report)
    else:
        report.warnings.append(f"{rec.path}: no /policy/shadow: policy_action unknown (record with the policy in "
                               "shadow_when_not_flying mode)")
    exp = rec.topic("/expert/sticks")
    expert = clean_stream(np.array([t for t, _ in exp]), _sticks_of(exp), "expert_action", report) if exp else None
    ev = rec.topic("/switch/events")
    return InterventionStreams(teleop, policy, expert,
                               np.array([t / 1e9 for t, m in ev if m["kind"] == "takeover"]),
                               np.array([t / 1e9 for t, m in ev if m["kind"] == "engage"]))


def flight_streams(rec: Recording, report: ConversionReport, need_images: bool,
                   interventions: bool = False) -> FlightStreams:
    fs = _flight_streams(rec, report, need_images)
    if interventions:
        cmap = ChannelMap.from_name(rec.config.get("channel_map", "AETR"))
        fs.interventions = intervention_streams(rec, report, cmap)
    return fs


def _flight_streams(rec: Recording, report: ConversionReport, need_images: bool) -> FlightStreams:
    name = str(rec.path)
    missing = [t for t in ("/pose/state", "/setpoint") if not rec.topic(t)]
    high_level_only = not rec.topic("/rc/fc") and not rec.topic("/rc/rx")
    if high_level_only and not (rec.topic("/sticks/human") and rec.topic("/authority")):
        missing.append("/rc/fc (or /rc/rx, or /sticks/human with /authority)")
    if need_images and not rec.topic("/camera/fpv") and not rec.topic("/camera/fpv/raw"):
        missing.append("/camera/fpv (convert with --no-video for flights without a camera)")
    if missing:
        raise ConversionError(f"{name}: missing channel(s) {missing}; present: {sorted({c.topic for c in rec.scan.channels.values()})}")
    cfg = rec.config
    try:
        cmap = ChannelMap.from_name(cfg.get("channel_map", "AETR"))
    except Exception as e:  # noqa: BLE001
        raise ConversionError(f"{name}: bad channel_map in the recording's config: {e}") from None
    arm_index = int(cfg.get("arm_channel", 5)) - 1

    msgs = rec.topic("/pose/state")
    pose = clean_stream(np.array([t for t, _ in msgs]), np.array(
        [[*_xyz(m["position"]), *_xyz(m["velocity"]), m["yaw"], m["yaw_rate"]] for _, m in msgs]), "pose", report)
    attitude = _attitude_stream(msgs, name, report)
    msgs = rec.topic("/setpoint")
    setpoint = clean_stream(np.array([t for t, _ in msgs]), np.array(
        [[*_xyz(m["position"]), m["yaw"], *_xyz(m["velocity"]), m["yaw_rate"]] for _, m in msgs]), "setpoint", report)
    if high_level_only:
        fs = _high_level_streams(rec, report, pose, setpoint, need_images)
        fs.attitude = attitude
        return fs
    fc_topic = "/rc/fc" if rec.topic("/rc/fc") else "/rc/rx"
    if fc_topic == "/rc/rx":
        report.warnings.append(f"{name}: no /rc/fc frames; actions come from the receiver frames")
    msgs = [(t, m) for t, m in rec.topic(fc_topic) if m.get("channels_us")]
    idx = cmap.stick_indices
    ch = np.array([m["channels_us"] for _, m in msgs], np.float64).reshape(-1, 16)
    sticks_v = np.clip((ch[:, list(idx)] - 1500.0) / 512.0, -1.0, 1.0)
    t_fc = np.array([t for t, _ in msgs])
    sticks = clean_stream(t_fc, sticks_v, "sticks", report)
    authority = clean_stream(t_fc, np.array([m["authority"] == "cyber" for _, m in msgs]), "authority_dup", report)
    report.duplicates.pop("authority_dup", None)
    report.out_of_order.pop("authority_dup", None)
    rx = [(t, m) for t, m in rec.topic("/rc/rx") if m.get("channels_us")] or msgs
    armed = clean_stream(np.array([t for t, _ in rx]),
                         np.array([m["channels_us"][arm_index] > ARM_ON_US and not m["failsafe"] for _, m in rx]),
                         "rx", report)
    takeovers = np.array([t / 1e9 for t, m in rec.topic("/switch/events") if m["kind"] == "takeover"])
    images = [(t / 1e9, m) for t, m in (rec.topic("/camera/fpv") or rec.topic("/camera/fpv/raw"))] if need_images else []
    images.sort(key=lambda x: x[0])
    task, cyber = _flight_meta(rec)
    return FlightStreams(rec.path, pose, sticks, authority, armed, setpoint, takeovers, images, task, cyber,
                         attitude=attitude)


def _flight_meta(rec: Recording) -> tuple[str, int]:
    cfg = rec.config
    controller = str(cfg.get("controller", "pid"))
    cyber = CONTROL_SOURCES.index(controller) if controller in CONTROL_SOURCES else 1
    task = cfg.get("task") or (f"fly the {cfg['mission']} mission" if cfg.get("mission") else "fly the drone")
    return task, cyber


def _high_level_streams(rec: Recording, report: ConversionReport, pose: Stream, setpoint: Stream,
                        need_images: bool) -> FlightStreams:
    """No RC frames (a high-level recorder alone, the mid-level in another process): the
    action is the human's sticks from the mid-level's status (/sticks/human, 100 Hz) while
    the human flew, and the control task's output (/sticks/command) while the cyber pilot
    did (/authority). Arming is not known: the flight is one episode, cut at gaps."""
    name = str(rec.path)
    report.warnings.append(f"{name}: no RC frames; actions from /sticks/human and /sticks/command (mid-level "
                           "status, 100 Hz), arming unknown")

    def sticks_stream(topic: str, label: str) -> Stream:
        msgs = rec.topic(topic)
        return clean_stream(np.array([t for t, _ in msgs], np.int64).reshape(-1),
                            np.array([[m["roll"], m["pitch"], m["throttle"], m["yaw"]] for _, m in msgs]).reshape(-1, 4),
                            label, report)

    human = sticks_stream("/sticks/human", "sticks")
    command = sticks_stream("/sticks/command", "command") if rec.topic("/sticks/command") else None
    auth_msgs = [(t, m) for t, m in rec.topic("/authority") if m.get("authority")]
    auth = clean_stream(np.array([t for t, _ in auth_msgs], np.int64), np.array([m["authority"] == "cyber"
                        for _, m in auth_msgs]), "authority", report)  # fmt: skip
    ia = hold_index(auth.t, human.t)
    cyber = np.where(ia >= 0, auth.values[np.maximum(ia, 0)], False)
    values = human.values.copy()
    if cyber.any():
        if command is None:
            raise ConversionError(f"{name}: the cyber pilot flew but /sticks/command was not recorded")
        ic = hold_index(command.t, human.t)
        ok = cyber & (ic >= 0)
        values[ok] = command.values[ic[ok]]
    takeovers = np.array([t / 1e9 for t, m in rec.topic("/switch/events") if m["kind"] == "takeover"])
    if not len(takeovers) and len(cyber) > 1:  # from the authority: cyber -> human
        takeovers = human.t[1:][cyber[:-1] & ~cyber[1:]]
    images = [(t / 1e9, m) for t, m in (rec.topic("/camera/fpv") or rec.topic("/camera/fpv/raw"))] if need_images else []
    images.sort(key=lambda x: x[0])
    task, cyber_source = _flight_meta(rec)
    return FlightStreams(rec.path, pose, Stream(human.t, values), Stream(human.t, cyber),
                         Stream(human.t, np.ones(len(human.t), bool)), setpoint, takeovers, images, task, cyber_source)


def _bool_segments(s: Stream) -> list[tuple[float, float]]:
    on = s.values.astype(bool)
    out, start = [], None
    for t, v in zip(s.t, on):
        if v and start is None:
            start = t
        elif not v and start is not None:
            out.append((start, t))
            start = None
    if start is not None:
        out.append((start, float(s.t[-1])))
    return out


def episodes_of(fs: FlightStreams, cfg: ConvertConfig, report: ConversionReport) -> list[tuple[float, float]]:
    """[start, end] (s) of each episode of a flight, after arm segments and gap cuts."""
    name = str(fs.path)
    spans = _bool_segments(fs.armed) if cfg.split == "armed" else [(float(fs.sticks.t[0]), float(fs.sticks.t[-1]))]
    if cfg.split == "armed" and not spans:
        report.warnings.append(f"{name}: never armed (arm channel low throughout): no episode")
    for label, s in (("pose", fs.pose), ("sticks", fs.sticks)):
        segs = gap_segments(s.t, cfg.max_gap_s)
        for (a0, a1), (b0, _) in zip(segs, segs[1:]):
            report.gaps.append(f"{name}: {label} stream has no samples from {a1:.3f} s to {b0:.3f} s "
                               f"({b0 - a1:.3f} s > {cfg.max_gap_s} s): episode split")
        spans = intersect(spans, segs)
    first = max(fs.pose.t[0], fs.sticks.t[0], fs.setpoint.t[0], fs.images[0][0] if fs.images else -math.inf)
    out = []
    for a, b in spans:
        a = max(a, first)
        if b - a < cfg.min_episode_s:
            if b > a or b > first:
                report.skipped_short.append(f"{name}: segment {a:.3f}..{b:.3f} s is {max(b - a, 0):.3f} s "
                                            f"< {cfg.min_episode_s} s minimum")
            continue
        out.append((a, b))
    return out


def resample(fs: FlightStreams, start: float, end: float, fps: int) -> dict[str, np.ndarray]:
    """Frames of one episode: times and every feature (see the module doc)."""
    n = int(math.floor((end - start) * fps + 1e-9)) + 1
    tk = start + np.arange(n) / fps
    out = {"t": tk, "observation.state": interp_pose(fs.pose, tk)}
    if fs.attitude is not None:
        out[ATTITUDE_KEY] = interp_attitude(fs.attitude, tk)
    for key, s in (("action", fs.sticks), ("observation.setpoint", fs.setpoint), ("cyber", fs.authority)):
        i = hold_index(s.t, tk)
        if (i < 0).any():
            raise ConversionError(f"{fs.path}: {key} has no sample before {tk[np.argmax(i < 0)]:.3f} s")
        out[key] = s.values[i]
        out[key + ".age"] = tk - s.t[i]
    out["control_source"] = np.where(out.pop("cyber").astype(bool), fs.cyber_source, 0).astype(np.int64)
    take = np.zeros(n, np.int64)
    for te in fs.takeovers:
        if start <= te <= end:
            take[min(n - 1, int(math.ceil((te - start) * fps - 1e-9)))] = 1
    out["takeover"] = take
    if fs.interventions is not None:
        out.update(_intervention_columns(fs.interventions, tk, out["control_source"], start, end, fps))
    if fs.images:
        it = np.array([t for t, _ in fs.images])
        out["image_index"] = hold_index(it, tk)
        out["image_index.age"] = tk - it[np.maximum(out["image_index"], 0)]
    return out


def _event_frame(te: float, start: float, n: int, fps: int) -> int:
    return min(n - 1, int(math.ceil((te - start) * fps - 1e-9)))


def _held(s: Stream | None, tk: np.ndarray, max_age_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(values (K, 4) with 0 where unknown, known (K,) 0/1): the newest sample at or before
    each tk, known when it is at most max_age_s old and finite."""
    if s is None or not len(s.t):
        return np.zeros((len(tk), 4)), np.zeros(len(tk))
    i = hold_index(s.t, tk)
    v = s.values[np.maximum(i, 0)]
    known = (i >= 0) & (tk - s.t[np.maximum(i, 0)] <= max_age_s) & np.isfinite(v).all(axis=1)
    return np.where(known[:, None], v, 0.0), known.astype(np.float64)


def _intervention_columns(iv: InterventionStreams, tk: np.ndarray, source: np.ndarray, start: float, end: float,
                          fps: int, max_age_s: float = 0.1) -> dict[str, np.ndarray]:
    """The intervention features of one episode's frames (the module doc)."""
    from train.features import (EXPERT_ACTION, EXPERT_ACTION_KNOWN, HANDBACK, INTERVENTION, POLICY_ACTION,
                                POLICY_ACTION_KNOWN, TELEOP_ACTION)

    n = len(tk)
    i = hold_index(iv.teleop.t, tk)
    if (i < 0).any():
        raise ConversionError(f"the human's sticks have no sample before {tk[np.argmax(i < 0)]:.3f} s")
    # inside an intervention: the newest of (takeover, engage) at or before the frame is a takeover
    it, ie = hold_index(iv.takeovers, tk), hold_index(iv.engages, tk)
    t_take = np.where(it >= 0, iv.takeovers[np.maximum(it, 0)] if len(iv.takeovers) else -np.inf, -np.inf)
    t_eng = np.where(ie >= 0, iv.engages[np.maximum(ie, 0)] if len(iv.engages) else -np.inf, -np.inf)
    inside = (t_take > t_eng) & (source == 0)
    hand = np.zeros(n, np.int64)
    for te in iv.engages:  # an engage after a takeover is a hand-back
        if start <= te <= end and len(iv.takeovers) and (iv.takeovers < te).any():
            hand[_event_frame(te, start, n, fps)] = 1
    pol, pol_known = _held(iv.policy, tk, max_age_s)
    exp, exp_known = _held(iv.expert, tk, max_age_s)
    return {INTERVENTION: inside.astype(np.float64), TELEOP_ACTION: iv.teleop.values[i], POLICY_ACTION: pol,
            POLICY_ACTION_KNOWN: pol_known, HANDBACK: hand, EXPERT_ACTION: exp, EXPERT_ACTION_KNOWN: exp_known}


def flight_files(flight) -> list[Path]:
    """One flight's files: a path, a list of paths, or "A.mcap+B.mcap" (several recorders of
    one flight on one clock, e.g. the mid-level process's RC frames and the high level's pose
    on board: both stamp time.monotonic, which is system-wide)."""
    if isinstance(flight, (list, tuple)):
        return [Path(p) for p in flight]
    p = Path(flight)
    if p.exists() or "+" not in str(flight):
        return [p]
    parts = [Path(x) for x in str(flight).split("+")]
    missing = [str(x) for x in parts if not x.exists()]
    if missing:
        raise ConversionError(f"{flight}: no such recording(s) {missing}")
    return parts


def merge_recordings(recs: list[Recording]) -> Recording:
    """Several recordings of one flight as one: messages merged per topic in time order;
    config and metadata from the first file that has them. Their clocks must be the same."""
    if len(recs) == 1:
        return recs[0]
    clocks = {r.clock for r in recs}
    if len(clocks) > 1:
        raise ConversionError(f"{[str(r.path) for r in recs]}: recordings of one flight must share a clock, "
                              f"got {sorted(clocks)}")
    topics: dict[str, list] = {}
    for r in recs:
        for name, msgs in r.topics.items():
            topics.setdefault(name, []).extend(msgs)
    for msgs in topics.values():
        msgs.sort(key=lambda x: x[0])
    metadata: dict = {}
    for r in recs:
        for k, v in r.metadata.items():
            metadata.setdefault(k, v)
    return Recording(recs[0].path, metadata, topics, recs[0].scan)


# --- the LeRobot edge --------------------------------------------------------------------------


def convert(paths: list[str | os.PathLike], root: str | os.PathLike, config: ConvertConfig | None = None,
            repo_id: str | None = None, overwrite: bool = False,
            progress: Callable[[str], None] | None = None) -> ConversionReport:
    """Convert recordings into a new LeRobot dataset at `root` (repo_id default "local/<name>")."""
    cfg = config or ConvertConfig()
    root = Path(root)
    say = progress or (lambda msg: print(f"convert: {msg}", file=sys.stderr, flush=True))
    if not paths:
        raise ConversionError("no recordings given")
    if root.exists():
        if not overwrite:
            raise ConversionError(f"{root} already exists; choose a new dataset folder or pass overwrite")
        shutil.rmtree(root)
    flights = [tuple(str(p) for p in flight_files(f)) for f in paths]
    repo_id = repo_id or f"local/{root.name}"
    workers = conversion_workers(cfg, flights)
    t0 = time.perf_counter()
    if workers == 1:
        report = write_dataset(ShardJob(tuple(flights), str(root), cfg, repo_id), say)
        report.wall_s = {"convert": time.perf_counter() - t0, "merge": 0.0}
    else:
        report = _convert_in_shards(flights, root, cfg, repo_id, workers, say)
    if report.episodes == 0:
        raise ConversionError(f"no episode came out of {len(paths)} recording(s): " + "; ".join(report.lines()[1:]))
    (root / REPO_ID_FILE).write_text(json.dumps({"repo_id": repo_id}) + "\n")
    return report


def conversion_workers(cfg: ConvertConfig, flights: list[tuple[str, ...]]) -> int:
    """Processes to convert with: cfg.workers, or (None) one per core for PARALLEL_MIN_BYTES of
    recordings or more; never more than there are flights."""
    from sim.parallel import default_workers

    n = cfg.workers
    if n is None:
        size = sum(Path(p).stat().st_size for f in flights for p in f if Path(p).exists())
        n = default_workers() if size >= PARALLEL_MIN_BYTES else 1
    return max(1, min(n, len(flights)))


def shard_groups(sizes: list[int], shards: int) -> list[range]:
    """Contiguous index ranges of the flights, `shards` of them (fewer if there are fewer
    flights), each cut where the running total of `sizes` (bytes) is nearest an equal share."""
    n = len(sizes)
    shards = max(1, min(shards, n))
    total = float(sum(sizes)) or 1.0
    cum = np.cumsum(sizes, dtype=np.float64)
    cuts = [0]
    for j in range(1, shards):
        c = int(np.argmin(np.abs(cum - total * j / shards))) + 1
        c = min(max(c, cuts[-1] + 1), n - (shards - j))  # every shard keeps at least one flight
        cuts.append(c)
    cuts.append(n)
    return [range(a, b) for a, b in itertools.pairwise(cuts)]


@dataclass(frozen=True)
class ShardJob:
    """One writer's part of a conversion: flights (each a tuple of its files) -> a dataset at root."""

    flights: tuple[tuple[str, ...], ...]
    root: str
    config: ConvertConfig
    repo_id: str


def _writer_options(cfg: ConvertConfig) -> dict:
    """LeRobotDataset.create's video options for cfg (none without video)."""
    if not cfg.video:
        return {}
    import av
    from lerobot.configs import RGBEncoderConfig

    # libx264's per-video summary is libav "info"; lerobot hands logging back to libav's own
    # printer after each video, which then prints it (warnings and errors still show)
    av.logging.set_libav_level(av.logging.WARNING)

    enc = RGBEncoderConfig(vcodec=cfg.video_codec, crf=cfg.video_crf, preset=cfg.video_preset, g=cfg.video_gop)
    # one encoder thread: the converter's processes already fill the cores; libx264's default
    # (1.5 threads per core) only adds frame latency at 128 x 96
    opts = {"rgb_encoder": enc, "encoder_threads": 1 if cfg.video_codec == "h264" else None}
    if cfg.video_streaming:
        # an unbounded queue: lerobot's encoder drops a frame when its queue is full for 0.1 s
        opts.update(streaming_encoding=True, encoder_queue_maxsize=0)
    return opts


def _quiet_libraries() -> None:
    """The user sees our one progress line per episode: datasets' per-episode "Map" bars and
    FFmpeg's muxer notes ("Starting second pass", "Auto-inserting ...") are errors-only here.
    An explicit HF_DATASETS_DISABLE_PROGRESS_BARS=0 in the environment still wins."""
    import av.logging
    from datasets.utils import disable_progress_bars

    if os.environ.get("HF_DATASETS_DISABLE_PROGRESS_BARS") is None:
        disable_progress_bars()
    av.logging.set_level(av.logging.ERROR)


def write_dataset(job: ShardJob, say: Callable[[str], None] | None = None) -> ConversionReport:
    """Read and check every flight of the job, then write them as a LeRobot dataset at job.root."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    os.environ.setdefault("SVT_LOG", "1")  # the AV1 encoder's per-video banner: errors only
    _quiet_libraries()

    from pilot.recorder.messages import decode_image

    cfg, root = job.config, Path(job.root)
    report = ConversionReport()
    cpu0 = time.process_time()
    # read and check everything first, so a bad file fails before anything is written
    flights = []
    for parts in job.flights:
        recs = []
        for p in parts:
            try:
                rec = read_recording(p, allow_unfinished=cfg.allow_unfinished, topics=CONVERTED_TOPICS)
            except RecordingError as e:
                raise ConversionError(str(e)) from None
            if not rec.scan.finished:
                s = rec.scan
                report.recovered.append(f"{p}: unfinished at offset {s.truncated_at} ({s.reason}); lost "
                                        f"{s.lost_bytes} bytes, {s.lost_chunks} chunk(s); kept {len(s.messages)} "
                                        f"messages up to {(s.last_time_ns or 0) / 1e9:.3f} s")
            recs.append(rec)
        rec = merge_recordings(recs)
        fs = flight_streams(rec, report, cfg.video, cfg.interventions)
        flights.append((fs, episodes_of(fs, cfg, report)))
        report.files += 1
    with_attitude = _with_attitude(cfg, [fs for fs, _ in flights])
    if not with_attitude:
        for fs, _ in flights:
            fs.attitude = None
    h, w = cfg.image_size
    features = dataset_features(with_video=cfg.video, image_shape=(h, w, 3), interventions=cfg.interventions,
                                attitude=with_attitude)
    ds = LeRobotDataset.create(job.repo_id, cfg.fps, features, root=root, robot_type=cfg.robot_type,
                               use_videos=cfg.video, video_backend=VIDEO_BACKEND, **_writer_options(cfg))
    try:
        for fs, spans in flights:
            for start, end in spans:
                fr = resample(fs, start, end, cfg.fps)
                frames = _frames(fs, fr, cfg, decode_image)
                for frame in frames:
                    ds.add_frame(frame)
                ds.save_episode()
                n = len(fr["t"])
                report.episodes += 1
                report.frames += n
                report.duration_s += n / cfg.fps
                report.takeovers += int(fr["takeover"].sum())
                report.spans.append((str(fs.path), float(fr["t"][0]), float(fr["t"][-1])))
                for k, name in enumerate(CONTROL_SOURCES):
                    c = int(np.sum(fr["control_source"] == k))
                    if c:
                        report.frames_by_source[name] = report.frames_by_source.get(name, 0) + c
                if say is not None:
                    say(_episode_line(report.episodes, fs.path, start, end, n))
    finally:
        ds.finalize()
    report.cpu_s = time.process_time() - cpu0
    return report


def _with_attitude(cfg: ConvertConfig, flights: list[FlightStreams]) -> bool:
    """Whether the dataset gets observation.attitude (ConvertConfig.attitude); ConversionError
    for recordings with and without it together, or without it where it is required."""
    if cfg.attitude is False:
        return False
    without = [str(fs.path) for fs in flights if fs.attitude is None]
    if not without:
        return True
    if cfg.attitude is None and len(without) == len(flights):
        return False
    why = "attitude was required" if cfg.attitude else "other recordings have it"
    raise ConversionError(f"{len(without)} recording(s) have no attitude in /pose/state ({why}): {without[:3]}"
                          f"{' ...' if len(without) > 3 else ''}; convert them apart, or pass --no-attitude")


def _episode_line(k: int, path, start: float, end: float, n: int) -> str:
    return f"episode {k}: {Path(path).name} {start:.2f}..{end:.2f} s, {n} frames"


def _write_shard(job: ShardJob) -> ConversionReport:
    """A worker's shard (module level: sim.parallel.process_map pickles it)."""
    return write_dataset(job)


def merge_reports(reports: list[ConversionReport]) -> ConversionReport:
    """One report for shards converted apart, in their order."""
    out = ConversionReport()
    for r in reports:
        out.files += r.files
        out.episodes += r.episodes
        out.frames += r.frames
        out.duration_s += r.duration_s
        out.takeovers += r.takeovers
        out.cpu_s += r.cpu_s
        for mine, theirs in ((out.frames_by_source, r.frames_by_source), (out.duplicates, r.duplicates),
                             (out.out_of_order, r.out_of_order)):
            for k, v in theirs.items():
                mine[k] = mine.get(k, 0) + v
        for name in ("spans", "skipped_short", "recovered", "gaps", "warnings"):
            getattr(out, name).extend(getattr(r, name))
    return out


def _same_attitude(shards: list[Path]) -> None:
    """Shards decide apart whether they hold observation.attitude (ConvertConfig.attitude None):
    one with it and one without cannot merge, so that is the mixed recordings' error."""
    have = [ATTITUDE_KEY in json.loads((p / "meta" / "info.json").read_text())["features"] for p in shards]
    if any(have) and not all(have):
        without = [str(p.name) for p, h in zip(shards, have) if not h]
        raise ConversionError(f"some recordings have the attitude in /pose/state and others not (shards without it: "
                              f"{without}); convert them apart, or pass --no-attitude")


def _convert_in_shards(flights: list[tuple[str, ...]], root: Path, cfg: ConvertConfig, repo_id: str,
                       workers: int, say: Callable[[str], None]) -> ConversionReport:
    """Shards converted by `workers` processes into a scratch folder beside root, then merged
    in order into root by lerobot's aggregate; the scratch folder goes either way."""
    from sim.parallel import process_map
    from train.dataset_tools import merge

    sizes = [sum(Path(p).stat().st_size for p in f) for f in flights]
    groups = shard_groups(sizes, SHARDS_PER_WORKER * workers)
    scratch = root.parent / f".{root.name}.shards"
    shutil.rmtree(scratch, ignore_errors=True)
    jobs = [ShardJob(tuple(flights[i] for i in g), str(scratch / f"shard-{k:03d}"), cfg, repo_id)
            for k, g in enumerate(groups)]
    reports: list[ConversionReport] = []
    episodes = 0

    def done(k: int, r: ConversionReport) -> None:
        nonlocal episodes
        reports.append(r)
        for path, a, b in r.spans:
            episodes += 1
            say(_episode_line(episodes, path, a, b, int(round((b - a) * cfg.fps)) + 1))

    say(f"{len(flights)} flights in {len(jobs)} shards on {workers} processes")
    t0 = time.perf_counter()
    try:
        process_map(_write_shard, jobs, workers, on_result=done)
        t1 = time.perf_counter()
        full = [Path(j.root) for j, r in zip(jobs, reports) if r.episodes]
        _same_attitude(full)
        if full:
            _quiet_libraries()
            with library_output_hidden():  # lerobot's aggregate draws its own tqdm bar
                merge(full, root, repo_id)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    report = merge_reports(reports)
    report.wall_s = {"convert": t1 - t0, "merge": time.perf_counter() - t1}
    report.workers = workers
    return report


def _frames(fs: FlightStreams, fr: dict, cfg: ConvertConfig, decode_image):
    n = len(fr["t"])
    state = fr["observation.state"].astype(np.float32)
    sp = fr["observation.setpoint"].astype(np.float32)
    act = fr["action"].astype(np.float32)
    att = fr[ATTITUDE_KEY].astype(np.float32) if ATTITUDE_KEY in fr else None
    from train.features import HANDBACK, intervention_features

    intervention_keys = tuple(intervention_features()) if fs.interventions is not None else ()
    img_cache: dict[int, np.ndarray] = {}
    for k in range(n):
        frame = {"observation.state": state[k], "observation.setpoint": sp[k], "action": act[k],
                 "control_source": np.array([fr["control_source"][k]], np.int64),
                 "takeover": np.array([fr["takeover"][k]], np.int64), "task": fs.task}  # fmt: skip
        if att is not None:
            frame[ATTITUDE_KEY] = att[k]
        for key in intervention_keys:
            frame[key] = np.asarray(fr[key][k], np.int64 if key == HANDBACK else np.float32).reshape(-1)
        if cfg.video:
            i = int(fr["image_index"][k])
            if i < 0:
                raise ConversionError(f"{fs.path}: no FPV frame before {fr['t'][k]:.3f} s")
            if i not in img_cache:
                img_cache.clear()
                img_cache[i] = _fit(decode_image(fs.images[i][1]), cfg.image_size)
            frame[IMAGE_KEY] = img_cache[i]
        yield frame


def _fit(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    h, w = size
    if img.shape[:2] == (h, w):
        return img
    import cv2

    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
