"""Imagined lookahead: each candidate's future imagined further, chunk after chunk.

    ahead = imagine_ahead(model, cache, candidates, chunks=2, seed=seed, step=step)
    # [N, 2 K, C, H, W]: the candidate's own chunk, then one more imagined from it

A candidate's imagined chunk and its actions are committed to a copy of the cache, as if they
had been observed (no proprioception comes with them: the backbone keeps the last real one), and
the base policy's next chunk is imagined from there, `chunks - 1` times. A rule then scores the
far future: how much it moves (`lookahead_motion`, as `wcd.scores.motion` over the whole
horizon) or how far along the demonstrations its last frame looks (`lookahead_progress`, with
the demonstration-progress head). Caches are never written in place, so the branches cost only
their sampling: N x (chunks - 1) single-candidate proposals a decision. A backbone declares that
an imagined chunk may be committed so (`WAMSpec.imagines_ahead`).
"""

from __future__ import annotations

import torch
from torch import Tensor

from wcd.flow import sample
from wcd.wam.protocol import CacheStacking, Candidates, WorldActionModel
from wcd.wam.sampling import candidate_noise, propose


def sample_video(model: WorldActionModel, cache: object, noise: Tensor) -> Tensor:
    """The video flow alone from `noise` [M, K, C, H, W] -> imagined latents [M, K, C, H, W]."""
    video, _ = sample(
        lambda x, s: model.video_velocity(cache, x, s),
        noise,
        model.spec.video_schedule,
        keep_states=False,
    )
    return video


def imagine_ahead(
    model: WorldActionModel,
    cache: object,
    candidates: Candidates,
    chunks: int,
    seed: int,
    step: int,
) -> Tensor:
    """[N, chunks * K, C, H, W]: each candidate's imagined chunk followed by `chunks - 1` chunks
    imagined after committing it (noise from the episode `seed` and `step`, one stream per
    candidate and horizon)."""
    spec = model.spec
    if not spec.imagines_ahead:
        raise ValueError(f"the backbone {spec.name} does not declare imagines_ahead")
    if chunks < 1:
        raise ValueError(f"the lookahead needs chunks >= 1, got {chunks}")
    n = candidates.n
    branches = [cache] * n
    video, actions = candidates.video.detach(), candidates.actions.detach()
    frames = [video]
    for h in range(1, chunks):
        branches = [model.commit(b, video[i], None, actions[i]) for i, b in enumerate(branches)]
        last = h == chunks - 1
        if isinstance(model, CacheStacking):  # the N branches in one batch
            video, actions = _next_chunk(
                model, model.stack_caches(branches), seed, step, n, h, last
            )
        else:
            rows = [
                _next_chunk(model, b, seed, step, n, h, last, slice(i, i + 1))
                for i, b in enumerate(branches)
            ]
            video = torch.cat([v for v, _ in rows])
            actions = torch.cat([a for _, a in rows])
        frames.append(video)
    return torch.cat(frames, dim=1)


def _next_chunk(
    model: WorldActionModel,
    cache: object,
    seed: int,
    step: int,
    n: int,
    h: int,
    last: bool,
    rows: slice = slice(None),
) -> tuple[Tensor, Tensor]:
    """The `rows` of the N candidates' chunk h ahead: video [M, K, C, H, W] and actions [M, L, A]
    (empty where `last`: the last chunk's actions are never committed, its video is all a rule
    reads)."""
    spec = model.spec
    noise = candidate_noise(seed, step, n, spec.latent_shape, f"lookahead-video-{h}")[rows]
    if last:
        return sample_video(model, cache, noise).detach(), torch.empty(0)
    action_noise = candidate_noise(seed, step, n, spec.action_shape, f"lookahead-action-{h}")[rows]
    ahead = propose(model, cache, noise, action_noise, keep_video_states=False)
    return ahead.video.detach(), ahead.actions.detach()
