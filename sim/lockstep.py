"""A compiled lockstep runner: the same call sequence as the plain reference loop
(tests/lockstep.py LockstepScheduler; tests/sim/test_lockstep.py compares them), precomputed
over the tasks' hyperperiod so the per-call overhead is one tuple and one call per tick (the
steps due at one tick are fused into one generated function).

Each task's k-th step happens at tick k * period (period = round(1 / (rate_hz * resolution)))
and tasks due at the same tick run in the order given, exactly as the reference does;
`now` is computed the same way (tick * resolution_s), so a run through either is bit for bit
the same. Falls back to building events lazily in chunks when the hyperperiod is huge.
With the native module (sim/native) the event loop itself runs in C, same calls, same times.

A task with a `wake` (Wake: its inputs and its own timer) is woken instead of polled: in the C
loop its step runs only at those of its poll instants where it has work (bytes arrived, a
datagram waiting, its timer come). Such a step does nothing at the polls it skips (its first
lines are the same test), so the calls that are made, and every flight, stay the same. The
Python loop polls it at every instant as the reference does (the test costs a call either way).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Wake:
    """When a polled task has work (sim/native's run_events tests it before each poll):
    timed: deques of chunks (available_t s, ...), oldest first: work once the head has arrived;
    inboxes: lists (or deques): work while one is not empty;
    timer_s: [s], the task's own next deadline, kept by the task (early is harmless, late
    would skip a poll that acts: it must never be later than the first instant its step
    would act without new input)."""

    timed: tuple = ()
    inboxes: tuple = ()
    timer_s: list = field(default_factory=lambda: [-math.inf])  # -inf: at the first poll

    def __post_init__(self) -> None:
        if not (isinstance(self.timer_s, list) and len(self.timer_s) == 1):
            raise ValueError(f"Wake.timer_s must be a one-element list [s], got {self.timer_s!r}")

    def rule(self, step) -> tuple:
        """The woken step as run_events takes it: (step, timed, inboxes, timer_s)."""
        return (step, tuple(self.timed), tuple(self.inboxes), self.timer_s)


def _fuse(steps: list):
    """One function calling each step(now) in order (a single step is returned as is)."""
    if len(steps) == 1:
        return steps[0]
    names = [f"s{i}" for i in range(len(steps))]
    src = f"def fused(now, {', '.join(f'{n}={n}' for n in names)}):\n" + "".join(f"    {n}(now)\n" for n in names)
    ns: dict = dict(zip(names, steps))
    exec(src, ns)
    return ns["fused"]


def _native_run_events():
    """sim/native's run_events (the loop below in C: no Python frame per event), or None."""
    from sim import native

    module = None if native.disabled_by_env() else native.load()
    return None if module is None else module.run_events


class CompiledLockstep:
    def __init__(self, tasks: list, resolution_s: float = 1e-6, max_events: int = 200_000):
        self.resolution_s = resolution_s
        self.tasks = list(tasks)
        self.periods = []
        for t in self.tasks:
            if t.rate_hz <= 0:
                raise ValueError(f"task {t.name!r}: rate_hz must be positive, got {t.rate_hz}")
            p = round(1.0 / (t.rate_hz * resolution_s))
            if p < 1:
                raise ValueError(f"task {t.name!r}: {t.rate_hz} Hz is faster than the {resolution_s} s resolution")
            self.periods.append(p)
        hyper = math.lcm(*self.periods) if self.periods else 1
        n_events = sum(hyper // p for p in self.periods)
        self.hyperperiod_ticks = hyper if n_events <= max_events else None
        self._events: list[tuple[int, object]] = []
        self._steps_at: list[tuple[int, tuple]] = []  # the same events, steps unfused (for C)
        if self.hyperperiod_ticks is not None:
            ev = [(k * p, i) for i, p in enumerate(self.periods) for k in range(hyper // p)]
            ev.sort()
            # one event per tick: the steps due then, in task order, fused into one call
            groups: dict[int, list[int]] = {}
            for tick, i in ev:
                groups.setdefault(tick, []).append(i)
            fused: dict[tuple[int, ...], object] = {}
            for tick, idx in groups.items():
                key = tuple(idx)
                if key not in fused:
                    fused[key] = _fuse([self.tasks[i].step for i in key])
                self._events.append((tick, fused[key]))
                self._steps_at.append((tick, tuple(self._c_step(self.tasks[i]) for i in key)))
        self._run_events = _native_run_events() if self._steps_at else None
        self.tick = 0
        self._pos = 0  # index of the next event within the current cycle
        self._cycle_base = 0
        self._heap = [(0, i) for i in range(len(self.tasks))]  # fallback: (next tick, task index)
        heapq.heapify(self._heap)

    @staticmethod
    def _c_step(task):
        wake = getattr(task, "wake", None)
        return task.step if wake is None else wake.rule(task.step)

    @property
    def now(self) -> float:
        return self.tick * self.resolution_s

    def run_until(self, t_end: float) -> None:
        """Step every task due up to and including t_end (s)."""
        end_tick = round(t_end / self.resolution_s)
        if self.hyperperiod_ticks is None:
            self._run_heap(end_tick)
            return
        res = self.resolution_s
        hyper = self.hyperperiod_ticks
        pos, base = self._pos, self._cycle_base
        if self._run_events is not None:  # the same loop in C
            self._pos, self._cycle_base = self._run_events(self._steps_at, pos, base, hyper, end_tick, res)
            self.tick = end_tick
            return
        events = self._events
        n = len(events)
        while True:
            tick, fn = events[pos]
            abs_tick = base + tick
            if abs_tick > end_tick:
                break
            fn(abs_tick * res)
            pos += 1
            if pos == n:
                pos = 0
                base += hyper
        self._pos, self._cycle_base = pos, base
        self.tick = end_tick

    def _run_heap(self, end_tick: int) -> None:
        heap = self._heap
        res = self.resolution_s
        while heap and heap[0][0] <= end_tick:
            tick, i = heapq.heappop(heap)
            self.tasks[i].step(tick * res)
            heapq.heappush(heap, (tick + self.periods[i], i))
        self.tick = end_tick
