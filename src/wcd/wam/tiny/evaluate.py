"""Closed-loop episodes of a planner over a TinyWAM in a Meta-World environment.

    env = MetaWorldEnv("drawer-close")
    planner = Planner(load_model(), PlannerConfig(n_candidates=8, selector="wcd"))
    result = run_episode(planner, env, seed=0, scene="hard")
    result.success, result.steps, result.decisions[0].record.scores

One decision executes a whole action chunk of L = K * stride actions; the real key frames handed
back to the planner are those observed after actions stride - 1, 2 stride - 1, ... of the chunk
(the frames the imagined latent frames stand for). If the episode ends inside a chunk, the key
frames that exist are passed, or the last observed frame when none does.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from wcd.planner import Planner, StepRecord
from wcd.wam.protocol import Observation


@dataclass
class DecisionLog:
    """One decision step of an episode, as run."""

    record: StepRecord
    """The planner's record (scores, chosen index, backward errors, timings)."""
    imagined: torch.Tensor | None
    """[N, K, C, s, s] every candidate's imagined latent chunk (kept when asked)."""
    real_frames: np.ndarray
    """uint8 [K', H, W, 3] the real key frames observed after the chunk."""
    before: np.ndarray
    """uint8 [H, W, 3] the last real frame before the chunk ran."""


@dataclass
class EpisodeResult:
    """The outcome of one closed-loop episode."""

    task: str
    scene: str
    seed: int
    success: bool
    steps: int
    """Environment steps executed."""
    seconds: float
    decisions: list[DecisionLog] = field(default_factory=list)

    @property
    def decision_seconds(self) -> list[float]:
        return [d.record.timings.get("total", math.nan) for d in self.decisions]


def key_frame_indices(n: int, stride: int, frames: int) -> list[int]:
    """Indices (into the n frames observed along a chunk) of the latent frames' real frames."""
    idx = [k * stride - 1 for k in range(1, frames + 1) if k * stride - 1 < n]
    return idx or [n - 1]


def run_episode(
    planner: Planner,
    env: Any,
    seed: int,
    scene: str = "easy",
    *,
    keep: bool = False,
    max_steps: int | None = None,
) -> EpisodeResult:
    """Run one episode of `env.task` with `planner` from `env.reset(seed=seed)`.

    Args:
        planner: a planner over a backbone whose spec matches the environment (64x64, 4-D actions).
        env: a `wcd.envs.MetaWorldEnv` (anything with reset/step_chunk and a `task`).
        seed: the episode seed of both the environment and the planner.
        scene: "easy" or "hard".
        keep: keep every candidate's imagined latents and the real frames (for pictures).
        max_steps: stop after this many environment steps (default: the environment's budget).
    """
    spec = planner.model.spec
    stride = spec.chunk_length // spec.frames_per_chunk
    t0 = time.perf_counter()
    obs, _ = env.reset(seed=int(seed), options={"scene": scene})
    planner.reset(env.task, seed=int(seed))
    decision = planner.act(Observation(frames=obs["image"][None], state=obs["state"][None]))
    last = obs["image"]
    steps, success = 0, False
    result = EpisodeResult(
        task=env.task, scene=scene, seed=int(seed), success=False, steps=0, seconds=0
    )
    while True:
        actions = decision.actions
        if max_steps is not None:
            actions = actions[: max(max_steps - steps, 1)]
        chunk = env.step_chunk(actions)
        steps += chunk.n
        success = success or bool(chunk.successes.any())
        idx = key_frame_indices(chunk.n, stride, spec.frames_per_chunk)
        record = planner.observe(
            Observation(frames=chunk.frames[idx], state=chunk.states[idx]),
            executed_actions=actions[: chunk.n],
        )
        result.decisions.append(
            DecisionLog(
                record=record,
                imagined=decision.candidates.video.detach().clone() if keep else None,
                real_frames=chunk.frames[idx] if keep else chunk.frames[:0],
                before=last if keep else last[:0],
            )
        )
        last = chunk.frames[-1]
        if chunk.done or success or (max_steps is not None and steps >= max_steps):
            break
        decision = planner.act()
    result.success, result.steps = success, steps
    result.seconds = time.perf_counter() - t0
    return result


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95 % by default)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))
