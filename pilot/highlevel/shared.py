"""Variables shared between the high-level threads, under a reader/writer lock (paper Fig. 6).

- `RWLock`: many readers or one writer; writers have preference (a waiting writer blocks new
  readers), so the 200 Hz pose writer is never starved by the 20-200 Hz readers. `NoLock`
  has its interface for a state one thread steps (lockstep on sim time): the same code path,
  nothing to exclude.
- `SharedState`: named, typed variables (pose, setpoint, sticks, ...), each stored with the
  time it was written (s, scheduler clock) and a write count. A read returns a `Stamped`
  value; `snapshot()` reads several variables under one lock, so they belong together.
- The high level's records: `Pose` (with its `Attitude`: roll, pitch and their rates) and `Setpoint`
  (T265 frame, see pilot.highlevel.frames) and `Sticks` (normalized stick values, the paper's s_ll).

Values are immutable (frozen dataclasses, tuples, numbers; numpy arrays are copied and made
read-only on write), so a reader holding a snapshot never sees it change under it.
"""

from __future__ import annotations

import contextlib
import math
from math import isfinite
import threading
from dataclasses import dataclass
from typing import Any, Callable, ContextManager, Generic, Mapping, NamedTuple, Sequence, TypeVar, Union

import numpy as np

from pilot.compiled import is_compiled
from pilot.frozen import Frozen
from pilot.rc.channels import AETR, ChannelMap, put_sticks_us, us_to_normalized
from pilot.rc.frame import NUM_CHANNELS

T = TypeVar("T")

Vec3 = tuple[float, float, float]
# what the records' __init__ take for a vector: any 3 numbers (_checked_vec3 converts and checks
# them); wider than Vec3 because compiled (pilot.compiled) an argument's annotation is enforced
Vec3Like = Union[Vec3, Sequence[float], np.ndarray]


class _Guard:
    """`with guard:` calls enter() and exit(): a reusable context manager (no generator per use)."""

    __slots__ = ("_enter", "_exit")

    def __init__(self, enter: Callable[[], None], exit: Callable[[], None]):
        self._enter, self._exit = enter, exit

    def __enter__(self) -> None:
        self._enter()

    def __exit__(self, *exc) -> None:
        self._exit()


class RWLock:
    """Reader/writer lock with writer preference. Not reentrant: a thread holding the read
    lock must not take it again while a writer may be waiting (it would wait for itself)."""

    def __init__(self) -> None:
        self._cond = threading.Condition(threading.Lock())
        self._readers = 0  # readers inside
        self._writer = False  # a writer inside
        self._writers_waiting = 0
        self._readers_waiting = 0
        self._read = _Guard(self.acquire_read, self.release_read)
        self._write = _Guard(self.acquire_write, self.release_write)

    def acquire_read(self) -> None:
        with self._cond:
            if self._writer or self._writers_waiting:
                self._readers_waiting += 1
                try:
                    while self._writer or self._writers_waiting:
                        self._cond.wait()
                finally:
                    self._readers_waiting -= 1
            self._readers += 1

    def release_read(self) -> None:
        with self._cond:
            self._readers -= 1
            if self._readers == 0 and self._writers_waiting:
                self._cond.notify_all()  # only writers wait for the readers to leave

    def acquire_write(self) -> None:
        with self._cond:
            self._writers_waiting += 1
            try:
                while self._writer or self._readers:
                    self._cond.wait()
            finally:
                self._writers_waiting -= 1
            self._writer = True

    def release_write(self) -> None:
        with self._cond:
            self._writer = False
            if self._writers_waiting or self._readers_waiting:
                self._cond.notify_all()

    def read(self) -> ContextManager[None]:
        """`with lock.read():` holds the read lock inside."""
        return self._read

    def write(self) -> ContextManager[None]:
        """`with lock.write():` holds the write lock inside."""
        return self._write


