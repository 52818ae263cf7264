"""Shared plumbing for benchmarks: every bench writes bench/results/<name>.json and a Markdown
table, each row comparing a measurement with its baseline measured in the same run."""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

RESULTS_DIR = Path(__file__).resolve().parent / "results"


@dataclass
class Row:
    """One measured figure. ratio = value / baseline (or baseline / value when lower is
    better), so ratio > 1 always means 'better than the baseline'. value None: not measured
    (the notes say why), never a quoted stand-in."""

    metric: str
    value: float | None
    unit: str
    baseline: float | None = None
    baseline_name: str = ""
    higher_is_better: bool = True
    goal: str = ""
    goal_met: bool | None = None
    notes: str = ""
    ratio: float | None = field(default=None)

    def __post_init__(self) -> None:
        if self.baseline is not None and self.baseline > 0 and self.value is not None and self.value > 0:
            self.ratio = self.value / self.baseline if self.higher_is_better else self.baseline / self.value


def machine_info() -> dict:
    return {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "processor": platform.processor() or platform.uname().machine,
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def markdown_table(name: str, rows: list[Row]) -> str:
    lines = [
        f"### {name}",
        "",
        "| metric | value | unit | baseline (same run) | ratio | goal | met |",
        "|---|---:|---|---|---:|---|---|",
    ]
    for r in rows:
        base = f"{r.baseline:.4g} ({r.baseline_name})" if r.baseline is not None else "-"
        ratio = f"{r.ratio:.2f}x" if r.ratio is not None else "-"
        met = {True: "yes", False: "NO", None: "-"}[r.goal_met]
        value = f"{r.value:.4g}" if r.value is not None else "-"
        lines.append(f"| {r.metric} | {value} | {r.unit} | {base} | {ratio} | {r.goal or '-'} | {met} |")
    notes = [f"- {r.metric}: {r.notes}" for r in rows if r.notes]
    if notes:
        lines += ["", "Notes:", *notes]
    return "\n".join(lines) + "\n"


def write_result(name: str, rows: list[Row], config: dict | None = None) -> dict:
    """Write bench/results/<name>.json and <name>.md; print the table; return the JSON dict."""
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    doc = {"name": name, "machine": machine_info(), "config": config or {}, "rows": [asdict(r) for r in rows]}
    (RESULTS_DIR / f"{name}.json").write_text(json.dumps(doc, indent=2) + "\n")
    table = markdown_table(name, rows)
    (RESULTS_DIR / f"{name}.md").write_text(table)
    print(table)
    return doc
