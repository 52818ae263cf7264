"""What the SBUS and CRSF stream parsers share: a byte buffer framed by idle gaps on the line.

A subclass keeps the buffered bytes in `_buf`, the time (s, the reads' clock) of the last
byte it was given in `_last_end_t`, its `pilot.rc.line_timing.LineTiming` in `_timing` (None:
no idle inference from reads), counters with `skipped_bytes` in `stats`, and defines
`_consume(n)` (drop the first n buffered bytes) and `_on_gap(out)` (the line was idle after
the buffered bytes: decide what they hold, appending frames to out).
"""

from __future__ import annotations

from typing import Any

from pilot.rc.frame import Received
from pilot.rc.line_timing import LineTiming


class GapFramedParser:
    # what a subclass keeps (declared here, so the methods below type-check and compile)
    _buf: bytearray
    _timing: LineTiming | None
    _last_end_t: float | None
    stats: Any  # the subclass's own counters (pilot.rc.sbus.ParserStats, pilot.rc.crsf.CrsfStats)

    def decided_by(self) -> float | None:
        """s (the reads' clock) by which line_idle decides what is buffered (a frame waiting for
        the byte after it, or a partial one), if no byte comes; None: nothing is waiting. The
        relay wakes then instead of at the next frame, so a held frame goes out a few ms late,
        not a frame period late."""
        if not self._buf or self._timing is None or self._last_end_t is None:
            return None
        return self._timing.idle_proven_at(self._last_end_t)

    def line_idle(self, t_s: float) -> list[Received]:
        """Say that no bytes came up to t_s (s, a clock read after a read or a wait that
        brought nothing). Once that proves an idle gap after the buffered bytes, they are
        decided: a frame waiting for the byte after it goes out, a partial one is dropped."""
        decide_at = self.decided_by()
        if decide_at is None or t_s < decide_at:
            return []
        out: list[Received] = []
        self._on_gap(out)
        return out

    def _skip(self, n: int) -> None:
        """Discard n bytes while searching for a frame start (counted)."""
        self.stats.skipped_bytes += n
        self._consume(n)

    def _consume(self, n: int) -> None:
        raise NotImplementedError  # the subclass's: drop the first n buffered bytes

    def _on_gap(self, out: list[Received]) -> None:
        raise NotImplementedError  # the subclass's: decide what the buffered bytes hold
