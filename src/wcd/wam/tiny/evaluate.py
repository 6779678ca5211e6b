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

from wcd.envs.chunk import execute_key_frames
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
    sampling_seconds: list[float] = field(default_factory=list)
    """Seconds of candidate sampling per decision step (`run_base_episode` only)."""

    @property
    def decision_seconds(self) -> list[float]:
        return [d.record.timings.get("total", math.nan) for d in self.decisions]


def make_env(wam: Any, task: str, **overrides: Any) -> Any:
    """A `wcd.envs.MetaWorldEnv` for `task` that renders what `wam` was trained on (its camera)."""
    from wcd.envs import MetaWorldEnv

    camera = getattr(wam, "camera", None)
    if camera is not None:
        overrides.setdefault("camera", camera)
    return MetaWorldEnv(task, **overrides)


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
        env: a `wcd.envs.MetaWorldEnv` (anything with reset, step(action, render=), render()
            and a `task`).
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
        chunk, key_frames, key_states = execute_key_frames(
            env, actions, stride, spec.frames_per_chunk
        )
        steps += chunk.n
        success = success or bool(chunk.successes.any())
        record = planner.observe(
            Observation(frames=key_frames, state=key_states), executed_actions=actions[: chunk.n]
        )
        result.decisions.append(
            DecisionLog(
                record=record,
                imagined=decision.candidates.video.detach().clone() if keep else None,
                real_frames=key_frames if keep else key_frames[:0],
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


# ---------------------------------------------------------------------- branching at a prefix


@dataclass
class BranchResult:
    """The N candidates of one prefix, each executed from the same simulator state."""

    task: str
    scene: str
    seed: int
    prefix: int
    """Decision steps run by the base policy before the branch point."""
    hindsight: list[float]
    """[N] each candidate's imagined chunk against the real key frames it produced (mean MSE)."""
    success: list[bool]
    """[N] whether the episode, finished by the base policy from that branch, succeeded."""
    steps: list[int]
    """[N] environment steps of each finished branch."""
    action_spread: float
    """Mean over action entries of the std across the N candidates' action chunks."""


def _base_chunk(wam: Any, cache: Any, seed: int, step: int, n: int = 1) -> Any:
    """The base policy's candidates: the planner's noise streams, so candidate 0 is Base's."""
    from wcd.wam.sampling import candidate_noise, propose

    spec = wam.spec
    return propose(
        wam,
        cache,
        candidate_noise(seed, step, n, spec.latent_shape, "video"),
        candidate_noise(seed, step, n, spec.action_shape, "action"),
        keep_video_states=False,
    )


def _execute(wam: Any, env: Any, cache: Any, actions: np.ndarray) -> tuple[Any, Any, torch.Tensor]:
    """Run a chunk; commit what was seen. Returns (chunk result, new cache, real key latents)."""
    spec = wam.spec
    stride = spec.chunk_length // spec.frames_per_chunk
    chunk, key_frames, key_states = execute_key_frames(env, actions, stride, spec.frames_per_chunk)
    latents = wam.encode(key_frames)
    cache = wam.commit(
        cache, latents, torch.as_tensor(key_states), torch.as_tensor(actions[: chunk.n])
    )
    return chunk, cache, latents


def _start(wam: Any, env: Any, seed: int, scene: str, max_steps: int | None) -> tuple[Any, int]:
    """Reset the environment and a fresh cache holding its first frame; also the step budget."""
    obs, _ = env.reset(seed=int(seed), options={"scene": scene})
    cache = wam.commit(
        wam.reset(env.task),
        wam.encode(obs["image"][None]),
        torch.as_tensor(obs["state"][None]),
        None,
    )
    return cache, max_steps if max_steps is not None else env.config.max_steps


def branch_prefix(
    wam: Any, env: Any, seed: int, scene: str, prefix: int, n: int = 8, max_steps: int | None = None
) -> BranchResult | None:
    """Run Base for `prefix` decision steps, then execute each of `n` candidates from the same
    simulator state (snapshot/restore), measure its hindsight error, and finish every branch with
    Base. None if the episode ended before the prefix."""
    from wcd.online.audit import frame_errors

    cache, budget = _start(wam, env, seed, scene, max_steps)
    steps = 0
    for m in range(prefix):
        c = _base_chunk(wam, cache, seed, m)
        chunk, cache, _ = _execute(wam, env, cache, c.actions[0].numpy())
        steps += chunk.n
        if chunk.done or chunk.successes.any():
            return None
    cands = _base_chunk(wam, cache, seed, prefix, n)
    snap = env.snapshot()
    hindsight, success, lengths = [], [], []
    for i in range(n):
        env.restore(snap)
        chunk, branch_cache, real = _execute(wam, env, cache, cands.actions[i].numpy())
        err = frame_errors(cands.video[i], real)
        hindsight.append(float(torch.nanmean(err)))
        done, ok, t = chunk.done, bool(chunk.successes.any()), steps + chunk.n
        m = prefix + 1
        while not (done or ok) and t < budget:
            # Base continues from the branch with the episode's own noise stream
            c = _base_chunk(wam, branch_cache, seed, m)
            chunk, branch_cache, _ = _execute(wam, env, branch_cache, c.actions[0].numpy())
            done, ok, t, m = chunk.done, bool(chunk.successes.any()), t + chunk.n, m + 1
        success.append(ok)
        lengths.append(t)
    spread = float(cands.actions.std(dim=0).mean())
    return BranchResult(
        task=env.task,
        scene=scene,
        seed=int(seed),
        prefix=prefix,
        hindsight=hindsight,
        success=success,
        steps=lengths,
        action_spread=spread,
    )


def run_base_episode(
    wam: Any, env: Any, seed: int, scene: str = "easy", max_steps: int | None = None
) -> EpisodeResult:
    """Base (N = 1) without the planner's bookkeeping: the same actions as `run_episode` with
    `PlannerConfig(n_candidates=1, selector="random")` (same noise streams, candidate 0), minus
    the audit, features and predictor updates that Base does not use. For long measurements."""
    t0 = time.perf_counter()
    cache, budget = _start(wam, env, seed, scene, max_steps)
    steps, m, success = 0, 0, False
    seconds = []
    while steps < budget:
        t1 = time.perf_counter()
        actions = _base_chunk(wam, cache, seed, m).actions[0].numpy()[: budget - steps]
        seconds.append(time.perf_counter() - t1)
        chunk, cache, _ = _execute(wam, env, cache, actions)
        steps, m = steps + chunk.n, m + 1
        success = success or bool(chunk.successes.any())
        if chunk.done or success:
            break
    res = EpisodeResult(
        task=env.task, scene=scene, seed=int(seed), success=success, steps=steps, seconds=0.0
    )
    res.seconds = time.perf_counter() - t0
    res.sampling_seconds = seconds
    return res
