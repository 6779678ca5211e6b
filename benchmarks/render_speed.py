"""Milliseconds per rendered frame: WCD's fast render settings versus MuJoCo's defaults.

Both renderers are measured in the same run, interleaved in rounds so that machine load affects
them alike, on the same Meta-World scene (the arm moving, so every frame is new)::

    python benchmarks/render_speed.py                      # 64x64, corner3, 200 frames x 3 rounds
    python benchmarks/render_speed.py --size 128 --camera corner2

Prints the median over rounds of the mean ms per frame for each setting, and their ratio.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import wcd.envs as E
from wcd.envs.renderer import Renderer


def measure(renderer: Renderer, env: E.MetaWorldEnv, frames: int, seed: int) -> float:
    """Mean ms per frame over `frames` renders, stepping the arm between renders."""
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(frames, 4))
    total = 0.0
    for action in actions:
        env.step(action)  # the step's own render is not timed: images are off in `env`
        start = time.perf_counter()
        renderer.render(env.data)
        total += time.perf_counter() - start
    return 1000.0 * total / frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="pick-place")
    parser.add_argument("--camera", default="corner3", choices=E.CAMERAS)
    parser.add_argument("--size", type=int, default=64, help="image height and width, pixels")
    parser.add_argument("--frames", type=int, default=200, help="frames per round")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()

    # one env per setting: `fast` changes the model's multisampling before its context exists
    envs = {
        name: E.MetaWorldEnv(args.task, image=False, max_steps=args.frames + 1)
        for name in ("fast", "default")
    }
    renderers = {
        name: Renderer(env.model, args.camera, args.size, args.size, fast=(name == "fast"))
        for name, env in envs.items()
    }
    times: dict[str, list[float]] = {name: [] for name in envs}
    for r in range(args.rounds):
        for name in envs:
            times[name].append(measure(renderers[name], envs[name], args.frames, seed=r))
    fast, default = (statistics.median(times[n]) for n in ("fast", "default"))
    print(
        f"{args.task} {args.camera} {args.size}x{args.size}, {args.frames} frames x {args.rounds}"
    )
    print(f"fast settings    {fast:7.2f} ms/frame   rounds: {[round(t, 2) for t in times['fast']]}")
    print(
        f"default settings {default:7.2f} ms/frame   rounds: {[round(t, 2) for t in times['default']]}"
    )
    print(f"default / fast   {default / fast:7.1f}x")


if __name__ == "__main__":
    main()
