"""Imagined motion: how much a candidate imagines the scene to change.

    s_v = - mean_k || z_hat_k - z_hat_{k-1} ||^2 / D,   z_hat_0 = the last real latent frame

Lower is better, so the candidate whose imagined future moves most wins. A reward-free signal:
a candidate that stands still is the easiest to imagine truly and makes no progress, so
world-coherence prefers it; this score prefers the opposite. On the branch-outcome testbed of
TinyWAM v2 it is the reward-free rule that correlates most with eventual success
(docs/results/sweeps.md).
"""

from __future__ import annotations

import torch
from torch import Tensor


def imagined_motion(video: Tensor, last_real: Tensor) -> Tensor:
    """Minus each candidate's mean squared change between consecutive imagined latent frames,
    the first against the last real frame: video [N, K, C, H, W], last_real [C, H, W]
    -> [N] float64."""
    if video.ndim != 5 or tuple(last_real.shape) != tuple(video.shape[2:]):
        raise ValueError(
            f"imagined motion takes video [N, K, C, H, W] and the last real frame [C, H, W], "
            f"got {tuple(video.shape)} and {tuple(last_real.shape)}"
        )
    video = video.detach().to(torch.float64)
    first = last_real.detach().to(torch.float64).expand_as(video[:, :1])
    steps = torch.diff(torch.cat([first, video], dim=1), dim=1)
    return -(steps**2).mean(dim=(1, 2, 3, 4))
