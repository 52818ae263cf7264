"""Builds and loads the C twin of pilot.rc.sbus's per-frame encode and decode (sbus_codec.c)
on first use; pilot/rc/sbus.py keeps the Python reference and uses it whenever this is None.

Compiled with the system C compiler (`$CC`, else cc/gcc/clang) against this interpreter's
headers, well under a second, once per source and interpreter: the result is cached under
pilot/rc/native/_build/ (or the user cache when the package directory is read-only), keyed
by a hash of both, and written atomically so parallel processes can race. An on-board
install without a compiler or headers runs the Python reference, same bytes, and says why
in `unavailable_reason()`; CYBERPILOT_NATIVE=0 chooses the reference too.
"""

from __future__ import annotations

from pathlib import Path

from pilot import native_build
from pilot.errors import RcError

SOURCE = Path(__file__).resolve().parent / "sbus_codec.c"
MODULE = "sbus_codec"

_loaded = None
_failure: str | None = None


class CodecBuildError(RcError, RuntimeError):
    """The compiled SBUS codec could not be built or loaded (the message says why)."""


_compiler = native_build.compiler


def _cache_dirs():
    return native_build.cache_dirs(SOURCE)


def _build(cc: str) -> Path:
    return native_build.build(SOURCE, MODULE, cc, CodecBuildError, dirs=_cache_dirs())


disabled_by_env = native_build.disabled_by_env


def load(required: bool = False):
    """The compiled codec, or None when disabled or when it cannot be built (then
    unavailable_reason() says why); required=True raises CodecBuildError instead."""
    global _loaded, _failure
    if _loaded is not None:
        return _loaded
    if disabled_by_env() and not required:
        return None
    if _failure is None:
        try:
            cc = _compiler()
            if cc is None:
                raise CodecBuildError("no C compiler (set CC, or install cc/gcc/clang)")
            _loaded = native_build.load_extension(MODULE, _build(cc))
            return _loaded
        except (CodecBuildError, ImportError, OSError) as e:
            _failure = str(e)
    if required:
        raise CodecBuildError(f"the compiled SBUS codec is required but unavailable: {_failure}")
    return None


def unavailable_reason() -> str | None:
    """Why load() gave None (None: it did not, or it was not tried yet)."""
    return "CYBERPILOT_NATIVE=0" if disabled_by_env() and _loaded is None else _failure
