"""What a deferred predictor update does to WCD's selections, against training inline.

    python benchmarks/update_modes.py [--episodes 8] [--warmup 4]

The same WCD episodes (N = 8, Hard scenes, MT10 tasks in turn, seeds 0, 1, ...) run with
`--planner.predictor_update` inline and deferred, one planner per mode whose task states carry
over from episode to episode (a short warm-up, so that most decisions score with the
predictor). Deferred scores each decision with a predictor one label behind. Prints, for each mode, the share of decisions that chose as
inline did until the episodes parted, how many episodes chose identically throughout, and the
successes.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import torch

TASKS = ("drawer-close", "reach", "window-open", "button-press-topdown", "door-open", "push")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--warmup", type=int, default=4, help="labels before the predictor scores")
    args = parser.parse_args()
    torch.set_num_threads(1)
    from wcd.online.predictor import PredictorConfig
    from wcd.planner import Planner, PlannerConfig
    from wcd.rollout.agents import PlannerAgent, make_env
    from wcd.rollout.loop import run_episode
    from wcd.wam.tiny import load_model

    wam = load_model()
    base = PlannerConfig(
        n_candidates=8, selector="wcd", predictor=PredictorConfig(warmup=args.warmup)
    )
    modes = ("inline", "deferred")
    agents = {m: PlannerAgent(Planner(wam, replace(base, predictor_update=m))) for m in modes}
    chosen: dict[str, list[list[int]]] = {m: [] for m in modes}
    wins = dict.fromkeys(modes, 0)
    post_warm = 0
    for k in range(args.episodes):
        env = make_env(wam, TASKS[k % len(TASKS)])
        for mode, agent in agents.items():
            ep = run_episode(agent, env, seed=k, scene="hard")
            chosen[mode].append([d.record.chosen for d in agent.decisions])
            wins[mode] += ep.success
            if mode == "inline":
                post_warm += sum(d.record.phase == "post-warm" for d in agent.decisions)
        env.close()
    decisions = sum(len(c) for c in chosen["inline"])
    print(f"{args.episodes} episodes, {decisions} inline decisions, {post_warm} post-warm")
    for mode in modes:
        same = total = 0
        for a, b in zip(chosen["inline"], chosen[mode], strict=True):
            for x, y in zip(a, b, strict=False):
                total += 1
                if x != y:
                    break
                same += 1
        identical = sum(a == b for a, b in zip(chosen["inline"], chosen[mode], strict=True))
        print(
            f"{mode:<10} {100 * same / max(1, total):5.1f} % of decisions as inline until the "
            f"episodes parted, {identical}/{args.episodes} episodes identical, "
            f"successes {wins[mode]}/{args.episodes}"
        )


if __name__ == "__main__":
    main()
