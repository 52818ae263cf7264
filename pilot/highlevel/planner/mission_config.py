"""Missions as configuration: from plain dicts (JSON / TOML) by name.

`mission_from_config({"type": "circle", "radius_m": 0.5})`, `load_missions({...})`,
`load_mission_file(path)`, `BUILTIN_MISSIONS`, `mission_by_name`, and `mission_from_spec`
(the command-line form: a built-in name or a mission file).
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path
from typing import Any, Mapping

from pilot.highlevel.planner.missions import (CircleMission, FigureEightMission, HoverMission, LandingMission,
                                              Mission, MissionError, SequenceMission, TakeoffMission,
                                              WaypointsMission)
from pilot.highlevel.vision.approach import MarkerApproachMission

MISSION_TYPES: dict[str, type] = {
    "hover": HoverMission,
    "circle": CircleMission,
    "figure_eight": FigureEightMission,
    "waypoints": WaypointsMission,
    "takeoff": TakeoffMission,
    "landing": LandingMission,
    "sequence": SequenceMission,
    "marker": MarkerApproachMission,  # flies to a marker vision sees (bound to the shared state by PlannerTask)
}


def mission_from_config(cfg: Mapping[str, Any]) -> Mission:
    """{"type": "circle", "radius_m": 0.5, ...} -> CircleMission(radius_m=0.5, ...).
    A sequence takes {"type": "sequence", "steps": [{...}, {...}]}."""
    if not isinstance(cfg, Mapping) or "type" not in cfg:
        raise MissionError(f"a mission config needs a 'type' (one of {sorted(MISSION_TYPES)}), got {cfg!r}")
    kind = cfg["type"]
    if kind not in MISSION_TYPES:
        raise MissionError(f"unknown mission type {kind!r}; types are {sorted(MISSION_TYPES)}")
    cls = MISSION_TYPES[kind]
    fields = {f.name for f in dataclasses.fields(cls)}
    kwargs = {k: v for k, v in cfg.items() if k != "type"}
    unknown = sorted(set(kwargs) - fields)
    if unknown:
        raise MissionError(f"mission type {kind!r} has no field(s) {unknown}; fields are {sorted(fields)}")
    if cls is SequenceMission:
        kwargs["steps"] = tuple(mission_from_config(s) for s in kwargs.get("steps", ()))
    return cls(**kwargs)


def mission_to_config(m: Mission) -> dict[str, Any]:
    """The inverse of mission_from_config (JSON-ready)."""
    kind = next(k for k, c in MISSION_TYPES.items() if isinstance(m, c))
    d: dict[str, Any] = {"type": kind}
    for f in dataclasses.fields(m):
        v = getattr(m, f.name)
        if isinstance(m, SequenceMission) and f.name == "steps":
            v = [mission_to_config(s) for s in v]
        elif f.name == "waypoints":
            v = [list(wp) for wp in v]
        d[f.name] = v
    return d


def load_missions(cfg: Mapping[str, Mapping[str, Any]]) -> dict[str, Mission]:
    """{"name": {mission config}, ...} -> {"name": Mission}. A top-level "missions" table is
    accepted too ({"missions": {...}})."""
    table = cfg.get("missions", cfg) if isinstance(cfg, Mapping) else cfg
    out = {}
    for name, m in table.items():
        try:
            out[name] = mission_from_config(m)
        except (ValueError, TypeError) as e:
            raise MissionError(f"mission {name!r}: {e}") from e
    return out


def load_mission_file(path: str | Path) -> dict[str, Mission]:
    """Missions from a .json or .toml file (a table of named mission configs)."""
    path = Path(path)
    if path.suffix == ".json":
        cfg = json.loads(path.read_text())
    elif path.suffix == ".toml":
        cfg = tomllib.loads(path.read_text())
    else:
        raise MissionError(f"mission file {path} must end in .json or .toml")
    return load_missions(cfg)

BUILTIN_MISSIONS: dict[str, Mission] = {
    "hover": HoverMission(),
    "circle": CircleMission(),  # the paper's: r 0.5 m, 0.1 m/s, orthogonal to the heading
    "figure_eight": FigureEightMission(),
    # faster variants (the mission suite, sim.suite): a 1 s speed ramp so the start is a
    # smooth acceleration, not a 0.5-1 m/s step in the setpoint's velocity
    "circle_0.5": CircleMission(speed_m_s=0.5, laps=2.0, ramp_s=1.0),  # 6.3 s per lap
    "circle_1": CircleMission(speed_m_s=1.0, laps=3.0, ramp_s=1.0),  # 3.1 s per lap, 2 m/s^2 centripetal
    "figure_eight_0.5": FigureEightMission.at_mean_speed(0.5, laps=2.0, ramp_s=1.0),  # 6.1 s per eight
    "takeoff": TakeoffMission(),
    "landing": LandingMission(),
    "takeoff_circle_land": SequenceMission((TakeoffMission(), HoverMission(3.0), CircleMission(),
                                            HoverMission(3.0), LandingMission())),  # fmt: skip
    "marker": MarkerApproachMission(),
}


def mission_by_name(name: str, missions: Mapping[str, Mission] | None = None) -> Mission:
    """A mission from `missions` (or BUILTIN_MISSIONS) by name. Missions that read the shared
    state (the marker mission: vision's detections) are bound by PlannerTask."""
    table = BUILTIN_MISSIONS if missions is None else missions
    if name not in table:
        raise KeyError(f"no mission {name!r}; known: {sorted(table)}")
    return table[name]


def mission_from_spec(spec: str, name: str | None = None) -> Mission:
    """A built-in mission by name, or one from a .json/.toml mission file (`name` picks which;
    default the file's first). The command-line form of a mission."""
    if spec.endswith((".json", ".toml")):
        table = load_mission_file(spec)
        return mission_by_name(name or next(iter(table)), table)
    if name is not None:
        raise ValueError(f"--mission-name {name!r} picks a mission of a .json/.toml file; {spec!r} is a built-in mission")
    return mission_by_name(spec)
