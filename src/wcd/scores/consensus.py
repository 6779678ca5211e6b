"""Consensus: how central a candidate is among the step's N candidates.

    s_c(x)_n = mean_{m != n} mean_entries (x_n - x_m)^2

Lower is better: the medoid of the candidates wins, the choice that recent best-of-N work on VLAs
and WAMs reports gains from (the candidate most others agree with, not an outlier of the
sampler's noise). Two spaces: the action chunks (`action_consensus`) and the imagined latent
futures (`latent_consensus`, a compatibility consensus among the futures). Reward-free; whether
centrality tracks progress is a measurement (``wcd testbed score``).
"""

from __future__ import annotations

import torch
from torch import Tensor


def consensus(x: Tensor) -> Tensor:
    """Mean squared distance of each candidate to the others: [N, ...] -> [N] float64 (0 for a
    single candidate)."""
    n = x.shape[0]
    if n < 2:
        return torch.zeros(n, dtype=torch.float64)
    flat = x.detach().to(torch.float64).flatten(1)
    # sum_m |x_n - x_m|^2 = N |x_n - mean|^2 + sum_m |x_m - mean|^2: O(N D), no N x N table
    centred = (flat - flat.mean(dim=0)).pow(2).sum(dim=1)
    return (n * centred + centred.sum()) / ((n - 1) * flat.shape[1])
