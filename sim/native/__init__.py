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
import warnings
from functools import cache
from pathlib import Path

from pilot import native_build
from sim.errors import SimError

SOURCE = Path(__file__).resolve().parent / "airframe_core.c"
MODULE = "airframe_core"

_loaded = None
_failure: str | None = None


class NativeBuildError(SimError, RuntimeError):
    """The native core could not be built or loaded (the message says why)."""


_compiler = native_build.compiler
# CYBERPILOT_NATIVE=0: every Python reference (core, battery, turbulence, loop; and pilot/rc/native's SBUS codec)
disabled_by_env = native_build.disabled_by_env


def _cache_dirs() -> list[Path]:
    return native_build.cache_dirs(SOURCE)


def _mujoco_include() -> str:
    import mujoco

    inc = Path(mujoco.__file__).parent / "include"
    if not (inc / "mujoco" / "mjmodel.h").is_file():
        raise NativeBuildError(f"the mujoco package has no headers in {inc}")
    return str(inc)


def _build(cc: str) -> Path:
    import mujoco

    return native_build.build(SOURCE, MODULE, cc, NativeBuildError, include_dirs=(_mujoco_include(),),
                              key_extra=mujoco.__version__, dirs=_cache_dirs())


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
            _loaded = native_build.load_extension(MODULE, _build(cc))
            return _loaded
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


