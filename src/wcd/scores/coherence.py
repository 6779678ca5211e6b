"""Backward coherence: how far a candidate's first actions are from what was just executed.

    s_c = mean_{l < m, a} (a_{l, a} - a_prev_a)^2

with a_prev the last action executed of the previous chunk. Lower is better: the candidate that
continues the motion the robot is in, rather than switching to another mode of the policy, as
Bidirectional Decoding's backward coherence prefers (Liu et al. 2024). Before the first chunk of
an episode there is nothing to continue, and every candidate scores 0.
"""

from __future__ import annotations

import torch
from torch import Tensor


def backward_coherence(actions: Tensor, previous: Tensor | None, m: int = 2) -> Tensor:
    """Mean squared difference of each candidate's first `m` actions from `previous`.

    Args:
        actions: [N, L, A] the candidates' action chunks.
        previous: [A] the last executed action, or None at an episode's first step.
        m: actions compared per candidate (all L if the chunk is shorter).

    Returns:
        [N] float64, zeros when `previous` is None.
    """
    if m < 1:
        raise ValueError(f"the coherence compares m >= 1 actions, got {m}")
    a = actions.detach().to(torch.float64)
    if previous is None:
        return torch.zeros(a.shape[0], dtype=torch.float64)
    prev = torch.as_tensor(previous).detach().to(torch.float64).flatten()
    if prev.numel() != a.shape[-1]:
        raise ValueError(
            f"the last executed action has {prev.numel()} values, the candidates {a.shape[-1]}"
        )
    return (a[:, :m] - prev).pow(2).flatten(1).mean(1)
