"""Sampling N candidates from a backbone: video flow, then the action flow conditioned on it.

The candidates of one decision step are one batch: the cache is shared, only the denoisers are
widened to N. Noise is an explicit argument; `candidate_noise` derives it per candidate from a
seed, so candidate n of an N-candidate step is the same sample as candidate n of any larger N
(paired comparisons across N and across selectors).
"""

from __future__ import annotations

import torch
from torch import Tensor

from wcd.base.seeds import derive_seed
from wcd.flow import StepEvaluator, StepHook, sample
from wcd.wam.protocol import Cache, Candidates, WorldActionModel, check_latents


def candidate_noise(seed: int, step: int, n: int, shape: tuple[int, ...], stream: str) -> Tensor:
    """[n, *shape] standard normal noise, candidate i drawn from derive_seed(seed, step, i, stream)."""
    if n < 1:
        raise ValueError(f"the number of candidates must be >= 1, got {n}")
    rows = []
    for i in range(n):
        g = torch.Generator().manual_seed(derive_seed(seed, step, i, stream))
        rows.append(torch.randn(shape, generator=g))
    return torch.stack(rows)


def propose(
    model: WorldActionModel,
    cache: Cache,
    video_noise: Tensor,
    action_noise: Tensor,
    *,
    keep_video_states: bool = True,
    video_hook: StepHook | None = None,
    video_grad: bool = False,
    video_evaluate: StepEvaluator | None = None,
    action_samples: int = 1,
) -> Candidates:
    """Sample the candidates of one decision step.

    Args:
        model: the backbone.
        cache: its causal cache C_m, shared by all candidates.
        video_noise: [N, K, C, H, W] initial video noise.
        action_noise: [N * action_samples, L, A] initial action noise, candidate by candidate.
        action_samples: k, action-flow samples per imagined future; above 1, each candidate's
            actions are the mean of its k samples (the action flow's own noise averaged away)
            and its action trace is its first sample's.
        keep_video_states: keep x_r of the video flow (needed by replayed surprisal).
        video_hook, video_grad, video_evaluate: passed to `wcd.flow.sample` for the video flow
            (fused surprisal: a hook with gradients, or an estimator that evaluates the velocity).
    """
    spec = model.spec
    check_latents("video_noise", video_noise, spec.latent_shape)
    check_latents("action_noise", action_noise, spec.action_shape)
    k = int(action_samples)
    if k < 1:
        raise ValueError(f"action_samples must be >= 1, got {action_samples}")
    if video_noise.shape[0] * k != action_noise.shape[0]:
        raise ValueError(
            f"video_noise and action_noise disagree on N: {video_noise.shape[0]} futures with "
            f"{k} action samples each need {video_noise.shape[0] * k}, got {action_noise.shape[0]}"
        )
    video, video_trace = sample(
        lambda x, s: model.video_velocity(cache, x, s),
        video_noise,
        spec.video_schedule,
        keep_states=keep_video_states,
        hook=video_hook,
        grad=video_grad,
        evaluate=video_evaluate,
    )
    condition = model.prepare_actions(cache, video if k == 1 else video.repeat_interleave(k, 0))
    actions, action_trace = sample(
        lambda x, s: model.action_velocity(condition, x, s),
        action_noise,
        spec.action_schedule,
        keep_states=True,
    )
    if k > 1:
        actions = actions.reshape(video.shape[0], k, *actions.shape[1:]).mean(dim=1)
        action_trace = action_trace.select(torch.arange(0, action_noise.shape[0], k))
    return Candidates(
        video=video, actions=actions, video_trace=video_trace, action_trace=action_trace
    )
