"""Peer simulators measured on this machine in the same run as ours, never quoted.

Each peer lives in its own venv under .venv-peers/ (scripts/setup_peers.sh installs them from
PyPI) and is run as a subprocess of that venv's python: a small script in bench/peer_scripts/ flies
the peer's hover env (or batched env) with one fixed action and prints one JSON object. A peer
whose venv is missing gives a row that says so, with no value; gym-pybullet-drones is not on PyPI,
so its row always says that.

"Real time" for a peer is its own control step: real-time factor = num_envs * steps *
control_dt_s / wall_s (summed over the envs of a batch), resets that episode ends force counted in
the wall time, as bench_sim counts them for our Hover-v0 env.

The JSON a peer script prints (one object on the last line of stdout):
    peer, version, env: str       what ran
    num_envs: int                 envs stepped together (1 for a plain env)
    steps: int                    env steps per timed run (batched steps for a batch)
    control_dt_s: float           simulated seconds one env step advances (the agent's step)
    physics_dt_s: float           the physics integrator's step, s
    inner_loop_dt_s: float        the peer's own low-level controller's period, s
    wall_s: list[float]           wall seconds of each timed run (the median is used)
    cpu_s: list[float]            the process's CPU seconds in each timed run (cpu/wall < 1: the
                                  shared machine starved it)
    resets: list[int]             env resets inside each timed run
    action: list[float]           the fixed action, in the env's action space
"""

from __future__ import annotations

import json
import math
import statistics
import subprocess
from dataclasses import dataclass
from pathlib import Path

from bench.common import Row

ROOT = Path(__file__).resolve().parent.parent
PEERS_ROOT = ROOT / ".venv-peers"  # scripts/setup_peers.sh's root; one venv per peer below it
SCRIPTS_DIR = Path(__file__).resolve().parent / "peer_scripts"
SETUP_HINT = "run scripts/setup_peers.sh"
INSTALLED_STAMP = ".installed"  # setup_peers.sh writes it after a successful install
RUN_TIMEOUT_S = 600.0


class PeerError(RuntimeError):
    """A peer's script failed or printed something that is not its JSON report."""


@dataclass(frozen=True)
class PeerSpec:
    """One peer measurement: which venv, which script with which arguments, and what it is
    comparable with (said in the row's notes)."""

    metric: str  # the row's name
    venv: str  # folder under PEERS_ROOT; "" when the peer cannot be installed from PyPI
    script: str  # file in SCRIPTS_DIR
    args: tuple[str, ...]  # the script's arguments, step counts included (scaled by `scale`)
    comparable: str  # what the peer simulates and how that compares with ours
    missing: str = ""  # why the peer is absent when it is not installable at all


@dataclass(frozen=True)
class PeerRun:
    """One peer script's JSON report."""

    peer: str
    version: str
    env: str
    num_envs: int
    steps: int
    control_dt_s: float
    physics_dt_s: float
    inner_loop_dt_s: float
    wall_s: tuple[float, ...]
    cpu_s: tuple[float, ...]
    resets: tuple[int, ...]
    action: tuple[float, ...]

    @property
    def rtfs(self) -> list[float]:
        """Real-time factor of each timed run, summed over the envs of a batch."""
        return [self.num_envs * self.steps * self.control_dt_s / w for w in self.wall_s]

    @property
    def rtf(self) -> float:
        return statistics.median(self.rtfs)

    @property
    def cpu_share(self) -> float:
        """Process CPU seconds per wall second over all timed runs (about 1 on an idle core)."""
        return sum(self.cpu_s) / sum(self.wall_s)


