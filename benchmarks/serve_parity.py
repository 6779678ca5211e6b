"""Episodes through the policy server against the same episodes in process: success and choices.

    python benchmarks/serve_parity.py [--checkpoint DIR] [--tasks drawer-close,reach] [--seeds 0,1,2]

For every (task, scene, seed) it runs `wcd.rollout.run_episode` with a planner in
process, then `wcd.serve.run_remote_episode` through a server over loopback (same backbone,
same planner settings, a fresh task state on both sides), and prints whether the successes,
the step counts and the chosen candidate of every decision are the same.
"""

from __future__ import annotations

import argparse
import time

import torch


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None, help="a TinyWAM folder [default: reference]")
    parser.add_argument("--tasks", default="drawer-close,button-press-topdown")
    parser.add_argument("--scenes", default="easy")
    parser.add_argument("--seeds", default="0,1")
    parser.add_argument("--n", type=int, default=8)
    parser.add_argument("--max-steps", type=int, default=None)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from wcd.planner import Planner, PlannerConfig
    from wcd.rollout.agents import PlannerAgent, make_env
    from wcd.rollout.loop import run_episode
    from wcd.serve import BackgroundServer, PolicyClient, ServerConfig, run_remote_episode
    from wcd.wam.tiny import load_model

    wam = load_model(args.checkpoint)
    cfg = PlannerConfig(n_candidates=args.n, selector="wcd")
    same, total, wins = 0, 0, [0, 0]
    t0 = time.perf_counter()
    print(f"{wam.spec.name}, N = {args.n}, selector wcd")
    for task in args.tasks.split(","):
        env = make_env(wam, task)
        for scene in args.scenes.split(","):
            for seed in (int(s) for s in args.seeds.split(",")):
                agent = PlannerAgent(Planner(wam, cfg))
                ref = run_episode(agent, env, seed, scene, max_steps=args.max_steps)
                with (
                    BackgroundServer(wam, ServerConfig(port=0), cfg) as srv,
                    PolicyClient(port=srv.port) as client,
                ):
                    far = run_remote_episode(client, env, seed, scene, max_steps=args.max_steps)
                chosen = [d.record.chosen for d in agent.decisions]
                ok = (ref.success, ref.steps, chosen) == (far.success, far.steps, far.chosen)
                same += ok
                total += 1
                wins[0] += ref.success
                wins[1] += far.success
                print(
                    f"  {task:<22} {scene:<5} seed {seed:<3} in process: "
                    f"{'success' if ref.success else 'failure'} {ref.steps:>3} steps | server: "
                    f"{'success' if far.success else 'failure'} {far.steps:>3} steps | "
                    f"{len(chosen)} choices {'identical' if far.chosen == chosen else 'DIFFER'}",
                    flush=True,
                )
        env.close()
    print(
        f"{same}/{total} episodes identical; successes {wins[0]} in process, {wins[1]} through the "
        f"server ({time.perf_counter() - t0:.0f} s)"
    )
    return 0 if same == total else 1


if __name__ == "__main__":
    raise SystemExit(main())