class NoLock:
    """RWLock's interface for a SharedState that one thread uses (the lockstep stack on sim
    time: every task runs in turn on the caller's thread), so there is nothing to exclude and
    read()/write() cost nothing. The tasks' code path is the same as on board, under an RWLock."""

    _nothing = contextlib.nullcontext()

    def acquire_read(self) -> None:
        pass

    def release_read(self) -> None:
        pass

    def acquire_write(self) -> None:
        pass

    def release_write(self) -> None:
        pass

    def read(self) -> ContextManager[None]:
        return self._nothing

    def write(self) -> ContextManager[None]:
        return self._nothing


class Stamped(NamedTuple, Generic[T]):
    """A value with when it was written (t: s, scheduler clock) and its write count (1, 2, ...).
    Immutable (a named tuple: one is made per write, so it must be cheap to make)."""

    value: T
    t: float
    seq: int

    def age(self, now: float) -> float:
        """s since the write."""
        return now - self.t


class SharedState:
    """Named variables of declared types, guarded by one RWLock.

        state = SharedState({"pose": Pose, "setpoint": Setpoint})
        state.write("pose", pose, t=now)
        s = state.read("pose")          # Stamped[Pose] or None if never written
        snap = state.snapshot("pose", "setpoint")   # consistent: one read lock

    lock: an RWLock (default: a new one) for tasks on real threads; NoLock() when one thread
    steps every task (lockstep), where there is nobody to exclude. Numpy arrays are copied
    and made read-only on write; other values must be immutable already.
    """

    def __init__(self, schema: Mapping[str, type | tuple[type, ...]], lock: RWLock | NoLock | None = None):
        if not schema:
            raise ValueError("schema is empty; declare the variables, e.g. {'pose': Pose}")
        self.schema = dict(schema)
        self.lock = RWLock() if lock is None else lock
        self._values: dict[str, Stamped] = {}
        self._seq: dict[str, int] = {name: 0 for name in self.schema}

    def _checked(self, name: str, value: Any) -> Any:
        """value as stored: its type checked against the schema, an array frozen."""
        kind = self.schema.get(name)
        if kind is None:
            raise KeyError(f"unknown shared variable {name!r}; declared: {sorted(self.schema)}")
        if not isinstance(value, kind):
            raise TypeError(f"shared variable {name!r} takes {kind}, got {type(value).__name__}")
        if isinstance(value, np.ndarray):
            value = value.copy()
            value.setflags(write=False)
        return value

    def write(self, name: str, value: Any, t: float) -> None:
        """Store value (t: s, scheduler clock)."""
        kind = self.schema.get(name)  # _checked's tests, inline for the common case (one write per task step)
        if kind is None or not isinstance(value, kind) or isinstance(value, np.ndarray):
            value = self._checked(name, value)
        seqs = self._seq
        with self.lock.write():
            seq = seqs[name] + 1
            seqs[name] = seq
            self._values[name] = Stamped(value, t, seq)

    def write_many(self, values: Mapping[str, Any], t: float) -> None:
        """Store several values at once: a reader sees all of them or none."""
        schema, checked = self.schema, []
        for name, v in values.items():  # _checked's tests, inline for the common case
            kind = schema.get(name)
            if kind is None or not isinstance(v, kind) or isinstance(v, np.ndarray):
                v = self._checked(name, v)
            checked.append((name, v))
        seqs, stored = self._seq, self._values
        with self.lock.write():
            for name, value in checked:
                seq = seqs[name] + 1
                seqs[name] = seq
                stored[name] = Stamped(value, t, seq)

    def read(self, name: str) -> Stamped | None:
        if name not in self.schema:
            raise KeyError(f"unknown shared variable {name!r}; declared: {sorted(self.schema)}")
        with self.lock.read():
            return self._values.get(name)

    def value(self, name: str, default: Any = None) -> Any:
        """The value alone (default if never written)."""
        s = self.read(name)
        return default if s is None else s.value

    def snapshot(self, *names: str) -> dict[str, Stamped | None]:
        """Several variables read under one lock (all declared ones if no name is given)."""
        names = names or tuple(self.schema)
        schema = self.schema
        for name in names:
            if name not in schema:
                raise KeyError(f"unknown shared variable {name!r}; declared: {sorted(schema)}")
        get = self._values.get
        with self.lock.read():
            return {name: get(name) for name in names}