def parse_peer_json(text: str) -> PeerRun:
    """The PeerRun in a peer script's stdout (its last non-empty line); PeerError when it is not
    there or a field is missing or out of range."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines:
        raise PeerError("the peer script printed nothing on stdout")
    try:
        doc = json.loads(lines[-1])
    except json.JSONDecodeError as e:
        raise PeerError(f"the peer script's last line is not JSON ({e}): {lines[-1][:200]!r}") from None
    if not isinstance(doc, dict):
        raise PeerError(f"the peer script's JSON is a {type(doc).__name__}, not an object")
    try:
        run = PeerRun(
            peer=str(doc["peer"]), version=str(doc["version"]), env=str(doc["env"]),
            num_envs=int(doc["num_envs"]), steps=int(doc["steps"]),
            control_dt_s=float(doc["control_dt_s"]), physics_dt_s=float(doc["physics_dt_s"]),
            inner_loop_dt_s=float(doc["inner_loop_dt_s"]),
            wall_s=tuple(float(w) for w in doc["wall_s"]), cpu_s=tuple(float(c) for c in doc["cpu_s"]),
            resets=tuple(int(r) for r in doc["resets"]), action=tuple(float(a) for a in doc["action"]),
        )
    except KeyError as e:
        raise PeerError(f"the peer script's JSON has no {e.args[0]!r} field") from None
    except (TypeError, ValueError) as e:
        raise PeerError(f"the peer script's JSON has a field of the wrong type: {e}") from None
    if run.num_envs < 1 or run.steps < 1 or not run.wall_s or not len(run.wall_s) == len(run.cpu_s) == len(run.resets):
        raise PeerError(f"the peer script's JSON is inconsistent: num_envs={run.num_envs}, steps={run.steps}, "
                        f"{len(run.wall_s)} wall times, {len(run.cpu_s)} CPU times, {len(run.resets)} reset counts")
    for name in ("control_dt_s", "physics_dt_s", "inner_loop_dt_s"):
        if not (math.isfinite(getattr(run, name)) and getattr(run, name) > 0):
            raise PeerError(f"the peer script's {name} is {getattr(run, name)}, not a positive time")
    if not all(math.isfinite(w) and w > 0 for w in run.wall_s):
        raise PeerError(f"the peer script's wall times are not all positive: {run.wall_s}")
    return run


def peer_python(venv: Path) -> Path | None:
    """The venv's python when setup_peers.sh finished installing into it, else None."""
    py = venv / "bin" / "python"
    return py if py.exists() and (venv / INSTALLED_STAMP).exists() else None


def run_peer(python: Path, script: Path, args: tuple[str, ...], timeout_s: float = RUN_TIMEOUT_S) -> PeerRun:
    """Run one peer script with its venv's python and parse its report."""
    try:
        p = subprocess.run([str(python), str(script), *args], check=False, capture_output=True, text=True,
                           timeout=timeout_s, cwd=ROOT)
    except subprocess.TimeoutExpired:
        raise PeerError(f"{script.name} {' '.join(args)} ran past {timeout_s:.0f} s") from None
    if p.returncode:
        tail = (p.stderr.strip().splitlines() or ["(no stderr)"])[-1]
        raise PeerError(f"{script.name} {' '.join(args)} exited {p.returncode}: {tail}")
    return parse_peer_json(p.stdout)


def _shown(path: Path) -> str:
    """path relative to the repository when it is inside it (results files carry no machine paths)."""
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def _scaled(args: tuple[str, ...], scale: float) -> tuple[str, ...]:
    """The args with the value after --steps scaled (at least 10 steps)."""
    out = list(args)
    for i, a in enumerate(out[:-1]):
        if a == "--steps":
            out[i + 1] = str(max(10, round(int(out[i + 1]) * scale)))
    return tuple(out)


_PYFLYT_COMPARABLE = (
    "pybullet rigid body and floor contact, PyFlyt's own angle, rate and height PIDs (its flight mode 3, "
    "level at 0.8 m), motor lag; no sensors, SBUS, battery or turbulence; a reset rebuilds its pybullet world. Comparable with our Hover-v0 env (MuJoCo 500 Hz, FC "
    "500 Hz, SBUS 7 ms, battery, turbulence, T265+IMU+baro, agent step 1/50 s)"
)
_ROTORPY_COMPARABLE = (
    "torch on the CPU, one thread; one RK4 step per env step, rotor speed dynamics, aero drag, its body-rate "
    "controller; no sensors, no contacts; the action holds m*g with zero rates. Batched: compare with our "
    "vectorized env (the baseline here is our single Hover-v0 env)"
)

