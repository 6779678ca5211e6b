"""The decision cycles of `wcd bench latency` on LingBot-VA's own transformer.

The configurations and the timing are `wcd.bench.cycle`'s; `wcd.commands.bench` runs this part
after `wcd.bench.latency`'s TinyWAM part unless ``--no_lingbot`` is given.

A real LingBot-VA backbone in a tiny random configuration (`wcd.testing.lingbot`): its
attention, key-value caches and classifier-free guidance, where the divergence's share of a
decision is what users of the real model pay. It runs only where LingBot-VA's source is present
(`WCD_LINGBOT_SRC`) with the `lingbot` extra; the frames are seeded random images, since no
simulator renders for it here. Ratios are printed with a ``lingbot_`` prefix.
"""

from __future__ import annotations

import torch

from wcd.bench.cycle import (
    Observations,
    configurations,
    measure,
    print_ratios,
    report,
    sampling_shares,
)
from wcd.wam.lingbot import lingbot_source
from wcd.wam.protocol import Observation

TASK = "stack the blocks"


def run_lingbot(repeats: int) -> None:
    """The LingBot-VA cycles, `repeats` // 2 (at least 5) of each."""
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
    configs = configurations(wam, obs, TASK)
    repeats = max(5, repeats // 2)
    measure(configs, obs, TASK, repeats, "lingbot cycles")
    print(f"\n{wam.spec.name} (tiny random LingBot-VA), {repeats} cycles")
    probe = configs[1].planner
    probe.reset(TASK, seed=0)
    probe.act(obs.first)
    medians = report(configs, sampling_shares(wam, probe.cache, 8, 3))
    print()
    print_ratios(medians, prefix="lingbot_")
