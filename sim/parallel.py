"""Independent sim flights on several CPU cores: a fork-based map.

Lockstep flights share nothing, so evaluation seeds and demonstration flights run in worker
processes, one per core. Fork (not spawn) so the function and what it closes over (a
controller factory, a config) need not be picklable; only the results are. Use it before any
thread pool or GL context exists in the parent that the children would use (ONNX Runtime
sessions, MuJoCo renderers and torch models are made inside the function, in the child).
"""

from __future__ import annotations

import multiprocessing
import os
from typing import Callable, Sequence, TypeVar

T = TypeVar("T")
R = TypeVar("R")

_JOB: Callable | None = None


def _call(item):
    return _JOB(item)  # type: ignore[misc]


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def fork_map(fn: Callable[[T], R], items: Sequence[T], workers: int | None = None) -> list[R]:
    """[fn(x) for x in items], in order, on `workers` processes (default: one per core; 1 or a
    platform without fork: in this process)."""
    global _JOB
    n = default_workers() if workers is None else workers
    if n <= 1 or len(items) <= 1 or "fork" not in multiprocessing.get_all_start_methods():
        return [fn(x) for x in items]
    _JOB = fn
    try:
        with multiprocessing.get_context("fork").Pool(min(n, len(items))) as pool:
            return pool.map(_call, items, chunksize=1)
    finally:
        _JOB = None
