"""The mission suite (sim.suite, train.suite) on tiny settings: two missions, short flights,
two seeds; a broken policy (NaN outputs) beside the PID expert and the demonstrator."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pilot.cli import main
from pilot.highlevel.planner.mission_config import BUILTIN_MISSIONS
from sim.suite import SUITE, Gusts, suite_missions
from train.suite import DEMONSTRATOR, SuiteConfig, default_rows, fly_suite


@pytest.fixture(scope="module")
def nan_onnx(tmp_path_factory):
    p = tmp_path_factory.mktemp("suite") / "nan.onnx"
    assert main(["policy-synth", "nan", str(p)]) == 0
    return p


@pytest.fixture(scope="module")
def report(nan_onnx):
    rows = default_rows([nan_onnx])
    cfg = SuiteConfig(missions=("circle_1", "hover_gusts"), episodes=2, duration_s=4.5, plot_episodes=2, workers=2)
    return fly_suite(rows, cfg)


def test_every_suite_mission_is_a_planner_mission_with_a_reason():
    assert [m.name for m in SUITE] == ["circle", "circle_0.5", "circle_1", "figure_eight_0.5", "takeoff_circle_land",
                                       "hover_gusts"]
    for m in SUITE:
        assert m.mission in BUILTIN_MISSIONS and len(m.why) > 40 and m.bound_m > 0
    assert BUILTIN_MISSIONS["circle_1"].speed_m_s == 1.0 and BUILTIN_MISSIONS["circle_0.5"].speed_m_s == 0.5
    assert suite_missions(["hover_gusts", "circle"]) == (SUITE[0], SUITE[-1])  # the suite's order
    with pytest.raises(ValueError, match="no suite mission 'nope'"):
        SuiteConfig(missions=("nope",))


def test_same_seeds_and_starts_for_every_row(report):
    for mission, by_row in report.episodes.items():
        assert set(by_row) == {"nan", "pid_expert", "demonstrator"}
        for row, eps in by_row.items():
            assert [e.seed for e in eps] == [0, 1], (mission, row)
        for k in range(2):  # the randomized battery charge is the seed's, whoever flies
            starts = [by_row[row][k].log.voltage[0] for row in by_row]
            assert all(v == starts[0] for v in starts[1:])
        assert by_row["pid_expert"][0].log.voltage[0] != by_row["pid_expert"][1].log.voltage[0]


def test_the_table_and_json_are_the_episodes(report):
    summary, js, table = report.summary(), report.to_json(), report.table()
    json.dumps(js)  # plain
    for mission, by_row in report.episodes.items():
        for row, eps in by_row.items():
            r = summary[mission][row]
            assert r["success_rate"] == sum(e.success for e in eps) / 2
            assert r["crash_rate"] == sum(e.crashed for e in eps) / 2
            assert r["fallback_events"] == sum(e.fallbacks for e in eps)
            assert r["max_error_3d_cm"] == pytest.approx(max(e.max_error_3d_cm for e in eps))
            assert r["rmse_3d_cm"] == pytest.approx(math.sqrt(np.mean([e.rmse_3d_cm ** 2 for e in eps])))
            assert js["results"][mission][row]["success_rate"] == r["success_rate"]
            assert [e["seed"] for e in js["per_episode"][mission][row]] == [0, 1]
            line = (f"| {mission} | {row} | 2 | {r['success_rate']:.2f} | {r['crash_rate']:.2f} | "
                    f"{r['fallback_events']} | {r['rmse_3d_cm']:.2f} | {r['max_error_3d_cm']:.2f} |")
            assert line in table
            for e in eps:  # success is the mission's rule
                assert e.success == (not e.crashed and e.max_error_3d_cm < 30.0 and e.fallbacks == 0)
    o = report.overall()
    assert o["pid_expert"]["missions_all_successful"] == ["circle_1", "hover_gusts"]
    assert o["nan"]["success_rate"] == 0.0 and o["nan"]["missions_all_successful"] == []


def test_a_broken_policy_shows_its_fallbacks(report):
    """NaN sticks: the guard hands the sticks to the PID on the first tick, every episode."""
    for by_row in report.episodes.values():
        for e in by_row["nan"]:
            assert e.fallbacks >= 1 and not e.success and not e.crashed
        assert all(e.success for e in by_row["pid_expert"])


def test_gusts_reach_the_flight():
    """The same hover, seed and PID with and without the suite's gusts: the gusts move it."""
    from dataclasses import replace

    from train.evaluate import fly_controller_episode

    hover = SuiteConfig(missions=("hover_gusts",), duration_s=12.0).eval_config(SUITE[-1])
    assert hover.gusts == Gusts(0.2, 3.0, 1.5)
    a = fly_controller_episode(None, hover, 0)
    b = fly_controller_episode(None, replace(hover, gusts=None), 0)
    assert a.max_error_3d_cm > b.max_error_3d_cm


def test_report_files(report, tmp_path):
    plots = report.write(tmp_path)
    assert (tmp_path / "suite.png").stat().st_size > 10_000
    for m in ("circle_1", "hover_gusts"):
        assert (tmp_path / m / "episode_0.png").stat().st_size > 10_000
        assert (tmp_path / m / "episode_1.png").is_file()
    assert len(plots) == 5
    assert json.loads((tmp_path / "report.json").read_text())["results"] == report.to_json()["results"]
    assert (tmp_path / "report.md").read_text().startswith("# Mission suite: 2 missions x 3 rows")


def test_fly_suite_takes_any_rows():
    """An improvement loop's rows: a name for the PID expert, the demonstrator under another."""
    r = fly_suite({"baseline": None, "human": DEMONSTRATOR},
                  SuiteConfig(missions=("circle",), episodes=1, duration_s=3.5, plot_episodes=0, workers=1))
    assert list(r.rows) == ["baseline", "human"] and r.episodes["circle"]["baseline"][0].log is None
    with pytest.raises(ValueError, match="at least one row"):
        fly_suite({}, SuiteConfig(missions=("circle",), episodes=1))
