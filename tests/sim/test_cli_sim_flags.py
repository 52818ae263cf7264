"""`cyberpilot sim`: every option changes what it says it changes, or is refused (exit 2, named)
where it does not apply. Short lockstep hovers against one shared base flight."""

from __future__ import annotations

import json
import os
import re

import numpy as np
import pytest

from pilot.cli import main

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # --windows: pygame on SDL's dummy driver

BASE = ("--mission", "hover", "--lockstep", "--duration", "4.5")  # 1.5 s measured: 1 s to engage, 2 s skipped


def sim(capsys, *argv):
    rc = main(["sim", *argv])
    out = capsys.readouterr()
    return rc, out


def flight(out_dir, *argv):
    """A lockstep run with --out --no-plots: (summary.json, flight.npz arrays)."""
    assert main(["sim", *argv, "--out", str(out_dir), "--no-plots"]) == 0
    return json.loads((out_dir / "summary.json").read_text()), dict(np.load(out_dir / "flight.npz"))


@pytest.fixture(scope="module")
def pilot_onnx(tmp_path_factory):
    from train import synthetic_models as synthetic

    p = tmp_path_factory.mktemp("models") / "pilot.onnx"
    synthetic.linear_pilot_model(p)
    return p


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    return flight(tmp_path_factory.mktemp("base"), *BASE)


def _std(s):
    return [s[f"std_{ax}_truth_cm"] for ax in "xyz"]


def _moving_m(run):
    """m: how far the setpoint moves once the cyber pilot flies (after 1.5 s)."""
    _, npz = run
    return float(np.ptp(npz["setpoint_position"][npz["t"] > 1.5], axis=0).max())


def _kinds(s):
    return [kind for _, kind in s["events"]]


# option -> (the run's arguments, check(base (summary, npz), that run (summary, npz)))
MISSION_FILE = '[a]\ntype = "hover"\n[b]\ntype = "circle"\nradius_m = 0.3\nlaps = 0.05\n'
CIRCLE = ("--lockstep", "--mission", "circle", "--laps", "0.05")  # default duration: the circle's 1.57 s + 2 s
CHANGES = {
    "--mission": ((*CIRCLE, "--duration", "4.5"), lambda b, v: _moving_m(v) > 0.05 and _moving_m(b) == 0.0),
    "--mission-name": (("--lockstep", "--mission", "{missions}", "--mission-name", "b", "--duration", "4.5"),
                       lambda b, v: 0.05 < _moving_m(v) < 0.6),
    # the summary's duration_s: the mission flown under the cyber pilot, 2 pi r laps / v
    "--laps": (CIRCLE, lambda b, v: v[0]["duration_s"] == pytest.approx(2 * np.pi * 0.5 * 0.05 / 0.1, abs=0.02)),
    "--speed": ((*CIRCLE, "--speed", "0.2"),
                lambda b, v: v[0]["duration_s"] == pytest.approx(2 * np.pi * 0.5 * 0.05 / 0.2, abs=0.02)),
    "--radius": ((*CIRCLE, "--radius", "0.25"),
                 lambda b, v: v[0]["duration_s"] == pytest.approx(2 * np.pi * 0.25 * 0.05 / 0.1, abs=0.02)),
    "--seed": ((*BASE, "--seed", "7"), lambda b, v: _std(v[0]) != _std(b[0])),
    "--randomize": ((*BASE, "--randomize"),  # the battery's charge among what it draws
                    lambda b, v: v[1]["voltage"][0] != b[1]["voltage"][0]),
    "--duration": (("--mission", "hover", "--lockstep", "--duration", "1.5"),
                   lambda b, v: v[0]["sim_s"] == pytest.approx(1.5, abs=0.02)),
    "--engage-at": ((*BASE, "--engage-at", "0.5"), lambda b, v: v[0]["events"][0][0] < 0.8 < b[0]["events"][0][0]),
    "--takeback-at": ((*BASE, "--takeback-at", "2.0"),
                      lambda b, v: "takeover" in _kinds(v[0]) and "takeover" not in _kinds(b[0])),
    "--no-turbulence": ((*BASE, "--no-turbulence"), lambda b, v: sum(_std(v[0])) < sum(_std(b[0]))),
    "--profile": ((*BASE, "--profile", "paper"), lambda b, v: sum(_std(v[0])) > sum(_std(b[0]))),
}


