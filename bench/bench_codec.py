"""Codec benchmark: SBUS/CRSF single-frame encode/decode, parser throughput, and the
vectorized SBUS decoder against the per-frame loop measured in the same run.

Run: .venv/bin/python -m bench.bench_codec
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from bench.common import Row, write_result
from pilot.rc import crsf, sbus

REPEATS = 7
SEED = 1


def _median_time(fn, repeats: int = REPEATS) -> float:
    """Median wall time (s) of fn() over `repeats` runs (one warm-up run first)."""
    fn()
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - t0)
    return statistics.median(runs)


def main() -> None:
    rng = np.random.default_rng(SEED)
    n_single = 5000
    raws = rng.integers(173, 1812, size=(n_single, 16)).tolist()
    sbus_frames = [sbus.encode_raw(r) for r in raws]
    crsf_frames = [crsf.encode_raw(r) for r in raws]
    rc_frames = [sbus.decode_frame(f) for f in sbus_frames]

    def us_per(fn_over_all) -> float:
        return _median_time(fn_over_all) / n_single * 1e6

    rows = [
        Row("sbus decode_frame", us_per(lambda: [sbus.decode_frame(f) for f in sbus_frames]), "us/frame",
            higher_is_better=False, goal="< 100 us (7 ms frame period)"),
        Row("sbus encode_frame", us_per(lambda: [sbus.encode_frame(f) for f in rc_frames]), "us/frame",
            higher_is_better=False, goal="< 100 us (7 ms frame period)"),
        Row("crsf decode_frame", us_per(lambda: [crsf.decode_frame(f) for f in crsf_frames]), "us/frame",
            higher_is_better=False, goal="< 100 us (1 ms at 1000 Hz)"),
        Row("crsf encode_frame", us_per(lambda: [crsf.encode_frame(f) for f in rc_frames]), "us/frame",
            higher_is_better=False, goal="< 100 us (1 ms at 1000 Hz)"),
    ]
    for r in rows:
        r.goal_met = r.value < 100.0

    # Parser throughput: 5000 back-to-back frames (no noise), fed in 64-byte reads
    # (a UART driver's typical FIFO/DMA chunk).
    chunk = 64
    sbus_stream = bytearray()
    for f in sbus_frames:
        sbus_stream += f
    crsf_stream = bytearray()
    for f in crsf_frames:
        crsf_stream += f
    sbus_stream, crsf_stream = bytes(sbus_stream), bytes(crsf_stream)

    def parse(parser_cls, data):
        def run():
            p = parser_cls()
            n = 0
            for i in range(0, len(data), chunk):
                n += len(p.feed(data[i : i + chunk]))
            assert n >= n_single - 1
        return run

    for name, cls, data, need in (
        ("sbus parser", sbus.SbusParser, sbus_stream, 1000 / 7),
        ("crsf parser", crsf.CrsfParser, crsf_stream, 1000.0),
    ):
        fps = n_single / _median_time(parse(cls, data))
        rows.append(Row(f"{name} throughput ({chunk}-byte chunks)", fps, "frames/s", goal=f">= 10x line rate ({need * 10:.0f}/s)",
                        goal_met=fps >= 10 * need))

    # Vectorized decode_many vs the per-frame decode_raw loop (same frames, same run).
    n_many = 20000
    many_raw = rng.integers(0, 2048, size=(n_many, 16)).tolist()
    block = b"".join(sbus.encode_raw(r, 0, 0x04) for r in many_raw)
    arr = np.frombuffer(block, dtype=np.uint8).reshape(n_many, 25)
    frames_list = [block[i * 25 : (i + 1) * 25] for i in range(n_many)]
    t_loop = _median_time(lambda: [sbus.decode_raw(f) for f in frames_list], repeats=5)
    t_vec = _median_time(lambda: sbus.decode_many(arr), repeats=REPEATS)
    assert sbus.decode_many(arr).raw.tolist() == [sbus.decode_raw(f)[0] for f in frames_list]
    loop_fps, vec_fps = n_many / t_loop, n_many / t_vec
    rows.append(Row("sbus decode_many", vec_fps, "frames/s", baseline=loop_fps, baseline_name="per-frame decode_raw loop",
                    goal=">= 50x the per-frame loop", goal_met=vec_fps >= 50 * loop_fps))

    write_result("codec", rows, {
        "repeats": REPEATS, "statistic": "median", "single_frames": n_single, "parser_chunk_bytes": chunk,
        "decode_many_frames": n_many, "seed": SEED,
    })


if __name__ == "__main__":
    main()
