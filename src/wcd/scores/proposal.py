"""A decision step's N candidates, with their video flow surprisal when it is asked for.

With a fused surprisal mode the divergence estimator evaluates the video velocity during the
sampling itself (one pass); in replay mode the video trace is kept and the divergence replayed
after it. Candidate noise and probes are drawn from the episode seed and the step, so a step's
candidates do not depend on what else is computed.
"""

from __future__ import annotations

import time
from typing import Any, Literal

import torch

from wcd.base.seeds import derive_seed
from wcd.scores.surprisal import (
    Surprisal,
    SurprisalAccumulator,
    SurprisalConfig,
    draw_probes,
    replay_surprisal,
)
from wcd.wam.protocol import Candidates, WorldActionModel
from wcd.wam.sampling import candidate_noise, propose

Proposal = Literal["independent", "shared-action", "mean-action"]
PROPOSALS: tuple[str, ...] = ("independent", "shared-action", "mean-action")
"""How a step's candidates are drawn: independent video and action noise (the paper);
shared-action, one action-flow noise for all, so that they differ only by what they imagine
(candidate 0 stays Base's sample); mean-action, each candidate's actions the mean of k
action-flow samples conditioned on its imagined future."""


def sample_candidates(
    model: WorldActionModel,
    cache: Any,
    n: int,
    config: SurprisalConfig,
    seed: int,
    step: int,
    want_surprisal: bool,
    timings: dict[str, float],
    proposal: Proposal = "independent",
    action_samples: int = 4,
) -> tuple[Candidates, Surprisal | None]:
    """The step's `n` candidates from `cache` and, when asked, their video surprisal (fused or
    replayed); the seconds spent go into `timings` ("sampling", "surprisal"). `proposal` says
    how they are drawn (`PROPOSALS`), `action_samples` is mean-action's k."""
    spec = model.spec
    video_noise = candidate_noise(seed, step, n, spec.latent_shape, "video")
    k = action_samples if proposal == "mean-action" else 1
    if proposal == "shared-action":
        # candidate 0's action noise for all: they differ only by what they imagine
        one = candidate_noise(seed, step, 1, spec.action_shape, "action")
        action_noise = one.repeat(n, *([1] * len(spec.action_shape)))
    elif proposal == "mean-action":
        action_noise = candidate_noise(seed, step, n * k, spec.action_shape, "mean-action")
    elif proposal == "independent":
        action_noise = candidate_noise(seed, step, n, spec.action_shape, "action")
    else:
        raise ValueError(f"proposal must be one of {PROPOSALS}, got {proposal!r}")
    probes = None
    if want_surprisal and config.mode != "exact":
        g = torch.Generator().manual_seed(derive_seed(seed, step, "probes"))
        probes = draw_probes(n, spec.latent_shape, config, g)
    fused = want_surprisal and config.mode != "replay"
    accumulator = SurprisalAccumulator(config, probes, spec.video_schedule.steps) if fused else None

    t0 = time.perf_counter()
    candidates = propose(
        model,
        cache,
        video_noise,
        action_noise,
        keep_video_states=want_surprisal and not fused,
        # the estimator evaluates the video velocity itself (with gradients, forward-mode
        # tangents or a widened batch at the probed steps, plainly at the others)
        video_evaluate=None if accumulator is None else accumulator.evaluate,
        action_samples=k,
    )
    timings["sampling"] = time.perf_counter() - t0
    if not want_surprisal:
        return candidates, None
    t0 = time.perf_counter()
    if accumulator is not None:
        surprisal = accumulator.result(video_noise, candidates.video_trace.sigmas)
        # the divergence VJPs ran inside sampling: book them under surprisal
        timings["sampling"] -= accumulator.seconds
        timings["surprisal"] = accumulator.seconds + time.perf_counter() - t0
    else:
        surprisal = replay_surprisal(
            lambda x, s: model.video_velocity(cache, x, s),
            candidates.video_trace,
            config,
            probes,
        )
        timings["surprisal"] = time.perf_counter() - t0
    return candidates, surprisal
