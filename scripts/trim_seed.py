"""The throttle trim's seed at a hand-over (deploy.trim, issue #16): how far the synthetic
pilot's throttle is from the drone's hover throttle, at an instant and as its mean over a
window; and the takeovers of supervised flights seeded either way.

    python scripts/trim_seed.py error --seeds 12                    # seed error by window
    python scripts/trim_seed.py takeovers --policy P.onnx --flights 18 --out runs/trim-seed

error: the pilot (sim.human.SyntheticHuman, skill 0.7, the "paper" drone) hovers seed by
seed; the hover throttle is the PID expert's mean throttle from 5 s to 9 s on the same drone
(same seed); at 4, 5 and 6 s the pilot's throttle (window 0) or its mean over the window is
compared with it. takeovers: train.improve.fly_supervised flights (the suite's missions in
turn, seeds 21000 + k, as round 1 of an improve run) with the contract's trim seeded from the
instant's throttle (seed_window_s 0) and from the window's mean.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def _hover_throttles(seed: int, human) -> np.ndarray:
    from sim.realism import apply_profile
    from sim.simulator import SimConfig
    from sim.stack import SimStack, StackConfig

    st = SimStack(StackConfig(mission="hover", seed=seed, randomize=True, engage_at_s=None, plan_from_start=True,
                              duration_s=9.0, sim=apply_profile(SimConfig(), "paper")), human=human)
    rows = []

    class _Tap:
        name, rate_hz = "tap", 100.0

        def step(self, now):
            h = st.human_task.last_sticks
            if h is not None:
                rows.append((now, h.throttle))

    st.add_task(_Tap())
    try:
        st.run()
    finally:
        st.close()
    return np.array(rows)


def seed_error(seeds: int, windows: list[float]) -> dict:
    from sim.human import ExpertHuman, SyntheticHuman, human_model_for

    errs: dict = {w: [] for w in windows}
    for seed in range(seeds):
        ref = _hover_throttles(seed, ExpertHuman())
        hover = ref[(ref[:, 0] > 5) & (ref[:, 0] < 9), 1].mean()
        h = _hover_throttles(seed, SyntheticHuman(0.7, human_model_for("paper")))
        for t_engage in (4.0, 5.0, 6.0):
            for w in windows:
                sel = (h[:, 0] <= t_engage) & (h[:, 0] > t_engage - max(w, 1e-6) - 1e-9)
                errs[w].append(float(h[sel, 1].mean() - hover))
    return {str(w): {"mean": float(np.mean(e)), "rms": float(np.sqrt(np.mean(np.square(e)))),
                     "max_abs": float(np.max(np.abs(e))), "n": len(e)} for w, e in errs.items()}


def takeovers(policy: str, flights: int, out: str, windows: list[float]) -> dict:
    from pathlib import Path

    from deploy import trim
    from train.improve import ImproveConfig, _flight_mission, fly_supervised

    cfg = ImproveConfig(labels="expert")
    res = {}
    for w in windows:
        trim.DEFAULT_TRIM["seed_window_s"] = w  # the contract has no seed_window_s: the default applies
        rows = []
        for k in range(flights):
            mission, seed = _flight_mission(cfg, k), 21000 + k
            s = fly_supervised(Path(out) / f"w{w}" / f"{k:03d}_{mission}.mcap", policy, mission, seed, cfg)
            rows.append({"mission": mission, "seed": seed, "takeovers": s["takeovers"], "human_s": s["human_s"],
                         "cyber_s": s["cyber_s"], "crashed": s["crashed"]})
            print(f"window {w} s flight {k} {mission} seed {seed}: {s['takeovers']} takeover(s), human "
                  f"{s['human_s']:.1f} s", file=sys.stderr, flush=True)
        res[str(w)] = {"takeovers": sum(r["takeovers"] for r in rows),
                       "intervention_rate": sum(r["human_s"] for r in rows) / sum(r["human_s"] + r["cyber_s"] for r in rows),
                       "crashes": sum(r["crashed"] for r in rows), "flights": rows}
    return res


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", required=True)
    e = sub.add_parser("error")
    e.add_argument("--seeds", type=int, default=12)
    e.add_argument("--windows", type=float, nargs="+", default=[0.0, 0.5, 1.0, 1.5, 2.0, 3.0])
    t = sub.add_parser("takeovers")
    t.add_argument("--policy", required=True)
    t.add_argument("--flights", type=int, default=18)
    t.add_argument("--out", required=True)
    t.add_argument("--windows", type=float, nargs="+", default=[0.0, 1.0])
    a = p.parse_args()
    r = seed_error(a.seeds, a.windows) if a.what == "error" else takeovers(a.policy, a.flights, a.out, a.windows)
    print(json.dumps(r, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
