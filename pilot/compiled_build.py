"""Builds pilot.compiled's modules with mypyc: `python -m pilot.compiled_build [--force] [--json]`
(scripts/setup.sh runs it; `--status` says whether this process would load a build).

The build runs mypy (pinned: mypy 2.4.1's mypyc aborts while importing these modules, "fatal:
out of memory" as it reports an import-time error; 2.0.0 compiles them) and the C compiler in
a subprocess, into a temporary folder renamed to pilot/_compiled/<key>/ when complete. Builds
of earlier sources are removed: they would never load again.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pilot.errors import CyberpilotError
from pilot.compiled import BUILD_DIR, GROUP, MODULES, ROOT, build_key, extension_files, source_of, status

MYPY_VERSION = "2.0.0"


class CompileError(CyberpilotError, RuntimeError):
    """The on-board modules could not be compiled (the message says why)."""


_SETUP = """
import sys
from setuptools import setup
from mypyc.build import mypycify
files, build_lib, build_temp = sys.argv[1].split(","), sys.argv[2], sys.argv[3]
setup(name="cyberpilot_onboard", script_args=["build_ext", "--build-lib", build_lib, "--build-temp", build_temp],
      ext_modules=mypycify(["--follow-imports=silent", "--ignore-missing-imports", *files], opt_level="3",
                           group_name="%s"))
""" % GROUP


def build(force: bool = False) -> Path:
    """Compile MODULES for the current sources into BUILD_DIR/<key>/ (nothing to do if that
    build exists, unless force). Raises CompileError saying why when mypyc is missing, the
    sources do not type-check, or the C compiler fails."""
    try:
        import mypy.version
    except ImportError as e:
        raise CompileError(f"mypy is not installed (pip install mypy=={MYPY_VERSION})") from e
    if mypy.version.__version__ != MYPY_VERSION:
        raise CompileError(f"mypy {mypy.version.__version__} is installed; the build is checked with {MYPY_VERSION}")
    key = build_key()
    folder = BUILD_DIR / key
    if (folder / "manifest.json").is_file() and not force:
        return folder
    BUILD_DIR.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{key}-", dir=BUILD_DIR))
    try:
        files = [str(source_of(m).relative_to(ROOT)) for m in MODULES]
        t0 = time.monotonic()
        r = subprocess.run([sys.executable, "-c", _SETUP, ",".join(files), str(work / "lib"), str(work / "tmp")],
                           cwd=ROOT, capture_output=True, text=True, check=False,
                           env={**os.environ, "MYPY_CACHE_DIR": str(work / "mypy_cache")})
        if r.returncode != 0:
            tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-15:])
            raise CompileError(f"mypyc failed (exit {r.returncode}):\n{tail}")
        lib = work / "lib"
        for f in extension_files(lib).values():
            if not f.is_file():
                raise CompileError(f"mypyc made no {f.relative_to(lib)}")
        if key != build_key():
            raise CompileError("the sources changed during the build: run it again")
        manifest = {"key": key, "mypy": MYPY_VERSION, "python": sys.version.split()[0], "modules": list(MODULES),
                    "seconds": round(time.monotonic() - t0, 1)}
        (lib / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
        if folder.exists():
            shutil.rmtree(folder)
        os.replace(lib, folder)  # atomic: a finder sees a whole build or none
        for old in BUILD_DIR.iterdir():  # builds of earlier sources are never loaded again
            if old.is_dir() and old.name != key and not old.name.startswith("."):
                shutil.rmtree(old, ignore_errors=True)
        return folder
    finally:
        shutil.rmtree(work, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m pilot.compiled_build",
                                description="Compile the per-tick on-board cores (pilot.compiled.MODULES) with mypyc.")
    p.add_argument("--force", action="store_true", help="rebuild even if a build of these sources exists")
    p.add_argument("--status", action="store_true", help="say whether this process loads a build; build nothing")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    a = p.parse_args(argv)
    if a.status:
        out = status()
        print(json.dumps(out) if a.json else (f"compiled: in use ({out['folder']})" if out["active"]
                                              else f"compiled: not in use: {out['reason']}"))
        return 0
    t0 = time.monotonic()
    try:
        folder = build(force=a.force)
    except CompileError as e:
        print(json.dumps({"built": False, "error": str(e)}) if a.json else f"compiled: not built: {e}",
              file=sys.stdout if a.json else sys.stderr)
        return 1
    out = {"built": True, "folder": str(folder), "seconds": round(time.monotonic() - t0, 1), "modules": len(MODULES)}
    print(json.dumps(out) if a.json else f"compiled: {len(MODULES)} modules in {folder} ({out['seconds']} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
