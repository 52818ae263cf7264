"""The per-tick on-board cores compiled by mypyc (pilot.compiled): built where the dev install
has mypy, loaded only for the exact sources they were built from, and flying the same flight,
bit for bit, as the same code run from source."""

import hashlib
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from pilot import compiled

ROOT = Path(__file__).resolve().parent.parent

try:
    import mypy  # noqa: F401 - the dev install (as in CI): scripts/setup.sh builds then
    HAS_MYPY = True
except ImportError:
    HAS_MYPY = False


def _run(code: str, **env) -> str:
    r = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, capture_output=True, text=True,
                       env={**os.environ, **env}, timeout=300, check=False)
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


WHERE = """
import json, importlib
from pilot import compiled
print(json.dumps({m: importlib.import_module(m).__file__ for m in compiled.MODULES}))
"""


@pytest.mark.skipif(not HAS_MYPY, reason="no mypy: an on-board install, which runs from source")
def test_the_dev_install_has_a_build_of_the_current_sources_and_loads_it():
    folder = compiled.current_build()
    assert folder is not None, "no build of the current sources: run scripts/setup.sh (python -m pilot.compiled_build)"
    files = json.loads(_run(WHERE, CYBERPILOT_COMPILED="1", CYBERPILOT_NATIVE="1"))
    for module, file in files.items():
        assert Path(file).is_relative_to(folder) and not file.endswith(".py"), (module, file)


def test_either_switch_chooses_the_source():
    for env in ({"CYBERPILOT_COMPILED": "0"}, {"CYBERPILOT_NATIVE": "0"}):
        files = json.loads(_run(WHERE, **env))
        assert all(f == str(compiled.source_of(m)) for m, f in files.items()), (env, files)


def test_a_build_of_other_sources_is_never_loaded(tmp_path, monkeypatch):
    monkeypatch.setattr(compiled, "BUILD_DIR", tmp_path)
    key = compiled.build_key()
    (tmp_path / "0123456789abcdef").mkdir()  # a build of earlier sources
    (tmp_path / "0123456789abcdef" / "manifest.json").write_text("{}")
    assert compiled.current_build() is None
    (tmp_path / key).mkdir()  # this key, but not finished (no manifest: a build in progress or killed)
    assert compiled.current_build() is None
    (tmp_path / key / "manifest.json").write_text("{}")
    assert compiled.current_build() == tmp_path / key
    # editing any compiled module's source changes the key
    first = compiled.MODULES[0]
    real = compiled.source_of

    def edited(module):
        if module != first:
            return real(module)
        p = tmp_path / "edited.py"
        p.write_bytes(real(module).read_bytes() + b"\n# edited\n")
        return p

    monkeypatch.setattr(compiled, "source_of", edited)
    assert compiled.build_key() != key and compiled.current_build() is None


FLIGHT = """
import hashlib, numpy as np
from pilot import compiled
from sim.stack import SimStack, StackConfig
frames = hashlib.sha256()
def hook(r):
    raw = getattr(r, "raw", None)
    if raw is not None:
        frames.update(r.wire.encode() + bytes(raw))
h = hashlib.sha256()
for mission, seed in (("circle", 3), ("takeoff_circle_land", 4)):
    stack = SimStack(StackConfig(mission=mission, seed=seed, randomize=True, duration_s=7.0), hook=hook)
    log = stack.run()
    stack.close()
    for name in ("t", "truth_position", "estimate_position", "truth_yaw", "estimate_yaw", "setpoint_position",
                 "setpoint_yaw", "sticks_fc", "authority", "voltage", "tilt_deg"):
        h.update(np.ascontiguousarray(getattr(log, name)).tobytes())
    h.update(repr([(e.t, e.kind, e.detail) for e in log.events]).encode())
    h.update(repr(stack.midlevel.stats).encode())
print(compiled.active(), h.hexdigest(), frames.hexdigest())
"""


@pytest.mark.skipif(compiled.current_build() is None, reason="no build of the current sources")
def test_the_compiled_cores_fly_the_same_flights_bit_for_bit():
    """Two missions from randomized starts through the whole stack (receiver, SBUS, the
    mid-level, the FC model, the high-level tasks): every flight-log array, every switch event,
    the mid-level's counters and every byte on both wires, compiled against from source."""
    active_c, flight_c, wires_c = _run(FLIGHT, CYBERPILOT_COMPILED="1").split()
    active_s, flight_s, wires_s = _run(FLIGHT, CYBERPILOT_COMPILED="0").split()
    assert (active_c, active_s) == ("True", "False")
    assert flight_c == flight_s
    assert wires_c == wires_s
    assert hashlib.sha256(b"").hexdigest() != wires_c  # the hook saw frames


LISTS = """
from pilot.rc.frame import RcFrame
from pilot.highlevel.shared import Inertial
f = RcFrame([1500.0] * 16)
i = Inertial([0.0, 0.0, 0.1], [0.0, 0.0, 9.81])
print(type(f.channels_us).__name__, f.channels_us == (1500.0,) * 16, type(i.gyro).__name__, i.accel == (0.0, 0.0, 9.81))
"""


def test_records_given_lists_store_tuples_compiled_and_from_source():
    """A list where a record keeps a vector is accepted the same way in both modes (compiled, a
    field's annotation is enforced: the record converts before it stores)."""
    for env in ({"CYBERPILOT_COMPILED": "1"}, {"CYBERPILOT_COMPILED": "0"}):
        assert _run(LISTS, **env).split() == ["tuple", "True", "tuple", "True"], env
