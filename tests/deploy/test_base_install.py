"""The on-board install as a user makes it: `cyberpilot` with no extras (numpy, pyserial, mcap,
onnxruntime and mypy_extensions only) in a fresh venv, built from a copy of the source (no
compiled build: it runs from source, pilot.compiled). The on-board commands run;
the commands of the sim and train extras say which extra to install and exit 2 (no traceback).

Needs uv (the .venv's, as scripts/setup.sh installs it, or one on PATH) and its cache or the
network for the five dependencies; skipped with the reason when either is missing.
"""

from __future__ import annotations

import importlib.metadata
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pilot.rc import sbus
from pilot.rc.frame import RcFrame

REPO = Path(__file__).resolve().parents[2]
BASE = ("numpy", "pyserial", "mcap", "onnxruntime", "mypy_extensions")
SOURCES = ("pyproject.toml", "README.md", "pilot", "sim", "train", "deploy")  # what a build needs


def find_uv() -> str | None:
    beside = Path(sys.executable).with_name("uv")
    return str(beside) if beside.exists() else shutil.which("uv")


pytestmark = [pytest.mark.install, pytest.mark.skipif(find_uv() is None, reason="uv is not installed "
                                                      "(scripts/setup.sh puts it in .venv)")]


def uv(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([find_uv(), *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def base_install(tmp_path_factory) -> Path:
    """bin/ of a venv holding the base install; module-scoped: built once (a few seconds)."""
    tmp = tmp_path_factory.mktemp("base-install")
    src = tmp / "src"
    src.mkdir()
    for name in SOURCES:  # a clean copy: no .venv, no build/ or egg-info left in the worktree
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "_build", "_compiled"))
        else:
            shutil.copy2(REPO / name, src / name)
    venv = tmp / "venv"
    out = uv("venv", "--quiet", "--python", sys.executable, str(venv))
    assert out.returncode == 0, out.stderr
    py = str(venv / "bin" / "python")
    # the versions this environment has (so the cache serves them offline), for the five only
    versions: dict[str, str] = {}
    for d in importlib.metadata.distributions():  # the first on sys.path wins, as for imports
        name = (d.metadata["Name"] or "").lower()
        if name and name != "cyberpilot":
            versions.setdefault(name, d.version)
    pins = tmp / "constraints.txt"
    pins.write_text("".join(f"{n}=={v}\n" for n, v in sorted(versions.items())))
    deps = ["pip", "install", "--quiet", "--python", py, "-c", str(pins), *BASE]
    out = uv(*deps[:2], "--offline", *deps[2:])
    if out.returncode != 0:
        out = uv(*deps)
    if out.returncode != 0:
        pytest.skip(f"cannot install the base set {BASE} (no network and not in uv's cache): {out.stderr[-500:]}")
    out = uv("pip", "install", "--quiet", "--offline", "--no-deps", "--python", py, str(src))
    if out.returncode != 0 and "offline" in out.stderr.lower():  # the build backend not cached: fetch it
        out = uv("pip", "install", "--quiet", "--no-deps", "--python", py, str(src))
    assert out.returncode == 0, f"`pip install .` of cyberpilot failed: {out.stderr[-2000:]}"
    return venv / "bin"


def run(bin_dir: Path, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    # no PYTHONPATH (the tests' points at the worktree): only what the venv installed counts
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run([str(bin_dir / "cyberpilot"), *args], capture_output=True, text=True, timeout=60,
                          cwd=cwd, env={**env, "COLUMNS": "200", "MUJOCO_GL": "egl"})


def test_the_base_install_holds_only_the_on_board_set(base_install, tmp_path):
    code = "import importlib.util as u; print([m for m in ('torch', 'mujoco', 'gymnasium', 'lerobot', 'onnx') if u.find_spec(m)])"
    out = subprocess.run([str(base_install / "python"), "-c", code], capture_output=True, text=True, cwd=tmp_path,
                         env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"})
    assert out.returncode == 0 and out.stdout.strip() == "[]", out.stdout + out.stderr


def test_on_board_commands_run(base_install, tmp_path, models):
    out = run(base_install, "--help", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "needs pip install 'cyberpilot[sim]'" in out.stdout and "midlevel" in out.stdout
    for command in ("midlevel", "fly", "relay-demo"):
        out = run(base_install, command, "--help", cwd=tmp_path)
        assert out.returncode == 0 and "usage: cyberpilot " + command in out.stdout, out.stderr
    dump = tmp_path / "rx.bin"
    dump.write_bytes(sbus.encode_frame(RcFrame.centered(throttle_index=2)) * 3)
    out = run(base_install, "sbus", "decode", str(dump), cwd=tmp_path)
    assert out.returncode == 0 and "summary: frames 3, dropped 0" in out.stdout, out.stderr
    out = run(base_install, "policy", "check", str(models["pilot"]), "--ticks", "20", "--deadline-ms", "250",
              cwd=tmp_path)
    assert out.returncode == 0 and "result: ok" in out.stdout, out.stderr


@pytest.mark.parametrize("argv, extras", [
    (["sim"], "the sim extra"), (["sim", "--mission", "circle", "--lockstep"], "the sim extra"),
    (["record", "--out", "x"], "the sim extra"), (["train", "--dataset", "d", "--out", "o"], "the train extra"),
    (["convert", "a.mcap", "--to", "d"], "the train extra"), (["policy-synth", "pilot", "p.onnx"], "the train extra"),
    (["demo"], "the train and sim extras"), (["eval", "--help"], "the train and sim extras"),
])
def test_commands_of_a_missing_extra_say_which_to_install(base_install, tmp_path, argv, extras):
    out = run(base_install, *argv, cwd=tmp_path)
    assert out.returncode == 2, out.stdout + out.stderr
    assert "Traceback" not in out.stderr
    assert f"cyberpilot {argv[0]}: needs {extras} (not installed): pip install 'cyberpilot[" in out.stderr