@pytest.mark.parametrize("option", sorted(CHANGES))
def test_each_flight_option_changes_the_flight(option, base, tmp_path):
    argv, changed = CHANGES[option]
    (tmp_path / "missions.toml").write_text(MISSION_FILE)
    variant = flight(tmp_path / "out", *(a.format(missions=tmp_path / "missions.toml") for a in argv))
    assert changed(base, variant), (option, variant[0])


def test_out_and_no_plots(base, capsys, tmp_path):
    rc, _ = sim(capsys, *BASE, "--out", str(tmp_path / "a"))
    assert rc == 0 and {"tracking.png", "errors.png", "sticks.png"} <= {p.name for p in (tmp_path / "a").iterdir()}
    assert base[0]["controller"] == "PID expert" and "policy" not in base[0]
    flight(tmp_path / "b", *BASE)  # flight() passes --no-plots
    assert {p.name for p in (tmp_path / "b").iterdir()} == {"summary.json", "flight.npz"}


def test_view_options_add_their_threads(capsys, tmp_path):
    rec = tmp_path / "run.mp4"
    rc, out = sim(capsys, "--mission", "hover", "--lockstep", "--duration", "1.2", "--windows", "--plot", "--ssh",
                  "--rec", str(rec), "--displaySampleTime")
    assert rc == 0, out.err
    threads = set(json.loads(out.out)["threads"])
    assert {"camera", "vision", "window", "plot", "rec", "display"} <= threads
    assert rec.stat().st_size > 0
    assert re.search(r"^window\s+5\.0\s", out.err, re.M)  # --ssh: the remote window redraws at 5 Hz
    rc, out = sim(capsys, "--mission", "hover", "--lockstep", "--duration", "1.0", "--camera")
    threads = set(json.loads(out.out)["threads"])
    assert rc == 0 and {"camera", "vision"} <= threads and not {"window", "plot", "rec", "display"} & threads


def test_policy_options_change_the_guards_decisions(pilot_onnx, capsys, tmp_path):
    fly = ("--mission", "hover", "--lockstep", "--duration", "2.5", "--policy", str(pilot_onnx))

    def policy(*extra):
        rc, out = sim(capsys, *fly, *extra)
        assert rc == 0, out.err
        s = json.loads(out.out)
        return s, s["policy"], [tuple(e[1:3]) for e in s["policy"]["guard_events"]]

    s, p, ev = policy()
    assert s["controller"].startswith(f"policy {pilot_onnx}") and ev == [("human", "policy")]
    assert (p["aux_channel"], p["deadline_ms"], p["modelled_latency_ms"], p["inference_clock"]) == (9, 5.0, 1.0, "modelled")
    _, p, ev = policy("--aux-channel", "0")  # no aux switch: the policy whenever one is loaded
    assert p["aux_channel"] is None and ev == [("human", "policy")]
    _, p, ev = policy("--aux-channel", "10")  # the simulated human holds channel 10 high instead
    assert p["aux_channel"] == 10 and ev == [("human", "policy")]
    _, p, ev = policy("--deadline-ms", "0.5")  # below the modelled 1 ms inference: handed over
    assert p["deadline_ms"] == 0.5 and ev[:2] == [("human", "policy"), ("policy", "pid")]
    assert "deadline" in p["guard_events"][1][3]
    _, p, ev = policy("--modelled-latency-ms", "8")  # above the 5 ms deadline
    assert p["modelled_latency_ms"] == 8.0 and ev[:2] == [("human", "policy"), ("policy", "pid")]
    s, p, ev = policy("--shadow")  # runs beside, never flies
    assert p["shadow"] and "policy" not in {to for _, to in ev} and len(p["shadow_mean_abs_difference"]) == 4
    assert s["controller"].startswith("PID expert (policy")
    # --interventions: it flies, and after the human takes the sticks back it runs in shadow, recorded
    from pilot.recorder import read_recording

    log = tmp_path / "interventions.mcap"
    s, p, ev = policy("--interventions", "--takeback-at", "2.0", "--log", str(log))
    assert ev == [("human", "policy"), ("policy", "human")]
    shadow = [(t / 1e9, m) for t, m in read_recording(log).topic("/policy/shadow")]
    flying = {m["flying"] for _, m in shadow}
    assert flying == {"human", "policy"}
    after = [m for t, m in shadow if t > 2.1]
    assert after and all(m["flying"] == "human" and len(m["would_be"]) == 4 for m in after)


