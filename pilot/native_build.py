"""Builds and loads the project's small C extensions on first use: pilot/rc/native's SBUS codec
and sim/native's airframe core (each module keeps its own source, flags, error and fallback).

An extension is compiled with the system C compiler (`$CC`, else cc/gcc/clang) against this
interpreter's headers (plus any the caller names), once per source, flags, headers and
interpreter: the result is cached under the package's `_build/` folder (or the user cache when
that is read-only), keyed by a hash of all of those, and written atomically so parallel
processes can race. Without a compiler or headers the caller runs its Python reference.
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

# -ffp-contract=off: no fused multiply-add, so the C rounds exactly as the Python reference
CFLAGS = ("-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math", "-std=c99")


def compiler() -> str | None:
    """`$CC` (may carry a wrapper or flags: "ccache gcc"), else the first of cc/gcc/clang on PATH."""
    cc = os.environ.get("CC")
    if cc:
        return cc
    for name in ("cc", "gcc", "clang"):
        if shutil.which(name):
            return name
    return None


def disabled_by_env() -> bool:
    """CYBERPILOT_NATIVE=0: every Python reference (sim's core, battery, turbulence, loop; pilot's
    SBUS codec) instead of the C."""
    return os.environ.get("CYBERPILOT_NATIVE", "") == "0"


def cache_dirs(source: Path) -> list[Path]:
    """Where builds of source go: beside it, else the user cache."""
    user = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "cyberpilot" / "native"
    return [source.parent / "_build", user]


def build(source: Path, module: str, cc: str, error: type[Exception], *, include_dirs: tuple[str, ...] = (),
          key_extra: str = "", dirs: list[Path] | None = None) -> Path:
    """The path of source compiled as extension `module` (built now unless a build of the same
    source, compiler, flags, headers and key_extra is cached). Raises `error` saying why not."""
    include = sysconfig.get_paths()["include"]
    if not (Path(include) / "Python.h").is_file():
        raise error(f"no Python.h in {include}: install this interpreter's development headers")
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    key = hashlib.sha256(source.read_bytes() + " ".join((cc, *CFLAGS, include, *include_dirs, key_extra,
                                                         suffix)).encode()).hexdigest()[:16]
    name = f"{module}-{key}{suffix}"
    dirs = cache_dirs(source) if dirs is None else dirs
    for d in dirs:
        if (d / name).is_file():
            return d / name
    errors = []
    for d in dirs:
        try:
            d.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{module}-", suffix=suffix, dir=d)
            os.close(fd)
        except OSError as e:
            errors.append(f"{d}: {e}")
            continue
        cmd = [*shlex.split(cc), *CFLAGS, f"-I{include}", *(f"-I{i}" for i in include_dirs), str(source), "-o",
               tmp, "-lm"]
        try:
            r = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=120)
        except (OSError, subprocess.TimeoutExpired) as e:
            os.unlink(tmp)
            raise error(f"running {cc} failed: {e}") from e
        if r.returncode != 0:
            os.unlink(tmp)
            raise error(f"{' '.join(cmd)} failed:\n{r.stderr.strip()}")
        os.replace(tmp, d / name)  # atomic: a racing process sees the old or the whole new file
        for stale in d.glob(f"{module}-*{suffix}"):
            if stale.name != name:  # builds of older sources (a loaded one stays valid on POSIX)
                stale.unlink(missing_ok=True)
        return d / name
    raise error("no writable cache directory: " + "; ".join(errors))


def load_extension(module: str, path: Path):
    """Import the built extension at path as `module` (ImportError/OSError when it cannot)."""
    loader = importlib.machinery.ExtensionFileLoader(module, str(path))
    spec = importlib.util.spec_from_file_location(module, path, loader=loader)
    mod = importlib.util.module_from_spec(spec)
    loader.exec_module(mod)
    return mod
