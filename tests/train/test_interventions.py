"""Learning from interventions (train.improve, sim.supervisor, train.convert's intervention
features, train.aggregate, the trainer's row weights, train.select): supervised flights through
the whole stack with real ONNX policies, converted with lerobot, aggregated with lerobot's own
dataset tools."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pilot.highlevel.control import CascadeConfig
from pilot.midlevel.switch import SwitchConfig
from pilot.recorder import read_recording
from sim.supervisor import SupervisorConfig
from train import synthetic_models as syn
from train.features import (
    EXPERT_ACTION,
    EXPERT_ACTION_KNOWN,
    HANDBACK,
    INTERVENTION,
    POLICY_ACTION,
    POLICY_ACTION_KNOWN,  # fmt: skip
    TELEOP_ACTION,
    intervention_features,
)
from train.improve import ImproveConfig, fly_supervised, frame_weights

ALL_COLUMNS = ["control_source", "takeover", "action", "episode_index", "frame_index", "index", "timestamp",
               *intervention_features()]
# a quick hand-back, so that the 10 s flight holds a takeover and a hand-back
HOVER = ImproveConfig(duration_s=10.0, profile="clean",
                      supervisor=SupervisorConfig(handback_error_m=0.12, handback_hold_s=0.5))


@pytest.fixture(scope="module")
def supervised(tmp_path_factory):
    """Supervised hover flights: a broken policy (a constant 0.3 roll stick: it drifts sideways),
    a NaN policy and the PID expert in the policy's seat (a perfect policy)."""
    d = tmp_path_factory.mktemp("supervised")
    hover = CascadeConfig().hover_throttle
    syn.constant_model([0.3, 0.0, hover, 0.0], d / "roll.onnx")
    syn.constant_model(np.nan, d / "nan.onnx")
    out = {"dir": d}
    out["roll"] = fly_supervised(d / "roll.mcap", d / "roll.onnx", "hover", 7, HOVER, expert_labels=True)
    out["nan"] = fly_supervised(d / "nan.mcap", d / "nan.onnx", "hover", 8, ImproveConfig(duration_s=7.0))
    out["pid"] = fly_supervised(d / "pid.mcap", None, "hover", 9, ImproveConfig(duration_s=8.0))
    out["circle"] = fly_supervised(d / "circle.mcap", None, "circle_1", 10, ImproveConfig(duration_s=6.0))
    return out


def _fc_channels(path) -> np.ndarray:
    rec = read_recording(path)
    return np.array([m["channels_us"] for _, m in rec.topic("/rc/fc") if m.get("channels_us")], float)


def test_a_perfect_policy_draws_no_interventions(supervised):
    s = supervised["pid"]
    assert s["takeovers"] == 0 and s["human_s"] == 0.0 and s["cyber_s"] > 2.5 and not s["crashed"]
    assert [e["kind"] for e in s["events"]] == ["engage"]


def test_the_mission_starts_at_the_first_hand_over_in_hover(supervised):
    """Before the hand-over the setpoint holds the start (the human settles the post-arm sag);
    the mission (here the 1 m/s circle) starts at the hand-over, as in the evaluation."""
    s = supervised["circle"]
    engaged = s["events"][0]["t"]
    cfg = SupervisorConfig()
    assert s["events"][0]["kind"] == "engage" and cfg.engage_at_s - 1e-9 <= engaged <= cfg.engage_by_s + 1e-9
    sp = [(t / 1e9, m) for t, m in read_recording(supervised["dir"] / "circle.mcap").topic("/setpoint")]
    before = [m for t, m in sp if t < engaged - 0.05]
    after = [m for t, m in sp if t > engaged + 0.5]
    assert before and all(m["position"] == before[0]["position"] for m in before)
    assert all(math.hypot(*(m["velocity"][k] for k in ("x", "y", "z"))) == 0.0 for m in before)
    assert after and max(math.hypot(*(m["velocity"][k] for k in ("x", "y", "z"))) for m in after) > 0.2