def test_repeat_flies_the_policy_and_says_so(pilot_onnx, capsys, tmp_path):
    rep = ("--mission", "circle", "--laps", "0.05", "--lockstep", "--repeat", "2", "--no-plots")

    def experiment(name, *extra):
        rc, out = sim(capsys, *rep, "--out", str(tmp_path / name), *extra)
        assert rc == 0, out.err
        return json.loads((tmp_path / name / "experiment.json").read_text()), out.out

    pid, pid_md = experiment("pid")
    pol, pol_md = experiment("policy", "--policy", str(pilot_onnx))
    shadow, _ = experiment("shadow", "--policy", str(pilot_onnx), "--shadow")
    assert pid["controller"] == "PID expert" and "Flown by the PID expert." in pid_md
    assert pol["controller"].startswith(f"policy {pilot_onnx}") and f"Flown by the policy {pilot_onnx}" in pol_md
    assert all([e[1:3] for e in r["policy"]["guard_events"]] == [["human", "policy"]] for r in pol["runs"])
    assert pol["table"]["std_x_truth_cm"] != pid["table"]["std_x_truth_cm"]  # the policy's numbers, not the PID's
    # in shadow the PID flies: the PID's flights, bit for bit, the policy only beside it
    assert shadow["controller"].startswith("PID expert (policy")
    assert [r["std_x_truth_cm"] for r in shadow["runs"]] == [r["std_x_truth_cm"] for r in pid["runs"]]
    assert all("shadow_mean_abs_difference" in r["policy"] for r in shadow["runs"])


REFUSED = [
    (("--lockstep", "--repeat", "2", "--log", "x.mcap"), "--log not with --repeat"),
    (("--lockstep", "--repeat", "2", "--windows"), "--windows not with --repeat"),
    (("--lockstep", "--repeat", "2", "--rec", "x.mp4"), "--rec not with --repeat"),
    (("--lockstep", "--repeat", "2", "--camera"), "--camera not with --repeat"),
    (("--lockstep", "--repeat", "2", "--displaySampleTime"), "--displaySampleTime not with --repeat"),
    (("--lockstep", "--repeat", "0"), "--repeat must be >= 1"),
    (("--repeat", "2"), "add --lockstep"),
    (("--lockstep", "--shadow"), "--shadow applies only with --policy"),
    (("--lockstep", "--aux-channel", "10"), "--aux-channel applies only with --policy"),
    (("--lockstep", "--interventions"), "--interventions applies only with --policy"),
    (("--lockstep", "--policy", "{model}", "--shadow", "--interventions", "--duration", "1"), "exclude each other"),
    (("--lockstep", "--deadline-ms", "3", "--modelled-latency-ms", "2"), "--deadline-ms, --modelled-latency-ms apply only"),
    (("--policy", "{model}", "--modelled-latency-ms", "2"), "--modelled-latency-ms is for lockstep runs"),
    (("--lockstep", "--no-plots"), "--no-plots only applies with --out"),
    (("--lockstep", "--plot"), "--plot needs --windows"),
    (("--lockstep", "--ssh"), "--ssh only changes how windows are drawn"),
    (("--lockstep", "--mission-name", "b"), "--mission-name 'b' picks a mission of a .json/.toml file"),
    (("--lockstep", "--policy", "{model}", "--aux-channel", "3", "--duration", "1"), "aux_channel 3 is a stick channel"),
    (("--lockstep", "--repeat", "2", "--policy", "{missing}"), "the policy did not load"),
]


@pytest.mark.parametrize("argv, words", REFUSED, ids=[w.split()[0] + "-" + a[-1] for a, w in REFUSED])
def test_options_that_do_not_apply_are_refused(argv, words, pilot_onnx, capsys, tmp_path):
    argv = [a.format(model=pilot_onnx, missing=tmp_path / "none.onnx") for a in argv]
    rc, out = sim(capsys, "--mission", "hover", *argv)
    assert rc == 2 and words in out.err and "Traceback" not in out.err
    assert out.out == ""


@pytest.mark.realtime
def test_real_time_honours_out_and_reports_the_policy(pilot_onnx, capsys, tmp_path):
    rc, out = sim(capsys, "--mission", "hover", "--duration", "2.5", "--policy", str(pilot_onnx), "--out", str(tmp_path),
                  "--no-plots")
    assert rc == 0, out.err
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["controller"].startswith(f"policy {pilot_onnx}") and s["policy"]["inference_clock"] == "wall"
    assert s["policy"]["modelled_latency_ms"] is None and s["policy"]["loaded"]
    assert set(np.load(tmp_path / "flight.npz").files) >= {"t", "truth_position", "setpoint_position"}