# --- the high level's records ------------------------------------------------------------


# (_vec3 and _checked_vec3 return `same`, not v: compiled (pilot.compiled), v narrowed to a
# 3-tuple is unpacked, and returning it would pack a new tuple where v itself is kept from source)
def _vec3(v, what: str) -> tuple:
    """v as a tuple of 3 finite floats (v itself when it is one already: the hot path)."""
    same = v
    if type(v) is tuple and len(v) == 3:
        x, y, z = v
        if type(x) is float and type(y) is float and type(z) is float and isfinite(x) and isfinite(y) and isfinite(z):
            return same
    t = tuple(float(x) for x in v)
    if len(t) != 3 or not all(isfinite(x) for x in t):
        raise ValueError(f"{what} must be 3 finite numbers, got {v!r}")
    return t


def _checked_vec3(v, what: str) -> tuple:
    """v as stored: 3 floats, validated. A tuple of 3 floats with a finite sum is one already
    (the hot path: one test); a huge finite sum overflows: _vec3 decides then."""
    same = v
    if type(v) is tuple and len(v) == 3:
        x, y, z = v
        if type(x) is float and type(y) is float and type(z) is float and isfinite(x + y + z):
            return same
    return _vec3(v, what)


# The records below are frozen dataclasses with their own __init__: the generated one's
# object.__setattr__ per field (then __post_init__'s checks) cost more than the rest of a
# pose task's step, so __init__ checks and writes the fields itself: from source into the
# instance dict; compiled (pilot.compiled, _NATIVE) straight into the native class's fields,
# which the frozen check (a Python-level __setattr__) does not see. The same values, the same
# errors in the same order; frozen, fields, eq, repr, replace and pickle as before
# (tests/highlevel/test_shared.py). Vectors are stored as tuple[float, ...] (3 floats): compiled,
# a Vec3 field would be unpacked and each read would build a new tuple.
_NATIVE = is_compiled(__file__)


@dataclass(frozen=True)
class Attitude(Frozen):
    """The T265's tilt, the part of its orientation Pose.yaw leaves out (pilot.highlevel.frames,
    `t265_attitude_from_quaternion`: T265 frame x right, y up, z back).

    The device's orientation is R = Ry(yaw) Rx(pitch) Rz(roll) (intrinsic y-x'-z'': yaw about
    up, then pitch about the device's right axis, then roll about its back axis; each a
    right-handed rotation).
    roll: rad about the device's +z (back) axis, + = right side UP (banked to the left).
    pitch: rad about the device's +x (right) axis, + = nose UP.
    roll_rate, pitch_rate: rad/s, the time derivatives of roll and pitch (Euler-angle rates,
    not gyro components; the same signs).
    """

    roll: float = 0.0
    pitch: float = 0.0
    roll_rate: float = 0.0
    pitch_rate: float = 0.0

    def __init__(self, roll: float = 0.0, pitch: float = 0.0, roll_rate: float = 0.0, pitch_rate: float = 0.0) -> None:
        # one test for the common case (a finite sum: all finite, unless a huge one overflowed)
        if not isfinite(roll + pitch + roll_rate + pitch_rate) and not (
                isfinite(roll) and isfinite(pitch) and isfinite(roll_rate) and isfinite(pitch_rate)):
            raise ValueError(f"Attitude roll {roll}, pitch {pitch}, roll_rate {roll_rate} and pitch_rate "
                             f"{pitch_rate} must be finite")
        if _NATIVE:
            self.roll, self.pitch, self.roll_rate, self.pitch_rate = roll, pitch, roll_rate, pitch_rate  # type: ignore[misc]
        else:
            d = self.__dict__
            d["roll"], d["pitch"], d["roll_rate"], d["pitch_rate"] = roll, pitch, roll_rate, pitch_rate


