"""The decision cycles of `wcd bench latency` on LingBot-VA's own transformer.

A real LingBot-VA backbone in a tiny random configuration (`wcd.testing.lingbot`): its
attention, key-value caches and classifier-free guidance, where the divergence's share of a
decision is what users of the real model pay. It runs only where LingBot-VA's source is present
(`WCD_LINGBOT_SRC`) with the `lingbot` extra; the frames are seeded random images, since no
simulator renders for it here. Ratios are printed with a ``lingbot_`` prefix.
"""

from __future__ import annotations

import argparse

import torch

from wcd.bench.latency import (
    CHEAP_SURPRISAL,
    Config,
    Observations,
    measure,
    plain,
    report,
    sampling_shares,
    warm_up,
    wcd,
)
from wcd.planner import Planner
from wcd.wam.lingbot import lingbot_source
from wcd.wam.protocol import Observation

TASK = "stack the blocks"


def run_lingbot(args: argparse.Namespace) -> None:
    if lingbot_source() is None:
        print("\nlingbot: skipped (LingBot-VA's source is absent; set WCD_LINGBOT_SRC)")
        return
    try:
        from wcd.testing.lingbot import tiny_random_lingbot

        wam = tiny_random_lingbot()
    except ImportError as exc:
        print(f"\nlingbot: skipped (the lingbot extra is missing: {exc})")
        return
    h, w, _ = wam.spec.frame_shape
    g = torch.Generator().manual_seed(0)

    def frames(t: int) -> torch.Tensor:
        return torch.randint(0, 256, (t, h, w, 3), generator=g, dtype=torch.uint8)

    # the first chunk's frame 0 is the initial observation: its feedback is frames_per_latent
    # frames, one latent frame
    obs = Observations(
        first=Observation(frames=frames(1).numpy()),
        chunk=Observation(frames=frames(wam.spec.frames_per_latent).numpy()),
        executed=None,
    )
    configs = [
        Config("base", Planner(wam, plain(1))),
        Config("bestof8", Planner(wam, plain(8))),
        Config("wcd-prewarm", Planner(wam, wcd(8, warm=False))),
        Config("wcd-postwarm", Planner(wam, wcd(8, warm=True))),
        Config(
            "wcd-pre-fast",
            Planner(wam, wcd(8, warm=False, surprisal=CHEAP_SURPRISAL, update="deferred")),
        ),
        Config("wcd-post-ovl", Planner(wam, wcd(8, warm=True, update="overlapped"))),
        Config("wcd-post-dfr", Planner(wam, wcd(8, warm=True, update="deferred"))),
    ]
    for config in (configs[3], configs[5], configs[6]):
        warm_up(config.planner, obs, TASK)
    repeats = max(5, args.repeats // 2)
    measure(configs, obs, TASK, repeats, "lingbot cycles")
    print(f"\n{wam.spec.name} (tiny random LingBot-VA), {repeats} cycles")
    probe = configs[1].planner
    probe.reset(TASK, seed=0)
    probe.act(obs.first)
    medians = report(configs, sampling_shares(wam, probe.cache, 8, 3))
    best = medians["bestof8"]
    print()
    print(f"ratio lingbot_bestof8_over_base {best / medians['base']:.3f}")
    print(f"ratio lingbot_wcd_prewarm_over_bestof8 {medians['wcd-prewarm'] / best:.3f}")
    print(f"ratio lingbot_wcd_postwarm_over_bestof8 {medians['wcd-postwarm'] / best:.3f}")
    print(f"ratio lingbot_wcd_prewarm_fast_over_bestof8 {medians['wcd-pre-fast'] / best:.3f}")
    print(
        f"ratio lingbot_wcd_postwarm_overlapped_over_bestof8 {medians['wcd-post-ovl'] / best:.3f}"
    )
    print(f"ratio lingbot_wcd_postwarm_deferred_over_bestof8 {medians['wcd-post-dfr'] / best:.3f}")