PEERS: tuple[PeerSpec, ...] = (
    PeerSpec("peer: gym-pybullet-drones HoverAviary real-time factor", "", "", (), "",
             missing="not installed: gym-pybullet-drones is not on PyPI, so scripts/setup_peers.sh does not "
                     "install it (no code is fetched from elsewhere); no figure is quoted"),
    PeerSpec("peer: PyFlyt QuadX-Hover-v4 real-time factor", "pyflyt", "pyflyt_hover.py",
             ("--steps", "2000", "--repeats", "3"), _PYFLYT_COMPARABLE),
    PeerSpec("peer: RotorPy QuadrotorEnv, 1 env, real-time factor", "rotorpy", "rotorpy_batched.py",
             ("--num-envs", "1", "--steps", "500", "--repeats", "3"), _ROTORPY_COMPARABLE),
    PeerSpec("peer: RotorPy QuadrotorEnv, 64 batched envs, summed real-time factor", "rotorpy",
             "rotorpy_batched.py", ("--num-envs", "64", "--steps", "200", "--repeats", "3"), _ROTORPY_COMPARABLE),
    PeerSpec("peer: RotorPy QuadrotorEnv, 512 batched envs, summed real-time factor", "rotorpy",
             "rotorpy_batched.py", ("--num-envs", "512", "--steps", "100", "--repeats", "3"), _ROTORPY_COMPARABLE),
)


@dataclass(frozen=True)
class PeerReport:
    rows: list[Row]
    failures: list[str]  # one line per peer that is installed but whose measurement failed


def peer_row(spec: PeerSpec, run: PeerRun, bare_rtf: float, lockstep_rtf: float, env_rtf: float) -> Row:
    """A measured peer's row: its real-time factor against our Hover-v0 env, with what ours is
    against it for each of our three figures in the notes (all measured in this run)."""
    rtf = run.rtf
    ours = f"ours / peer: bare mj_step {bare_rtf / rtf:.2f}x, lockstep sim {lockstep_rtf / rtf:.2f}x, " \
           f"Hover-v0 env {env_rtf / rtf:.2f}x"
    runs = ", ".join(f"{r:.3g}" for r in run.rtfs)
    notes = (f"{run.peer} {run.version}, {run.env}; real time = {run.num_envs} env(s) x {run.steps} steps x "
             f"{run.control_dt_s:.4g} s / wall; median of {len(run.wall_s)} runs ({runs}), resets {list(run.resets)}, "
             f"CPU/wall {run.cpu_share:.2f}; fixed action {[round(a, 4) for a in run.action]}; "
             f"physics step {run.physics_dt_s * 1e3:.3g} ms, its controller every {run.inner_loop_dt_s * 1e3:.3g} ms. "
             f"{spec.comparable}. {ours}")
    return Row(spec.metric, rtf, "x real time", baseline=env_rtf, baseline_name="our Hover-v0 env (measured)",
               notes=notes)


def peer_rows(bare_rtf: float, lockstep_rtf: float, env_rtf: float, *, scale: float = 1.0,
              root: Path = PEERS_ROOT, peers: tuple[PeerSpec, ...] = PEERS) -> PeerReport:
    """Measure every peer now, one subprocess each, and compare with our figures of this run:
    bare mj_step, the lockstep sim and the Hover-v0 env, all in x real time. `scale` scales the
    peers' step counts (bench_sim --quick)."""
    rows, failures = [], []
    for spec in peers:
        python = peer_python(root / spec.venv) if spec.venv else None
        if python is None:
            why = spec.missing or f"not installed: {SETUP_HINT} ({_shown(root / spec.venv)} has no finished " \
                                  f"install); no figure is quoted"
            rows.append(Row(spec.metric, None, "x real time", notes=why))
            continue
        try:
            run = run_peer(python, SCRIPTS_DIR / spec.script, _scaled(spec.args, scale))
        except PeerError as e:
            rows.append(Row(spec.metric, None, "x real time", notes=f"FAILED: {e}"))
            failures.append(f"{spec.metric}: {e}")
            continue
        rows.append(peer_row(spec, run, bare_rtf, lockstep_rtf, env_rtf))
    return PeerReport(rows, failures)


def any_installed(root: Path = PEERS_ROOT, peers: tuple[PeerSpec, ...] = PEERS) -> bool:
    """Whether setup_peers.sh has installed at least one peer (bench_sim's --peers default)."""
    return any(spec.venv and peer_python(root / spec.venv) for spec in peers)
