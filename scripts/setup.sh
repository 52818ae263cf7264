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
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
    exit 0
fi
if [ ! -x "$venv/bin/uv" ]; then
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check uv
fi
echo "setup: installing cyberpilot[$extras] into $venv"
"$venv/bin/uv" pip install --python "$venv/bin/python" -e ".[$extras]"
rm -f "$venv"/.installed-*
echo "$want" > "$stamp"
