"""What one audited step teaches the online predictor: its labelled rows.

The paper labels the executed candidate with its imagined frames' errors against the real ones
(`PredictorConfig.target` mismatch); `label_all_candidates` labels every candidate so. Aimed at
progress (demo-progress), the executed candidate's label is minus the demonstration-progress
head's gain on each real frame over the last real frame before the chunk.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from wcd.online.audit import observed_frames
from wcd.online.predictor import PredictorConfig
from wcd.scores.demo_progress import ProgressHead
from wcd.scores.features import Features


def step_labels(
    config: PredictorConfig,
    features: Features,
    errors: Tensor,
    chosen: int,
    progress: tuple[ProgressHead, str, Tensor, Tensor] | None = None,
    trailing: bool = False,
) -> tuple[Features, Tensor]:
    """The rows one step adds to the predictor's buffer: (features [B], labels [B, K]).

    Args:
        features: the step's N candidates' features.
        errors: [N, K] every candidate's frame errors against the real frames (`frame_errors`).
        chosen: the executed candidate.
        progress: for target demo-progress, the head, the task, the last real latent frame
            before the chunk [C, H, W] and the real latent frames [K', C, H, W].
        trailing: as in `frame_errors`.
    """
    if config.label_all_candidates:
        return usable_rows(features, errors)
    if config.target == "demo-progress":
        if progress is None:
            raise ValueError("target demo-progress labels with a progress head; none was given")
        head, task, last_real, real = progress
        start = float(head.score(last_real.unsqueeze(0), task)[0])
        gains = progress_labels(head.score(real, task), start, errors.shape[1], trailing)
        return usable_rows(features.select(chosen), gains.unsqueeze(0))
    return usable_rows(features.select(chosen), errors[chosen].unsqueeze(0))


def usable_rows(features: Features, labels: Tensor) -> tuple[Features, Tensor]:
    """The rows a buffer can learn from: finite features and at least one finite label (a
    candidate that imagined NaN, or whose frames all came after the episode's end, teaches
    nothing and would turn the predictor's weights into NaN). The buffer reads an inf label as
    unobserved (`ReplayBuffer.add`).

    Args:
        features: B candidates' features.
        labels: [B, K] their labels.
    Returns:
        (features [B'], labels [B', K]), B' <= B."""
    keep = (
        features.dynamics.isfinite().all(dim=1)
        & features.motion.isfinite().all(dim=1)
        & labels.isfinite().any(dim=1)
    )
    index = torch.nonzero(keep).flatten().tolist()
    return features.select(index), labels[keep]


def progress_labels(progress: Tensor, start: float, frames: int, trailing: bool = False) -> Tensor:
    """The labels of a predictor aimed at progress (`PredictorConfig.target` demo-progress):
    minus each real frame's demonstration progress gain over the last real frame before the
    chunk, placed as `frame_errors` places errors.

    Args:
        progress: [K'] the progress head's value of the K' real latent frames.
        start: its value of the last real frame before the chunk.
        frames: K, the imagined frames per candidate.
        trailing: as in `frame_errors`.

    Returns:
        [K] float64, NaN where no real frame exists.
    """
    kr = progress.shape[0] if progress.ndim == 1 else -1
    if not 1 <= kr <= frames:
        raise ValueError(
            f"expected [K'] progress values with 1 <= K' <= {frames}, got {tuple(progress.shape)}"
        )
    if not (torch.isfinite(progress).all() and math.isfinite(start)):
        raise ValueError("progress values must be finite")
    labels = torch.full((frames,), float("nan"), dtype=torch.float64)
    part = observed_frames(frames, kr, trailing)
    labels[part] = float(start) - progress.to(torch.float64)
    return labels
