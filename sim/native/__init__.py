"""Builds and loads the C twin of sim/airframe_core.py (airframe_core.c) on first use.

The extension is compiled with the system C compiler (`$CC`, else cc/gcc/clang) against this
interpreter's headers and the mujoco wheel's, about 1 s, once per source, interpreter and
MuJoCo version: the result is cached under sim/native/_build/ (or the user cache when the
package directory is read-only), keyed by a hash of all of those, and written atomically so
parallel processes can race.
No compiler or no headers: `load()` returns None and says why once (the simulator then runs
the Python reference, same results, slower), or raises with required=True.
"""

from __future__ import annotations

import glob
import hashlib
import importlib.machinery
import importlib.util
import os
import shlex
import shutil
import subprocess
import sysconfig
import tempfile
import warnings
from functools import cache
from pathlib import Path

from sim.errors import SimError

SOURCE = Path(__file__).resolve().parent / "airframe_core.c"
MODULE = "airframe_core"
# -ffp-contract=off: no fused multiply-add, so the C rounds exactly as the Python reference
CFLAGS = ("-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math", "-std=c99")

_loaded = None
_failure: str | None = None


class NativeBuildError(SimError, RuntimeError):
    """The native core could not be built or loaded (the message says why)."""


def _compiler() -> str | None:
    cc = os.environ.get("CC")
    if cc:
        return cc
    for name in ("cc", "gcc", "clang"):  # $CC may carry a wrapper or flags: "ccache gcc"
        if shutil.which(name):
            return name
    return None


def _cache_dirs() -> list[Path]:
    user = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "cyberpilot" / "native"
    return [SOURCE.parent / "_build", user]


def _mujoco_include() -> str:
    import mujoco

    inc = Path(mujoco.__file__).parent / "include"
    if not (inc / "mujoco" / "mjmodel.h").is_file():
        raise NativeBuildError(f"the mujoco package has no headers in {inc}")
    return str(inc)


def _build(cc: str) -> Path:
    import mujoco

    include = sysconfig.get_paths()["include"]
    if not (Path(include) / "Python.h").is_file():
        raise NativeBuildError(f"no Python.h in {include}: install this interpreter's development headers")
    mj_include = _mujoco_include()
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    key = hashlib.sha256(SOURCE.read_bytes() + " ".join((cc, *CFLAGS, include, mj_include, mujoco.__version__,
                                                         suffix)).encode()).hexdigest()[:16]
    name = f"{MODULE}-{key}{suffix}"
    for d in _cache_dirs():
        if (d / name).is_file():
            return d / name
    errors = []
    for d in _cache_dirs():
        try:
            d.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{MODULE}-", suffix=suffix, dir=d)
            os.close(fd)
        except OSError as e:
            errors.append(f"{d}: {e}")
            continue
        cmd = [*shlex.split(cc), *CFLAGS, f"-I{include}", f"-I{mj_include}", str(SOURCE), "-o", tmp, "-lm"]
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        except (OSError, subprocess.TimeoutExpired) as e:
            os.unlink(tmp)
            raise NativeBuildError(f"running {cc} failed: {e}") from e
        if r.returncode != 0:
            os.unlink(tmp)
            raise NativeBuildError(f"{' '.join(cmd)} failed:\n{r.stderr.strip()}")
        os.replace(tmp, d / name)  # atomic: a racing process sees the old or the whole new file
        for stale in d.glob(f"{MODULE}-*{suffix}"):
            if stale.name != name:  # builds of older sources (a loaded one stays valid on POSIX)
                stale.unlink(missing_ok=True)
        return d / name
    raise NativeBuildError("no writable cache directory: " + "; ".join(errors))


def disabled_by_env() -> bool:
    """CYBERPILOT_NATIVE=0: run every Python reference (core, battery, turbulence, loop; and pilot/rc/native's
    SBUS codec, which reads the same switch)."""
    return os.environ.get("CYBERPILOT_NATIVE", "") == "0"


def load(required: bool = False):
    """The compiled module, or None (with one warning saying why) when it cannot be built."""
    global _loaded, _failure
    if _loaded is not None:
        return _loaded
    if _failure is None:
        try:
            cc = _compiler()
            if cc is None:
                raise NativeBuildError("no C compiler (set CC, or install cc/gcc/clang)")
            path = _build(cc)
            loader = importlib.machinery.ExtensionFileLoader(MODULE, str(path))
            spec = importlib.util.spec_from_file_location(MODULE, path, loader=loader)
            module = importlib.util.module_from_spec(spec)
            loader.exec_module(module)
            _loaded = module
            return module
        except (NativeBuildError, ImportError, OSError) as e:
            _failure = str(e)
            if not required:
                warnings.warn(f"sim: native core unavailable, using the Python reference (slower): {e}",
                              RuntimeWarning, stacklevel=3)
    if required:
        raise NativeBuildError(f"the native core is required but unavailable: {_failure}")
    return None


@cache
def _mj_step_address() -> int:
    import ctypes

    import mujoco

    libs = sorted(glob.glob(str(Path(mujoco.__file__).parent / "libmujoco*")))
    if not libs:
        raise NativeBuildError(f"no libmujoco in {Path(mujoco.__file__).parent}")
    # the bindings loaded this library already: dlopen returns the same handle and state
    lib = ctypes.CDLL(libs[0])
    return ctypes.cast(lib.mj_step, ctypes.c_void_p).value


def NativeAirframeCore(module, model, data):
    """A native core stepping (model, data): the same interface as PyAirframeCore."""
    return module.Core(model, data, model._address, data._address, data.qpos.ctypes.data, data.qvel.ctypes.data,
                       data.ctrl.ctypes.data, _mj_step_address(), float(model.opt.timestep))