def test_a_broken_policy_is_taken_over_within_the_reaction_time(supervised):
    s, cfg = supervised["roll"], HOVER.supervisor
    assert [e["kind"] for e in s["events"]][:3] == ["engage", "takeover", "handback"]
    take = next(e for e in s["events"] if e["kind"] == "takeover")
    assert take["t"] - take["noticed_t"] == pytest.approx(cfg.reaction_s, abs=1e-6)
    rec = read_recording(supervised["dir"] / "roll.mcap")
    # the supervisor noticed on the first 10 ms tick its rule was met: the true error above 20 cm
    truth = [(t / 1e9, m["position"]) for t, m in rec.topic("/truth/state")]
    sp = [(t / 1e9, m["position"]) for t, m in rec.topic("/setpoint")]
    ts = np.array([t for t, _ in sp])

    def err(t, p):
        q = sp[int(np.searchsorted(ts, t, side="right")) - 1][1]
        return math.dist((p["x"], p["y"], p["z"]), (q["x"], q["y"], q["z"]))

    engaged = s["events"][0]["t"]
    assert cfg.engage_at_s - 1e-9 <= engaged <= cfg.engage_by_s + 1e-9
    first = next(t for t, p in truth if t > engaged and err(t, p) > cfg.takeover_error_m)
    assert take["noticed_t"] == pytest.approx(first, abs=0.011)
    # the mid-level gave the human the sticks within the reaction time, its debounce and a frame
    switch = [t / 1e9 for t, m in rec.topic("/switch/events") if m["kind"] == "takeover"]
    debounce = SwitchConfig().debounce_s
    assert switch and take["t"] <= switch[0] <= take["noticed_t"] + cfg.reaction_s + debounce + 0.015
    assert [m["kind"] for _, m in rec.topic("/intervention/events")] == [e["kind"] for e in s["events"]]
    ch = _fc_channels(supervised["dir"] / "roll.mcap")
    assert len(ch) > 500 and np.isfinite(ch).all() and ch.min() >= 988 - 1e-6 and ch.max() <= 2012 + 1e-6


def test_a_nan_policy_never_reaches_the_encoder(supervised):
    rec = read_recording(supervised["dir"] / "nan.mcap")
    assert any("non-finite" in m["reason"] for _, m in rec.topic("/guard/events"))  # the guard caught it
    ch = _fc_channels(supervised["dir"] / "nan.mcap")
    assert len(ch) > 300 and np.isfinite(ch).all() and ch.min() >= 988 - 1e-6 and ch.max() <= 2012 + 1e-6
    shadow = [m for _, m in rec.topic("/policy/shadow")]
    assert shadow and all("would_be" not in m for m in shadow if m["flying"] != "policy")  # NaN: left out


@pytest.fixture(scope="module")
def converted(supervised, tmp_path_factory):
    from train.aggregate import read_columns
    from train.convert import ConvertConfig, convert

    root = tmp_path_factory.mktemp("conv") / "round"
    rep = convert([str(supervised["dir"] / "roll.mcap")], root, ConvertConfig(video=False, interventions=True),
                  progress=lambda m: None)
    return root, rep, read_columns(root, ALL_COLUMNS)


def test_intervention_columns_follow_the_authority_stream(supervised, converted):
    root, rep, c = converted
    rec = read_recording(supervised["dir"] / "roll.mcap")
    start = rep.spans[0][1]
    t = start + c["frame_index"].reshape(-1) / 50.0
    # who flew each frame, from the mid-level's own frames to the FC (the authority stream)
    fc = [(ts / 1e9, m) for ts, m in rec.topic("/rc/fc") if m.get("channels_us")]
    tf = np.array([x for x, _ in fc])
    held = [fc[i][1]["authority"] for i in np.searchsorted(tf, t, side="right") - 1]
    src = c["control_source"].reshape(-1)
    assert [("human" if s == 0 else "cyber") for s in src] == held
    assert set(np.unique(src)) == {0, 2}  # the human and the policy
    takes = [ts / 1e9 for ts, m in rec.topic("/switch/events") if m["kind"] == "takeover"]
    engages = [ts / 1e9 for ts, m in rec.topic("/switch/events") if m["kind"] == "engage"]
    handbacks = [e for e in engages if any(tk < e for tk in takes)]
    assert takes and handbacks  # the flight holds at least one whole intervention
    want = np.zeros(len(t), bool)
    for tk in takes:  # from each takeover to the next engage (the hand-back), the human's frames
        want |= (t >= tk) & (t < min([e for e in engages if e > tk], default=math.inf))
    want &= src == 0
    iv = c[INTERVENTION].reshape(-1) > 0.5
    assert iv.sum() > 100 and np.array_equal(iv, want)
    assert not (iv & (src != 0)).any()
    frame_of = lambda te: int(math.ceil((te - start) * 50 - 1e-9))  # noqa: E731
    assert np.flatnonzero(c["takeover"].reshape(-1)).tolist() == [frame_of(x) for x in takes]
    assert np.flatnonzero(c[HANDBACK].reshape(-1)).tolist() == [frame_of(x) for x in handbacks]
    # the human's sticks on every frame; on the human's frames they are what flew
    human = src == 0
    assert np.array_equal(c[TELEOP_ACTION][human], c["action"][human])
    # the policy's would-be sticks: known on every frame; what flew on its frames, away from a switch
    known = c[POLICY_ACTION_KNOWN].reshape(-1) > 0.5
    assert known[t > 0.1].all()
    switch_near = np.convolve(np.abs(np.diff(src, prepend=src[0])) > 0, np.ones(5), "same") > 0
    pol = (src == 2) & ~switch_near
    assert pol.sum() > 50 and np.abs(c[POLICY_ACTION][pol] - c["action"][pol]).max() < 0.02
    # in shadow (the human flies) it is the constant policy's answer through its guard: roll 0.3,
    # after the guard's rate limit (8 stick/s) brought it there from the human's stick (< 0.1 s)
    ramp = np.convolve(np.abs(np.diff(src, prepend=src[0])) > 0, np.ones(11), "same") > 0
    assert np.abs(c[POLICY_ACTION][iv & ~ramp, 0] - 0.3).max() < 1e-3
    assert (c[EXPERT_ACTION_KNOWN] > 0.5).all() and np.isfinite(c[EXPERT_ACTION]).all()


