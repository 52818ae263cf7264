"""bench/peers.py: a peer that is not installed is reported as missing (a row with no value, never
a quoted figure); a peer script's JSON report is parsed and turned into real-time factors; the real
peers, where scripts/setup_peers.sh installed them, run and report."""

from __future__ import annotations

import json
import os
import sys
import textwrap
from pathlib import Path

import pytest

from bench import peers
from bench.common import markdown_table


def _report(**over) -> dict:
    doc = {"peer": "Fake", "version": "1.0", "env": "Fake-v0", "num_envs": 4, "steps": 100,
           "control_dt_s": 0.02, "physics_dt_s": 0.002, "inner_loop_dt_s": 0.002,
           "wall_s": [0.5, 0.1, 0.2], "cpu_s": [0.4, 0.1, 0.1], "resets": [0, 1, 0], "action": [0.0, 0.5]}
    doc.update(over)
    return doc


def _fake_venv(root: Path, name: str, stamp: bool = True) -> Path:
    """A 'venv' whose python is this interpreter, as setup_peers.sh leaves one (stamp included)."""
    (root / name / "bin").mkdir(parents=True)
    os.symlink(sys.executable, root / name / "bin" / "python")
    if stamp:
        (root / name / peers.INSTALLED_STAMP).write_text("Fake==1.0\n")
    return root / name


def test_missing_peers_are_rows_without_a_value(tmp_path):
    (tmp_path / "pyflyt").mkdir()  # an empty venv folder: no python in it
    _fake_venv(tmp_path, "rotorpy", stamp=False)  # an install that did not finish
    report = peers.peer_rows(600.0, 230.0, 220.0, root=tmp_path)
    assert report.failures == []
    assert [r.metric for r in report.rows] == [s.metric for s in peers.PEERS]
    for row, spec in zip(report.rows, peers.PEERS):
        assert row.value is None and row.ratio is None
        if spec.venv:
            assert row.notes.startswith("not installed: run scripts/setup_peers.sh"), row.notes
        else:
            assert "not on PyPI" in row.notes
    assert not peers.any_installed(tmp_path)
    table = markdown_table("sim", report.rows)
    assert "| peer: PyFlyt QuadX-Hover-v4 real-time factor | - | x real time | - | - |" in table


def test_parse_peer_json_gives_the_median_real_time_factor():
    run = peers.parse_peer_json("a warning the peer printed\n" + json.dumps(_report()) + "\n")
    # 4 envs x 100 steps x 0.02 s = 8 simulated s per run
    assert run.rtfs == pytest.approx([16.0, 80.0, 40.0])
    assert run.rtf == pytest.approx(40.0)
    assert run.resets == (0, 1, 0)
    assert run.cpu_share == pytest.approx(0.75)


@pytest.mark.parametrize("text, says", [
    ("", "printed nothing"),
    ("Traceback (most recent call last)\n", "not JSON"),
    ("[1, 2]", "not an object"),
    (json.dumps({k: v for k, v in _report().items() if k != "control_dt_s"}), "'control_dt_s'"),
    (json.dumps(_report(steps="many")), "wrong type"),
    (json.dumps(_report(wall_s=[0.1, 0.0, 0.2])), "not all positive"),
    (json.dumps(_report(resets=[0])), "inconsistent"),
    (json.dumps(_report(cpu_s=[0.1])), "inconsistent"),
    (json.dumps(_report(physics_dt_s=-0.002)), "physics_dt_s"),
])
def test_parse_peer_json_rejects_what_is_not_a_report(text, says):
    with pytest.raises(peers.PeerError, match=says):
        peers.parse_peer_json(text)


def test_an_installed_peer_is_run_and_compared_with_ours(tmp_path):
    _fake_venv(tmp_path, "fake")
    script = tmp_path / "fake_peer.py"
    script.write_text(textwrap.dedent(f"""
        import json, sys
        assert sys.argv[1:] == ["--steps", "50"], sys.argv
        print(json.dumps({_report(steps=50, num_envs=1, wall_s=[0.05], cpu_s=[0.05], resets=[0])!r}))
    """))
    spec = peers.PeerSpec("peer: fake", "fake", str(script), ("--steps", "100"), "a fake for the test")
    report = peers.peer_rows(600.0, 230.0, 200.0, scale=0.5, root=tmp_path, peers=(spec,))
    assert report.failures == []
    (row,) = report.rows
    assert row.value == pytest.approx(20.0)  # 50 x 0.02 s / 0.05 s
    assert row.baseline == 200.0 and row.ratio == pytest.approx(0.1)
    assert "bare mj_step 30.00x, lockstep sim 11.50x, Hover-v0 env 10.00x" in row.notes
    assert "a fake for the test" in row.notes and "CPU/wall 1.00" in row.notes
    assert peers.any_installed(tmp_path, (spec,))


def test_a_failing_peer_is_a_failure_not_a_figure(tmp_path):
    _fake_venv(tmp_path, "fake")
    script = tmp_path / "crash.py"
    script.write_text("raise SystemExit('no display for pybullet')\n")
    spec = peers.PeerSpec("peer: crash", "fake", str(script), (), "")
    report = peers.peer_rows(600.0, 230.0, 200.0, root=tmp_path, peers=(spec,))
    (row,) = report.rows
    assert row.value is None and row.notes.startswith("FAILED: crash.py  exited 1: no display for pybullet")
    assert len(report.failures) == 1


def _installed(venv: str) -> Path:
    py = peers.peer_python(peers.PEERS_ROOT / venv)
    if py is None:
        pytest.skip(f"peer {venv} not installed in {peers.PEERS_ROOT}: run scripts/setup_peers.sh")
    return py


def test_real_pyflyt_reports_its_hover_env():
    run = peers.run_peer(_installed("pyflyt"), peers.SCRIPTS_DIR / "pyflyt_hover.py", ("--steps", "40", "--repeats", "1"))
    assert run.peer == "PyFlyt" and run.env.startswith("PyFlyt/QuadX-Hover-v4") and run.num_envs == 1
    assert run.resets == (0,)  # 40 steps (1 s) of its height hold stay in the flight dome
    assert run.control_dt_s == pytest.approx(1 / 40)  # the env's default agent rate
    assert run.physics_dt_s == pytest.approx(1 / 240)
    assert run.rtf > 0


def test_real_rotorpy_reports_its_batched_env():
    run = peers.run_peer(_installed("rotorpy"), peers.SCRIPTS_DIR / "rotorpy_batched.py",
                         ("--num-envs", "4", "--steps", "20", "--repeats", "1"))
    assert run.peer == "RotorPy" and run.num_envs == 4 and run.steps == 20
    assert run.control_dt_s == pytest.approx(0.01)  # sim_rate 100 Hz
    assert run.resets == (0,)  # the hover action holds every env inside its bounds for 0.2 s
    assert run.rtf > 0
