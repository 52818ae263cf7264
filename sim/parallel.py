"""Independent sim flights on several CPU cores: a process map on a fork server.

Lockstep flights share nothing, so evaluation seeds and demonstration flights run in worker
processes, one per core. The parent often already runs thread pools (torch, ONNX Runtime,
a recorder's writer thread); forking such a process can deadlock the child on a lock some
other thread held at the fork. So workers come from a *fork server*: a clean interpreter,
started once, that imports the heavy modules (`PRELOAD`: MuJoCo, the stack) a single time
and forks each worker from itself, where no foreign threads exist. The price is that the
function and its items must be picklable: a module-level function, or a
`functools.partial` of one over picklable arguments (configs, paths, missions), never a
closure or a lambda. Results come back pickled, in order, the same as a serial run.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
from typing import Callable, Sequence, TypeVar

T = TypeVar("T")
R = TypeVar("R")

# Imported once in the fork server, so each worker starts with them loaded (seconds saved
# per worker: MuJoCo's bindings and the stack's modules).
PRELOAD = ("numpy", "mujoco", "sim.stack", "sim.simulator", "deploy.runtime")


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _check_picklable(fn: Callable) -> None:
    try:
        pickle.dumps(fn)
    except (pickle.PicklingError, AttributeError, TypeError) as e:
        raise TypeError(f"process_map needs a picklable function (a module-level function or a functools.partial "
                        f"of one), got {fn!r}: {e}") from e


def process_map(fn: Callable[[T], R], items: Sequence[T], workers: int | None = None,
                on_result: Callable[[int, R], None] | None = None) -> list[R]:
    """[fn(x) for x in items], in order, on `workers` processes forked from a fork server
    (default: one per core; 1, or a single item: in this process). fn must be picklable.
    on_result(k, result) is called in this process for each item in order, as soon as its
    result and those before it are in (progress lines while the rest still run)."""
    n = default_workers() if workers is None else workers
    out: list[R] = []
    if n <= 1 or len(items) <= 1:
        for k, x in enumerate(items):
            out.append(fn(x))
            if on_result is not None:
                on_result(k, out[-1])
        return out
    _check_picklable(fn)
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(list(PRELOAD))
    else:  # not POSIX: spawn is the other start method that forks no threads
        ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(min(n, len(items))) as pool:
        for k, r in enumerate(pool.imap(fn, items, chunksize=1)):
            out.append(r)
            if on_result is not None:
                on_result(k, r)
    return out