@dataclass(frozen=True)
class Pose(Frozen):
    """Where the drone is, in the T265 frame (pilot.highlevel.frames: x right, y up, z back of the
    initial heading; origin where the sensor started).

    position: m. velocity: m/s. yaw: rad about +y (up), positive = nose left (CCW seen from
    above), 0 = initial heading. yaw_rate: rad/s, same sign (the angular velocity's y
    component in the T265 frame). attitude: roll and pitch with their rates (Attitude), or
    None where the source gives none (a pose without orientation, the sim's truth).
    """

    position: tuple[float, ...]  # 3 floats (a Vec3: see above)
    velocity: tuple[float, ...] = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    yaw_rate: float = 0.0
    attitude: Attitude | None = None

    def __init__(self, position: Vec3Like, velocity: Vec3Like = (0.0, 0.0, 0.0), yaw: float = 0.0,
                 yaw_rate: float = 0.0, attitude: object = None) -> None:  # attitude: an Attitude or None, checked
        p = _checked_vec3(position, "Pose.position")
        v = _checked_vec3(velocity, "Pose.velocity")
        if not (isfinite(yaw) and isfinite(yaw_rate)):
            raise ValueError(f"Pose yaw {yaw} and yaw_rate {yaw_rate} must be finite")
        if attitude is not None and type(attitude) is not Attitude:
            raise ValueError(f"Pose attitude must be an Attitude or None, got {type(attitude).__name__}")
        if _NATIVE:
            self.position, self.velocity, self.yaw, self.yaw_rate = p, v, yaw, yaw_rate  # type: ignore[misc]
            self.attitude = attitude  # type: ignore[misc,assignment]
        else:
            d = self.__dict__
            d["position"], d["velocity"], d["yaw"], d["yaw_rate"], d["attitude"] = p, v, yaw, yaw_rate, attitude


@dataclass(frozen=True)
class Setpoint(Frozen):
    """The planner's output s_hl = [x_d, y_d, z_d, psi_d], T265 frame (same axes as Pose),
    with optional feed-forward.

    position: m. yaw: rad. velocity: m/s feed-forward. yaw_rate: rad/s feed-forward.
    """

    position: tuple[float, ...]  # 3 floats each, as Pose's
    yaw: float = 0.0
    velocity: tuple[float, ...] = (0.0, 0.0, 0.0)
    yaw_rate: float = 0.0
    # m/s^2: acceleration feed-forward (the trajectory's curvature), T265 frame
    acceleration: tuple[float, ...] = (0.0, 0.0, 0.0)

    def __init__(self, position: Vec3Like, yaw: float = 0.0, velocity: Vec3Like = (0.0, 0.0, 0.0), yaw_rate: float = 0.0,
                 acceleration: Vec3Like = (0.0, 0.0, 0.0)) -> None:
        p = _checked_vec3(position, "Setpoint.position")
        v = _checked_vec3(velocity, "Setpoint.velocity")
        a = _checked_vec3(acceleration, "Setpoint.acceleration")
        if not (isfinite(yaw) and isfinite(yaw_rate)):
            raise ValueError(f"Setpoint yaw {yaw} and yaw_rate {yaw_rate} must be finite")
        if _NATIVE:
            self.position, self.yaw, self.velocity, self.yaw_rate, self.acceleration = p, yaw, v, yaw_rate, a  # type: ignore[misc]
        else:
            d = self.__dict__
            d["position"], d["yaw"], d["velocity"], d["yaw_rate"], d["acceleration"] = p, yaw, v, yaw_rate, a

    def ahead(self, dt: float) -> "Setpoint":
        """The trajectory dt s later, by its feed-forward: the planner samples at 20 Hz, the
        control task flies at 100 Hz and extrapolates the last sample to its own instant."""
        if dt == 0.0:
            return self
        p, v, a = self.position, self.velocity, self.acceleration
        h = 0.5 * dt * dt
        return Setpoint((p[0] + v[0] * dt + a[0] * h, p[1] + v[1] * dt + a[1] * h, p[2] + v[2] * dt + a[2] * h),
                        self.yaw + self.yaw_rate * dt,
                        (v[0] + a[0] * dt, v[1] + a[1] * dt, v[2] + a[2] * dt), self.yaw_rate, a)

    @property
    def s_hl(self) -> np.ndarray:
        """[x_d, y_d, z_d, psi_d] (m, m, m, rad), the paper's high-level setpoint vector."""
        return np.array([*self.position, self.yaw])

    @classmethod
    def hold(cls, pose: Pose) -> "Setpoint":
        """Stay where the pose is, facing the way it faces."""
        return cls(pose.position, pose.yaw)


