#!/usr/bin/env bash
# Create .venv with a Python >= 3.12 and install cyberpilot with the extras named in $1
# (comma-separated, default "dev,sim,train"). Idempotent: reinstalls only when pyproject.toml or the
# extras change. Uses uv (installed into the venv from PyPI) for fast, cache-friendly installs.
set -euo pipefail
cd "$(dirname "$0")/.."
extras="${1:-dev,sim,train}"
venv=.venv
py=$(scripts/find_python.sh)

if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import sys; sys.exit(sys.version_info < (3, 12))"; then
    echo "setup: creating $venv with $py ($("$py" --version))"
    rm -rf "$venv"
    "$py" -m venv "$venv"
fi
stamp="$venv/.installed-$(echo "$extras" | tr ',' '-')"
# the install recipe is part of the stamp: a change to it (e.g. bytecode) reinstalls
want=$(cat pyproject.toml scripts/setup.sh | sha256sum | cut -d' ' -f1)
if ! [ -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    if [ ! -x "$venv/bin/uv" ]; then
        "$venv/bin/python" -m pip install --quiet --disable-pip-version-check uv
    fi
    echo "setup: installing cyberpilot[$extras] into $venv"
    # --compile-bytecode: every process (tests, demo workers, CLI calls) imports torch and lerobot;
    # from source that costs ~12 s of CPU per process, from bytecode a few (the venv is never
    # written to at run time when PYTHONDONTWRITEBYTECODE is set, as it is on these machines)
    "$venv/bin/uv" pip install --compile-bytecode --python "$venv/bin/python" -e ".[$extras]"
    # uv compiles only what it installed this time: a venv made before this recipe gets the rest here
    # (a few packages ship files that do not compile, e.g. templates: compileall's status is not ours)
    "$venv/bin/python" -m compileall -q -j 0 "$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')" >/dev/null || true
    rm -f "$venv"/.installed-*
    echo "$want" > "$stamp"
fi
# the per-tick on-board cores compiled by mypyc from the same source (pilot.compiled; mypy is in
# the dev extra): a no-op when a build of the current sources exists, and without one (no
# compiler, a type error) everything runs from source, so a failed build is a warning
if "$venv/bin/python" -c "import mypy" 2>/dev/null; then
    "$venv/bin/python" -m pilot.compiled_build || echo "setup: warning: the compiled on-board cores were not built; running from source"
fi
