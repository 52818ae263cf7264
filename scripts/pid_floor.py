"""The intervention rate the PID expert itself draws on an improve run's supervised flights
(issue #16): train.improve.fly_supervised with the PID expert in the policy's seat (a perfect
policy), on the same missions and seeds as rounds 1..R of `cyberpilot improve` (flight k of
round r: seed + 1000 r + k, the suite's missions in turn). What it draws is the supervisor's,
not the policy's: a floor under the rounds' intervention rates.

    python scripts/pid_floor.py --rounds 3 --flights 6 --out runs/pid-floor
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main() -> int:
    from train.improve import ImproveConfig, _flight_mission, fly_supervised

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--flights", type=int, default=6)
    p.add_argument("--seed", type=int, default=ImproveConfig().seed)
    p.add_argument("--out", required=True)
    a = p.parse_args()
    cfg = ImproveConfig(labels="expert", rounds=a.rounds, flights=a.flights, seed=a.seed)
    out = {}
    for r in range(1, a.rounds + 1):
        rows = []
        for k in range(a.flights):
            mission, seed = _flight_mission(cfg, k), a.seed + 1000 * r + k
            s = fly_supervised(Path(a.out) / f"round_{r}" / f"{k:03d}_{mission}.mcap", None, mission, seed, cfg)
            rows.append({"mission": mission, "seed": seed, "takeovers": s["takeovers"], "human_s": s["human_s"],
                         "cyber_s": s["cyber_s"], "events": s["events"]})
            print(f"round {r} flight {k} {mission} seed {seed}: {s['takeovers']} takeover(s), human "
                  f"{s['human_s']:.1f} s of {s['human_s'] + s['cyber_s']:.1f} s", file=sys.stderr, flush=True)
        human = sum(x["human_s"] for x in rows)
        out[f"round_{r}"] = {"intervention_rate": human / sum(x["human_s"] + x["cyber_s"] for x in rows),
                             "takeovers": sum(x["takeovers"] for x in rows), "flights": rows}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