_STICK_NAMES = ("roll", "pitch", "throttle", "yaw")


@dataclass(frozen=True)
class Sticks(Frozen):
    """Stick values, normalized: -1 = 988 us, 0 = 1500 us, +1 = 2012 us (pilot.rc.channels).

    Signs as a stabilize-mode flight controller reads them (body frame): roll + = roll right
    (accelerates toward +x of the heading frame); pitch + = stick forward = nose down
    (accelerates forward, toward -z of the heading frame); throttle + = more collective;
    yaw + = yaw right (nose right: negative yaw rate in pilot.highlevel.frames' convention).
    """

    roll: float = 0.0
    pitch: float = 0.0
    throttle: float = -1.0
    yaw: float = 0.0

    def __init__(self, roll: float = 0.0, pitch: float = 0.0, throttle: float = -1.0, yaw: float = 0.0) -> None:
        r, p, t, y = roll, pitch, throttle, yaw
        # floats already in [-1, 1] (the hot path: NaN fails the test) stay as they are: the
        # check and the clip would not change them
        if not (type(r) is float and type(p) is float and type(t) is float and type(y) is float
                and -1.0 <= r <= 1.0 and -1.0 <= p <= 1.0 and -1.0 <= t <= 1.0 and -1.0 <= y <= 1.0):
            if not (isfinite(r) and isfinite(p) and isfinite(t) and isfinite(y)):
                for name, v in zip(_STICK_NAMES, (r, p, t, y)):
                    if not isfinite(v):
                        raise ValueError(f"Sticks.{name} must be finite, got {v}")
            r, p, t, y = [v if type(v) is float and -1.0 <= v <= 1.0 else min(1.0, max(-1.0, float(v)))
                          for v in (r, p, t, y)]
        if _NATIVE:
            self.roll, self.pitch, self.throttle, self.yaw = r, p, t, y  # type: ignore[misc]
        else:
            d = self.__dict__
            d["roll"], d["pitch"], d["throttle"], d["yaw"] = r, p, t, y

    @property
    def s_ll(self) -> np.ndarray:
        """[roll, thrust, pitch, yaw rate] sticks, the paper's low-level command vector."""
        return np.array([self.roll, self.throttle, self.pitch, self.yaw])

    def to_channels_us(self, channel_map: ChannelMap = AETR, base_us=None) -> tuple[float, ...]:
        """16 channel values (us): the sticks on their channels, the rest from base_us
        (default 1500 us; pass the human's channels to keep their switches)."""
        ch = [1500.0] * NUM_CHANNELS if base_us is None else [float(v) for v in base_us]
        if len(ch) != NUM_CHANNELS:
            raise ValueError(f"base_us needs {NUM_CHANNELS} values, got {len(ch)}")
        put_sticks_us(ch, channel_map, self.roll, self.pitch, self.throttle, self.yaw)
        return tuple(ch)

    @classmethod
    def from_channels_us(cls, channels_us, channel_map: ChannelMap = AETR) -> "Sticks":
        """The sticks read from 16 channel values (us)."""
        m = channel_map
        return cls(us_to_normalized(float(channels_us[m.roll])), us_to_normalized(float(channels_us[m.pitch])),
                   us_to_normalized(float(channels_us[m.throttle])), us_to_normalized(float(channels_us[m.yaw])))


