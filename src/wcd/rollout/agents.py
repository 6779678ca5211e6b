"""In-process agents: WCD's planner, and the backbone's base policy without the planner.

    agent = PlannerAgent(Planner(wam, PlannerConfig(n_candidates=8)), keep=True)
    episode = run_episode(agent, make_env(wam, "drawer-close"), seed=0, scene="hard")
    agent.decisions[0].record.scores

`BaseAgent` takes the actions of `PlannerAgent` over ``PlannerConfig(n_candidates=1,
selector="random")`` (the same noise streams, candidate 0) without the audit, features and
predictor updates that Base does not use: for long measurements and for finishing branches.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from wcd.planner import Decision, HindsightFn, Planner, StepRecord
from wcd.rollout.loop import Agent, ChunkOutcome
from wcd.wam.protocol import (
    Cache,
    Candidates,
    Observation,
    WorldActionModel,
    encode_observation,
)
from wcd.wam.sampling import candidate_noise, propose

if TYPE_CHECKING:
    from wcd.envs import MetaWorldEnv


def chunk_geometry(model: WorldActionModel) -> tuple[int, int, int]:
    """(stride, K, per_latent) of a backbone, an `Agent`'s arguments: control steps per latent
    frame, latent frames per chunk, and real frames per latent frame."""
    spec = model.spec
    return spec.chunk_length // spec.frames_per_chunk, spec.frames_per_chunk, spec.frames_per_latent


def make_env(model: WorldActionModel, task: str, **overrides: Any) -> MetaWorldEnv:
    """A `wcd.envs.MetaWorldEnv` for `task` that renders what `model` was trained on: the
    camera its spec names, if any, with its spec's `rendering` settings, and, for a backbone
    that encodes the camera image as it comes (an RGB `frame_shape`, no `ObservationComposer`),
    frames of that size."""
    from wcd.envs import MetaWorldEnv
    from wcd.wam.protocol import ObservationComposer

    spec = model.spec
    if spec.camera is not None:
        overrides.setdefault("camera", spec.camera)
    for name, value in spec.rendering:  # e.g. the multisampled view of LeRobot's environment
        overrides.setdefault(name, value)
    shape = tuple(spec.frame_shape)
    if len(shape) == 3 and shape[2] == 3 and not isinstance(model, ObservationComposer):
        overrides.setdefault("height", int(shape[0]))
        overrides.setdefault("width", int(shape[1]))
    return MetaWorldEnv(task, **overrides)


class HeldFrame:
    """The actions of latent frame 0 of an episode's first chunk, for a backbone that pins that
    frame to the initial observation (`WAMSpec.first_chunk_holds_observation`, LingBot-VA):
    they are never executed (LingBot-VA's clients skip them), yet the backbone commits the
    chunk's actions frame by frame, so they go back in front of what was executed."""

    def __init__(self, model: WorldActionModel, stride: int) -> None:
        self.on = model.spec.first_chunk_holds_observation
        self.stride = stride
        self.actions: np.ndarray | None = None

    def first_chunk(self, actions: np.ndarray) -> np.ndarray:
        """The first chunk's actions to execute: all but frame 0's, when held."""
        if not self.on:
            return actions
        self.actions = np.asarray(actions)[: self.stride]
        return np.asarray(actions)[self.stride :]

    def executed(self, executed: np.ndarray) -> np.ndarray:
        """The executed actions as the backbone commits them (frame 0's in front, once)."""
        if self.actions is None:
            return executed
        held, self.actions = self.actions, None
        return np.concatenate([held, np.asarray(executed, dtype=held.dtype)])


@dataclass
class DecisionLog:
    """One decision step of an episode, as run."""

    record: StepRecord
    """The planner's record (scores, chosen index, backward errors, timings)."""
    imagined: torch.Tensor | None
    """[N, K, C, s, s] every candidate's imagined latent chunk (kept when asked)."""
    real_frames: np.ndarray
    """uint8 [K', H, W, 3] the real key frames observed after the chunk (empty unless kept)."""
    before: np.ndarray
    """uint8 [H, W, 3] the last real frame before the chunk ran (empty unless kept)."""


class PlannerAgent(Agent):
    """WCD's planner as the agent of an episode.

    Args:
        planner: a planner over a backbone whose spec matches the environment.
        keep: keep every candidate's imagined latents and the real frames (for pictures).
        hindsight: the privileged hook passed to every `Planner.act` (Oracle-N, analyses).
    """

    reads_trailing = True

    def __init__(
        self, planner: Planner, *, keep: bool = False, hindsight: HindsightFn | None = None
    ) -> None:
        super().__init__(*chunk_geometry(planner.model))
        self.planner, self.keep, self.hindsight = planner, keep, hindsight
        self.held = HeldFrame(planner.model, self.stride)
        self._decisions: list[DecisionLog] = []
        self._decision: Decision | None = None
        self._before: np.ndarray = np.zeros((0, 0, 3), np.uint8)

    @property
    def decisions(self) -> list[DecisionLog]:
        """The episode's decision steps, in order (cleared by `start`), their records complete
        (the predictor's background training waited for)."""
        self.planner.settle()
        return self._decisions

    def start(self, task: str, seed: int, image: np.ndarray, state: np.ndarray) -> np.ndarray:
        self._decisions = []
        self.planner.reset(task, seed=seed)
        self._before = image
        first = Observation(frames=image[None], state=state[None])
        return self.held.first_chunk(self._act(first))

    def observe(self, outcome: ChunkOutcome) -> None:
        assert self._decision is not None, "observe() before start()"
        key_frames = outcome.key_frames
        if not len(key_frames):
            # the episode ended before the chunk's first whole latent frame (a backbone whose
            # latent frame stands for several real ones): nothing to audit, nothing follows
            self._before = outcome.chunk.frames[-1]
            return
        # one state per key frame; a backbone that takes none (LingBot-VA) gets none, since
        # its latent frames stand for several key frames each
        states = outcome.key_states if self.planner.model.spec.state_dim else None
        record = self.planner.observe(
            Observation(frames=key_frames, state=states),
            executed_actions=self.held.executed(outcome.executed),
            trailing=outcome.trailing,
        )
        keep = self.keep
        self._decisions.append(
            DecisionLog(
                record=record,
                imagined=self._decision.candidates.video.detach().clone() if keep else None,
                real_frames=key_frames if keep else key_frames[:0],
                before=self._before if keep else self._before[:0],
            )
        )
        self._before = outcome.chunk.frames[-1]

    def act(self) -> np.ndarray:
        return self._act(None)

    def finish(self) -> None:
        self.planner.finish_episode()  # a deferred update's last training, so records complete

    @property
    def decision(self) -> Decision | None:
        """The decision whose chunk runs next (its candidates, scores and record)."""
        return self._decision

    def _act(self, observation: Observation | None) -> np.ndarray:
        self._decision = self.planner.act(observation, self.hindsight)
        return self._decision.actions


class BaseAgent(Agent):
    """The backbone's base policy (N = 1, candidate 0 of the planner's noise streams), with
    only the bookkeeping Base needs: the cache.

    Args:
        model: the backbone.
    """

    def __init__(self, model: WorldActionModel) -> None:
        super().__init__(*chunk_geometry(model))
        self.model = model
        self.held = HeldFrame(model, self.stride)
        self.cache: Cache = None
        self.seed = 0
        self.step = 0
        """Decision steps taken in this episode (the next chunk's noise stream index)."""
        self.sampling_seconds: list[float] = []
        """Seconds of candidate sampling per decision step."""
        self.last_latents: torch.Tensor | None = None
        """[k, C, H, W] the latents of the key frames committed last."""

    def start(self, task: str, seed: int, image: np.ndarray, state: np.ndarray) -> np.ndarray:
        model = self.model
        self.seed, self.step, self.sampling_seconds = int(seed), 0, []
        latents, cache = encode_observation(model, model.reset(task), image[None])
        self.cache = model.commit(cache, latents, torch.as_tensor(state[None]), None)
        return self.held.first_chunk(self.act())

    def observe(self, outcome: ChunkOutcome) -> None:
        if not len(outcome.key_frames):
            return  # ended before the chunk's first whole latent frame: nothing follows
        latents, cache = encode_observation(self.model, self.cache, outcome.key_frames)
        self.cache = self.model.commit(
            cache,
            latents,
            torch.as_tensor(outcome.key_states),
            torch.as_tensor(self.held.executed(outcome.executed)),
        )
        self.step += 1
        self.last_latents = latents

    def act(self) -> np.ndarray:
        t0 = time.perf_counter()
        actions = self.candidates(1).actions[0].numpy()
        self.sampling_seconds.append(time.perf_counter() - t0)
        return actions

    def candidates(self, n: int) -> Candidates:
        """The planner's first n candidates at this step (candidate 0 is Base's)."""
        spec = self.model.spec
        return propose(
            self.model,
            self.cache,
            candidate_noise(self.seed, self.step, n, spec.latent_shape, "video"),
            candidate_noise(self.seed, self.step, n, spec.action_shape, "action"),
            keep_video_states=False,
        )

    @classmethod
    def following(cls, planner: Planner) -> BaseAgent:
        """The base policy at the planner's current decision step: its cache, episode seed and
        step, so that it goes on with the noise streams the planner's candidate 0 would use."""
        agent = cls(planner.model)
        agent.cache, agent.seed, agent.step = planner.cache, planner.episode_seed, planner.step
        return agent

    def fork(self) -> BaseAgent:
        """An agent that continues from this one's cache and step (caches are never written in
        place, so a shallow copy is an independent branch)."""
        twin = copy.copy(self)
        twin.sampling_seconds = list(self.sampling_seconds)
        twin.held = copy.copy(self.held)  # each branch commits the held frame-0 actions itself
        return twin
