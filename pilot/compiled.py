"""The on-board pure cores compiled by mypyc from their own source, and the import hook that
loads them.

The modules in MODULES (the mid-level core, the RC codecs and parsers, the shared records and
the high-level tasks: the code that runs on every tick) are type-checked Python; mypyc
compiles the same files to C extensions, which run the same code without the interpreter's
per-bytecode cost (measured in bench/bench_sim.py: the whole stack with and without them).
Nothing is written twice: the .py files are the only source, and the same flight comes out
bit for bit either way (tests/test_compiled.py).

`python -m pilot.compiled_build` (pilot.compiled_build, run by scripts/setup.sh) compiles them
into `pilot/_compiled/<key>/`, key = a hash of the sources and the interpreter, atomically. At
import, `install()` (called by pilot/__init__.py) puts a finder first on sys.meta_path that
loads those extensions, only if a build of exactly the current sources exists: an edited
module is never shadowed by a stale build, it runs from source until the next build. Without
a build (an on-board install without mypy or a C compiler) everything runs from source.
CYBERPILOT_COMPILED=0, or CYBERPILOT_NATIVE=0 (every Python reference), chooses the source.

This module is imported by every process (pilot/__init__): the finder only, nothing of the build.
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import os
import sys
from pathlib import Path

from pilot import native_build

ROOT = Path(__file__).resolve().parent.parent  # the folder that holds the pilot package
BUILD_DIR = Path(__file__).resolve().parent / "_compiled"
GROUP = "cyberpilot_onboard"  # mypyc's shared library: GROUP + "__mypyc"

# the modules compiled, by import name: the ones every tick runs through (bench_sim's task costs)
MODULES = (
    "pilot.frozen",
    "pilot.rc.frame",
    "pilot.rc.channels",
    "pilot.rc.gap_framing",
    "pilot.rc.line_timing",
    "pilot.rc.sbus",
    "pilot.rc.crsf",
    "pilot.midlevel.switch",
    "pilot.midlevel.command_link",
    "pilot.midlevel.relay",
    "pilot.highlevel.shared",
    "pilot.highlevel.frames",
    "pilot.highlevel.pose",
    "pilot.highlevel.inertial",
    "pilot.highlevel.communication",
    "pilot.highlevel.control.pid",
    "pilot.highlevel.control.cascade",
    "pilot.highlevel.control.task",
    "pilot.highlevel.planner.task",
    "pilot.highlevel.planner.missions",
)


def source_of(module: str) -> Path:
    return ROOT.joinpath(*module.split(".")).with_suffix(".py")


def build_key() -> str:
    """A hash of every compiled module's source, its name, and this interpreter's extension ABI."""
    h = hashlib.sha256(importlib.machinery.EXTENSION_SUFFIXES[0].encode())
    for m in MODULES:
        h.update(m.encode() + b"\0" + source_of(m).read_bytes() + b"\0")
    return h.hexdigest()[:16]


def extension_files(folder: Path) -> dict[str, Path]:
    """Where a build in folder keeps each of MODULES, and mypyc's shared library, by import name."""
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    files = {m: folder.joinpath(*m.split(".")).with_name(m.rsplit(".", 1)[-1] + suffix) for m in MODULES}
    files[GROUP + "__mypyc"] = folder / (GROUP + "__mypyc" + suffix)
    return files


def disabled_by_env() -> bool:
    """CYBERPILOT_COMPILED=0, or CYBERPILOT_NATIVE=0 (pilot.native_build's: every Python reference)."""
    return os.environ.get("CYBERPILOT_COMPILED", "") == "0" or native_build.disabled_by_env()


def current_build() -> Path | None:
    """The folder of a complete build of the current sources, or None."""
    folder = BUILD_DIR / build_key()
    return folder if (folder / "manifest.json").is_file() else None


class _CompiledFinder(importlib.abc.MetaPathFinder):
    """Finds MODULES (and mypyc's shared library) in one build folder."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.files = extension_files(folder)

    def find_spec(self, fullname, path=None, target=None):
        file = self.files.get(fullname)
        if file is None:
            return None
        loader = importlib.machinery.ExtensionFileLoader(fullname, str(file))
        return importlib.util.spec_from_file_location(fullname, file, loader=loader)


_installed: _CompiledFinder | None = None


def install() -> bool:
    """Load MODULES from the current build from now on, if there is one and it is not disabled
    (True if so). Modules imported before this stay as they are (pilot/__init__ calls it first)."""
    global _installed
    if _installed is not None:
        return True
    if disabled_by_env():
        return False
    try:
        folder = current_build()
    except OSError:  # a source not readable: run from source
        return False
    if folder is None:
        return False
    _installed = _CompiledFinder(folder)
    sys.meta_path.insert(0, _installed)
    return True


def active() -> bool:
    return _installed is not None


def status() -> dict:
    """Whether the compiled modules are in use, and why not."""
    if _installed is not None:
        return {"active": True, "folder": str(_installed.folder), "modules": list(MODULES)}
    if disabled_by_env():
        reason = "disabled (CYBERPILOT_COMPILED=0 or CYBERPILOT_NATIVE=0)"
    elif current_build() is None:
        reason = f"no build of the current sources in {BUILD_DIR} (python -m pilot.compiled_build)"
    else:
        reason = "built after this process started: a new process uses it"
    return {"active": False, "reason": reason, "modules": list(MODULES)}


def is_compiled(module_file: str) -> bool:
    """Is the module whose __file__ this is running compiled (a C extension), not from source?"""
    return module_file.endswith(tuple(importlib.machinery.EXTENSION_SUFFIXES))
