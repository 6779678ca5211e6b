"""Action path effort: how hard the action denoiser had to work, per unit of solver step.

    s_a = sum_q mean[(x_{q+1} - x_q)^2] / (|sigma_{q+1} - sigma_q| + eps)

Lower is better: a smoother, more direct action generation path. It is a relative score among
candidates that share the same conditioning; its scale means nothing across steps.
"""

from __future__ import annotations

import torch
from torch import Tensor

from wcd.flow import FlowTrace


def path_effort(trace: FlowTrace, eps: float = 1e-8) -> Tensor:
    """Path effort of each candidate's action denoising trace: -> [N] float64."""
    if trace.states is None:
        raise ValueError("path effort needs the action trace states (sample with keep_states=True)")
    states = trace.states.to(torch.float64)
    steps = (states[1:] - states[:-1]).flatten(2).pow(2).mean(-1)  # [Q, N]
    dsigma = (trace.sigmas[1:] - trace.sigmas[:-1]).abs().to(torch.float64)  # [Q]
    return (steps / (dsigma[:, None] + eps)).sum(0)
