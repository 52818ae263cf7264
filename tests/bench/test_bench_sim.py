"""bench_sim's breakdown of the whole stack's time by task (task_costs, _cost_rows)."""

from bench.bench_sim import _cost_rows, task_costs
from sim.stack import SimStack, StackConfig


def test_task_costs_times_every_task_of_the_stack_at_its_rate():
    costs, total_ms, timer_us = task_costs(2.0)
    stack = SimStack(StackConfig(mission="circle"))
    expected = [(t.name, t.rate_hz) for t in stack.tasks]
    stack.close()
    assert [c[0] for c in costs] == [name for name, _ in expected]
    sides = {name: side for name, side, _, _ in costs}
    # the code that flies on the drone, and the sim around it
    assert {n for n, s in sides.items() if s == "on board"} == {"midlevel", "pose", "inertial", "planner", "control",
                                                                 "communication"}
    assert sides["human"] == sides["physics"] == sides["flight_log"] == "sim"
    for (name, _, per_s, us), (_, rate_hz) in zip(costs, expected):
        if name == "midlevel":  # woken, not polled: a fraction of its 1 kHz grid, at least every frame
            assert 1000 / 7 <= per_s < rate_hz
        else:
            assert abs(per_s - rate_hz) <= 1.0, name
        # each step costs something; the timer's own cost (timed apart, at another moment) is
        # not compared: under load a 0.2 us step came in below a 0.27 us timer reading
        assert us > 0 and timer_us > 0
    # the tasks' time is the flight's time, less the runner's own (one C call per step)
    spent_ms = sum(per_s * us for _, _, per_s, us in costs) * 1e-3
    assert 0.8 * total_ms < spent_ms <= total_ms


def test_cost_rows_put_the_costliest_first_and_sum_each_side():
    costs = [("a", "sim", 100.0, 2.0), ("b", "on board", 200.0, 5.0), ("c", "on board", 10.0, 1.0)]
    rows = _cost_rows(costs, total_ms=2.0, timer_us=0.1)
    assert [r.metric.split(": ")[1] for r in rows] == ["b (on board)", "a (sim)", "c (on board)",
                                                       "every on board task", "every sim task"]
    assert [round(r.value, 6) for r in rows] == [1.0, 0.2, 0.01, 1.01, 0.2]
    assert "50.0% of the timed flight" in rows[0].notes
