"""`make bench`: run every bench/bench_*.py, then collect their tables into BENCHMARKS.md."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from bench.common import RESULTS_DIR

ROOT = Path(__file__).resolve().parent.parent


def collect() -> None:
    """BENCHMARKS.md from every table in bench/results/ (after one bench ran alone:
    `python -c "from bench.run_all import collect; collect()"`)."""
    tables = [p.read_text() for p in sorted(RESULTS_DIR.glob("*.md"))]
    (ROOT / "BENCHMARKS.md").write_text(
        "# Benchmarks\n\nMade by `make bench` (each table by `python -m bench.bench_<name>`; JSON beside it in "
        "bench/results/). Ratios compare with a baseline measured in the same run; ratio > 1 is better than the "
        "baseline.\n\n" + "\n".join(tables)
    )


def main(argv: list[str]) -> int:
    only = set(argv)
    benches = sorted(p.stem for p in (ROOT / "bench").glob("bench_*.py"))
    failed = []
    for name in benches:
        if only and name not in only and name.removeprefix("bench_") not in only:
            continue
        print(f"== {name}", flush=True)
        t0 = time.monotonic()
        rc = subprocess.call([sys.executable, "-m", f"bench.{name}"], cwd=ROOT)
        print(f"== {name}: exit {rc} after {time.monotonic() - t0:.0f} s", flush=True)
        if rc:
            failed.append(name)
    collect()
    if failed:
        print(f"benchmarks that failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
