#!/usr/bin/env bash
# Install the peer simulators that bench/peers.py measures beside ours, each from PyPI into its own
# venv under .venv-peers/ (git-ignored), so their pins never touch .venv or each other:
#   .venv-peers/pyflyt   PyFlyt (QuadX-Hover-v4; pulls pybullet, which may build from its sdist:
#                        minutes on a small machine, then the uv cache keeps the built wheel)
#   .venv-peers/rotorpy  RotorPy with its batched extra (torch) and stable-baselines3, which its
#                        batched QuadrotorEnv subclasses (VecEnv)
# gym-pybullet-drones is not on PyPI, so it is not installed (never fetched from elsewhere): its bench
# row says so. Idempotent: a peer is reinstalled only when its requirement line below changes.
# Usage: scripts/setup_peers.sh [PEER...]   (default: all). Exit status 0 when every asked peer is
# installed, 1 when any failed (the others are still installed), 2 on a usage error.
set -euo pipefail
cd "$(dirname "$0")/.."
root=.venv-peers

# peer -> its requirements (space-separated). torch is pinned to the version .venv has, so uv links
# it from its cache instead of downloading about 3 GB again.
declare -A spec=(
    [pyflyt]="PyFlyt==0.29.0"
    [rotorpy]="rotorpy[batched]==3.0.0 stable-baselines3>=2.3 torch==2.11.0"
)
all=(pyflyt rotorpy)

want_peers=("$@")
[ ${#want_peers[@]} -eq 0 ] && want_peers=("${all[@]}")
for peer in "${want_peers[@]}"; do
    if [ -z "${spec[$peer]:-}" ]; then
        echo "setup_peers: unknown peer '$peer' (known: ${all[*]})" >&2
        exit 2
    fi
done

py=$(scripts/find_python.sh)
# uv: on PATH, else the project venv's (scripts/setup.sh puts it there), else a tools venv of our own.
if command -v uv >/dev/null 2>&1; then
    uv=$(command -v uv)
elif [ -x .venv/bin/uv ]; then
    uv=.venv/bin/uv
else
    if [ ! -x "$root/tools/bin/uv" ]; then
        echo "setup_peers: installing uv into $root/tools"
        mkdir -p "$root"
        "$py" -m venv "$root/tools"
        "$root/tools/bin/python" -m pip install --quiet --disable-pip-version-check uv
    fi
    uv=$root/tools/bin/uv
fi

failed=()
for peer in "${want_peers[@]}"; do
    venv=$root/$peer
    req=${spec[$peer]}
    read -r -a reqs <<< "$req"
    stamp=$venv/.installed
    if [ -x "$venv/bin/python" ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$req" ]; then
        echo "setup_peers: $peer already installed ($req in $venv)"
        continue
    fi
    echo "setup_peers: installing $req into $venv (a source build can take minutes)"
    if [ ! -x "$venv/bin/python" ]; then
        mkdir -p "$root"
        "$py" -m venv "$venv"
    fi
    rm -f "$stamp"
    if "$uv" pip install --python "$venv/bin/python" "${reqs[@]}"; then
        echo "$req" > "$stamp"
        echo "setup_peers: $peer installed ($req)"
    else
        echo "setup_peers: installing $req into $venv failed (see uv's message above)" >&2
        failed+=("$peer")
    fi
done
echo "setup_peers: gym-pybullet-drones is not on PyPI: not installed (its bench row says so)"
if [ ${#failed[@]} -gt 0 ]; then
    echo "setup_peers: failed: ${failed[*]}" >&2
    exit 1
fi
