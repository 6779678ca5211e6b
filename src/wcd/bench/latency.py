"""`wcd bench latency`: what each part of a decision costs, side by side, in one run.

The TinyWAM part, on Meta-World: every configuration of `wcd.bench.cycle` (base, bestof8,
wcd-prewarm, wcd-postwarm, oracle, wcd-pre-fast, wcd-post-dfr) cycles on the first frame of a
seeded episode and the key frames of one real chunk executed from it, `--repeats` timed cycles
after one warm-up cycle each.

The ratios are printed as ``ratio NAME VALUE`` lines; the cost curve over N and the split into
parts follow. `wcd.commands.bench` then runs `wcd.bench.lingbot_latency`, the same cycles on
LingBot-VA's transformer, when its source is present (and `--no_lingbot` is not given).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Any

import torch

from wcd.bench.cycle import (
    Config,
    Observations,
    configurations,
    measure,
    plain,
    print_ratios,
    report,
    sampling_shares,
    warm_up,
    wcd,
)
from wcd.config import add_config_args, config_from_args
from wcd.planner import Planner
from wcd.wam.protocol import Observation, WorldActionModel

CURVE_NS = (1, 2, 4, 8, 16, 32)


@dataclass(frozen=True)
class LatencyArgs:
    """Options of ``wcd bench latency``."""

    threads: int = 1
    """Torch threads."""
    repeats: int = 20
    """Timed cycles."""
    task: str = "drawer-close"
    """Meta-World task."""
    checkpoint: str | None = None
    """TinyWAM folder, or a shipped checkpoint's name
    (`wcd.wam.tiny.checkpoint.REFERENCES`: mt10-workspace, mt10, mt50); None: the reference,
    mt10-workspace."""
    curve: tuple[int, ...] = CURVE_NS
    """N of the cost curve."""
    no_lingbot: bool = False
    """Skip LingBot-VA even if its source is present."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_args(parser, LatencyArgs)


def real_observations(model: WorldActionModel, env: Any) -> Observations:
    """The first frame of episode seed 0 and the key frames of one Base chunk executed from it;
    the environment is left at the first frame's state (where the oracle branches)."""
    from wcd.rollout.agents import BaseAgent
    from wcd.rollout.loop import execute

    obs, _ = env.reset(seed=0)
    snapshot = env.snapshot()
    base = BaseAgent(model)
    actions = base.start(env.task, 0, obs["image"], obs["state"])
    outcome = execute(env, actions, base)
    env.restore(snapshot)
    return Observations(
        first=Observation(frames=obs["image"][None], state=obs["state"][None]),
        chunk=Observation(frames=outcome.key_frames, state=outcome.key_states),
        executed=outcome.executed,
    )


def run(namespace: argparse.Namespace) -> int:
    args = config_from_args(LatencyArgs, namespace)
    torch.set_num_threads(args.threads)
    from wcd.rollout.agents import make_env
    from wcd.rollout.branching import BranchHindsight
    from wcd.wam.tiny import load_model

    wam = load_model(args.checkpoint)
    env = make_env(wam, args.task)
    obs = real_observations(wam, env)
    print(f"{wam.spec.name} on {args.task}, {args.threads} torch thread(s), {args.repeats} cycles")

    configs = configurations(wam, obs, args.task, BranchHindsight(env, wam))
    measure(configs, obs, args.task, args.repeats, "cycles")
    probe = configs[1].planner
    probe.reset(args.task, seed=0)
    probe.act(obs.first)
    video_share = sampling_shares(wam, probe.cache, 8, max(3, args.repeats // 4))
    medians = report(configs, video_share)
    print()
    print_ratios(medians)

    ns = list(args.curve)
    curve = [Config(f"plain N={n}", Planner(wam, plain(n))) for n in ns]
    curve += [Config(f"wcd-post N={n}", Planner(wam, wcd(n, warm=True))) for n in ns]
    for c in curve[len(ns) :]:
        warm_up(c.planner, obs, args.task)
    measure(curve, obs, args.task, max(5, args.repeats // 2), "cost curve")
    print()
    print(f"cost curve, median s per cycle ({max(5, args.repeats // 2)} cycles)")
    print(f"{'N':>4} {'plain':>8} {'wcd-post':>9} {'plain/N=1':>10}")
    for i, n in enumerate(ns):
        p, w = curve[i].median(), curve[len(ns) + i].median()
        print(f"{n:>4} {p:>8.4f} {w:>9.4f} {p / curve[0].median():>10.2f}")
    for i, n in enumerate(ns):
        print(f"ratio plain_n{n}_over_n1 {curve[i].median() / curve[0].median():.3f}")
    env.close()
    return 0
