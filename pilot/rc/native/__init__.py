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

import hashlib
import importlib.machinery
import importlib.util
import os
import shlex
import shutil
import subprocess
import sysconfig
import tempfile
from pathlib import Path

from pilot.errors import RcError

SOURCE = Path(__file__).resolve().parent / "sbus_codec.c"
MODULE = "sbus_codec"
# -ffp-contract=off: no fused multiply-add, so the C rounds exactly as the Python reference
CFLAGS = ("-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math", "-std=c99")

_loaded = None
_failure: str | None = None


class CodecBuildError(RcError, RuntimeError):
    """The compiled SBUS codec could not be built or loaded (the message says why)."""


def _compiler() -> str | None:
    cc = os.environ.get("CC")
    if cc:
        return cc
    for name in ("cc", "gcc", "clang"):
        if shutil.which(name):
            return name
    return None


def _cache_dirs() -> list[Path]:
    user = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "cyberpilot" / "native"
    return [SOURCE.parent / "_build", user]


def _build(cc: str) -> Path:
    include = sysconfig.get_paths()["include"]
    if not (Path(include) / "Python.h").is_file():
        raise CodecBuildError(f"no Python.h in {include}: install this interpreter's development headers")
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    key = hashlib.sha256(SOURCE.read_bytes() + " ".join((cc, *CFLAGS, include, suffix)).encode()).hexdigest()[:16]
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
        cmd = [*shlex.split(cc), *CFLAGS, f"-I{include}", str(SOURCE), "-o", tmp, "-lm"]
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        except (OSError, subprocess.TimeoutExpired) as e:
            os.unlink(tmp)
            raise CodecBuildError(f"running {cc} failed: {e}") from e
        if r.returncode != 0:
            os.unlink(tmp)
            raise CodecBuildError(f"{' '.join(cmd)} failed:\n{r.stderr.strip()}")
        os.replace(tmp, d / name)  # atomic: a racing process sees the old or the whole new file
        for stale in d.glob(f"{MODULE}-*{suffix}"):
            if stale.name != name:  # builds of older sources (a loaded one stays valid on POSIX)
                stale.unlink(missing_ok=True)
        return d / name
    raise CodecBuildError("no writable cache directory: " + "; ".join(errors))


def disabled_by_env() -> bool:
    """CYBERPILOT_NATIVE=0: the Python reference codec (as sim/native's switch)."""
    return os.environ.get("CYBERPILOT_NATIVE", "") == "0"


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
            path = _build(cc)
            loader = importlib.machinery.ExtensionFileLoader(MODULE, str(path))
            spec = importlib.util.spec_from_file_location(MODULE, path, loader=loader)
            module = importlib.util.module_from_spec(spec)
            loader.exec_module(module)
            _loaded = module
            return module
        except (CodecBuildError, ImportError, OSError) as e:
            _failure = str(e)
    if required:
        raise CodecBuildError(f"the compiled SBUS codec is required but unavailable: {_failure}")
    return None


def unavailable_reason() -> str | None:
    """Why load() gave None (None: it did not, or it was not tried yet)."""
    return "CYBERPILOT_NATIVE=0" if disabled_by_env() and _loaded is None else _failure
