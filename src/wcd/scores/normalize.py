"""Per-step normalization of scores across the N candidates, fusion, and the argmin choice.

Every edge case has a defined answer, and none of them produces a NaN choice:
- N = 1 or zero spread: all z-scores are 0 (the score carries no information at this step).
- non-finite scores: a RuntimeWarning; the z-scores are computed over the finite candidates and
  the non-finite ones rank last (z = max finite z + 1); if none is finite, all are 0.
"""

from __future__ import annotations

import warnings

import torch
from torch import Tensor


def zscore(scores: Tensor, eps: float = 1e-6, name: str = "score") -> Tensor:
    """(s - mean) / (std + eps) across candidates: [N] -> [N] float64, never NaN."""
    s = torch.as_tensor(scores, dtype=torch.float64).flatten()
    if s.numel() < 1:
        raise ValueError(f"{name}: no candidates to normalize")
    finite = torch.isfinite(s)
    z = torch.zeros_like(s)
    if not finite.all():
        warnings.warn(
            f"{name}: {int((~finite).sum())} of {s.numel()} candidates have non-finite scores; "
            "they rank last",
            RuntimeWarning,
            stacklevel=2,
        )
    if finite.sum() >= 2:
        vals = s[finite]
        std = vals.std(unbiased=False)
        z[finite] = (vals - vals.mean()) / (std + eps)
    if not finite.all():
        z[~finite] = (z[finite].max() + 1.0) if finite.any() else 0.0
    return z


def fuse(video: Tensor, action: Tensor, lam: float) -> Tensor:
    """c_n = lambda * video_n + (1 - lambda) * action_n on z-scored inputs: [N] -> [N]."""
    if not 0.0 <= lam <= 1.0:
        raise ValueError(f"the fusion weight lambda must be in [0, 1], got {lam}")
    return lam * video + (1.0 - lam) * action


def argmin_choice(scores: Tensor) -> int:
    """Index of the lowest score; ties go to the lowest index (deterministic)."""
    s = torch.as_tensor(scores, dtype=torch.float64)
    if not torch.isfinite(s).all():
        raise ValueError("argmin_choice got non-finite scores; normalize them first")
    return int(torch.argmin(s).item())
