#!/usr/bin/env bash
# Print the path of a Python >= 3.12 interpreter, or explain what to install and fail.
# Order: $CYBERPILOT_PYTHON, python3.12/python3/3.13/3.14 on PATH, pyenv's versions, uv's.
set -u
want_major=3
want_minor=12

ok() {  # ok PATH: is PATH a CPython >= 3.12 that can make a venv?
    "$1" -c "import sys, venv; sys.exit(0 if sys.version_info >= ($want_major, $want_minor) else 1)" >/dev/null 2>&1
}

candidates=()
[ -n "${CYBERPILOT_PYTHON:-}" ] && candidates+=("$CYBERPILOT_PYTHON")
# 3.12 first: it is the version lerobot 0.6 and torch are most tested on.
for name in python3.12 python3 python3.13 python3.14; do
    p=$(command -v "$name" 2>/dev/null) && candidates+=("$p")
done
if command -v pyenv >/dev/null 2>&1; then
    root=$(pyenv root 2>/dev/null)
    for p in $(ls -d "$root"/versions/3.1[2-9]*/bin/python3 2>/dev/null | sort -V); do candidates+=("$p"); done
fi
if command -v uv >/dev/null 2>&1; then
    p=$(uv python find ">=3.12" 2>/dev/null) && candidates+=("$p")
fi

for p in "${candidates[@]}"; do
    if ok "$p"; then echo "$p"; exit 0; fi
done

cat >&2 <<MSG
cyberpilot needs Python >= 3.12 (lerobot 0.6 requires it) and found none.
Looked at: \$CYBERPILOT_PYTHON, python3.12/python3/3.13/3.14 on PATH, pyenv versions, uv pythons.
Install one, for example:  apt-get install python3.12 python3.12-venv   or   pyenv install 3.12
then run again (or point CYBERPILOT_PYTHON at it).
MSG
exit 1
