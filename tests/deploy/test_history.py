"""The one history rule (deploy.history): the newest frame at or before each slot's time."""

import numpy as np
import pytest

from deploy.history import history_targets, pick_history


def test_targets_are_one_period_apart_oldest_first():
    assert history_targets(1.0, 3, 0.25).tolist() == [0.5, 0.75, 1.0]
    assert history_targets(np.array([1.0, 2.0]), 2, 0.5).tolist() == [[0.5, 1.0], [1.5, 2.0]]


def test_pick_is_the_newest_frame_at_or_before_each_target_never_the_nearest_later_one():
    times = np.array([0.0, 0.011, 0.019, 0.031, 0.040])
    # targets 0.0, 0.02, 0.04: at 0.02 the nearest frame is 0.019 (before) -> index 2;
    assert pick_history(times, 0.04, 3, 0.02).tolist() == [0, 2, 4]
    # targets 0.011, 0.021, 0.031: 0.021 is nearest to 0.019 (before), 0.031 exactly -> 3
    assert pick_history(times, 0.031, 3, 0.01).tolist() == [1, 2, 3]
    # target 0.03: 0.031 is nearer but after it; the rule takes 0.019 (causal, as datasets hold)
    assert pick_history(times, 0.040, 2, 0.01).tolist() == [2, 4]


def test_pick_pads_with_the_oldest_frame_and_tolerates_rounding():
    times = np.array([0.5, 0.51])
    assert pick_history(times, 0.51, 4, 0.01).tolist() == [0, 0, 0, 1]
    # 0.1 + 0.2 != 0.3 in floats: a frame a rounding error after its target still counts
    grid = np.array([0.0, 0.1, 0.2, 0.1 + 0.2])
    assert pick_history(grid, 0.1 + 0.2, 4, 0.1).tolist() == [0, 1, 2, 3]


def test_pick_many_nows_at_once_matches_one_by_one():
    rng = np.random.default_rng(3)
    times = np.cumsum(rng.uniform(0.005, 0.015, 200))
    nows = times[::7]
    many = pick_history(times, nows, 5, 0.02)
    assert many.shape == (len(nows), 5)
    for row, now in zip(many, nows):
        assert row.tolist() == pick_history(times, now, 5, 0.02).tolist()
        # every slot with a frame that old gets the newest one at or before its target;
        # the others (before the first frame) get the first frame
        tg = history_targets(now, 5, 0.02)
        known = tg >= times[0]
        assert np.all(times[row[known]] <= tg[known]) and np.all(times[row[known] + 1] > tg[known])
        assert np.all(row[~known] == 0)


@pytest.mark.parametrize("kw, match", [({"history": 0}, "history"), ({"period_s": 0.0}, "period_s"),
                                       ({"times": np.array([])}, "times")])
def test_bad_arguments_say_what_was_wrong(kw, match):
    args = {"times": np.array([0.0]), "now": 0.0, "history": 2, "period_s": 0.02, **kw}
    with pytest.raises(ValueError, match=match):
        pick_history(**args)


def test_past_commands_are_one_period_back_never_the_one_being_computed():
    from deploy.history import pick_past_commands

    times = np.arange(0.0, 1.01, 0.1)  # a command every 0.1 s, the newest at 1.0
    # 3 slots 0.3 s apart at now = 1.0: targets 0.1, 0.4, 0.7 (now - 3P .. now - P)
    assert pick_past_commands(times, 1.0, 3, 0.3).tolist() == [1, 4, 7]
    # a command given at the very tick (1.0) is never among them, even with a short period
    assert 10 not in pick_past_commands(times, 1.0, 2, 0.05).tolist()
    # before any command that old: the oldest (the seed) repeats
    assert pick_past_commands(times, 0.2, 3, 0.3).tolist() == [0, 0, 0]
    # it is pick_history one period back
    assert pick_past_commands(times, 0.95, 4, 0.2).tolist() == pick_history(times, 0.75, 4, 0.2).tolist()
