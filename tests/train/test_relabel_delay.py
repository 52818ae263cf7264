"""train.relabel.undo_human_delay: in a dataset mixing the expert's labels (no reaction delay)
with a human's (delayed), only the human's rows are shifted, never across an episode."""

import numpy as np
import pytest

from train.data import PolicyData
from train.relabel import undo_human_delay


def _data(actions, episodes):
    n = len(actions)
    return PolicyData(np.zeros((n, 8), np.float32), np.zeros((n, 8), np.float32), np.asarray(actions, np.float32),
                      np.asarray(episodes, np.int64), np.arange(n), 50.0, "local/t", "/tmp/t")


def test_only_the_human_rows_move_and_never_across_an_episode():
    a = np.zeros((8, 4), np.float32)
    a[:, 2] = np.arange(8)
    d = _data(a, [0, 0, 0, 0, 1, 1, 1, 1])
    known = np.array([0, 0, 0, 0, 1, 1, 1, 1])  # episode 0: a human's; episode 1: the expert's
    out, w = undo_human_delay(d, known, 2)
    assert out.action[:, 2].tolist() == [2, 3, 2, 3, 4, 5, 6, 7]  # rows 2, 3 have no row 2 later in episode 0
    assert w.tolist() == [1, 1, 0, 0, 1, 1, 1, 1]
    same, w0 = undo_human_delay(d, known, 0)
    assert np.array_equal(same.action, d.action) and w0.all()
    with pytest.raises(ValueError, match="shift must be >= 0"):
        undo_human_delay(d, known, -1)
