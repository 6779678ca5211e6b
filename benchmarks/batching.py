"""Best-of-N batching on CPU: what brings sampling N = 8 candidates closer to sampling one.

    python benchmarks/batching.py [--repeats 15] [--episodes 6] [--compile]

One decision's candidate sampling (`wcd.wam.sampling.propose`: 10 video Euler steps, then 10
action Euler steps) of the reference TinyWAM on a real Meta-World frame, N = 1 and N = 8, one
torch thread, every variant measured interleaved in one run:

- ``default``: today's sampling (`torch.no_grad`, contiguous NCHW convolutions);
- ``inference_mode``: `torch.inference_mode` instead of `torch.no_grad` (same numbers);
- ``channels_last``: the two flows' convolutions in channels-last memory (oneDNN's layout);
- ``bf16``: bfloat16 autocast on the CPU (AMX / AVX-512 BF16 where the CPU has them);
- ``compiled`` (with --compile): the video flow's network through `torch.compile`.

Prints the median milliseconds for N = 1 and N = 8, their ratio, and the largest deviation of
the sampled actions from the default's. For every variant whose numbers differ, `--episodes`
WCD episodes (N = 8, Hard scenes, seeds 0, 1, ...) are run with it and with the default, and
the share of decisions that chose the same candidate before the episodes part ways is printed
with the successes: what the change does to selections.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import torch

TASKS = ("drawer-close", "reach", "window-open", "button-press-topdown", "door-open", "push")


@contextlib.contextmanager
def variant(name: str, wam: Any) -> Iterator[None]:
    """Sampling as the variant does it, restored afterwards."""
    net = wam.net
    if name == "inference_mode":
        with torch.inference_mode():
            yield
    elif name == "channels_last":
        net.video.to(memory_format=torch.channels_last)
        net.action.to(memory_format=torch.channels_last)
        try:
            yield
        finally:
            net.video.to(memory_format=torch.contiguous_format)
            net.action.to(memory_format=torch.contiguous_format)
    elif name == "bf16":
        with torch.autocast("cpu", dtype=torch.bfloat16):
            yield
    elif name == "compiled":
        video = net.video
        net.video = torch.compile(video)
        try:
            yield
        finally:
            net.video = video
    else:
        yield


def first_cache(wam: Any) -> Any:
    from wcd.rollout.agents import make_env
    from wcd.wam.protocol import encode_observation

    env = make_env(wam, "drawer-close")
    obs, _ = env.reset(seed=0)
    env.close()
    latents, cache = encode_observation(wam, wam.reset("drawer-close"), obs["image"][None])
    return wam.commit(cache, latents, torch.as_tensor(obs["state"][None]), None)


def timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def selections(wam: Any, name: str, episodes: int) -> tuple[float, int, int]:
    """(share of decisions choosing as the default does until the episodes part ways,
    successes with the variant, successes with the default)."""
    from wcd.planner import Planner, PlannerConfig
    from wcd.rollout.agents import PlannerAgent, make_env
    from wcd.rollout.loop import run_episode

    same = total = wins = base_wins = 0
    for k in range(episodes):
        task = TASKS[k % len(TASKS)]
        env = make_env(wam, task)
        runs = []
        for v in ("default", name):
            agent = PlannerAgent(Planner(wam, PlannerConfig(n_candidates=8, selector="wcd")))
            with variant(v, wam):
                ep = run_episode(agent, env, seed=k, scene="hard")
            runs.append((ep.success, [d.record.chosen for d in agent.decisions]))
        env.close()
        (base_ok, a), (ok, b) = runs
        for x, y in zip(a, b, strict=False):
            total += 1
            if x != y:
                break
            same += 1
        wins += ok
        base_wins += base_ok
    return same / max(1, total), wins, base_wins


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--episodes", type=int, default=6, help="WCD episodes per variant")
    parser.add_argument("--compile", action="store_true", help="also torch.compile")
    args = parser.parse_args()
    torch.set_num_threads(1)
    from wcd.wam.sampling import candidate_noise, propose
    from wcd.wam.tiny import load_model

    wam = load_model()
    cache = first_cache(wam)
    spec = wam.spec
    names = ["default", "inference_mode", "channels_last", "bf16"]
    names += ["compiled"] if args.compile else []
    noise = {
        n: (
            candidate_noise(0, 0, n, spec.latent_shape, "video"),
            candidate_noise(0, 0, n, spec.action_shape, "action"),
        )
        for n in (1, 8)
    }

    def sample(n: int) -> Any:
        return propose(wam, cache, *noise[n], keep_video_states=False)

    times: dict[tuple[str, int], list[float]] = {}
    actions: dict[str, np.ndarray] = {}
    for r in range(args.repeats + 1):
        for name in names:
            with variant(name, wam):
                for n in (1, 8):
                    dt, out = timed(lambda n=n: sample(n))
                    if r > 0:  # the first round compiles and warms up
                        times.setdefault((name, n), []).append(dt)
                    actions[name] = out.actions.detach().float().numpy()
    print(f"{'variant':<15} {'N=1 ms':>8} {'N=8 ms':>8} {'N=8/N=1':>8} {'max |da|':>9}")
    deviates = []
    for name in names:
        t1 = statistics.median(times[(name, 1)]) * 1000
        t8 = statistics.median(times[(name, 8)]) * 1000
        dev = float(np.abs(actions[name] - actions["default"]).max())
        if dev > 0:
            deviates.append(name)
        print(f"{name:<15} {t1:>8.1f} {t8:>8.1f} {t8 / t1:>8.2f} {dev:>9.2e}")
    for name in names:
        print(
            f"ratio {name}_n8_over_n1 "
            f"{statistics.median(times[(name, 8)]) / statistics.median(times[(name, 1)]):.3f}"
        )
    for name in deviates if args.episodes > 0 else []:
        share, wins, base_wins = selections(wam, name, args.episodes)
        print(
            f"{name}: {100 * share:.1f} % of decisions chose as the default until the episodes "
            f"parted; successes {wins}/{args.episodes} (default {base_wins}/{args.episodes})"
        )


if __name__ == "__main__":
    main()