def test_aggregation_keeps_episodes_indices_and_stats(converted, dataset_dir, tmp_path, capsys):
    from train.aggregate import aggregate, read_columns, with_intervention_features
    from train.convert import ConvertConfig, convert
    from train.data import load_dataset

    root, rep, c_round = converted
    capsys.readouterr()
    base = with_intervention_features(dataset_dir, tmp_path / "base")
    assert capsys.readouterr().err == ""  # lerobot's progress bars stay out of ours
    c_src = read_columns(dataset_dir, ["action", "episode_index", "observation.state"])
    # lerobot aggregates only datasets with the same robot type and features: convert the round
    # with the base's (its robot type, and no attitude: the base was written without one)
    again = convert([rep.spans[0][0]], tmp_path / "round", ConvertConfig(video=False, interventions=True,
                    robot_type=None, attitude=False), progress=lambda m: None)  # fmt: skip
    capsys.readouterr()
    agg = aggregate([base, tmp_path / "round"], tmp_path / "agg")
    assert capsys.readouterr().err == ""
    c = read_columns(agg, [*ALL_COLUMNS, "observation.state"])
    n_base, n_round = len(c_src["action"]), again.frames
    ep = c["episode_index"].reshape(-1)
    assert len(ep) == n_base + n_round and np.array_equal(c["index"].reshape(-1), np.arange(len(ep)))
    assert np.unique(ep).tolist() == list(range(7))  # 6 base episodes, then the round's one
    assert [int(np.sum(ep == e)) for e in range(7)] == [400] * 6 + [n_round]
    assert all(c["frame_index"].reshape(-1)[ep == e][0] == 0 for e in range(7))
    # the base's frames unchanged; its intervention columns: the human flew, no policy ran
    b = ep < 6
    assert np.array_equal(c["action"][b], c_src["action"]) and np.array_equal(c["observation.state"][b],
                                                                                c_src["observation.state"])
    assert np.array_equal(c[TELEOP_ACTION][b], c["action"][b]) and not c[INTERVENTION][b].any()
    assert not c[POLICY_ACTION_KNOWN][b].any() and not c[EXPERT_ACTION_KNOWN][b].any()
    # the round's columns as converted
    assert np.array_equal(c[INTERVENTION][~b], c_round[INTERVENTION])
    assert np.array_equal(c[POLICY_ACTION][~b], c_round[POLICY_ACTION])
    # meta/stats.json: the statistics of all frames
    stats = json.loads((agg / "meta" / "stats.json").read_text())
    for key in ("action", "observation.state", TELEOP_ACTION):
        np.testing.assert_allclose(stats[key]["mean"], c[key].mean(axis=0), rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(stats[key]["std"], c[key].std(axis=0), rtol=1e-3, atol=1e-5)
    assert stats[INTERVENTION]["max"] == [1.0] and stats["action"]["count"] == [len(ep)]
    data = load_dataset(agg)  # the trainer's loader takes it
    assert len(data) == len(ep) and data.episodes.tolist() == list(range(7))


def test_the_weight_rule():
    # episode 0: a demonstration (the human throughout); episode 1: a supervised flight (the
    # human before the hand-over, the policy, an intervention, the PID)
    cols = {"control_source": np.array([0, 0, 0, 2, 2, 0, 0, 1]), "episode_index": np.array([0, 0, 1, 1, 1, 1, 1, 1]),
            INTERVENTION: np.array([0, 0, 0, 0, 0, 1, 1, 0.0]), EXPERT_ACTION_KNOWN: np.array([1, 0, 1, 1, 1, 1, 1, 0.0])}
    w = frame_weights(cols, ImproveConfig(intervention_weight=3, human_weight=1))
    assert w.tolist() == [1, 1, 1, 0, 0, 3, 3, 0]  # the policy's and the PID's own frames are no labels
    # DAgger: the expert's label where known, on a demonstration's frames and on the states the
    # policy visited; a supervised flight's human frames (the expert open loop there) are none
    assert frame_weights(cols, ImproveConfig(labels="expert")).tolist() == [1, 0, 0, 1, 1, 0, 0, 0]


def test_relabel_takes_the_experts_action_where_known(data):
    from train.relabel import relabel

    n = len(data)
    expert = np.full((n, 4), 0.5, np.float32)
    known = (np.arange(n) % 2).astype(float)
    new, w = relabel(data, expert, known)
    assert np.array_equal(new.action[1::2], expert[1::2]) and np.array_equal(new.action[::2], data.action[::2])
    assert w.tolist() == known.tolist() and new.state is data.state


def test_row_weights_repeat_frames_and_leave_out_zero_weights(data, tmp_path):
    import torch

    from train.trainer import TrainConfig, load_checkpoint, train

    cfg = TrainConfig(policy="mlp", epochs=2, batch_size=256, hidden=(16,), threads=1, val_fraction=0.34,
                      action_delay_s=0.0, keep_every=1)
    a = train(data, tmp_path / "a", cfg, progress=False)
    b = train(data, tmp_path / "b", cfg, progress=False, row_weights=np.ones(len(data)))
    pa, _ = load_checkpoint(a.checkpoint / "last")
    pb, mb = load_checkpoint(b.checkpoint / "last")
    assert all(torch.equal(x, y) for x, y in zip(pa.state_dict().values(), pb.state_dict().values()))  # 1 = as before
    assert sorted(p.name for p in (tmp_path / "a" / "epochs").iterdir()) == ["epoch_000", "epoch_001"]  # keep_every
    w = np.ones(len(data))
    w[data.episode_index == 0] = 0
    w[data.episode_index == 1] = 3
    _, mc = load_checkpoint(train(data, tmp_path / "c", cfg, progress=False, row_weights=w).checkpoint)
    per_ep = {int(e): int(np.sum(data.episode_index == e)) for e in data.episodes}
    tr = mc["dataset"]["train_episodes"]
    assert mc["row_weights"]["train_samples"] == sum(per_ep[e] * (0 if e == 0 else 3 if e == 1 else 1) for e in tr)
    assert mc["row_weights"]["frames_by_weight"] == {"0": per_ep[0], "1": len(data) - per_ep[0] - per_ep[1],
                                                     "3": per_ep[1]}
    with pytest.raises(ValueError, match="integers >= 0"):
        train(data, tmp_path / "d", cfg, progress=False, row_weights=np.full(len(data), 0.5))


def test_the_pick_is_by_flying_not_by_validation_loss():
    from train.select import pick

    c = [{"name": "best", "val_loss": 0.1, "success_rate": 0.8, "rmse_3d_cm": 5.0},
         {"name": "epochs/epoch_009", "val_loss": 0.2, "success_rate": 1.0, "rmse_3d_cm": 7.0},
         {"name": "last", "val_loss": 0.15, "success_rate": 1.0, "rmse_3d_cm": 6.0}]
    best, why = pick(c)
    assert best["name"] == "last" and "lowest RMSE 6.00 cm" in why and "the lowest validation loss was best" in why
    c[2]["rmse_3d_cm"] = 7.0
    best, why = pick(c)
    assert best["name"] == "last" and "then lowest validation loss" in why  # the tie broken by the loss


def test_the_flight_schedule_puts_the_flights_where_the_takeovers_are():
    """by_rate: one flight per mission, the rest in proportion to the flying policy's paired
    rate per mission; turns, no probe, or no takeover anywhere: the missions in turn."""
    from collections import Counter
    from dataclasses import replace

    from train.improve import flight_schedule

    cfg = ImproveConfig(flights=12, schedule="by_rate")
    names = cfg.mission_names()
    turns = [names[k % 6] for k in range(12)]
    probe = {"per_mission": {"circle_1": {"intervention_rate": 0.2}, "hover_gusts": {"intervention_rate": 0.1},
                             "circle": {"intervention_rate": 0.0}}}
    plan = flight_schedule(cfg, probe)
    assert len(plan) == 12 and plan[:6] == list(names)  # every mission first, interleaved
    assert Counter(plan) == {**{m: 1 for m in names}, "circle_1": 1 + 4, "hover_gusts": 1 + 2}  # the 6 more: 2 : 1
    assert flight_schedule(replace(cfg, schedule="turns"), probe) == turns
    assert flight_schedule(cfg, None) == turns
    assert flight_schedule(cfg, {"per_mission": {}}) == turns
    few = flight_schedule(replace(cfg, flights=3), probe)  # fewer flights than missions: all by rate
    assert Counter(few) == {"circle_1": 2, "hover_gusts": 1}
    with pytest.raises(ValueError, match="schedule must be one of"):
        ImproveConfig(schedule="random")
