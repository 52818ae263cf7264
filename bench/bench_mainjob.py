"""Main-job benchmark: MCAP -> LeRobot conversion with video, before and after, in one run.

On the same recordings (default: 3 synthetic-human flights with the FPV camera, as the main job
records them: 2 circles and a hover), three conversions:
- before: today's settings up to this change, lerobot's defaults: a PNG per frame, AV1 (libsvtav1,
  crf 30, preset 12) at the end of each episode, one process;
- after, one process: lerobot's streaming encoder, H.264 crf 18 ultrafast (ConvertConfig's defaults);
- after, in parallel: the same on one process per core (shards merged by lerobot's aggregate).
Figures: frames/s (wall), CPU ms per frame (the writers' processes, all threads: steadier than wall
on a shared machine) and the PSNR of the decoded video against the recorded frames it holds.
Also the FPV render cost per frame (sim.camera at the dataset's 128 x 96), the recording's other
big CPU item.

Run: .venv/bin/python -m bench.bench_mainjob [--recordings DIR] [--flights 3] [--keep DIR]
The machine's 2 cores are shared with other work while this runs: wall figures are upper bounds.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench.common import Row, write_result

# today's settings before this change: lerobot's own default writer and encoder
BEFORE = {"video_codec": "libsvtav1", "video_crf": 30, "video_preset": None, "video_streaming": False, "workers": 1}


def record(out: Path, flights: int) -> list[str]:
    """Flights as the main job records them (train.demo): circles of one lap, then a 15 s hover."""
    from pilot.highlevel.planner.missions import CircleMission, HoverMission
    from sim.cli_record import record_episode
    from sim.human import SyntheticHuman

    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(flights):
        hover = k == flights - 1 and flights > 1
        name, mission, dur = ("hover", HoverMission(duration_s=15.0), 15.0) if hover else \
            ("circle", CircleMission(laps=1.0), None)
        p = out / f"{name}_{k:03d}.mcap"
        record_episode(p, SyntheticHuman(skill=0.7), mission, k, dur, True, extra_metadata={"task": f"fly the {name} mission"})
        paths.append(str(p))
    return paths


def recorded_frames(paths: list[str], cfg) -> np.ndarray:
    """The recorded FPV frame each dataset frame holds (the converter's own resampling), in order."""
    from pilot.recorder import read_recording
    from pilot.recorder.messages import decode_image
    from train.convert import (
        CONVERTED_TOPICS,
        ConversionReport,
        _fit,
        episodes_of,
        flight_streams,
        resample,
    )

    out = []
    for p in paths:
        fs = flight_streams(read_recording(p, topics=CONVERTED_TOPICS), ConversionReport(), True)
        for a, b in episodes_of(fs, cfg, ConversionReport()):
            idx = resample(fs, a, b, cfg.fps)["image_index"]
            cache = {i: _fit(decode_image(fs.images[i][1]), cfg.image_size) for i in np.unique(idx)}
            out += [cache[i] for i in idx]
    return np.stack(out)


def video_frames(root: Path) -> np.ndarray:
    """Every frame of the dataset's video, decoded by PyAV (independent of lerobot's loader)."""
    import av

    frames = []
    for path in sorted((root / "videos").rglob("*.mp4")):
        with av.open(str(path)) as c:
            frames += [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    return np.stack(frames)


def psnr_db(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(mean, min) over frames of the PSNR (dB) of b against a, uint8 images."""
    err = ((a.astype(np.float64) - b.astype(np.float64)) ** 2).reshape(len(a), -1).mean(axis=1)
    p = 10.0 * np.log10(255.0 ** 2 / np.maximum(err, 1e-12))
    return float(p.mean()), float(p.min())


def render_ms(frames: int = 300) -> float:
    """CPU ms per FPV frame of sim.camera at the dataset's size (llvmpipe here: no GPU)."""
    from sim.camera import CameraConfig, FpvCamera
    from sim.drone import DronePhysics

    ph = DronePhysics()
    ph.reset("hover")
    cam = FpvCamera(ph, CameraConfig(width=128, height=96))
    cam.step(0.0)  # the GL context
    t = time.process_time()
    for k in range(frames):
        cam.step(k / 30.0)
    cam.close()
    return (time.process_time() - t) / frames * 1e3


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--recordings", default=None, help="folder of *.mcap to convert (default: record --flights)")
    ap.add_argument("--flights", type=int, default=3)
    ap.add_argument("--keep", default=None, help="keep the recordings and datasets here")
    args = ap.parse_args(argv)
    from sim.parallel import default_workers
    from train.convert import ConvertConfig, convert

    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_mainjob_"))
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    paths = sorted(str(p) for p in Path(args.recordings).glob("*.mcap")) if args.recordings else \
        record(work / "recordings", args.flights)
    record_s = time.perf_counter() - t0
    cores = default_workers()
    runs = {"before": ConvertConfig(**BEFORE), "after, 1 process": ConvertConfig(),
            f"after, {cores} processes": ConvertConfig(workers=cores)}
    res = {}
    truth = None
    for name, cfg in runs.items():
        root = work / ("ds_" + name.replace(",", "").replace(" ", "_"))
        t = time.perf_counter()
        rep = convert(paths, root, cfg, overwrite=True, progress=lambda m: None)
        wall = time.perf_counter() - t
        if truth is None:
            truth = recorded_frames(paths, replace(cfg, workers=1))
        decoded = video_frames(root)
        assert decoded.shape == truth.shape, (name, decoded.shape, truth.shape)
        res[name] = {"wall_s": wall, "frames": rep.frames, "fps": rep.frames / wall, "cpu_ms": 1e3 * rep.cpu_s / rep.frames,
                     "psnr": psnr_db(truth, decoded), "mb": sum(p.stat().st_size for p in (root / "videos").rglob("*.mp4")) / 1e6,
                     "steps": rep.wall_s}
        print(f"bench_mainjob: {name}: {res[name]}", file=sys.stderr, flush=True)
    before = res["before"]
    rows = []
    for name, r in res.items():
        if name == "before":
            continue
        rows.append(Row(f"conversion throughput ({name})", r["fps"], "frames/s", baseline=before["fps"],
                        baseline_name="before: PNG + AV1, 1 process",
                        notes=f"{r['frames']} frames; convert {r['steps'].get('convert', 0):.1f} s, merge "
                              f"{r['steps'].get('merge', 0):.1f} s; wall time on a shared machine"))
        rows.append(Row(f"conversion CPU per frame ({name})", r["cpu_ms"], "ms", baseline=before["cpu_ms"],
                        baseline_name="before", higher_is_better=False,
                        notes="the writer processes' CPU, every thread (lerobot's encoder thread too)"))
        rows.append(Row(f"video PSNR vs recorded frames ({name})", r["psnr"][0], "dB", baseline=before["psnr"][0],
                        baseline_name="before (AV1 crf 30)", goal=">= before - 0.5 dB",
                        goal_met=r["psnr"][0] >= before["psnr"][0] - 0.5,
                        notes=f"min over frames {r['psnr'][1]:.1f} dB (before {before['psnr'][1]:.1f}); video "
                              f"{r['mb']:.2f} MB (before {before['mb']:.2f})"))
    rows.append(Row("FPV render CPU per frame (128 x 96)", render_ms(), "ms",
                    notes="sim.camera through MuJoCo EGL on llvmpipe; 30 per s of flight"))
    write_result("mainjob", rows, {"recordings": paths, "record_s": record_s, "cores": cores, "runs": res,
                                   "note": "2 shared CPU cores; other sessions were running"})
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
