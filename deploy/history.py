"""Which past frames a policy sees: the one history rule (pure numpy).

A policy with history H looks at H frames one period P = 1 / rate_hz apart, newest last:
for slot j = 0..H-1 (oldest first) the target time is now - (H-1-j) P, and the slot gets the
NEWEST FRAME AT OR BEFORE its target (1e-9 s of rounding allowed). Before a frame that old
exists, the oldest frame repeats (LeRobot pads episode starts with the first frame).

Why "at or before" (not "nearest in time"): datasets are built that way (train.convert:
frame k is what was held at t_k = t_start + k / fps, zero-order hold, and a window's rows are
the earlier grid rows), and a causal pilot cannot look past a target instant: the nearest
frame may be one taken after it, which no dataset frame at that instant could contain.

Used by the training windows (train.data.window_indices, on the frame grid), evaluation
(train.torch_controller), export parity and the on-board runtime (deploy.runtime).

A policy's own past commands (contract.command_history K slots, command_period_s P apart) are
picked by the same rule one period back: the slots' targets are now - K P .. now - P, so the
newest slot is the command of at least P ago, never the one being computed
(`pick_past_commands`; training pairs them with the label's time, the runtime with its tick).
"""

from __future__ import annotations

import numpy as np

# s: a frame this much after a target still counts as at it (sums of dt round differently)
TOLERANCE_S = 1e-9


def history_targets(now, history: int, period_s: float) -> np.ndarray:
    """Target times (s) of the history slots, oldest first: [H] for a scalar now, [N, H] for
    an array of N nows."""
    if history < 1:
        raise ValueError(f"history must be >= 1 frame, got {history}")
    if not period_s > 0:
        raise ValueError(f"period_s must be > 0 s, got {period_s!r}")
    lags = np.arange(history - 1, -1, -1, dtype=np.float64) * period_s
    return np.asarray(now, dtype=np.float64)[..., None] - lags


def pick_history(times: np.ndarray, now, history: int, period_s: float) -> np.ndarray:
    """Indices into `times` (frame times, s, ascending) of the frames the policy sees at
    `now` (a scalar: [H]; an array of N times: [N, H]), oldest first: the newest frame at or
    before each target, index 0 (the oldest frame) where none is that old."""
    t = np.asarray(times, dtype=np.float64)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"times must be a non-empty 1-D array of frame times, got shape {t.shape}")
    idx = np.searchsorted(t, history_targets(now, history, period_s) + TOLERANCE_S, side="right") - 1
    return np.maximum(idx, 0)


def pick_past_commands(times: np.ndarray, now, count: int, period_s: float) -> np.ndarray:
    """Indices into `times` (the times of the commands given, s, ascending) of the policy's
    own past commands it sees at `now`: `count` slots, oldest first, at now - count P .. now - P
    (P = period_s), each the newest command at or before its target (pick_history's rule)."""
    return pick_history(times, np.asarray(now, dtype=np.float64) - period_s, count, period_s)
