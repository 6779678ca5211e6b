"""Milliseconds per rendered frame: WCD's fast render settings versus MuJoCo's defaults.

Both renderers are measured in the same run, interleaved in rounds so that machine load affects
them alike, on the same Meta-World scene (the arm moving, so every frame is new)::

    python benchmarks/render_speed.py                      # 64x64, corner3, 200 frames x 3 rounds
    python benchmarks/render_speed.py --size 128 --camera corner2

Prints, per setting, the median over rounds of the mean wall-clock ms per frame and of the CPU ms
per frame (all threads of this process: Mesa renders on several), and the ratios. On a loaded
machine the CPU time is the steadier of the two.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import wcd.envs as E
from wcd.envs.renderer import Renderer


def measure(renderer: Renderer, env: E.MetaWorldEnv, frames: int, seed: int) -> tuple[float, float]:
    """Mean (wall, CPU) ms per frame over `frames` renders, stepping the arm between renders."""
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(frames, 4))
    wall = cpu = 0.0
    for action in actions:
        env.step(action)  # the step's own render is not timed: images are off in `env`
        start, start_cpu = time.perf_counter(), time.process_time()
        renderer.render(env.data)
        wall += time.perf_counter() - start
        cpu += time.process_time() - start_cpu
    return 1000.0 * wall / frames, 1000.0 * cpu / frames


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
    wall: dict[str, list[float]] = {name: [] for name in envs}
    cpu: dict[str, list[float]] = {name: [] for name in envs}
    for r in range(args.rounds):
        for name in envs:
            w, c = measure(renderers[name], envs[name], args.frames, seed=r)
            wall[name].append(w)
            cpu[name].append(c)
    print(
        f"{args.task} {args.camera} {args.size}x{args.size}, {args.frames} frames x {args.rounds}"
    )
    med = {k: {n: statistics.median(v[n]) for n in envs} for k, v in (("wall", wall), ("cpu", cpu))}
    for name in envs:
        rounds = [round(t, 1) for t in wall[name]]
        print(
            f"{name:<8} settings {med['wall'][name]:7.2f} ms/frame wall "
            f"{med['cpu'][name]:7.2f} ms/frame CPU   wall rounds: {rounds}"
        )
    print(
        f"default / fast   {med['wall']['default'] / med['wall']['fast']:7.1f}x wall "
        f"{med['cpu']['default'] / med['cpu']['fast']:7.1f}x CPU"
    )


if __name__ == "__main__":
    main()
