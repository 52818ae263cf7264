"""sim.parallel.process_map: workers come from a fork server (no fork of a threaded parent),
results are those of a serial run, in order, and a closure is refused with a clear error."""

import functools
import threading
import warnings

import pytest

from sim.parallel import process_map
from train.evaluate import EvalConfig, fly_controller, fly_demonstrator


def _square_with_pid(x: int) -> tuple[int, int]:
    import os

    return x * x, os.getpid()


def test_results_in_order_from_other_processes():
    import os

    out = process_map(_square_with_pid, list(range(6)), workers=2)
    assert [v for v, _ in out] == [x * x for x in range(6)]
    assert all(pid != os.getpid() for _, pid in out)


def test_a_threaded_parent_forks_nothing_and_warns_nothing():
    stop = threading.Event()
    busy = threading.Thread(target=stop.wait, daemon=True)  # the parent is multi-threaded, like torch's pool
    busy.start()
    try:
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")  # Python warns "multi-threaded, use of fork() may lead to deadlocks"
            assert [v for v, _ in process_map(_square_with_pid, [1, 2, 3], workers=2)] == [1, 4, 9]
        assert [str(w.message) for w in seen if "fork" in str(w.message)] == []
    finally:
        stop.set()


def test_a_closure_is_refused_with_a_clear_error():
    k = 3
    with pytest.raises(TypeError, match="picklable"):
        process_map(lambda x: x * k, [1, 2], workers=2)


def test_parallel_flights_equal_serial_flights():
    """The same seeds flown in worker processes and here give identical episodes."""
    cfg = EvalConfig(mission="hover", episodes=2, duration_s=4.0, engage_at_s=1.0)
    for fly in (functools.partial(fly_controller, None), fly_demonstrator):
        serial, parallel = fly(cfg, workers=1), fly(cfg, workers=2)
        assert [e.seed for e in parallel] == [0, 1]
        for a, b in zip(serial, parallel):
            assert (a.rmse, a.std, a.max_abs, a.success, a.fallbacks) == (b.rmse, b.std, b.max_abs, b.success, b.fallbacks)
            assert (a.log.truth_position == b.log.truth_position).all() and (a.log.sticks_fc == b.log.sticks_fc).all()


@pytest.mark.parametrize("workers", [1, 2])
def test_on_result_sees_each_result_in_order_as_it_comes(workers):
    seen = []
    out = process_map(_square_with_pid, [3, 1, 2], workers=workers, on_result=lambda k, r: seen.append((k, r[0])))
    assert seen == [(0, 9), (1, 1), (2, 4)] and [v for v, _ in out] == [9, 1, 4]