@dataclass(frozen=True)
class Inertial(Frozen):
    """IMU (and barometer) reading, body frame FLU (x forward, y left, z up).

    gyro: rad/s. accel: m/s^2, specific force (reads +9.81 on z at rest). baro_altitude: m
    above the start, NaN without a barometer. t_sample: s, when the IMU sampled (sensor clock).
    """

    gyro: tuple[float, ...]  # 3 floats each, as Pose's
    accel: tuple[float, ...]
    baro_altitude: float = math.nan
    t_sample: float = math.nan

    def __init__(self, gyro: Vec3Like, accel: Vec3Like, baro_altitude: float = math.nan,
                 t_sample: float = math.nan) -> None:
        g = gyro if type(gyro) is tuple else tuple(gyro)  # (one per IMU sample: see Pose; a list: stored as a tuple)
        a = accel if type(accel) is tuple else tuple(accel)
        if _NATIVE:
            self.gyro, self.accel, self.baro_altitude, self.t_sample = g, a, baro_altitude, t_sample  # type: ignore[misc]
        else:
            d = self.__dict__
            d["gyro"], d["accel"], d["baro_altitude"], d["t_sample"] = g, a, baro_altitude, t_sample


@dataclass(frozen=True)
class GnssFix(Frozen):
    """A GNSS fix (WGS84): lat/lon deg, alt m; fix False = no solution (e.g. indoors)."""

    fix: bool
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_m: float = math.nan


# The variables the high-level tasks share, by name (the wiring may add its own).
HIGH_LEVEL_SCHEMA: dict[str, type | tuple[type, ...]] = {
    "pose": Pose,  # from the pose task (T265), 200 Hz
    "setpoint": Setpoint,  # from the planner, 20 Hz
    "sticks": Sticks,  # from the control task, 100 Hz: what goes to the mid-level
    "human_sticks": Sticks,  # the human's sticks, from the mid-level's status
    "engaged": bool,  # channel 8 high: the cyber pilot flies
    "authority": int,  # pilot.midlevel.command_link.Authority, from the mid-level's status
    "aux_us": tuple,  # the receiver's 16 channels (us) as the mid-level last saw them
    "engage_high": bool,  # the mid-level's switch reads the engage channel high (its status)
    "pilot_kind": int,  # pilot.midlevel.command_link.CyberPilotKind: which cyber pilot commands (deploy)
    "link": tuple,  # (uplink link quality %, RSSI dBm) from the mid-level's status (CRSF receivers)
    "inertial": Inertial,  # from the inertial task, 200 Hz
    "gnss": GnssFix,  # from the GNSS task, 18 Hz
    "image": np.ndarray,  # FPV frame, H x W x 3 uint8 RGB, from the vision task, 20-30 Hz
    "markers": tuple,  # vision output: tuple of pilot.highlevel.vision.detection.Marker
    "truth": Pose,  # sim only: the true pose (T265 frame), for ground-truth errors
}


def high_level_state(threaded: bool = True) -> SharedState:
    """A SharedState with the high level's standard variables (HIGH_LEVEL_SCHEMA).
    threaded=False: for tasks that one thread steps in turn (lockstep on sim time): no lock."""
    return SharedState(HIGH_LEVEL_SCHEMA, lock=None if threaded else NoLock())
