"""The mission suite: the missions `cyberpilot eval --suite` flies (train.suite.fly_suite) and
`cyberpilot record --suite` records, each with its sim time, success bound, gusts and why.

    from sim.suite import SUITE, suite_missions
    for m in suite_missions(["circle", "hover_gusts"]):
        m.name, m.mission, m.duration_s, m.bound_m, m.gusts

A suite mission names a planner mission (pilot.highlevel.planner.mission_config.BUILTIN_MISSIONS,
so `--mission NAME` flies the same one alone) and adds what the planner does not know: how long
to fly it, the 3-D error that still counts as success, and the weather (sim.disturbances'
1-cosine gusts). Every mission flies from randomized starts (position, heading, battery charge,
turbulence strength: sim.stack.StackConfig.randomize), the same seeds for every row.

The definition lives in sim (not train) so that `record` (sim.cli_record) can read it: sim
never imports train (tests/test_dependency_direction.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from pilot.checks import require_non_negative, require_positive


@dataclass(frozen=True)
class Gusts:
    """1-cosine gusts (sim.disturbances.DisturbanceConfig's gust_* fields): a random horizontal
    direction, peak speed_m_s (m/s, world frame), lasting duration_s (s), starting at random
    with mean rate rate_hz (1/s)."""

    rate_hz: float = 0.2
    speed_m_s: float = 3.0
    duration_s: float = 1.5

    def __post_init__(self) -> None:
        require_non_negative(self, "rate_hz", "speed_m_s")
        require_positive(self, "duration_s")

    def apply(self, sim_config):
        """A copy of a sim.simulator.SimConfig with these gusts (set after its realism profile,
        so they survive it); a config without disturbances stays without."""
        d = sim_config.disturbances
        if d is None:
            return sim_config
        return replace(sim_config, disturbances=replace(d, gust_rate_hz=self.rate_hz, gust_speed_m_s=self.speed_m_s,
                                                         gust_duration_s=self.duration_s))


@dataclass(frozen=True)
class SuiteMission:
    """One mission of the suite. name: the suite's key (tables, files); mission: a built-in
    planner mission name; duration_s: s of sim time per episode (None: the stack's default,
    engage + the mission's length + 2 s settle); bound_m: m, the largest 3-D position error
    (truth) of a successful episode; gusts: the weather (None: still air); why: what it tests."""

    name: str
    mission: str
    duration_s: float | None
    bound_m: float
    gusts: Gusts | None = None
    why: str = ""

    def __post_init__(self) -> None:
        if not self.name or not self.mission:
            raise ValueError(f"SuiteMission needs a name and a mission, got {self.name!r}, {self.mission!r}")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"SuiteMission {self.name!r}: duration_s must be > 0 s or None, got {self.duration_s!r}")
        if not (math.isfinite(self.bound_m) and self.bound_m > 0):
            raise ValueError(f"SuiteMission {self.name!r}: bound_m must be > 0 m, got {self.bound_m!r}")


# Success bound: 0.3 m everywhere (the single-mission eval's bound, train.evaluate.EvalConfig):
# one yardstick across missions, wide enough for the PID expert under "paper" on every mission
# (max error well below it) and tight enough that a drifting or oscillating pilot fails.
BOUND_M = 0.3

SUITE: tuple[SuiteMission, ...] = (
    SuiteMission("circle", "circle", None, BOUND_M,
                 why="the paper's experiment: radius 0.5 m at 0.1 m/s, one 31.4 s lap; slow, so it measures "
                     "station-keeping against turbulence more than tracking"),
    SuiteMission("circle_0.5", "circle_0.5", None, BOUND_M,
                 why="the same circle at 0.5 m/s (two 6.3 s laps, 1 s ramps): tracking a moving setpoint, "
                     "0.5 m/s^2 centripetal"),
    SuiteMission("circle_1", "circle_1", None, BOUND_M,
                 why="the circle at 1 m/s (three 3.1 s laps, 1 s ramps): 2 m/s^2 centripetal, where a reaction "
                     "delay costs (0.2 s at 1 m/s is 20 cm behind)"),
    SuiteMission("figure_eight_0.5", "figure_eight_0.5", None, BOUND_M,
                 why="a 1 x 0.5 m figure eight at 0.5 m/s mean (two 6.1 s eights, 1 s ramps): lateral and "
                     "vertical motion at different frequencies, the altitude reversing twice per eight"),
    # takeoff (1 m up at 0.3 m/s: 4.3 s) + 3 s hover + the paper's circle (31.4 s) + 3 s hover
    # + landing back to the start's altitude (0.7 m at 0.3 m/s, then 0.35 m at 0.1 m/s: 7.3 s)
    # = 49 s, after the 2.2 s engage and with 3.8 s to settle
    SuiteMission("takeoff_circle_land", "takeoff_circle_land", 55.0, BOUND_M,
                 why="a whole sortie: climb, hover, the paper's circle, hover and descend, with the switches "
                     "between segments; the landing ends at the start's altitude (the T265's origin: the "
                     "randomized start is in the air)"),
    SuiteMission("hover_gusts", "hover", 20.0, BOUND_M, Gusts(rate_hz=0.2, speed_m_s=3.0, duration_s=1.5),
                 why="hold a point for 20 s in 1-cosine gusts (3 m/s peak, 1.5 s long, one per 5 s on average, "
                     "random direction): disturbance rejection the turbulence alone does not test"),
)

SUITE_BY_NAME = {m.name: m for m in SUITE}


def suite_missions(names=None) -> tuple[SuiteMission, ...]:
    """The suite's missions by name, in the suite's order (None or empty: all of them)."""
    if not names:
        return SUITE
    unknown = [n for n in names if n not in SUITE_BY_NAME]
    if unknown:
        raise ValueError(f"no suite mission {', '.join(map(repr, unknown))}; the suite's are {', '.join(SUITE_BY_NAME)}")
    return tuple(m for m in SUITE if m.name in set(names))
