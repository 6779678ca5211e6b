"""A small TinyWAM with seeded random weights, for tests and benchmarks that need a real backbone.

What they exercise is the protocol, the planner's bookkeeping or the server, not the model's
skill, so random weights do; a small one keeps each step fast on a CPU. The weights depend on
`seed` alone: the global torch random stream is left as it was, so that building a backbone
never shifts the draws of the code around it.
"""

from __future__ import annotations

from typing import Any

import torch

from wcd.wam.tiny import TinyWAM, TinyWAMConfig, TinyWAMNet

SMALL_SIZES: dict[str, Any] = {
    "ae_widths": (8, 16, 16, 32),
    "video_width": 32,
    "video_blocks": 1,
    "action_width": 64,
    "action_blocks": 1,
}
"""The sizes of `random_tiny_wam` unless a caller overrides them: a few milliseconds a step."""


def random_tiny_wam(
    tasks: tuple[str, ...] = ("drawer-close",),
    *,
    seed: int = 0,
    name: str = "tiny-wam:random",
    randomize_outputs: bool = False,
    **sizes: Any,
) -> TinyWAM:
    """A TinyWAM in eval mode with seeded random weights.

    Args:
        tasks: the task vocabulary (a reset to another task is refused, as by any TinyWAM).
        seed: seeds the weights; the same seed gives the same backbone.
        name: the name in the backbone's spec (a served run reports it in its metadata).
        randomize_outputs: also draw the layers that start at zero (the flows' output layers,
            the video blocks' FiLM), so that flows and conditioning are not trivially zero.
        **sizes: `TinyWAMConfig` fields over `SMALL_SIZES` (widths, blocks, flow steps, ...).
    """
    cfg = TinyWAMConfig(tasks=tuple(tasks), **{**SMALL_SIZES, **sizes})
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = TinyWAMNet(cfg)
        if randomize_outputs:
            with torch.no_grad():
                for block in net.video.blocks:
                    film = getattr(block, "film", None)
                    if isinstance(film, torch.nn.Linear):  # None without conditioning
                        film.weight.normal_(0, 0.1)
                for p in (net.video.out.weight, net.action.out.weight):
                    p.normal_(0, 0.1)
    return TinyWAM(net.eval(), name=name)
