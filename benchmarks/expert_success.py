"""Success rate of Meta-World's scripted experts per task, on easy and hard scenes.

Each episode uses the seeds ``0 .. episodes-1`` (the same initial states for both scenes) and the
given DART noise scales::

    python benchmarks/expert_success.py --tasks mt10 --episodes 30 --noise 0,0.2

Hard scenes change only what is rendered (their distractors do not collide), so by default the
images are not rendered, which makes the run about ten times faster; ``--images`` renders every
step as collection does.
"""

from __future__ import annotations

import argparse
import time

import wcd.envs as E
from wcd.data.rollout import run_expert_episode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", default="mt10", help="task set or comma-separated tasks")
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--noise", default="0,0.2", help="comma-separated DART noise scales")
    parser.add_argument("--max-steps", type=int, default=300)
    parser.add_argument("--images", action="store_true", help="render every step")
    parser.add_argument("--scenes", default="easy,hard", help="comma-separated scenes")
    args = parser.parse_args()
    scales = [float(s) for s in args.noise.split(",")]
    scenes = [s.strip() for s in args.scenes.split(",")]
    tasks = E.resolve_tasks(args.tasks)

    heads = [f"{scene} s={s:g}" for s in scales for scene in scenes]
    print(f"{'task':<24}" + "".join(f"{h:>13}" for h in heads))
    totals = {h: [0, 0] for h in heads}
    start = time.perf_counter()
    for task in tasks:
        env = E.MetaWorldEnv(task, image=args.images, max_steps=args.max_steps)
        cells = []
        for s in scales:
            for scene in scenes:
                wins = sum(
                    run_expert_episode(env, seed=i, scene=scene, noise_scale=s).success
                    for i in range(args.episodes)
                )
                totals[f"{scene} s={s:g}"][0] += wins
                totals[f"{scene} s={s:g}"][1] += args.episodes
                cells.append(f"{wins}/{args.episodes}")
        env.close()
        print(f"{task:<24}" + "".join(f"{c:>13}" for c in cells), flush=True)
    print(f"{'all':<24}" + "".join(f"{w / n:>13.1%}" for w, n in totals.values()))
    print(f"{time.perf_counter() - start:.0f} s, images {'on' if args.images else 'off'}")


if __name__ == "__main__":
    main()
