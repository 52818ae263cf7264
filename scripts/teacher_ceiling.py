"""How well a learner of the synthetic human's own labels could fly at best (issue #16's
human-teacher goal): the suite's missions flown, from the same randomized starts and seeds as
`cyberpilot eval --suite`, by

- the demonstrator (sim.human.SyntheticHuman at --skill, the pilot of --profile's drone);
- the same pilot at skill 1 with no reaction delay and no tremor (its 2.5 Hz low-pass kept);
- its controller alone: the cascade it imitates (HumanModel.expert) on the true pose, with no
  delay, noise or low-pass (sim.human.ExpertHuman).

Imitation of the human's sticks (HG-DAgger's labels) converges at best to the human's own
controller with the delay undone; if that controller misses the success bound, no policy taught
only by this human is expected to meet it. Prints JSON (mission -> row -> success, crash, RMSE
and max 3-D error cm); a line per mission and row on stderr.

    python scripts/teacher_ceiling.py --episodes 12 --seed 10000 --profile paper
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace


def main() -> int:
    from sim.human import ExpertHuman, SyntheticHuman, human_model_for
    from train.evaluate import fly_demonstrator_episode
    from train.suite import SuiteConfig

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=12, help="seeds per mission")
    p.add_argument("--seed", type=int, default=10000, help="the first seed (the suite evaluation's: 10000)")
    p.add_argument("--profile", default="paper", choices=("paper", "clean"))
    p.add_argument("--skill", type=float, default=0.7, help="the demonstrator's skill")
    a = p.parse_args()
    model = human_model_for(a.profile)
    rows = {
        "demonstrator": lambda: SyntheticHuman(a.skill, model),
        "no_delay_no_tremor": lambda: SyntheticHuman(1.0, replace(model, delay_s=0.0, extra_delay_s=0.0,
                                                                  tremor_std_high_skill=0.0, tremor_std_low_skill=0.0)),
        "controller_alone": lambda: ExpertHuman(model.expert),
    }
    suite = SuiteConfig(episodes=a.episodes, seed=a.seed, profile=a.profile, demonstrator_skill=a.skill, workers=1)
    out: dict = {}
    for m in suite.selected():
        cfg = suite.eval_config(m)
        for name, make in rows.items():
            eps = [fly_demonstrator_episode(cfg, cfg.seed + k, human=make()) for k in range(a.episodes)]
            n = len(eps)
            r = out.setdefault(m.name, {})[name] = {
                "success_rate": sum(e.success for e in eps) / n, "crash_rate": sum(e.crashed for e in eps) / n,
                "rmse_3d_cm": sum(e.rmse_3d_cm for e in eps) / n, "max_error_3d_cm": sum(e.max_error_3d_cm for e in eps) / n,
                "bound_cm": 100.0 * cfg.bound_m}
            print(f"{m.name} {name}: success {r['success_rate']:.2f}, crash {r['crash_rate']:.2f}, RMSE "
                  f"{r['rmse_3d_cm']:.1f} cm, max {r['max_error_3d_cm']:.1f} cm", file=sys.stderr, flush=True)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
