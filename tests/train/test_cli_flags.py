"""`cyberpilot train`, `export`, `eval`, `policy-synth`, `demo` and `improve`: each option changes what it
says it changes, or is refused (exit 2, named) where it does not apply. Tiny datasets and
checkpoints from tests/train/conftest.py; 1-episode hover evaluations."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from pilot.cli import main


def run(capsys, *argv):
    rc = main(list(argv))
    out = capsys.readouterr()
    return rc, out


def _meta(folder):
    return json.loads((folder / "config.json").read_text())


def test_train_options_reach_the_checkpoint(dataset_dir, tmp_path, capsys):
    out = tmp_path / "a"
    rc, o = run(capsys, "train", "--dataset", str(dataset_dir), "--out", str(out), "--policy", "history", "--history", "3",
                "--epochs", "2", "--batch-size", "128", "--lr", "0.001", "--hidden", "16,8", "--loss", "huber",
                "--patience", "0", "--val-fraction", "0.34", "--seed", "4", "--threads", "1", "--no-progress")
    assert rc == 0, o.err
    r = json.loads(o.out)
    meta = _meta(out / "last")
    tc = meta["train_config"]
    assert r["epochs"] == 2 and (tc["epochs"], tc["batch_size"], tc["lr"]) == (2, 128, 0.001)
    assert (tc["loss"], tc["patience"], tc["seed"], tc["threads"]) == ("huber", 0, 4, 1)
    assert meta["policy_type"] == "history" and meta["policy_config"] == {"history": 3, "hidden": [16, 8]}
    assert len(meta["dataset"]["val_episodes"]) == 2  # --val-fraction 0.34 of 6 episodes
    assert "train history" not in o.err  # --no-progress: no progress bar
    # --resume: the run goes on from its last epoch to --epochs 3
    rc, o = run(capsys, "train", "--dataset", str(dataset_dir), "--out", str(out), "--policy", "history", "--history", "3",
                "--epochs", "3", "--batch-size", "128", "--lr", "0.001", "--hidden", "16,8", "--loss", "huber",
                "--patience", "0", "--val-fraction", "0.34", "--seed", "4", "--threads", "1", "--resume", str(out / "last"))
    assert rc == 0, o.err
    assert [e["epoch"] for e in _meta(out / "last")["epochs_log"]] == [0, 1, 2] and "train history" in o.err
    # --max-minutes: stops at the end of the first epoch past the limit; --policy mlp
    rc, o = run(capsys, "train", "--dataset", str(dataset_dir), "--out", str(tmp_path / "b"), "--policy", "mlp",
                "--epochs", "5", "--hidden", "8", "--max-minutes", "0.00001", "--no-progress")
    assert rc == 0 and json.loads(o.out)["epochs"] == 1 and _meta(tmp_path / "b" / "last")["policy_type"] == "mlp"


@pytest.mark.parametrize("argv, words", [
    (("--policy", "mlp", "--history", "3"), "--history is for --policy history"),
    (("--policy", "cnn",), "no video feature"),  # the cnn trains from the camera: this dataset has none
    (("--hidden", "a,b"), "--hidden takes comma-separated layer widths"),
    (("--policy", "history", "--command-history", "2"), "are for --policy cnn"),
    (("--command-period", "0.2",), "are for --policy cnn"),
    (("--policy", "history", "--attitude"), "--attitude is for --policy cnn"),
])
def test_train_refuses(argv, words, dataset_dir, tmp_path, capsys):
    rc, o = run(capsys, "train", "--dataset", str(dataset_dir), "--out", str(tmp_path), *argv)
    assert rc in (1, 2) and words in o.err
    assert rc == 2 or words.startswith(("--hidden", "no video"))  # a bad value or dataset (1), an option that does not apply (2)


def test_export_options(checkpoints, tmp_path, capsys):
    import onnx

    from train.export import read_contract

    a, b = tmp_path / "a.onnx", tmp_path / "b.onnx"
    assert main(["export", str(checkpoints["mlp"]), str(a)]) == 0
    assert main(["export", str(checkpoints["mlp"]), str(b), "--opset", "15", "--no-trim"]) == 0
    opset = [{o.domain: o.version for o in onnx.load(str(m)).opset_import}[""] for m in (a, b)]
    assert opset == [17, 15]  # --opset
    assert read_contract(a).trim is not None and read_contract(b).trim is None  # --no-trim


@pytest.fixture(scope="module")
def pilot_onnx(tmp_path_factory):
    p = tmp_path_factory.mktemp("eval") / "pilot.onnx"
    assert main(["policy-synth", "pilot", str(p)]) == 0
    return p


EVAL = ("--mission", "hover", "--episodes", "1", "--duration", "4", "--no-demonstrator", "--json")


def evaluate(capsys, *argv):
    rc, o = run(capsys, "eval", *argv)
    assert rc == 0, o.err
    return json.loads(o.out)


def test_eval_options(pilot_onnx, dataset_dir, checkpoints, tmp_path, capsys):
    base = evaluate(capsys, "--policy", str(pilot_onnx), *EVAL, "--out", str(tmp_path / "r"))
    assert set(base) == {"policy", "pid_expert"}  # --no-demonstrator
    report = json.loads((tmp_path / "r" / "report.json").read_text())  # --out
    assert report["policy_kind"] == "onnx+trim" and (tmp_path / "r" / "report.md").is_file()
    rmse = base["policy"]["rmse_3d_cm"]

    def rmse_with(*extra):
        return evaluate(capsys, "--policy", str(pilot_onnx), *EVAL, "--no-pid", *extra)["policy"]

    assert rmse_with("--seed", "3")["rmse_3d_cm"] != rmse  # --seed
    assert rmse_with("--engage-at", "1.5")["rmse_3d_cm"] != rmse  # --engage-at
    assert rmse_with("--duration", "5")["rmse_3d_cm"] != rmse  # --duration
    assert rmse_with("--mission", "circle")["rmse_3d_cm"] != rmse  # --mission (the last "hover" wins otherwise)
    assert rmse_with("--episodes", "2")["episodes"] == 2  # --episodes
    assert rmse_with("--bound", "0.01")["success_rate"] == 0.0 < base["policy"]["success_rate"]  # --bound: 1 cm
    assert rmse_with("--no-trim")["rmse_3d_cm"] != rmse  # --no-trim: the bare policy
    assert rmse_with("--profile", "clean")["rmse_3d_cm"] < rmse  # --profile: the default "paper" is rougher
    rows = evaluate(capsys, "--mission", "hover", "--episodes", "1", "--duration", "4", "--json", "--no-pid",
                    "--dataset", str(dataset_dir))
    assert set(rows) == {"demonstrator", "demonstrations"}  # no --policy: baselines only; --dataset, --no-pid
    rc, o = run(capsys, "eval", "--policy", str(checkpoints["mlp"]), *EVAL[:-1], "--no-pid")  # a checkpoint, Markdown
    assert rc == 0 and "(checkpoint+trim)" in o.out and o.out.startswith("# Closed-loop evaluation")
    rc, o = run(capsys, "eval", *EVAL, "--no-trim")
    assert rc == 2 and "--no-trim is about the policy's trim; give --policy" in o.err


def test_policy_synth_options(tmp_path, capsys):
    from train.export import read_contract

    files = {}
    for name, argv in (("a", ("mlp",)), ("b", ("mlp", "--seed", "1")), ("c", ("mlp", "--seed", "0")),
                       ("h", ("history",)), ("p", ("pilot",))):
        files[name] = tmp_path / f"{name}.onnx"
        assert main(["policy-synth", argv[0], str(files[name]), *argv[1:]]) == 0
    data = {k: p.read_bytes() for k, p in files.items()}
    assert data["a"] != data["b"] and data["a"] == data["c"]  # --seed (default 0)
    assert read_contract(files["h"]).policy_type == "history" and read_contract(files["p"]).policy_type == "mlp"
    rc, o = run(capsys, "policy-synth", "nan", str(tmp_path / "n.onnx"), "--seed", "2")
    assert rc == 2 and "--seed draws random weights" in o.err and not (tmp_path / "n.onnx").exists()


def test_demo_options_make_its_config(capsys):
    from dataclasses import replace

    from train.demo import DemoConfig, configure, demo_config_from_args

    p = argparse.ArgumentParser()
    configure(p)
    assert demo_config_from_args(p.parse_args([])) == DemoConfig()
    cfg = demo_config_from_args(p.parse_args(["--quick", "--seed", "3", "--out", "runs/x", "--eval-episodes", "2"]))
    assert cfg == replace(DemoConfig.quick(seed=3), out="runs/x", eval_episodes=2)
    assert cfg.profile == "paper"  # the documented default
    assert demo_config_from_args(p.parse_args(["--profile", "clean"])).profile == "clean"
    rc, o = run(capsys, "demo", "--eval-episodes", "0")
    assert rc == 2 and "--eval-episodes must be >= 1" in o.err


SUITE = ("--suite", "hover_gusts", "--episodes", "1", "--duration", "4.5", "--json")


def test_eval_suite_options(pilot_onnx, tmp_path, capsys):
    nan = tmp_path / "nan.onnx"
    assert main(["policy-synth", "nan", str(nan)]) == 0
    base = evaluate(capsys, *SUITE, "--policy", str(pilot_onnx), "--policy", str(nan), "--out", str(tmp_path / "s"))
    assert list(base["rows"]) == ["pilot", "nan", "pid_expert", "demonstrator"]  # --policy repeated
    assert list(base["results"]) == ["hover_gusts"]  # --suite NAME: only that mission
    assert "onnx+trim+guard" in base["rows"]["pilot"]
    assert base["results"]["hover_gusts"]["nan"]["fallback_events"] >= 1
    report = json.loads((tmp_path / "s" / "report.json").read_text())  # --out
    assert report["results"] == base["results"] and (tmp_path / "s" / "suite.png").is_file()
    pid = base["results"]["hover_gusts"]["pid_expert"]

    def pid_with(*extra):
        return evaluate(capsys, *SUITE, "--no-demonstrator", *extra)["results"]["hover_gusts"]["pid_expert"]

    several = evaluate(capsys, *SUITE, "--policy", str(pilot_onnx), str(nan), "--no-pid", "--no-demonstrator")
    assert list(several["rows"]) == ["pilot", "nan"]  # --policy A B; --no-pid, --no-demonstrator
    assert several["results"]["hover_gusts"]["pilot"] == base["results"]["hover_gusts"]["pilot"]
    assert pid_with("--seed", "3")["rmse_3d_cm"] != pid["rmse_3d_cm"]  # --seed
    assert pid_with("--engage-at", "1.5")["rmse_3d_cm"] != pid["rmse_3d_cm"]  # --engage-at
    assert pid_with("--duration", "5")["rmse_3d_cm"] != pid["rmse_3d_cm"]  # --duration
    assert pid_with("--episodes", "2")["episodes"] == 2  # --episodes
    assert pid_with("--bound", "0.001")["success_rate"] == 0.0 < pid["success_rate"]  # --bound: 1 mm
    assert pid_with("--profile", "clean")["rmse_3d_cm"] < pid["rmse_3d_cm"]  # --profile
    assert "trim" not in evaluate(capsys, *SUITE, "--policy", str(pilot_onnx), "--no-trim", "--no-pid",
                                  "--no-demonstrator")["rows"]["pilot"]  # --no-trim
    all_missions = evaluate(capsys, "--suite", "--episodes", "1", "--duration", "3.5", "--no-demonstrator", "--json")
    assert list(all_missions["results"]) == ["circle", "circle_0.5", "circle_1", "figure_eight_0.5",
                                             "takeoff_circle_land", "hover_gusts"]  # --suite alone: all
    rc, o = run(capsys, "eval", *SUITE[:-1], "--no-demonstrator")  # Markdown
    assert rc == 0 and o.out.startswith("# Mission suite: 1 missions x 1 rows")


@pytest.mark.parametrize("argv, rc_want, words", [
    (("--suite", "--mission", "circle"), 2, "--mission is for one mission"),
    (("--suite", "--dataset", "x"), 2, "--dataset is for one mission"),
    (("--suite", "--no-pid", "--no-demonstrator"), 2, "nothing to fly"),
    (("--suite", "nope"), 1, "no suite mission 'nope'"),
    (("--policy", "a.onnx", "b.onnx"), 2, "2 policies given; one mission evaluates one --policy"),
])
def test_eval_suite_refuses(argv, rc_want, words, capsys):
    rc, o = run(capsys, "eval", *argv)
    assert rc == rc_want and words in o.err


def _improve(*argv) -> tuple[int, argparse.Namespace]:
    """`cyberpilot improve` through its own parser (train.cli_improve), as main() builds it."""
    from train.cli_improve import configure_improve

    p = argparse.ArgumentParser()
    configure_improve(p)
    args = p.parse_args(list(argv))
    return args.func(args), args


def test_improve_end_to_end_on_tiny_data_and_its_options(dataset_dir, tmp_path, capsys):
    """One round: fly (a policy holding a 0.3 roll stick: it drifts, the supervisor takes
    over), convert, aggregate, retrain with weights, pick by flying, evaluate; every option
    reaches where it says."""
    from pilot.highlevel.control import CascadeConfig
    from pilot.recorder import read_recording
    from train import synthetic_models as syn
    from train.features import INTERVENTION
    from dataclasses import replace

    from train.improve import ImproveConfig, frame_weights

    roll = tmp_path / "roll.onnx"
    syn.constant_model([0.3, 0.0, CascadeConfig().hover_throttle, 0.0], roll)
    out = tmp_path / "run"
    rc, _ = _improve("--out", str(out), "--dataset", str(dataset_dir), "--policy", str(roll),
                     "--rounds", "1", "--flights", "1", "--suite-missions", "hover_gusts", "--duration", "4",
                     "--seed", "5", "--engage-at", "1.0", "--engage-by", "1.5", "--takeover-error", "0.15",
                     "--handback-error", "0.12", "--handback-speed", "0.4", "--reaction", "0.2", "--intervention-weight", "4",
                     "--human-weight", "2", "--epochs", "2", "--keep-every", "1", "--select-episodes", "1",
                     "--eval-episodes", "1", "--eval-seed", "3", "--references", "pid_expert", "--profile", "clean",
                     "--skill", "0.9", "--probe-flights", "1", "--probe-seed", "41", "--schedule", "turns",
                     "--json")
    o = capsys.readouterr()
    assert rc == 0, o.err
    report = json.loads(o.out)
    assert json.loads((out / "report.json").read_text())["rounds"][1]["round"] == 1
    assert (out / "report.md").is_file() and (out / "rounds.png").stat().st_size > 1000
    r0, r1 = report["rounds"]
    # --suite-missions, --eval-episodes: every round on the suite's mission, one seed each
    assert list(r0["eval"]["missions"]) == list(r1["eval"]["missions"]) == ["hover_gusts"]
    assert r0["eval"]["missions"]["hover_gusts"]["episodes"] == r0["eval"]["overall"]["episodes"] == 1
    assert set(report["references"]) == {"pid_expert"}  # --references: round 0's yardsticks, same seeds
    assert report["references"]["pid_expert"]["hover_gusts"]["success_rate"] == 1.0
    f = r1["flights"][0]
    assert f["seed"] == 5 + 1000 and f["sim_s"] == pytest.approx(4.0) and f["mission"] == "hover_gusts"  # --seed, --duration
    e0 = f["events"][0]  # --engage-at, --engage-by (after it: once inside the hand-back bounds)
    assert e0["t"] >= 1.0 - 1e-9 and (e0["t"] <= 1.5 + 1e-9 or "after 1.5 s, unheld" in e0["reason"])
    take = next(e for e in f["events"] if e["kind"] == "takeover")
    assert take["t"] - take["noticed_t"] == pytest.approx(0.2) and "> 15 cm" in take["reason"]  # --reaction, --takeover-error
    assert r1["per_mission"]["hover_gusts"]["flights"] == 1 and r1["per_mission"]["hover_gusts"]["takeovers"] >= 1
    md = (out / "report.md").read_text()
    assert "| 1 | hover_gusts |" in md and "| 1 | **overall** |" in md and "Goals after round 1" in md
    rec = read_recording(f["file"])
    assert rec.config["skill"] == 0.9 and rec.config["supervisor"]["handback_error_m"] == 0.12  # --skill, --handback-error
    assert rec.config["supervisor"]["engage_by_s"] == 1.5 and rec.config["mission"] == "hover_gusts"
    assert rec.config["supervisor"]["handback_speed_m_s"] == 0.4  # --handback-speed
    assert rec.config["profile"] == "clean"
    assert r1["intervention_rate"] > 0.3 and r1["human_minutes"] > 0  # the roll policy is taken over
    # --probe-flights, --probe-seed: round 0's policy and round 1's on the same held-out flight, recorded apart
    p0, p1 = r0["probe"], r1["probe"]
    assert [(x["seed"], x["mission"]) for x in p0["flights"]] == [(x["seed"], x["mission"]) for x in p1["flights"]]
    assert p0["flights"][0]["seed"] == 41 and p0["seeds"] == [41, 41]
    assert (out / "round_0" / "probe").is_dir() and p1["flights"][0]["file"].startswith(str(out / "round_1" / "probe"))
    assert read_recording(p0["flights"][0]["file"]).config["probe"] is True
    assert p0["takeovers"] >= 1 and p0["intervention_rate"] > 0.3  # the roll policy is taken over there too
    assert p0["per_mission"]["hover_gusts"]["takeovers"] == p0["takeovers"]
    floor = report["probe_floor"]  # the PID expert in the seat on the same held-out flight: no takeover
    assert floor["flights"][0]["seed"] == 41 and floor["takeovers"] == 0 and floor["intervention_rate"] == 0.0
    assert read_recording(floor["flights"][0]["file"]).config["controller"] == "pid"
    from train.improve import goals

    g = goals(report)  # the falling-rate goal is checked on the paired rates, round 0's included
    assert g["intervention_rates_of"] == "probe"
    assert g["intervention_rates"] == [p0["intervention_rate"], p1["intervention_rate"]]
    assert g["intervention_rate_falling"] == (p1["intervention_rate"] < p0["intervention_rate"])
    assert "paired rate (takeovers)" in md and f"{p0['intervention_rate']:.3f} ({p0['takeovers']})" in md
    from train.aggregate import read_columns
    from train.trainer import read_checkpoint_config

    agg = read_columns(out / "round_1" / "aggregate", ["episode_index", "control_source", INTERVENTION])
    assert np.unique(agg["episode_index"]).size == 7  # the base's 6 and the round's flight
    w = frame_weights(agg, ImproveConfig(intervention_weight=4, human_weight=2))
    meta = read_checkpoint_config(out / "round_1" / "policy" / "last")
    by_w = meta["row_weights"]["frames_by_weight"]
    assert set(by_w) == {"0", "2", "4"} and by_w["4"] == int(np.sum(w == 4)) > 0  # --*-weight
    assert meta["train_config"]["epochs"] == 2 and meta["train_config"]["keep_every"] == 1  # --epochs, --keep-every
    sel = json.loads((out / "round_1" / "policy" / "selection.json").read_text())
    assert sel["config"]["episodes"] == 1 and sel["picked"] == r1["train"]["picked"]  # --select-episodes
    assert sel["config"]["missions"] == ["hover_gusts"] and sel["config"]["profile"] == "clean"
    cands = sel["candidates"]  # one per epoch: best, last and the kept epochs, duplicates dropped
    assert "best" in {k["name"] for k in cands} and len({k["epoch"] for k in cands}) == len(cands) == 2
    assert all(k["onnx"].endswith(".onnx") and (out / "round_1" / "policy" / "selection").is_dir() for k in cands)
    assert sel["why"].startswith("highest success")
    assert (out / "round_1" / "policy.onnx").is_file() and r1["eval"]["overall"]["episodes"] == 1
    ev = json.loads((out / "report.json").read_text())["config"]
    assert ev["eval_seed"] == 3 and ev["labels"] == "human"  # --eval-seed
    assert ev["schedule"] == "turns"  # --schedule (one mission: its one flight either way)
    # --reuse-round0: round 0 is taken only from a run that evaluated the same model the same way
    from train.improve import ImproveError, reused_round0

    cfg = ImproveConfig(missions=("hover_gusts",), eval_episodes=1, eval_seed=3, profile="clean", duration_s=4.0,
                        references=("pid_expert",))
    again = reused_round0(out, out / "round_0" / "policy.onnx", cfg)
    assert again["missions"] == r0["eval"]["missions"] and again["references"] == report["references"]
    with pytest.raises(ImproveError, match="eval_seed 3 .wanted 4."):
        reused_round0(out, out / "round_0" / "policy.onnx", replace(cfg, eval_seed=4))
    rc, _ = _improve("--out", str(tmp_path / "run2"), "--dataset", str(dataset_dir), "--policy", str(roll),
                     "--suite-missions", "hover_gusts", "--duration", "4", "--eval-episodes", "1", "--eval-seed", "3",
                     "--references", "pid_expert", "--profile", "paper", "--reuse-round0", str(out))
    assert rc == 1 and "round 0 cannot be reused: profile 'clean' (wanted 'paper')" in capsys.readouterr().err


def test_improve_expert_labels_rule_reaches_the_label_task(dataset_dir, tmp_path, capsys):
    """--label-integrals and --label-leak-tau: the rule the supervised flight's label task ran
    (its recording's metadata, written from the same ExpertLabelConfig) and the report's config."""
    from pilot.highlevel.control import CascadeConfig
    from pilot.recorder import read_recording
    from train import synthetic_models as syn

    hover = tmp_path / "hover.onnx"
    syn.constant_model([0.0, 0.0, CascadeConfig().hover_throttle, 0.0], hover)
    out = tmp_path / "run"
    rc, _ = _improve("--out", str(out), "--dataset", str(dataset_dir), "--policy", str(hover), "--labels", "expert",
                     "--label-integrals", "leaky", "--label-leak-tau", "0.7", "--rounds", "1", "--flights", "1",
                     "--suite-missions", "hover_gusts", "--duration", "3", "--engage-at", "1.0", "--engage-by", "1.5",
                     "--epochs", "1", "--select-episodes", "0", "--eval-episodes", "1", "--probe-flights", "0",
                     "--references", "--json")
    o = capsys.readouterr()
    assert rc == 0, o.err
    report = json.loads(o.out)
    assert report["rounds"][0]["probe"] is None and report["rounds"][1]["probe"] is None  # --probe-flights 0
    assert report["config"]["expert_labels"]["integrals"] == "leaky"
    assert report["config"]["expert_labels"]["leak_tau_s"] == 0.7
    rec = read_recording(report["rounds"][1]["flights"][0]["file"])
    assert rec.config["expert_labels"] is True
    assert rec.config["label_rule"]["integrals"] == "leaky" and rec.config["label_rule"]["leak_tau_s"] == 0.7
    rc, _ = _improve("--out", str(tmp_path / "x"), "--labels", "expert", "--label-leak-tau", "0")
    assert rc == 2 and "--label-leak-tau: only for --labels expert --label-integrals leaky" in capsys.readouterr().err
    rc, _ = _improve("--out", str(tmp_path / "x"), "--labels", "expert", "--label-integrals", "leaky",
                     "--label-leak-tau", "0")
    assert rc == 1 and "leak_tau_s must be > 0 s" in capsys.readouterr().err and not (tmp_path / "x").exists()


@pytest.mark.parametrize("argv, words", [
    (("--labels", "expert", "--intervention-weight", "5"), "only for --labels human"),
    (("--label-integrals", "own"), "--label-integrals: only for --labels expert"),
    (("--dart-demos", "3"), "only for --labels expert without --dataset"),
    (("--rounds", "1", "--recordings", "a.mcap", "--recordings", "b.mcap"), "given for 2 rounds"),
])
def test_improve_refuses_options_that_do_not_apply(argv, words, dataset_dir, tmp_path, capsys):
    rc, _ = _improve("--out", str(tmp_path / "x"), "--dataset", str(dataset_dir), *argv)
    assert rc == 2 and words in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_improve_refuses_a_mission_outside_the_suite(dataset_dir, tmp_path, capsys):
    rc, _ = _improve("--out", str(tmp_path / "x"), "--dataset", str(dataset_dir), "--suite-missions", "hover")
    assert rc == 1 and "no suite mission 'hover'" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_improve_without_a_base_for_human_labels_is_refused(tmp_path, capsys):
    rc, _ = _improve("--out", str(tmp_path / "x"))
    assert rc == 2 and "--labels human needs --dataset" in capsys.readouterr().err
