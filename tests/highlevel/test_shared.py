"""Shared variables: the RW lock's rules, consistent snapshots under hammering, typed records."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from pilot.rc.channels import AETR, TAER
from pilot.highlevel.shared import (HIGH_LEVEL_SCHEMA, NoLock, Pose, RWLock, Setpoint, SharedState, Stamped, Sticks,
                          high_level_state)


def test_readers_share_the_lock():
    lock = RWLock()
    both_inside = threading.Barrier(2, timeout=2.0)

    def reader():
        with lock.read():
            both_inside.wait()  # would time out if readers excluded each other

    threads = [threading.Thread(target=reader) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not both_inside.broken


def test_writer_is_preferred_over_new_readers():
    lock = RWLock()
    order: list[str] = []
    lock.acquire_read()  # a reader inside

    def writer():
        with lock.write():
            order.append("writer")

    def late_reader():
        with lock.read():
            order.append("late reader")

    w = threading.Thread(target=writer)
    w.start()
    deadline = time.monotonic() + 2.0
    while lock._writers_waiting == 0 and time.monotonic() < deadline:
        time.sleep(0.001)
    r = threading.Thread(target=late_reader)
    r.start()
    time.sleep(0.05)
    assert order == []  # the writer waits for the reader inside; the late reader waits for the writer
    lock.release_read()
    w.join(2.0)
    r.join(2.0)
    assert order == ["writer", "late reader"]


def test_lock_invariants_under_hammering():
    lock = RWLock()
    inside = {"readers": 0, "writers": 0}
    guard = threading.Lock()
    violations: list[str] = []
    stop = time.monotonic() + 0.6

    def check(kind: str, delta: int) -> None:
        with guard:
            inside[kind] += delta
            if inside["writers"] > 1 or (inside["writers"] and inside["readers"]):
                violations.append(str(inside))

    def reader():
        while time.monotonic() < stop:
            with lock.read():
                check("readers", 1)
                check("readers", -1)

    def writer():
        while time.monotonic() < stop:
            with lock.write():
                check("writers", 1)
                check("writers", -1)

    threads = [threading.Thread(target=f) for f in (reader, reader, reader, writer, writer)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert violations == []


def test_snapshots_are_never_torn():
    """Two writers store k into several variables at once (and as the timestamp); readers must
    always see one k across all of them. Without the lock, snapshot() tears."""
    state = SharedState({"a": tuple, "b": tuple, "c": float})
    stop = time.monotonic() + 0.8
    torn: list = []
    reads = [0]

    def writer(sign: int):
        k = 0
        while time.monotonic() < stop:
            k += 1
            v = float(sign * k)
            state.write_many({"a": (v, v, v), "b": (v, -v), "c": v}, t=v)

    def reader():
        while time.monotonic() < stop:
            snap = state.snapshot("a", "b", "c")
            if snap["a"] is None or snap["b"] is None or snap["c"] is None:
                continue
            a, b, c = snap["a"], snap["b"], snap["c"]
            v = c.value
            if not (a.value == (v, v, v) and b.value == (v, -v) and a.t == b.t == c.t == v and a.seq == b.seq == c.seq):
                torn.append((a, b, c))
            reads[0] += 1

    threads = [threading.Thread(target=writer, args=(s,)) for s in (1, -1)]
    threads += [threading.Thread(target=reader) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert reads[0] > 1000
    assert torn == []


def test_values_are_stamped_typed_and_frozen():
    state = SharedState({"pose": Pose, "arr": np.ndarray})
    assert state.read("pose") is None and state.value("pose", "none") == "none"
    state.write("pose", Pose((1, 2, 3)), t=0.5)
    state.write("pose", Pose((1, 2, 4)), t=0.6)
    s = state.read("pose")
    assert s.value.position == (1.0, 2.0, 4.0) and s.t == 0.6 and s.seq == 2
    assert s.age(1.0) == pytest.approx(0.4)
    with pytest.raises(TypeError, match="'pose' takes"):
        state.write("pose", (1, 2, 3), t=0.0)
    with pytest.raises(KeyError, match="unknown shared variable 'nope'"):
        state.write("nope", 1, t=0.0)
    with pytest.raises(KeyError, match="unknown shared variable"):
        state.snapshot("nope")
    arr = np.zeros(3)
    state.write("arr", arr, t=0.0)
    arr[0] = 5.0  # the writer's later change does not leak into the stored value
    stored = state.value("arr")
    assert stored[0] == 0.0 and not stored.flags.writeable
    with pytest.raises(ValueError, match="schema is empty"):
        SharedState({})


def test_high_level_schema():
    state = high_level_state()
    assert set(state.schema) == set(HIGH_LEVEL_SCHEMA) >= {"pose", "setpoint", "sticks", "human_sticks", "engaged"}
    state.write("engaged", True, t=0.0)
    with pytest.raises(TypeError):
        state.write("setpoint", Pose((0, 0, 0)), t=0.0)


def test_records_validate_and_order_their_vectors():
    sp = Setpoint((1, 2, 3), yaw=0.5)
    assert list(sp.s_hl) == [1.0, 2.0, 3.0, 0.5]  # [x_d, y_d, z_d, psi_d]
    st = Sticks(roll=0.1, pitch=0.2, throttle=0.3, yaw=0.4)
    assert list(st.s_ll) == [0.1, 0.3, 0.2, 0.4]  # [roll, thrust, pitch, yaw rate]
    assert Sticks(roll=3.0).roll == 1.0  # clipped to full stick
    with pytest.raises(ValueError, match="Pose.position"):
        Pose((0, 0))
    with pytest.raises(ValueError, match="Sticks.yaw"):
        Sticks(yaw=float("nan"))
    assert Setpoint.hold(Pose((1, 2, 3), yaw=0.3)) == Setpoint((1, 2, 3), 0.3)


def test_sticks_to_channels_through_the_channel_map():
    st = Sticks(roll=1.0, pitch=-1.0, throttle=0.0, yaw=0.5)
    aetr = st.to_channels_us(AETR)
    assert len(aetr) == 16
    assert aetr[:4] == (2012.0, 988.0, 1500.0, 1756.0)  # A E T R
    taer = st.to_channels_us(TAER)
    assert taer[:4] == (1500.0, 2012.0, 988.0, 1756.0)  # T A E R
    human = [1500.0] * 16
    human[7] = 2000.0  # channel 8 (engage) and the other switches are kept from base_us
    assert st.to_channels_us(AETR, base_us=human)[7] == 2000.0
    for cmap in (AETR, TAER):
        back = Sticks.from_channels_us(st.to_channels_us(cmap), cmap)
        assert back == st


def test_a_state_without_a_lock_stores_and_reads_as_the_locked_one():
    """high_level_state(threaded=False) (lockstep: one thread steps every task) takes NoLock;
    what is written and read back, stamps and write counts included, is the same."""
    locked, free = high_level_state(), high_level_state(threaded=False)
    assert isinstance(locked.lock, RWLock) and isinstance(free.lock, NoLock)
    for k in range(5):
        for state in (locked, free):
            state.write("pose", Pose((k, 0, 0)), t=0.1 * k)
            state.write_many({"engaged": k % 2 == 0, "authority": k}, t=0.1 * k)
    assert locked.snapshot() == free.snapshot()
    assert free.read("pose") == Stamped(Pose((4.0, 0.0, 0.0)), 0.4, 5)
    with free.lock.read(), free.lock.write():  # NoLock: nothing to wait for, even nested
        pass


def test_a_lockstep_stack_shares_variables_without_a_lock_and_a_threaded_one_with_it():
    from sim.stack import SimStack, StackConfig

    with SimStack(StackConfig(duration_s=0.1)) as stack:
        assert isinstance(stack.state.lock, NoLock)
    with SimStack(StackConfig(duration_s=0.1), state=high_level_state()) as stack:
        assert isinstance(stack.state.lock, RWLock)  # e.g. sim.sitl_stack's, for real threads


def test_sticks_keep_floats_in_range_and_convert_the_rest():
    s = Sticks(roll=np.float64(0.25), pitch=-0.5, throttle=2, yaw=-7.5)
    assert (s.roll, s.pitch, s.throttle, s.yaw) == (0.25, -0.5, 1.0, -1.0)
    assert all(type(v) is float for v in (s.roll, s.pitch, s.throttle, s.yaw))
    with pytest.raises(ValueError, match="Sticks.pitch must be finite"):
        Sticks(roll=0.0, pitch=float("inf"), yaw=float("nan"))  # the first bad one is named
    # us -> stick: the same values as pilot.rc.channels.us_to_normalized, NaN included
    from pilot.rc.channels import us_to_normalized

    for us in (900.0, 988.0, 1234.5, 1500.0, 2012.0, 2100.0, float("nan")):
        ch = [us] * 16
        assert Sticks.from_channels_us(ch).roll == us_to_normalized(us)


def test_records_convert_their_vectors_to_float_tuples():
    p = Pose(np.array([1, 2, 3]), [0.5, 0.25, 0.0], yaw=np.float64(0.1))
    assert p.position == (1.0, 2.0, 3.0) and all(type(v) is float for v in p.position + p.velocity)
    exact = (0.1, 0.2, 0.3)
    assert Pose(exact).position is exact  # already 3 floats: kept as it is
    with pytest.raises(ValueError, match="Setpoint.velocity must be 3 finite numbers"):
        Setpoint((0, 0, 0), velocity=(0.0, float("nan"), 0.0))


def test_records_with_their_own_init_stay_frozen_dataclasses():
    """Pose, Setpoint and Sticks write their fields themselves (no generated __init__): still
    frozen, still dataclasses (fields, replace, eq, hash, pickle), keywords and defaults as
    declared, and a huge finite vector (its sum overflows) kept as given."""
    import dataclasses
    import pickle

    from pilot.highlevel.shared import Attitude

    for rec in (Pose((1.0, 2.0, 3.0), yaw_rate=0.5), Setpoint((1.0, 2.0, 3.0), 0.1, acceleration=(0.0, 1.0, 0.0)),
                Sticks(pitch=0.5), Pose((1.0, 2.0, 3.0), attitude=Attitude(0.1, -0.2, 0.3, 0.0))):
        with pytest.raises(dataclasses.FrozenInstanceError):
            rec.yaw = 0.2  # type: ignore[misc]
        cls = type(rec)
        assert rec == cls(**{f.name: getattr(rec, f.name) for f in dataclasses.fields(cls)})
        assert hash(rec) == hash(pickle.loads(pickle.dumps(rec))) and pickle.loads(pickle.dumps(rec)) == rec
        assert dataclasses.replace(rec, yaw=0.3).yaw == 0.3
        assert {f.name: f.default for f in dataclasses.fields(cls) if f.name != "position"} == \
               {f.name: getattr(cls(**({"position": (0.0, 0.0, 0.0)} if cls is not Sticks else {})), f.name)
                for f in dataclasses.fields(cls) if f.name != "position"}
    huge = (1e308, 1e308, 0.0)
    assert Attitude(1e308, 1e308).roll == 1e308  # a finite attitude whose sum overflows is kept
    assert Pose(huge).position is huge and Setpoint((0.0, 0.0, 0.0), velocity=huge).velocity is huge
    with pytest.raises(ValueError, match="Pose yaw"):
        Pose((0.0, 0.0, 0.0), yaw=float("nan"))


def test_sticks_to_channels_is_normalized_to_us_per_stick():
    """to_channels_us's inlined float path gives pilot.rc.channels.normalized_to_us's values."""
    from pilot.rc.channels import normalized_to_us

    rng = np.random.default_rng(5)
    for values in [(-1.0, 1.0, -0.0, 0.0)] + [tuple(rng.uniform(-1.0, 1.0, 4).tolist()) for _ in range(500)]:
        s = Sticks(*values)
        for cmap in (AETR, TAER):
            ch = s.to_channels_us(cmap)
            assert [ch[cmap.roll], ch[cmap.pitch], ch[cmap.throttle], ch[cmap.yaw]] == \
                   [normalized_to_us(v) for v in values]


def test_attitude_is_checked_and_optional_in_a_pose():
    import dataclasses

    from pilot.highlevel.shared import Attitude, Pose

    assert Pose((0.0, 1.0, 0.0)).attitude is None  # a source without orientation
    a = Attitude(0.1, -0.2, 0.3, -0.4)
    assert Pose((0.0, 1.0, 0.0), attitude=a).attitude == a
    with pytest.raises(ValueError, match="must be finite"):
        Attitude(0.1, float("nan"))
    with pytest.raises(ValueError, match="attitude must be an Attitude or None"):
        Pose((0.0, 1.0, 0.0), attitude=(0.1, 0.2, 0.0, 0.0))
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.roll = 1.0
