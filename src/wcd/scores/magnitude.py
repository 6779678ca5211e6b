"""Action magnitude: how decisively a candidate acts.

    s_m = - mean_{l, a} |a_{l, a}|

Lower is better, so the candidate with the largest mean absolute action wins. A reward-free
signal measured on the branch-outcome testbed: among candidates of one step, the one that moves
least is the easiest to imagine truly and, on the tasks where the branches' outcomes differ,
often the one that makes no progress.
"""

from __future__ import annotations

import torch
from torch import Tensor


def action_magnitude(actions: Tensor) -> Tensor:
    """Minus the mean absolute action of each candidate's chunk: [N, L, A] -> [N] float64."""
    return -actions.detach().to(torch.float64).abs().flatten(1).mean(1)
