"""Planning-time features phi of each candidate, the online predictor's input.

Everything here comes out of ordinary video sampling, so it costs nothing extra:
- dynamics: the log velocity-norm sequence of the video denoising, [R];
- motion: the imagined latent frames pooled over space, [K, C], and the pooled RMS of the frame
  differences (the first one against the last real latent frame), [K, C].
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from wcd.wam.protocol import Candidates, WAMSpec


@dataclass
class Features:
    """phi for N candidates."""

    dynamics: Tensor
    """[N, R] log RMS velocity per video solver step."""
    motion: Tensor
    """[N, 2 K C] pooled future latents, then pooled frame-difference RMS."""

    @property
    def n(self) -> int:
        return int(self.dynamics.shape[0])

    def select(self, index: int | list[int]) -> Features:
        idx = torch.as_tensor([index] if isinstance(index, int) else index, dtype=torch.long)
        return Features(dynamics=self.dynamics[idx], motion=self.motion[idx])


def feature_dims(spec: WAMSpec) -> tuple[int, int, int]:
    """The sizes of phi and of the predictor's output for a backbone: (R video solver steps,
    2 K C motion features, K predicted per-frame errors). The online predictor and its saved
    state are built for exactly these sizes."""
    k, c = spec.latent_shape[:2]
    return (spec.video_schedule.steps, 2 * k * c, k)


def candidate_features(candidates: Candidates, last_real: Tensor | None) -> Features:
    """phi of every candidate.

    Args:
        candidates: the step's candidates (video [N, K, C, H, W] and its trace).
        last_real: [C, H, W] the last committed real latent frame, or None at episode start
            (the first difference is then taken against the first imagined frame, i.e. zero).
    """
    video = candidates.video.detach().to(torch.float32)
    n = video.shape[0]
    dynamics = torch.log(candidates.video_trace.velocity_norms.T.to(torch.float32) + 1e-8)
    pooled = video.mean(dim=(-2, -1))  # [N, K, C]
    prev = video[:, :1] if last_real is None else last_real.to(video).expand(n, 1, *video.shape[2:])
    diffs = torch.diff(torch.cat([prev, video], dim=1), dim=1)  # [N, K, C, H, W]
    diff_rms = diffs.pow(2).mean(dim=(-2, -1)).sqrt()  # [N, K, C]
    motion = torch.cat([pooled.flatten(1), diff_rms.flatten(1)], dim=1)
    return Features(dynamics=dynamics, motion=motion)
