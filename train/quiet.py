"""The libraries' own progress bars kept out of our one progress display.

lerobot's dataset tools (merge_datasets, modify_features, recompute_stats) draw tqdm bars on
stderr for every step; a command that reports its own progress ("improve: round 2: ...")
runs them inside `library_output_hidden()`. What they wrote is dropped when they succeed and
written out when they fail, so an error keeps its context.
"""

from __future__ import annotations

import contextlib
import io
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def library_output_hidden() -> Iterator[None]:
    """Capture stderr for the block: dropped if it returns, replayed on the real stderr if it raises."""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            yield
    except BaseException:
        sys.stderr.write(captured.getvalue())
        raise
