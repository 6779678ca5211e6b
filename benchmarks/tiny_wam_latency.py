"""Decision-step latency of the built-in WAM: N = 1, 4, 8 candidates, measured in one run.

    python benchmarks/tiny_wam_latency.py [--checkpoint DIR] [--threads 1] [--repeats 20]

A decision step is `Planner.act` on a real Meta-World frame: video sampling (10 Euler steps),
action sampling (10 Euler steps), and the scores the selector needs. Two selectors: ``random``
(sampling only, Base's cost) and ``wcd`` (before warm-up it also computes the fused Hutchinson
surprisal during video sampling, one vector-Jacobian product per Euler step). Prints the median
and the 90th percentile over `repeats` steps after one warm-up step.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--task", default="drawer-close")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from wcd.planner import Planner, PlannerConfig
    from wcd.rollout.agents import make_env
    from wcd.wam.protocol import Observation
    from wcd.wam.tiny import load_model

    wam = load_model(args.checkpoint)
    env = make_env(wam, args.task)
    obs, _ = env.reset(seed=0)
    first = Observation(frames=obs["image"][None], state=obs["state"][None])
    print(f"{wam.spec.name}, {args.threads} torch thread(s), {args.repeats} decision steps each")
    print(f"{'selector':<8} {'N':>3} {'median s':>9} {'p90 s':>7} {'sampling s':>11}")
    for selector in ("random", "wcd"):
        for n in (1, 4, 8):
            planner = Planner(wam, PlannerConfig(n_candidates=n, selector=selector))
            times, sampling = [], []
            for r in range(args.repeats + 1):
                planner.reset(args.task, seed=r)
                t0 = time.perf_counter()
                d = planner.act(first)
                dt = time.perf_counter() - t0
                if r > 0:  # the first step warms up allocators and kernels
                    times.append(dt)
                    sampling.append(d.record.timings["sampling"])
            p90 = float(np.quantile(times, 0.9))
            print(
                f"{selector:<8} {n:>3} {statistics.median(times):>9.3f} {p90:>7.3f} "
                f"{statistics.median(sampling):>11.3f}"
            )
    env.close()


if __name__ == "__main__":
    main()
