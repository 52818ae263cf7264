"""Checkpoints chosen by flying: a training run's candidate checkpoints (the best validation
loss, the last epoch, every kept epoch: train.trainer's `keep_every`) each fly the mission
suite's missions (train.suite.fly_suite: all candidates, missions and seeds in one map) on
held-out seeds (not the evaluation's), and the pick is the one that flies best over them.

    choice = select_checkpoint("runs/mlp", SelectConfig(episodes=6))
    choice["picked"]        # the folder; runs/mlp/selection.json and selection.md say why

Rule, in order: the highest closed-loop success rate (over every mission and seed); then the
lowest 3-D RMSE (cm) over the episodes that had one; then the lowest validation loss. The validation loss alone is not
the rule because a policy's loss on held-out demonstrations says little about the compounding
error of flying it (the issue's point); it only breaks ties.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

from train.trainer import CONFIG_FILE, read_checkpoint_config

SELECTION_FILE = "selection.json"


@dataclass(frozen=True)
class SelectConfig:
    # the suite missions flown (sim.suite.SUITE names; empty: all) and the episodes per mission
    # and candidate (seeds seed .. seed + episodes - 1)
    missions: tuple[str, ...] = ()
    episodes: int = 2
    # held out: the evaluation's seeds start at 0 (train.evaluate.EvalConfig) or 10000
    # (train.improve), demonstrations at 0 and 1000, supervised flights at 20000
    seed: int = 50_000
    # the sim's realism profile (sim.realism)
    profile: str = "paper"
    # s of sim time per episode (None: each mission's own, sim.suite)
    duration_s: float | None = None
    workers: int | None = 1

    def __post_init__(self) -> None:
        from sim.suite import suite_missions

        object.__setattr__(self, "missions", tuple(self.missions))
        suite_missions(self.missions)
        if not (isinstance(self.episodes, int) and self.episodes >= 1):
            raise ValueError(f"SelectConfig.episodes must be an integer >= 1, got {self.episodes!r}")


def candidates(run: str | Path) -> list[Path]:
    """The run's checkpoint folders, one per epoch: the best (run/), last/, then the kept
    epochs/epoch_NNN/ of other epochs."""
    run = Path(run)
    found = [run] if (run / CONFIG_FILE).is_file() else []
    if (run / "last" / CONFIG_FILE).is_file():
        found.append(run / "last")
    found += sorted(p for p in (run / "epochs").glob("epoch_*") if (p / CONFIG_FILE).is_file())
    out, epochs = [], set()
    for p in found:
        e = read_checkpoint_config(p).get("epoch")
        if e not in epochs:
            epochs.add(e)
            out.append(p)
    return out


def _name(folder: Path, run: Path) -> str:
    return "best" if folder == run else str(folder.relative_to(run))


def _rank_key(c: dict) -> tuple:
    rmse = c["rmse_3d_cm"] if math.isfinite(c["rmse_3d_cm"]) else math.inf
    val = c["val_loss"] if c["val_loss"] is not None and math.isfinite(c["val_loss"]) else math.inf
    return (-c["success_rate"], rmse, val)


def pick(scored: list[dict]) -> tuple[dict, str]:
    """(the best candidate by the module's rule, why in words)."""
    if not scored:
        raise ValueError("no candidates to pick from")
    ranked = sorted(scored, key=_rank_key)
    best = ranked[0]
    why = f"highest success {best['success_rate']:.2f}"
    if len(ranked) > 1:
        second = ranked[1]
        if second["success_rate"] == best["success_rate"]:
            why += f", then lowest RMSE {best['rmse_3d_cm']:.2f} cm (next {second['rmse_3d_cm']:.2f} cm)"
            if _rank_key(second)[1] == _rank_key(best)[1]:
                why += f", then lowest validation loss {best['val_loss']:.4g}"
        else:
            why += f" (next {second['success_rate']:.2f})"
    lowest = min(scored, key=lambda c: c["val_loss"] if c["val_loss"] is not None else math.inf)
    if lowest is not best:
        why += f"; the lowest validation loss was {lowest['name']} ({lowest['val_loss']:.4g}), which flew " \
               f"{lowest['success_rate']:.2f} success, {lowest['rmse_3d_cm']:.2f} cm"
    return best, why


def select_checkpoint(run: str | Path, cfg: SelectConfig | None = None, progress=None) -> dict:
    """Fly every candidate of a run on cfg's suite missions and held-out seeds (exported to
    run/selection/<candidate>.onnx, with the contract's trim and under its guard, as
    train.improve evaluates), pick by the rule, write run/selection.json and selection.md.
    Returns the selection dict. progress: train.suite.fly_suite's."""
    from train.evaluate import make_policy_factory, summarize
    from train.export import export_onnx
    from train.suite import SuiteConfig, fly_suite

    cfg = cfg or SelectConfig()
    run = Path(run)
    found = candidates(run)
    if not found:
        raise FileNotFoundError(f"{run}: no checkpoints (config.json + model.safetensors) to select from")
    names = [_name(f, run) for f in found]
    # each candidate flies as its exported ONNX with the contract's trim, under its guard: what
    # the evaluation flies and the drone would (and onnxruntime is ~3x cheaper per flight here
    # than the torch controller)
    rows = {n: make_policy_factory(export_onnx(f, run / "selection" / f"{n.replace('/', '_')}.onnx"), trim=True,
                                   guarded=True)[0] for n, f in zip(names, found)}
    rep = fly_suite(rows, SuiteConfig(missions=cfg.missions, episodes=cfg.episodes, seed=cfg.seed,
                                      profile=cfg.profile, duration_s=cfg.duration_s, plot_episodes=0,
                                      workers=cfg.workers), progress)
    scored = []
    for name, folder in zip(names, found):
        meta = read_checkpoint_config(folder)
        row = summarize([e for by_row in rep.episodes.values() for e in by_row[name]])
        per_mission = {m: by_row[name] for m, by_row in rep.episodes.items()}
        log = meta.get("epochs_log") or []
        epoch = int(meta.get("epoch", -1))
        val = next((r["val_loss"] for r in log if r["epoch"] == epoch), meta.get("best_val_loss"))
        scored.append({"name": name, "path": str(folder), "onnx": rows[name].path,
                       "epoch": epoch, "val_loss": val, "success_rate": row["success_rate"],
                       "rmse_3d_cm": row["rmse_3d_cm"], "max_error_3d_cm": row["max_error_3d_cm"],
                       "crash_rate": row["crash_rate"],
                       "success_by_mission": {m: sum(e.success for e in eps) / len(eps)
                                              for m, eps in per_mission.items()}})  # fmt: skip
    best, why = pick(scored)
    sel = {"config": asdict(cfg), "rule": "highest success, then lowest RMSE 3-D, then lowest validation loss "
                                          "(train.select)", "candidates": scored, "picked": best["path"],
           "picked_name": best["name"], "why": why}
    (run / SELECTION_FILE).write_text(json.dumps(sel, indent=1))
    (run / "selection.md").write_text(markdown(sel))
    return sel


def markdown(sel: dict) -> str:
    c = sel["config"]
    missions = ", ".join(c["missions"]) or "every suite mission"
    lines = [f"# Checkpoint selection by flying: {missions}, {c['episodes']} held-out seeds each from {c['seed']}", "",
             "| candidate | epoch | val loss | success | RMSE 3-D cm | max 3-D cm |", "|---|---:|---:|---:|---:|---:|"]
    for k in sel["candidates"]:
        mark = " **picked**" if k["path"] == sel["picked"] else ""
        val = "-" if k["val_loss"] is None else f"{k['val_loss']:.4g}"
        lines.append(f"| {k['name']}{mark} | {k['epoch']} | {val} | {k['success_rate']:.2f} | "
                     f"{k['rmse_3d_cm']:.2f} | {k['max_error_3d_cm']:.2f} |")
    lines += ["", f"Picked `{sel['picked_name']}`: {sel['why']}.", ""]
    return "\n".join(lines)
