"""Policy benchmark: one guarded policy tick on one thread, onnxruntime (deploy.runtime) against
torch eager on the same model, and the memory of the on-board process.

A tick = prepare the inputs (pose, setpoint -> the preallocated float32 buffers; normalization
is in the graph), infer, guard (deploy.guard.Guard.check: finite, clamps, tilt, envelope, rate
limit). The torch baseline runs the very same nn.Module the ONNX file was exported from
(train.policies' MLP and history policies; a small CNN on a 96 x 128 RGB image defined here),
on the same buffers (torch.from_numpy, no copy), under inference_mode, one intra-op and one
inter-op thread, with the same guard: only the inference differs. They run in alternating
blocks of 500 ticks, so they share whatever else the machine is doing.

Image tick (issue 17's goal: p99 <= 2 ms under SCHED_FIFO): the cnn policy the project trains
(train.policies.CnnPolicy, 48 x 64 RGB, its 4 past commands and the T265 attitude as the
visual task's recipe has them, exported by train.export.write_onnx with its ImageSpec)
with a new camera frame on every tick: the frame (96 x 128 RGB, the recordings' camera) is
written to the shared "image", then prepare resizes it to the contract's size (INTER_AREA),
checks it is neither stale nor frozen and scales it to CHW 0..1, then inference, then the
guard. Torch eager runs the same module on the same prepared buffers.

Memory: resident set (VmRSS after the run, VmHWM peak) of a fresh process that flies 2000
guarded ticks with the PID beside the policy: the on-board one (pilot + deploy +
onnxruntime, torch made unimportable), against a process doing the same with torch eager.

Passes: back-to-back ticks under SCHED_FIFO (priority 40, as the high-level unit runs the
control thread; the goal is judged here), the same with 1 ms of sleep between tick pairs (a
control thread sleeps between its ticks: caches are cold when it wakes), and back-to-back at
normal priority. Without CAP_SYS_NICE only the normal pass runs. On a shared machine the
normal-priority p99 includes preemption by other processes (the load average is recorded).

Run: .venv/bin/python -m bench.bench_policy [--ticks 5000] [--priority 40]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

from bench.common import Row, write_result

P99_GOAL_US = 150.0
IMAGE_P99_GOAL_US = 2000.0  # issue 17: one image tick (frame in, preprocessing, inference, guard)
BLOCK = 500  # ticks per backend before switching
SPEEDUP_GOAL = 2.0


def log(msg: str) -> None:
    print(f"bench_policy: {msg}", file=sys.stderr, flush=True)


# --- models (torch, exported to ONNX with a contract) -------------------------------------


def small_cnn(history: int = 1):
    """A small CNN on the FPV image (3 x 96 x 128, 0..1) plus state and setpoint: three
    stride-2 3x3 convs (16, 32, 32) with ReLU, global average pool, concatenated with the raw
    frames, a 64-unit Tanh layer, 4 sticks (Tanh)."""
    import torch
    from torch import nn

    class SmallCnn(nn.Module):
        def __init__(self):
            super().__init__()
            self.conv = nn.Sequential(nn.Conv2d(3, 16, 3, 2, 1), nn.ReLU(), nn.Conv2d(16, 32, 3, 2, 1), nn.ReLU(),
                                      nn.Conv2d(32, 32, 3, 2, 1), nn.ReLU(), nn.AdaptiveAvgPool2d(1), nn.Flatten())
            self.head = nn.Sequential(nn.Linear(32 + 16 * history, 64), nn.Tanh(), nn.Linear(64, 4), nn.Tanh())

        def forward(self, state, setpoint, image):
            obs = torch.cat((state, setpoint), dim=2).flatten(1)
            return self.head(torch.cat((self.conv(image), obs), dim=1))

    return SmallCnn()


def export(module, contract, path: Path, with_image: bool) -> None:
    import onnx
    import torch

    from deploy.contract import CONTRACT_KEY

    H = contract.history
    ex = [torch.zeros(1, H, 8), torch.zeros(1, H, 8)]
    names = ["state", "setpoint"]
    if with_image:
        ex.append(torch.zeros(1, 3, contract.image.height, contract.image.width))
        names.append("image")
    axes = {n: {0: "batch"} for n in names + ["action"]}
    with torch.no_grad():
        torch.onnx.export(module, tuple(ex), str(path), input_names=names, output_names=["action"],
                          dynamic_axes=axes, opset_version=17, dynamo=False)
    m = onnx.load(str(path))
    e = m.metadata_props.add()
    e.key, e.value = CONTRACT_KEY, contract.to_json()
    onnx.checker.check_model(m)
    onnx.save(m, str(path))


def build_models(out: Path) -> dict:
    """name -> (torch module, onnx path, contract)."""
    import torch

    from train import synthetic_models as syn
    from train.policies import build_policy

    torch.manual_seed(0)
    models = {}
    for name, ptype, hist in (("mlp", "mlp", 1), ("history", "history", 10)):
        m = build_policy(ptype, history=hist).eval()
        c = syn.contract_for(ptype, history=hist, source_dataset="bench (random weights)")
        p = out / f"{name}.onnx"
        export(m, c, p, False)
        models[name] = (m, p, c)
    c = syn.contract_for("cnn", source_dataset="bench (random weights)")
    m = small_cnn().eval()
    p = out / "cnn.onnx"
    export(m, c, p, True)
    models["cnn"] = (m, p, c)
    models["cnn_policy"] = cnn_policy_model(out)
    return models


CAMERA_SHAPE = (96, 128, 3)  # the recordings' camera frame (sim/cli_record.py, train.visual_task)


def cnn_policy_model(out: Path):
    """(module, onnx path, contract) of the project's cnn policy (random weights, eval mode)."""
    import dataclasses

    import torch

    from deploy.contract import ATTITUDE_NAMES, ImageSpec
    from train import synthetic_models as syn
    from train.export import write_onnx
    from train.policies import DEFAULT_IMAGE_SIZE, build_policy

    torch.manual_seed(0)
    # the visual task's recipe (README): its own 4 past commands 0.5 s apart and the T265's
    # attitude as inputs too
    m = build_policy("cnn", history=1, hidden=(128,), image_size=DEFAULT_IMAGE_SIZE, command_history=4,
                     command_period_s=0.5, attitude=True).eval()
    c = dataclasses.replace(syn.contract_for("cnn", source_dataset="bench (random weights)"),
                            image=ImageSpec(height=DEFAULT_IMAGE_SIZE[0], width=DEFAULT_IMAGE_SIZE[1]),
                            command_history=4, command_period_s=0.5, attitude_names=ATTITUDE_NAMES)
    p = write_onnx(m, c, out / "cnn_policy.onnx")
    return m, p, c


