"""Arrival times of bytes in a stream fed in chunks, for the parsers' Received.t."""

from __future__ import annotations

from collections import deque


class StreamClock:
    """Remembers when each fed chunk began, and derives the time of any byte still buffered
    from its chunk's start and the line's byte time (bytes in a chunk arrived back to back)."""

    def __init__(self, byte_time_s: float):
        self.byte_time_s = byte_time_s
        self._chunks: deque[tuple[int, float]] = deque()  # (stream offset, time s)

    def clear(self) -> None:
        self._chunks.clear()

    def record(self, offset: int, t: float | None) -> None:
        if t is not None:
            self._chunks.append((offset, t))

    def forget_before(self, offset: int) -> None:
        """Drop chunks that end before `offset` (keeps the one `offset` falls in)."""
        while len(self._chunks) > 1 and self._chunks[1][0] <= offset:
            self._chunks.popleft()

    def time_of(self, offset: int) -> float | None:
        for start, t in reversed(self._chunks):
            if start <= offset:
                return t + (offset - start) * self.byte_time_s
        return None
