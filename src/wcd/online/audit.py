"""Delayed self-verification: the real observation audits the executed imagination.

    e_k = MSE(z_hat_{n*, k}, E(o_k)) per latent frame,   b_m = mean_k e_k,
    lambda_{m+1} = lambda_base * min(1, mean(b_1 .. b_{m-1}) / max(b_m, eps_b)).

Self-supervised: no reward, no success detector. The fusion weight is episode-local: it starts at
lambda_base each episode and, once mismatches are known, trusts the video score less whenever the
latest mismatch exceeds the episode's running mean.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import Tensor


def observed_frames(frames: int, real: int, trailing: bool) -> slice:
    """Which of a chunk's `frames` imagined frames the `real` observed ones stand for: the first
    ones, or the last ones where the observation is the chunk's trailing frames."""
    return slice(frames - real, frames) if trailing else slice(0, real)


def frame_errors(imagined: Tensor, real: Tensor, trailing: bool = False) -> Tensor:
    """Per-frame MSE between imagined and real latent frames.

    Args:
        imagined: [K, C, H, W] (one candidate) or [N, K, C, H, W] (several).
        real: [K', C, H, W] with K' <= K real frames (an episode may end mid-chunk); frames
            beyond K' are compared with nothing and come back as NaN.
        trailing: the real frames are the chunk's last K' frames instead of its first (a
            client that reports only the observation after the whole chunk); the frames before
            them come back as NaN.

    Returns:
        [K] or [N, K] float64 errors, NaN where no real frame exists.
    """
    single = imagined.ndim == 4
    z = imagined.unsqueeze(0) if single else imagined
    k = z.shape[1]
    if real.ndim != 4 or tuple(real.shape[1:]) != tuple(z.shape[2:]):
        raise ValueError(
            f"real latents must be [K', {', '.join(map(str, z.shape[2:]))}], got {tuple(real.shape)}"
        )
    if not 1 <= real.shape[0] <= k:
        raise ValueError(f"expected between 1 and {k} real latent frames, got {real.shape[0]}")
    if not torch.isfinite(real).all():
        raise ValueError("real latents contain non-finite values")
    errors = torch.full((z.shape[0], k), float("nan"), dtype=torch.float64)
    part = observed_frames(k, real.shape[0], trailing)
    diff = z[:, part].to(torch.float64) - real.to(torch.float64).unsqueeze(0)
    errors[:, part] = diff.pow(2).flatten(2).mean(-1)
    return errors[0] if single else errors


@dataclass
class FusionWeight:
    """The episode-local fusion weight lambda and the backward errors it is driven by."""

    base: float = 0.5
    """lambda_base."""
    eps: float = 1e-8
    """eps_b, the floor of the current backward error in the ratio."""
    history: list[float] = field(default_factory=list)
    """Backward errors b_1 .. b_m of this episode."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.base <= 1.0:
            raise ValueError(f"lambda_base must be in [0, 1], got {self.base}")

    @property
    def value(self) -> float:
        """lambda for the next decision step."""
        if len(self.history) < 2:
            return self.base
        *previous, current = self.history
        ratio = (sum(previous) / len(previous)) / max(current, self.eps)
        return self.base * min(1.0, ratio)

    def update(self, backward_error: float) -> float:
        """Record b_m and return lambda_{m+1}."""
        if not math.isfinite(backward_error) or backward_error < 0:
            raise ValueError(
                f"backward error must be a finite non-negative number, got {backward_error}"
            )
        self.history.append(float(backward_error))
        return self.value

    def reset(self) -> None:
        self.history.clear()