# --- tick timing ---------------------------------------------------------------------------


def time_ticks(module, path: Path, ticks: int, seed: int = 0, gap_s: float = 0.0) -> dict:
    """ticks of each backend in alternating blocks, gap_s of sleep before each tick (a control
    thread sleeps between its ticks; so does the loop, leaving the CPU to others)."""
    import torch

    from deploy.guard import Guard
    from deploy.runtime import OnnxPolicy
    from pilot.highlevel.shared import Attitude, Pose, Setpoint, Sticks, high_level_state

    state = high_level_state()
    pol = OnnxPolicy(path, state=state)
    c = pol.contract
    rng = np.random.default_rng(seed)
    if c.image is not None:
        state.write("image", rng.integers(0, 256, (c.image.height, c.image.width, 3), dtype=np.uint8), t=0.0)
    # the cnn policy: a new camera frame every tick (frame in -> resize -> CHW in prepare)
    camera = [rng.integers(0, 256, CAMERA_SHAPE, dtype=np.uint8) for _ in range(8)] \
        if c.image is not None and (c.image.height, c.image.width) != CAMERA_SHAPE[:2] else None
    clock = [0.0]

    def frame_in() -> None:
        if camera is not None:
            clock[0] += 1.0 / 30.0
            state.write("image", camera[int(clock[0] * 30.0) % len(camera)], t=clock[0])

    g_ort, g_torch = Guard(), Guard()
    start = Sticks(throttle=-0.2)
    g_ort.start(start)
    g_torch.start(start)
    pol.engage(start)  # seeds its past commands (command_history), as the guard's engage does
    feeds = [torch.from_numpy(pol._state_in), torch.from_numpy(pol._setpoint_in)]  # the same buffers, no copy
    if pol._image_in is not None:
        feeds.append(torch.from_numpy(pol._image_in))
    if pol._past_in is not None:
        feeds.append(torch.from_numpy(pol._past_in))
    if pol._attitude_in is not None:  # (the module's argument after past_action)
        feeds.append(torch.from_numpy(pol._attitude_in))
    poses = [Pose(tuple(rng.normal(0, 0.05, 3) + (0, 1, 0)), tuple(rng.normal(0, 0.1, 3)), float(rng.normal(0, 0.05)),
                  float(rng.normal(0, 0.05)), Attitude(*rng.normal(0, 0.05, 4).tolist()))
             for _ in range(256)]  # fmt: skip
    sp = Setpoint((0.0, 1.0, 0.0))
    dt = 0.01

    def ort_tick(pose, new_frame=True):
        if new_frame:
            frame_in()
        pol.prepare(pose, sp, dt)
        t0 = time.perf_counter()
        a = pol.session.run(pol._outputs, pol._feeds)[0][0]
        inf = time.perf_counter() - t0
        if pol._commands is not None:  # kept for the next ticks' past commands, as OnnxPolicy.run does
            pol._commands.push_action(pol._clock, a)
        return g_ort.check(a, inf, pose, sp, dt)

    def torch_tick(pose, new_frame=True):
        if new_frame:
            frame_in()
        pol.prepare(pose, sp, dt)
        t0 = time.perf_counter()
        with torch.inference_mode():
            a = module(*feeds).numpy()[0]
        inf = time.perf_counter() - t0
        return g_torch.check(a, inf, pose, sp, dt)

    ns = time.perf_counter_ns
    o, t = np.empty(ticks), np.empty(ticks)
    max_diff = 0.0
    for k in range(200):  # warm up both (allocator, caches, lazy init)
        ort_tick(poses[k % 256])
        torch_tick(poses[k % 256])
    for k in range(256):  # both backends give the same sticks on the same prepared inputs
        frame_in()
        pol.prepare(poses[k], sp, dt)
        a = pol.session.run(pol._outputs, pol._feeds)[0][0]
        with torch.inference_mode():
            b = module(*feeds).numpy()[0]
        if pol._commands is not None:
            pol._commands.push_action(pol._clock, a)
        max_diff = max(max_diff, float(np.max(np.abs(np.clip(a, -1.0, 1.0) - np.clip(b, -1.0, 1.0)))))
    # blocks of BLOCK ticks, alternating backends: each runs in its own steady state (on board
    # only one runs), both share the machine's noise over the run
    for k0 in range(0, ticks, BLOCK):
        for tick, out in ((ort_tick, o), (torch_tick, t)) if (k0 // BLOCK) % 2 == 0 else ((torch_tick, t), (ort_tick, o)):
            for k in range(k0, min(k0 + BLOCK, ticks)):
                if gap_s > 0:
                    time.sleep(gap_s)
                pose = poses[k % 256]
                t0 = ns()
                tick(pose)
                out[k] = (ns() - t0) / 1e3
    # inference alone (ORT) for the record
    inf = np.empty(min(ticks, 2000))
    for k in range(len(inf)):
        pol.prepare(poses[k % 256], sp, dt)
        t0 = ns()
        pol.session.run(pol._outputs, pol._feeds)
        inf[k] = (ns() - t0) / 1e3
    pct = lambda v, q: float(np.percentile(v, q))  # noqa: E731
    return {"ort_p50_us": pct(o, 50), "ort_p99_us": pct(o, 99), "torch_p50_us": pct(t, 50), "torch_p99_us": pct(t, 99),
            "ort_infer_p50_us": pct(inf, 50), "ort_infer_p99_us": pct(inf, 99), "max_abs_diff_sticks": max_diff,
            "ticks": ticks}  # fmt: skip


# --- memory of a fresh process ---------------------------------------------------------------

_RSS_CHILD = textwrap.dedent('''
    import sys, json, importlib.abc
    BACKEND, MODEL = sys.argv[1], sys.argv[2]
    if BACKEND == "ort":
        class _NoTorch(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in ("torch", "onnx", "lerobot", "train", "sim"):
                    raise ImportError(name + " is not on board")
                return None
        sys.meta_path.insert(0, _NoTorch())
    import numpy as np
    from pilot.highlevel.control import CascadePid
    from pilot.highlevel.shared import Pose, Setpoint, Sticks, high_level_state
    from deploy.guard import GuardedController
    from deploy.runtime import OnnxPolicy
    state = high_level_state()
    pol = OnnxPolicy(MODEL, state=state)
    c = pol.contract
    if c.image is not None:
        state.write("image", np.zeros((c.image.height, c.image.width, 3), np.uint8), t=0.0)
    if BACKEND == "torch":  # the same ticks, inference in torch eager
        import torch
        sys.path.insert(0, sys.argv[3])
        from bench.bench_policy import build_models
        import tempfile, pathlib
        torch.set_num_threads(1)
        module = build_models(pathlib.Path(tempfile.mkdtemp()))[sys.argv[4]][0]
        feeds = [torch.from_numpy(pol._state_in), torch.from_numpy(pol._setpoint_in)]
        if pol._image_in is not None:
            feeds.append(torch.from_numpy(pol._image_in))
        if pol._past_in is not None:
            feeds.append(torch.from_numpy(pol._past_in))
        def run():
            with torch.inference_mode():
                return module(*feeds).numpy()[0]
        pol.run = run
    ctrl = GuardedController(pol, CascadePid(), state=state)
    ctrl.engage(Sticks(throttle=-0.2), Pose((0.0, 1.0, 0.0)))
    for k in range(2000):
        ctrl.compute(Pose((0.001 * (k % 10), 1.0, 0.0)), Setpoint((0.0, 1.0, 0.0)), 0.01)
    st = {l.split(":")[0]: int(l.split()[1]) for l in open("/proc/self/status") if l.startswith(("VmRSS", "VmHWM"))}
    print(json.dumps({"rss_kb": st["VmRSS"], "hwm_kb": st["VmHWM"], "rung": ctrl.rung.value,
                      "torch_loaded": "torch" in sys.modules}))
''')


def process_memory(backend: str, model: Path, name: str) -> dict:
    root = str(Path(__file__).resolve().parents[1])
    out = subprocess.run([sys.executable, "-c", _RSS_CHILD, backend, str(model), root, name], capture_output=True,
                         text=True, timeout=600, cwd=root)
    if out.returncode != 0:
        raise RuntimeError(f"memory child ({backend}, {name}) failed:\n{out.stderr[-2000:]}")
    r = json.loads(out.stdout.strip().splitlines()[-1])
    # the torch child's dt per tick is longer: the guard may hand over on a deadline; memory is what counts here
    return r


# --- main ----------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=5000, help="timed ticks per model")
    ap.add_argument("--priority", type=int, default=40,
                    help="SCHED_FIFO priority of the real-time pass (the high-level unit's; 0: skip that pass)")
    args = ap.parse_args(argv)
    import os
    import onnxruntime as ort
    import torch

    torch.set_num_threads(1)
    torch.set_num_interop_threads(1)
    tmp = Path(tempfile.mkdtemp(prefix="bench_policy_"))
    log(f"exporting models to {tmp}")
    models = build_models(tmp)
    timing, memory = {}, {}
    rt = None
    if args.priority > 0:
        try:  # as deploy/systemd/cyberpilot-highlevel.service runs the control thread
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.priority))
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            rt = args.priority
        except (PermissionError, OSError) as e:
            log(f"cannot use SCHED_FIFO {args.priority} ({e}); real-time passes skipped")
    # pass name -> (SCHED_FIFO priority or None, s of sleep between tick pairs)
    passes = {"normal": (None, 0.0)}
    if rt is not None:
        passes = {"fifo": (rt, 0.0), "fifo_100hz": (rt, 1e-3), "normal": (None, 0.0)}
    for name, (module, path, contract) in models.items():
        timing[name] = {}
        for pname, (prio, gap) in passes.items():
            log(f"{name}: {args.ticks} interleaved ticks, pass {pname}, onnxruntime vs torch eager")
            if prio is not None:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            try:
                timing[name][pname] = time_ticks(module, path, args.ticks, gap_s=gap)
            finally:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            log(f"{name} {pname}: {json.dumps(timing[name][pname])}")
    for name in ("mlp", "cnn"):
        for backend in ("ort", "torch"):
            log(f"{name}: memory of a fresh {backend} process")
            memory[(name, backend)] = process_memory(backend, models[name][1], name)
            log(f"{name} {backend}: {memory[(name, backend)]}")
    rows = []
    main_pass = "fifo" if rt is not None else "normal"
    how = f"SCHED_FIFO {rt}" if rt is not None else "normal priority"
    for name, label in (("mlp", "MLP 256x256"), ("history", "history MLP, 10 frames"), ("cnn", "CNN 96x128 RGB"),
                        ("cnn_policy", "cnn policy 48x64 + past commands + attitude, new 96x128 frame per tick")):
        r = timing[name][main_pass]
        speed = r["torch_p99_us"] / r["ort_p99_us"]
        p99_goal = name not in ("cnn", "cnn_policy")
        if name == "cnn_policy":  # issue 17: frame in, preprocessing, inference, guard
            rows.append(Row(f"{label}: tick p99 ({how})", r["ort_p99_us"], "us", r["torch_p99_us"], "torch eager",
                            higher_is_better=False, goal=f"<= {IMAGE_P99_GOAL_US:g} us",
                            goal_met=r["ort_p99_us"] <= IMAGE_P99_GOAL_US and rt is not None,
                            notes=f"p50 {r['ort_p50_us']:.0f} us vs {r['torch_p50_us']:.0f} us; inference alone p99 "
                                  f"{r['ort_infer_p99_us']:.0f} us; sticks agree to {r['max_abs_diff_sticks']:.1e}"
                                  + ("" if rt is not None else "; no SCHED_FIFO here: the goal is not judged")))  # fmt: skip
            continue
        rows.append(Row(f"{label}: tick p50 ({how})", r["ort_p50_us"], "us", r["torch_p50_us"], "torch eager",
                        higher_is_better=False,
                        notes=f"inference alone p50 {r['ort_infer_p50_us']:.1f} us; sticks agree to "
                              f"{r['max_abs_diff_sticks']:.1e}"))  # fmt: skip
        rows.append(Row(f"{label}: tick p99 ({how})", r["ort_p99_us"], "us", r["torch_p99_us"], "torch eager",
                        higher_is_better=False,
                        goal=(f"<= {P99_GOAL_US:g} us and >= {SPEEDUP_GOAL:g}x torch" if p99_goal
                              else f">= {SPEEDUP_GOAL:g}x torch"),
                        goal_met=((r["ort_p99_us"] <= P99_GOAL_US) if p99_goal else True) and speed >= SPEEDUP_GOAL,
                        notes=f"back-to-back ticks; inference alone p99 {r['ort_infer_p99_us']:.1f} us"))  # fmt: skip
        if "fifo_100hz" in timing[name]:
            g = timing[name]["fifo_100hz"]
            rows.append(Row(f"{label}: tick p99 ({how}, 1 ms sleep between ticks)", g["ort_p99_us"], "us",
                            g["torch_p99_us"], "torch eager", higher_is_better=False,
                            notes=f"p50 {g['ort_p50_us']:.0f} us vs {g['torch_p50_us']:.0f} us: caches cold after "
                                  "the sleep (other processes ran)"))  # fmt: skip
        if main_pass != "normal":
            n = timing[name]["normal"]
            rows.append(Row(f"{label}: tick p99 (normal priority)", n["ort_p99_us"], "us", n["torch_p99_us"],
                            "torch eager", higher_is_better=False,
                            notes=f"p50 {n['ort_p50_us']:.0f} us vs {n['torch_p50_us']:.0f} us; includes preemption "
                                  "by other processes on this shared machine"))  # fmt: skip
    for name, label in (("mlp", "MLP"), ("cnn", "CNN")):
        o, t = memory[(name, "ort")], memory[(name, "torch")]
        assert not o["torch_loaded"]
        rows.append(Row(f"on-board process RSS ({label})", o["rss_kb"] / 1024, "MiB", t["rss_kb"] / 1024,
                        "same process, torch eager", higher_is_better=False,
                        notes=f"peak {o['hwm_kb'] / 1024:.0f} MiB (torch {t['hwm_kb'] / 1024:.0f} MiB); pilot + deploy "
                              "+ onnxruntime, torch unimportable, 2000 guarded ticks"))  # fmt: skip
    load = os.getloadavg()
    write_result("policy", rows, config={"ticks": args.ticks, "threads": 1, "fifo_priority": rt,
                                         "loadavg_at_end": load, "onnxruntime": ort.__version__,
                                         "torch": torch.__version__, "timing": timing,
                                         "memory": {f"{k[0]}/{k[1]}": v for k, v in memory.items()}})
    return 0


if __name__ == "__main__":
    sys.exit(main())
