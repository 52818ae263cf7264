"""The visual task "marker hold": reach and hold 1.5 m in front of marker 0, facing it.

The task is defined by what the camera sees: marker 0 hangs somewhere on the east wall
(sim.domain_randomization moves it, relights the room, retints its textures, mis-mounts the
camera, blurs and noises the image), and the drone starts where the marker is in view
(`MarkerHoldTask`: 0.9..2.1 m short of the goal, +-0.5 m to the side, 0.9..1.5 m up, heading
within +-0.3 rad of facing the marker). The goal is the T265's position standoff_m in front
of the marker's printed face at the marker's height, yaw facing it.

Who knows what:
- the synthetic human demonstrator (sim.human.SyntheticHuman) flies from the truth: its
  setpoint is `MarkerHoldMission`, a carrot at most lead_m (m) ahead of the drone on the way
  to the true goal (a function of where the drone is, not of time, so the sticks it shows are
  a function of what the drone sees);
- the image policy (train.policies.CnnPolicy) gets the FPV image, the on-board inertial
  signals (T265 velocity in the heading frame, yaw rate), with attitude the T265's roll and
  pitch and their rates (the camera is fixed to the body: the marker's place in the image moves
  with the tilt) and, with command_history, its own past commands (the throttle that holds the
  drone up on this battery), never the goal: the setpoint input of its graph is not read;
- the paper's pipeline (the baseline) gets the FPV image at 320 x 240 through the vision
  thread (ArUco detection, pilot.highlevel.vision.task) -> the marker mission
  (pilot.highlevel.vision.approach.MarkerApproachMission, re-aimed at each detection) -> PID.

Episodes are seeded: `episode_setup(task, seed, held_out)` gives the scenario (the room's
look) and the start; held_out=True draws from seeds training never uses
(sim.domain_randomization.scenario_seed). The same seed flies every controller.

Metrics per episode (`EpisodeResult`, truth against the goal, T265 frame): final error = mean
3-D position error over the last hold_s (cm), the yaw error there (deg), time to settle
(s from engage until the error stays below success_position_m for good), success = no crash,
no fallback (guard events, authority lost) and, over the last hold_s, the 3-D error below
success_position_m and |yaw error| below success_yaw_deg.

    python -m train.visual_task record --episodes 40 --out runs/vision/recordings
    python -m train.visual_task eval --policy runs/vision/policy.onnx --episodes 20 --json
    python -m train.visual_task dagger --policy runs/vision/policy.onnx --base DATASET --out runs/vision/dagger1

`dagger` (one round of DAgger with a privileged expert): the policy flies training scenarios
with the true-pose PID expert's sticks recorded beside it (train.relabel.ExpertLabelTask); the
flights are merged after a base dataset, and `cyberpilot train --expert-labels` learns the
expert's sticks on the states the policy visited, the demonstrator's on its own.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from pilot.highlevel.frames import wrap_angle
from pilot.highlevel.shared import Pose, Setpoint
from sim.domain_randomization import (
    DomainRandomization,
    ImageCorruption,
    Scenario,
    apply_to_model,
    sample_scenario,
    scenario_seed,
)
from sim.stack import SimStack, StackConfig
from train.report_json import jsonable

Vec3 = tuple[float, float, float]


# --- the mission the demonstrator flies ----------------------------------------------------


@dataclass(frozen=True)
class MarkerHoldMission:
    """Fly to `goal` (m, T265) and yaw `goal_yaw` (rad, T265): the setpoint is a carrot at
    most lead_m ahead of the pose towards the goal and at most yaw_lead_rad of yaw ahead; the
    goal itself once within reach. The truth mission of the visual task (the demonstrator's)."""

    goal: Vec3 = (0.0, 0.0, 0.0)
    goal_yaw: float = 0.0
    # m: farthest the setpoint leads the drone
    lead_m: float = 0.4
    # rad: farthest the setpoint's yaw leads the drone's
    yaw_lead_rad: float = 0.4

    def __post_init__(self) -> None:
        if not (self.lead_m > 0 and self.yaw_lead_rad > 0):
            raise ValueError(f"MarkerHoldMission lead_m and yaw_lead_rad must be > 0, got {self.lead_m}, {self.yaw_lead_rad}")

    def build(self, start: Setpoint) -> "_MarkerHold":
        return _MarkerHold(self)


class _MarkerHold:
    def __init__(self, m: MarkerHoldMission):
        self.m = m
        self.goal = np.asarray(m.goal, dtype=float)

    def sample(self, t: float, pose: Pose | None) -> Setpoint:
        m = self.m
        if pose is None:
            return Setpoint(m.goal, m.goal_yaw)
        p = np.asarray(pose.position, dtype=float)
        gap = self.goal - p
        d = float(np.linalg.norm(gap))
        sp = self.goal if d <= m.lead_m else p + gap * (m.lead_m / d)
        dyaw = wrap_angle(m.goal_yaw - pose.yaw)
        yaw = wrap_angle(pose.yaw + max(-m.yaw_lead_rad, min(m.yaw_lead_rad, dyaw)))
        return Setpoint(tuple(float(v) for v in sp), yaw)

    def done(self, t: float, pose: Pose | None) -> bool:
        return False


# --- the task ------------------------------------------------------------------------------


@dataclass(frozen=True)
class MarkerHoldTask:
    marker_id: int = 0
    # m in front of the marker's printed face
    standoff_m: float = 1.5
    # s of sim time per episode; s at which channel 8 goes high (evaluation)
    duration_s: float = 14.0
    engage_at_s: float = 1.0
    # start, world ENU (the room's centre is the origin), m and rad: x is short of the goal
    start_x_m: tuple[float, float] = (-0.6, 0.6)
    start_y_m: tuple[float, float] = (-0.5, 0.5)
    start_z_m: tuple[float, float] = (0.9, 1.5)
    # rad: heading error against facing the marker at the start (the marker stays in view)
    start_yaw_error_rad: float = 0.3
    # the camera the image policy and the recordings see (px, Hz)
    camera_width: int = 128
    camera_height: int = 96
    camera_rate_hz: float = 30.0
    # the camera the ArUco baseline sees (its detector's design size)
    baseline_camera_width: int = 320
    baseline_camera_height: int = 240
    # the sim's realism profile (sim.realism)
    profile: str = "clean"
    # success over the last hold_s: 3-D error below this (m), |yaw error| below this (deg)
    success_position_m: float = 0.2
    success_yaw_deg: float = 10.0
    hold_s: float = 2.0
    # the demonstrator's mission
    lead_m: float = 0.6
    # m/s: the baseline marker mission's approach speed (its setpoint slides at this speed)
    baseline_speed_m_s: float = 0.5
    dr: DomainRandomization = field(default_factory=DomainRandomization)


@dataclass(frozen=True)
class EpisodeSetup:
    seed: int
    held_out: bool
    scenario: Scenario
    # world ENU, m and rad: the drone body's start
    start_xyz: Vec3
    start_yaw: float
    # world ENU: where the T265 should end (m) and the yaw facing the marker (rad)
    goal_world: Vec3
    goal_yaw_world: float


def episode_setup(task: MarkerHoldTask, seed: int, held_out: bool = False) -> EpisodeSetup:
    """The room's look and the start of an episode (deterministic in seed and held_out)."""
    s_seed = scenario_seed(seed, held_out)
    rng = np.random.default_rng(np.random.SeedSequence([s_seed, 0x4D48]))
    scenario = sample_scenario(task.dr, rng)
    marker = scenario.marker()
    n = np.asarray(marker.normal_world)
    goal = np.asarray(marker.center_world) + task.standoff_m * n
    facing = math.atan2(-n[1], -n[0])
    x = float(rng.uniform(*task.start_x_m))
    y = float(rng.uniform(*task.start_y_m))
    z = float(rng.uniform(*task.start_z_m))
    to_marker = math.atan2(marker.center_world[1] - y, marker.center_world[0] - x)
    yaw = to_marker + float(rng.uniform(-task.start_yaw_error_rad, task.start_yaw_error_rad))
    return EpisodeSetup(seed, held_out, scenario, (x, y, z), yaw, tuple(float(v) for v in goal), facing)


def _sim_config(task: MarkerHoldTask, width: int, height: int):
    from sim.camera import CameraConfig
    from sim.realism import apply_profile
    from sim.simulator import SimConfig

    cam = CameraConfig(rate_hz=task.camera_rate_hz, width=width, height=height)
    return apply_profile(SimConfig(camera=cam), task.profile)


def make_stack(task: MarkerHoldTask, setup: EpisodeSetup, *, controller=None, human=None, baseline: bool = False,
               demonstrate: bool = False, state=None):
    """The whole stack (sim.stack.SimStack) for one episode, the room as setup.scenario has
    it. demonstrate: the human flies the truth mission from the start (channel 8 never high);
    baseline: the vision thread + marker mission + PID (controller None) at the baseline's
    camera size; else `controller` flies the truth mission's setpoint from engage_at_s."""
    from pilot.highlevel.shared import high_level_state

    w, h = ((task.baseline_camera_width, task.baseline_camera_height) if baseline
            else (task.camera_width, task.camera_height))  # fmt: skip
    state = state or high_level_state()
    if baseline:
        from pilot.highlevel.vision.approach import MarkerApproachMission

        mission = MarkerApproachMission(marker_id=task.marker_id, standoff_m=task.standoff_m, hold_altitude=False, speed_m_s=task.baseline_speed_m_s,
                                        settle_s=None, search_yaw_rate_rad_s=0.0).bind(state)  # fmt: skip
    else:
        mission = MarkerHoldMission(lead_m=task.lead_m)  # the goal is set below, once the T265 frame is known
    cfg = StackConfig(mission=mission, seed=setup.seed, duration_s=task.duration_s,
                      engage_at_s=None if demonstrate else task.engage_at_s, plan_from_start=demonstrate,
                      sim=_sim_config(task, w, h), randomize=True)  # fmt: skip
    stack = MarkerHoldStack(setup, cfg, controller=controller, human=human, state=state)
    if not baseline:
        stack.mission = stack.planner.mission = replace(mission, goal=stack.goal_t265, goal_yaw=stack.goal_yaw)
    if baseline:
        from pilot.highlevel.vision.sources import SharedImageSource
        from pilot.highlevel.vision.task import VisionTask
        from sim.marker_room import SceneMarkerDetector

        stack.add_task(VisionTask(state, SharedImageSource(state), SceneMarkerDetector(), rate_hz=20.0,
                                  write_image=False))  # fmt: skip
    return stack


class MarkerHoldStack(SimStack):
    """SimStack with the episode's start and the scenario's look (the battery and the
    turbulence are drawn as the stack draws them)."""

    def __init__(self, setup: EpisodeSetup, config, **kw):
        self.setup = setup
        super().__init__(config, **kw)
        apply_to_model(self.sim.physics.model, setup.scenario)
        if self.sim.camera is not None:
            rng = np.random.default_rng(np.random.SeedSequence([scenario_seed(setup.seed, setup.held_out), 0x4E]))
            self.sim.camera.postprocess = ImageCorruption(setup.scenario, rng)
        # where the T265 should end, in its own frame (anchored at the start)
        ref = self.sim.t265.reference
        self.goal_t265: Vec3 = tuple(float(v) for v in ref.position(setup.goal_world))
        self.goal_yaw: float = wrap_angle(setup.goal_yaw_world - ref.yaw0)

    def _randomized(self, sim_cfg):
        sim_cfg, _ = super()._randomized(sim_cfg)
        x, y, z = self.setup.start_xyz
        yaw = self.setup.start_yaw
        return sim_cfg, np.array([x, y, z, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


# --- metrics -------------------------------------------------------------------------------


@dataclass
class EpisodeResult:
    seed: int
    success: bool
    crashed: bool
    fallbacks: int
    # cm, deg: mean over the last hold_s
    final_error_cm: float
    final_yaw_error_deg: float
    # s from engage (NaN: never settled)
    settle_s: float
    # cm: 3-D error at the start
    start_error_cm: float


def episode_result(task: MarkerHoldTask, log, goal_t265, goal_yaw: float, seed: int, t0: float,
                   fallbacks: int) -> EpisodeResult:
    """Metrics of a flight log against the goal (truth, T265). t0: s the controller took over."""
    t = np.asarray(log.t)
    if len(t) == 0:
        return EpisodeResult(seed, False, bool(log.crashed), fallbacks, math.nan, math.nan, math.nan, math.nan)
    err = np.linalg.norm(np.asarray(log.truth_position) - np.asarray(goal_t265), axis=1)
    yaw_err = np.degrees(np.abs(np.arctan2(np.sin(np.asarray(log.truth_yaw) - goal_yaw),
                                           np.cos(np.asarray(log.truth_yaw) - goal_yaw))))  # fmt: skip
    end = t >= t[-1] - task.hold_s
    complete = t[-1] >= task.duration_s - 0.05 and not log.crashed
    final = float(err[end].mean())
    final_yaw = float(yaw_err[end].mean())
    ok = err <= task.success_position_m
    after = t >= t0
    settle = math.nan
    if ok[-1] and after.any():
        bad = np.flatnonzero(after & ~ok)
        settle = float(t[bad[-1] + 1] - t0) if bad.size else 0.0
    success = bool(complete and fallbacks == 0 and err[end].max() <= task.success_position_m
                   and yaw_err[end].max() <= task.success_yaw_deg)  # fmt: skip
    return EpisodeResult(seed, success, bool(log.crashed), fallbacks, 100.0 * final, final_yaw, settle,
                         100.0 * float(err[0]))


def _cyber_t0_and_lost(log) -> tuple[float, int]:
    from pilot.midlevel.command_link import Authority

    cyber = np.asarray(log.authority) == int(Authority.CYBER)
    if not cyber.any():
        return math.inf, 1
    i0 = int(np.argmax(cyber))
    lost = int(np.sum(cyber[i0:][:-1] & ~cyber[i0:][1:]))
    return float(log.t[i0]), lost


def _guard_fallbacks(ctrl) -> int:
    """Guard events that took the sticks from the policy (an engage is not a fallback)."""
    ev = getattr(ctrl, "events", None)
    if not isinstance(ev, list):
        return 0
    return sum(1 for e in ev if e.from_ == "policy" and e.to != "policy")


# --- flying one episode --------------------------------------------------------------------


def fly_policy(task: MarkerHoldTask, setup: EpisodeSetup, make_controller) -> EpisodeResult:
    """The controller make_controller() (e.g. a guarded ONNX image policy) on one episode."""
    ctrl = make_controller()
    stack = make_stack(task, setup, controller=ctrl)
    if hasattr(ctrl, "attach"):
        ctrl.attach(stack.state)
    try:
        log = stack.run()
    finally:
        stack.close()
    t0, lost = _cyber_t0_and_lost(log)
    return episode_result(task, log, stack.goal_t265, stack.goal_yaw, setup.seed, t0, lost + _guard_fallbacks(ctrl))


def fly_baseline(task: MarkerHoldTask, setup: EpisodeSetup) -> EpisodeResult:
    """The paper's pipeline on one episode: ArUco vision thread -> marker mission -> PID."""
    stack = make_stack(task, setup, baseline=True)
    try:
        log = stack.run()
    finally:
        stack.close()
    t0, lost = _cyber_t0_and_lost(log)
    return episode_result(task, log, stack.goal_t265, stack.goal_yaw, setup.seed, t0, lost)


def fly_demonstrator(task: MarkerHoldTask, setup: EpisodeSetup, skill: float = 0.9) -> EpisodeResult:
    """The synthetic human flying the truth mission itself (the demonstrations' quality)."""
    from sim.human import SyntheticHuman

    stack = make_stack(task, setup, human=SyntheticHuman(skill), demonstrate=True)
    try:
        log = stack.run()
    finally:
        stack.close()
    return episode_result(task, log, stack.goal_t265, stack.goal_yaw, setup.seed, 0.0, 0)


@dataclass(frozen=True)
class GuardedOnnx:
    """Picklable factory: the ONNX policy under the guard with the PID beside it (deploy.guard);
    no integral trim: it would integrate the setpoint error, which the image policy must not see."""

    path: str

    def __call__(self):
        from deploy.guard import GuardedController
        from deploy.runtime import OnnxPolicy
        from deploy.watchdog import InferenceTiming
        from pilot.highlevel.control import CascadePid

        # lockstep: the inference takes a modelled 1 ms of sim time (deterministic on a loaded machine)
        return GuardedController(OnnxPolicy(self.path), CascadePid(), timing=InferenceTiming(clock="modelled"))


# --- recording demonstrations --------------------------------------------------------------


def record_demonstration(task: MarkerHoldTask, setup: EpisodeSetup, out: Path, skill: float = 0.9) -> dict:
    """One demonstration (the synthetic human on the truth mission) recorded to an MCAP file
    (pilot.recorder: RC frames, pose, setpoint, sticks, the FPV camera)."""
    from pilot.recorder import Recorder
    from sim.human import SyntheticHuman

    human = SyntheticHuman(skill)
    metadata = {"source": "sim", "mission": "marker_hold", "seed": setup.seed, "pilot": "SyntheticHuman",
                "skill": skill, "controller": "pid", "channel_map": "AETR", "profile": task.profile,
                "camera": {"width": task.camera_width, "height": task.camera_height, "rate_hz": task.camera_rate_hz},
                "task": f"hold {task.standoff_m} m in front of marker {task.marker_id}, facing it",
                "scenario": setup.scenario.as_dict()}  # fmt: skip
    t0 = time.perf_counter()
    with Recorder(out, metadata, clock="sim") as rec:
        stack = make_stack(task, setup, human=human, demonstrate=True)
        stack.hook = rec.relay_hook
        try:
            stack.add_task(rec.task(stack.state, rate_hz=stack.config.pose_hz))
            log = stack.run()
        finally:
            stack.close()
    r = episode_result(task, log, stack.goal_t265, stack.goal_yaw, setup.seed, 0.0, 0)
    return {"file": str(out), "wall_s": time.perf_counter() - t0, "crashed": bool(log.crashed),
            "final_error_cm": r.final_error_cm, "success": r.success}


def record_demonstrations(task: MarkerHoldTask, out_dir: str | Path, episodes: int, seed: int = 0,
                          skill: float = 0.9, workers: int | None = 1, progress=None) -> list[dict]:
    """episodes demonstrations (training scenarios seed .. seed + episodes - 1) as MCAP files."""
    from functools import partial

    from sim.parallel import process_map

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return process_map(partial(_record_one, task, out, seed, skill, progress), list(range(episodes)), workers)


def _record_one(task, out: Path, seed: int, skill: float, progress, k: int) -> dict:
    setup = episode_setup(task, seed + k, held_out=False)
    r = record_demonstration(task, setup, out / f"episode_{k:03d}.mcap", skill)
    if progress is not None:
        progress(f"demo {k}: seed {seed + k} final error {r['final_error_cm']:.1f} cm"
                 f"{' CRASH' if r['crashed'] else ''} ({r['wall_s']:.1f} s)")
    return r


# --- DAgger: the privileged expert labels the states the image policy visits --------------


def record_student_flight(task: MarkerHoldTask, setup: EpisodeSetup, policy: str, out: Path) -> dict:
    """One flight of the image policy (GuardedOnnx, from engage_at_s) recorded to an MCAP file
    with the privileged expert beside it (train.relabel.ExpertLabelTask on /expert/sticks:
    the demonstrator's own cascade, sim.human.HUMAN_EXPERT, without its delay and noise, on the
    TRUE pose and the truth mission's setpoint, its integrators re-seeded from the flown sticks
    every second; CascadePid's stiffer own gains taught tilts past the guard's 30 deg): the
    states the policy visits,
    and what the expert would command in each (DAgger, Ross et al. 2011; the recipe of Kaufmann
    et al. 2020 and Chen et al. 2019 for vision-based control)."""
    from pilot.recorder import Recorder
    from sim.human import HUMAN_EXPERT
    from train.relabel import ExpertLabelTask

    ctrl = GuardedOnnx(str(policy))()
    metadata = {"source": "sim", "mission": "marker_hold", "seed": setup.seed, "pilot": "policy", "controller": "policy",
                "policy": str(policy), "channel_map": "AETR", "profile": task.profile, "expert_labels": True,
                "camera": {"width": task.camera_width, "height": task.camera_height, "rate_hz": task.camera_rate_hz},
                "task": f"hold {task.standoff_m} m in front of marker {task.marker_id}, facing it",
                "scenario": setup.scenario.as_dict()}  # fmt: skip
    t0 = time.perf_counter()
    with Recorder(out, metadata, clock="sim") as rec:
        stack = make_stack(task, setup, controller=ctrl)
        ctrl.attach(stack.state)
        stack.hook = rec.relay_hook
        try:
            stack.add_task(rec.task(stack.state, rate_hz=stack.config.pose_hz))
            stack.add_task(ExpertLabelTask(stack, rec, expert_config=HUMAN_EXPERT))
            log = stack.run()
        finally:
            stack.close()
    t_engage, lost = _cyber_t0_and_lost(log)
    r = episode_result(task, log, stack.goal_t265, stack.goal_yaw, setup.seed, t_engage, lost + _guard_fallbacks(ctrl))
    return {"file": str(out), "wall_s": time.perf_counter() - t0, "crashed": bool(log.crashed),
            "final_error_cm": r.final_error_cm, "success": r.success}


def _student_one(task, out: Path, seed: int, policy: str, progress, k: int) -> dict:
    setup = episode_setup(task, seed + k, held_out=False)
    r = record_student_flight(task, setup, policy, out / f"flight_{k:03d}.mcap")
    if progress is not None:
        progress(f"flight {k}: seed {seed + k} final error {r['final_error_cm']:.1f} cm"
                 f"{' CRASH' if r['crashed'] else ''} ({r['wall_s']:.1f} s)")
    return r


def dagger_round(task: MarkerHoldTask, policy: str, base: str | Path, out_dir: str | Path, episodes: int,
                 seed: int = 1000, workers: int | None = 1, image_size: tuple[int, int] = (48, 64),
                 progress=None) -> dict:
    """One DAgger round: the policy flies `episodes` training scenarios (seed ..) with the
    expert's labels recorded, they are converted (video at image_size, the intervention
    columns: complementary_info.expert_action) and merged after the base dataset (converted
    with the same features, e.g. the demonstrations) into out_dir/dataset; train it with
    `cyberpilot train --expert-labels` (the expert's sticks where it labelled, the
    demonstrator's elsewhere). Returns the round's summary."""
    from functools import partial

    from sim.parallel import process_map
    from train.convert import ConvertConfig, convert
    from train.dataset_tools import merge
    from train.features import ATTITUDE_KEY

    out = Path(out_dir)
    flights = out / "flights"
    flights.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = process_map(partial(_student_one, task, flights, seed, str(policy), progress), list(range(episodes)), workers)
    fly_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    # the base's features (lerobot merges equal ones only): the attitude where the base has it
    attitude = ATTITUDE_KEY in json.loads((Path(base) / "meta" / "info.json").read_text())["features"]
    rep = convert([r["file"] for r in res], out / "flights_dataset",
                  ConvertConfig(image_size=image_size, interventions=True, workers=workers, attitude=attitude),
                  repo_id="local/flights_dataset", progress=lambda msg: None)  # fmt: skip
    merge([base, out / "flights_dataset"], out / "dataset")
    return {"dataset": str(out / "dataset"), "flights": len(res), "flight_success_rate": sum(r["success"] for r in res) / len(res),
            "crashed": sum(r["crashed"] for r in res), "frames": rep.frames, "fly_s": fly_s,
            "convert_merge_s": time.perf_counter() - t1}  # fmt: skip


# --- evaluation ----------------------------------------------------------------------------


def summarize(results: list[EpisodeResult]) -> dict:
    n = len(results)
    fin = [r.final_error_cm for r in results if math.isfinite(r.final_error_cm)]
    settle = [r.settle_s for r in results if math.isfinite(r.settle_s)]
    ok = [r for r in results if r.success]
    return {"episodes": n, "success_rate": sum(r.success for r in results) / n if n else math.nan,
            "crash_rate": sum(r.crashed for r in results) / n if n else math.nan,
            "fallbacks": int(sum(r.fallbacks for r in results)),
            "final_error_cm_mean": float(np.mean(fin)) if fin else math.nan,
            "final_error_cm_median": float(np.median(fin)) if fin else math.nan,
            "final_error_cm_mean_successful": float(np.mean([r.final_error_cm for r in ok])) if ok else math.nan,
            "final_yaw_error_deg_mean": float(np.mean([r.final_yaw_error_deg for r in results])) if n else math.nan,
            "settle_s_median": float(np.median(settle)) if settle else math.nan,
            "settled_episodes": len(settle)}  # fmt: skip


def _fly_row(kind: str, task: MarkerHoldTask, held_out: bool, seed0: int, arg, k: int) -> EpisodeResult:
    setup = episode_setup(task, seed0 + k, held_out)
    if kind == "baseline":
        return fly_baseline(task, setup)
    if kind == "demonstrator":
        return fly_demonstrator(task, setup)
    return fly_policy(task, setup, arg)


def evaluate(task: MarkerHoldTask, policies: dict[str, object], episodes: int, seed: int = 0, held_out: bool = True,
             baseline: bool = True, demonstrator: bool = False, workers: int | None = 1, progress=None) -> dict:
    """Every row on the same seeds: {name: make_controller} policies, the ArUco + PID baseline,
    the demonstrator. Returns {"rows": {name: summary}, "episodes": {name: [EpisodeResult dict]}}."""
    from functools import partial

    from sim.parallel import process_map

    rows: dict[str, tuple[str, object]] = {name: ("policy", f) for name, f in policies.items()}
    if baseline:
        rows["vision_pid"] = ("baseline", None)
    if demonstrator:
        rows["demonstrator"] = ("demonstrator", None)
    out = {"rows": {}, "episodes": {}, "seed": seed, "held_out": held_out, "task": jsonable(asdict(task))}
    for name, (kind, arg) in rows.items():
        t0 = time.perf_counter()
        res = process_map(partial(_fly_row, kind, task, held_out, seed, arg), list(range(episodes)), workers)
        out["rows"][name] = {**summarize(res), "wall_s": time.perf_counter() - t0}
        out["episodes"][name] = [asdict(r) for r in res]
        if progress is not None:
            s = out["rows"][name]
            progress(f"{name}: success {s['success_rate']:.0%}, final error {s['final_error_cm_mean']:.1f} cm, "
                     f"settle {s['settle_s_median']:.1f} s ({s['wall_s']:.0f} s)")
    return out


def table(report: dict) -> str:
    """The evaluation as a markdown table."""
    lines = ["| controller | success | final error (cm, mean) | final yaw error (deg) | settle (s, median) | fallbacks |",
             "|---|---|---|---|---|---|"]
    def f(v, fmt=".1f"):  # NaN (JSON null): no value
        return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)

    for name, r in report["rows"].items():
        lines.append(f"| {name} | {f(r['success_rate'], '.0%')} | {f(r['final_error_cm_mean'])} | "
                     f"{f(r['final_yaw_error_deg_mean'])} | {f(r['settle_s_median'])} | {r['fallbacks']} |")
    return "\n".join(lines)


# --- command line --------------------------------------------------------------------------


def _say(msg: str) -> None:
    print(f"visual-task: {msg}", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m train.visual_task", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record", help="record demonstrations of the marker-hold task (MCAP)")
    r.add_argument("--out", required=True)
    r.add_argument("--episodes", type=int, default=40)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--skill", type=float, default=0.9)
    r.add_argument("--workers", type=int, default=1)
    r.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    d = sub.add_parser("dagger", help="one DAgger round: the policy flies training scenarios, the true-pose expert "
                                      "labels them, merged after a base dataset")
    d.add_argument("--policy", required=True, help="the .onnx image policy that flies")
    d.add_argument("--base", required=True, help="dataset the flights are merged after (converted with the intervention "
                                                 "features, e.g. the demonstrations)")
    d.add_argument("--out", required=True, help="folder: flights/, flights_dataset/, dataset/ (the merge)")
    d.add_argument("--episodes", type=int, default=40)
    d.add_argument("--seed", type=int, default=1000, help="first training scenario flown")
    d.add_argument("--image-size", default="48x64", help="HxW of the flights' video (the base's)")
    d.add_argument("--workers", type=int, default=1)
    d.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    e = sub.add_parser("eval", help="fly policies beside the ArUco + PID pipeline on held-out seeds")
    e.add_argument("--policy", action="append", default=[], help="an .onnx image policy (repeatable)")
    e.add_argument("--lerobot", action="append", default=[], metavar="CHECKPOINT_DIR",
                   help="a lerobot-train checkpoint (ACT, ...; train.lerobot_policy) flown under the same guard (repeatable)")
    e.add_argument("--episodes", type=int, default=20)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--training-scenarios", action="store_true", help="fly training scenarios instead of held-out ones")
    e.add_argument("--no-baseline", action="store_true")
    e.add_argument("--demonstrator", action="store_true")
    e.add_argument("--wider", action="store_true", help="held-out randomization ranges widened beyond training's")
    e.add_argument("--workers", type=int, default=1)
    e.add_argument("--out", default=None, help="write the report JSON and table here (folder)")
    e.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    args = p.parse_args(argv)
    task = MarkerHoldTask()
    if args.cmd == "record":
        if args.episodes < 1:
            p.error("--episodes must be >= 1")
        res = record_demonstrations(task, args.out, args.episodes, args.seed, args.skill, args.workers, _say)
        summary = {"files": [r["file"] for r in res], "crashed": sum(r["crashed"] for r in res),
                   "demonstrator_success_rate": sum(r["success"] for r in res) / len(res)}
        print(json.dumps(summary) if args.json else f"recorded {len(res)} demonstrations into {args.out}")
        return 0 if summary["crashed"] == 0 else 1
    if args.cmd == "dagger":
        if args.episodes < 1:
            p.error("--episodes must be >= 1")
        try:
            size = tuple(int(v) for v in args.image_size.lower().split("x"))
        except ValueError:
            p.error(f"--image-size takes HxW, e.g. 48x64; got {args.image_size!r}")
        rep = dagger_round(task, args.policy, args.base, args.out, args.episodes, args.seed, args.workers, size, _say)
        print(json.dumps(rep) if args.json else f"DAgger round: {rep['flights']} flights merged into {rep['dataset']}")
        return 0
    if args.wider:
        task = replace(task, dr=task.dr.held_out())
    policies = {Path(pth).stem: GuardedOnnx(str(pth)) for pth in args.policy}
    if args.lerobot:
        from train.lerobot_policy import GuardedLerobot, row_name

        policies.update({row_name(pth): GuardedLerobot(str(pth)) for pth in args.lerobot})
    rep = evaluate(task, policies, args.episodes, args.seed, held_out=not args.training_scenarios,
                   baseline=not args.no_baseline, demonstrator=args.demonstrator, workers=args.workers,
                   progress=_say)  # fmt: skip
    rep = jsonable(rep)
    if args.out:
        o = Path(args.out)
        o.mkdir(parents=True, exist_ok=True)
        (o / "marker_hold_eval.json").write_text(json.dumps(rep, indent=1))
        (o / "marker_hold_eval.md").write_text(table(rep) + "\n")
    print(json.dumps(rep) if args.json else table(rep))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
