"""`TinyWAM`: the backbone protocol (`wcd.wam.WorldActionModel`) over a trained `TinyWAMNet`.

The network is in `wcd.wam.tiny.model`; this module holds what the planner calls: the episode's
causal cache (`TinyCache`), encoding, the two velocity fields and committing real frames.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from wcd.base.rendering import rendering_options
from wcd.flow import FlowSchedule
from wcd.wam.protocol import CacheStacking, WAMSpec
from wcd.wam.tiny.model import TinyWAMNet


@dataclass
class TinyCache:
    """The causal cache of one episode: real latent frames, proprioception, executed actions.

    `history_map` and `ctx` are the video flow's encoding of the history, computed once per
    commit and shared by every candidate of the next decision step (batch 1, broadcast to N)."""

    task: str
    task_index: int
    latents: list[Tensor] = field(default_factory=list)
    """Committed real latent frames, each [C, s, s], one every `stride` control steps."""
    state: Tensor | None = None
    """[S] proprioception at the last committed frame (standardized), None before any."""
    actions: list[Tensor] = field(default_factory=list)
    """Executed action chunks, each [L', A]."""
    history: Tensor | None = None
    """[1, H, C, s, s] the frames the flows are conditioned on."""
    ctx: Tensor | None = None
    """[1, d] task, proprioception and last-chunk context."""
    history_map: Tensor | None = None
    """[1, w, s, s] the video flow's first-layer response to `history`."""
    stacked: bool = False
    """Several caches stacked for one batch (`TinyWAM.stack_caches`): [N, ...] above."""


@dataclass
class TinyActionCondition:
    """The action flow's visual feature per candidate, computed once per batch: [N, w]."""

    feature: Tensor


class TinyWAM(CacheStacking):
    """The built-in World Action Model over a trained `TinyWAMNet` (see the module docstring).

    Args:
        net: the trained network (put in eval mode; its weights are never changed here).
        name: the name in `spec` and logs.
        camera: the camera its training frames came from (`spec.camera`; None if unknown).
        rendering: how they were rendered beside the camera (`spec.rendering`; the settings
            of `wcd.base.rendering`, e.g. ``{"fast_render": False}``; None: the defaults).
        weights_sha256: the sha256 of the weights file it was loaded from (None: not loaded
            from a file). Heads trained on its latents record it, and are refused by a
            backbone with other weights (`wcd.scores.demo_progress.check_progress_head`).

    Frames are uint8 [64, 64, 3] RGB, one real key frame per latent frame; proprioception is [4]
    (hand xyz, gripper opening); an action chunk is [8, 4] in [-1, 1], the units the robot
    executes (no `RobotActionTransform`); an imagined chunk is [2, 4, 8, 8] standardized latents.
    """

    def __init__(
        self,
        net: TinyWAMNet,
        name: str = "tiny-wam",
        camera: str | None = None,
        weights_sha256: str | None = None,
        rendering: Mapping[str, Any] | None = None,
    ) -> None:
        self.net = net.eval()
        self.weights_sha256 = weights_sha256
        for p in self.net.parameters():
            p.requires_grad_(False)
        cfg = net.cfg
        self.cfg = cfg
        self._task_index = {t: i for i, t in enumerate(cfg.tasks)}
        self._spec = WAMSpec(
            name=name,
            latent_shape=cfg.latent_shape,
            action_shape=(cfg.chunk_length, cfg.action_dim),
            frame_shape=(cfg.image_size, cfg.image_size, 3),
            video_schedule=FlowSchedule(cfg.video_steps, cfg.video_shift),
            action_schedule=FlowSchedule(cfg.action_steps, cfg.action_shift),
            state_dim=cfg.state_dim,
            frame_dtype="uint8",
            frames_per_latent=1,
            camera=camera,
            rendering=tuple(rendering_options(rendering or {}).items()),
            # commit keeps the last proprioception when given none
            imagines_ahead=True,
        )

    @property
    def spec(self) -> WAMSpec:
        return self._spec

    @property
    def camera(self) -> str | None:
        """The camera its training frames came from (None if unknown): `spec.camera`."""
        return self._spec.camera

    @property
    def tasks(self) -> tuple[str, ...]:
        return self.cfg.tasks

    # -- episode and history ----------------------------------------------------------------
    def reset(self, task: str) -> TinyCache:
        name = task.removesuffix("-v3")
        if name not in self._task_index:
            raise ValueError(
                f"TinyWAM was trained on {', '.join(self.cfg.tasks)}; it does not know task {task!r}"
            )
        return TinyCache(task=name, task_index=self._task_index[name])

    @torch.no_grad()
    def encode(self, frames: np.ndarray | Tensor) -> Tensor:
        x = torch.as_tensor(np.asarray(frames))
        if x.ndim == 3:
            x = x[None]
        if x.ndim != 4 or tuple(x.shape[1:]) != self.spec.frame_shape or x.dtype != torch.uint8:
            raise ValueError(
                f"frames must be uint8 [T, {', '.join(map(str, self.spec.frame_shape))}], "
                f"got {x.dtype} {tuple(x.shape)}"
            )
        return self.net.encode(x)

    @torch.no_grad()
    def decode(self, latents: Tensor) -> np.ndarray:
        """Latent frames [..., C, s, s] (imagined or real) -> uint8 frames [..., 64, 64, 3]."""
        lead = latents.shape[:-3]
        flat = latents.reshape(-1, *latents.shape[-3:])
        return self.net.decode(flat).reshape(*lead, *self.spec.frame_shape).numpy()

    @torch.no_grad()
    def commit(
        self,
        cache: TinyCache,
        latents: Tensor,
        state: Tensor | None,
        executed_actions: Tensor | None,
    ) -> TinyCache:
        cfg, dtype = self.cfg, self.net.latent_mean.dtype
        if cache.stacked:
            raise ValueError("a stack of caches is for sampling; commit to each cache")
        if latents.ndim != 4 or tuple(latents.shape[1:]) != self.spec.latent_shape[1:]:
            raise ValueError(
                f"latents must be [T, {', '.join(map(str, self.spec.latent_shape[1:]))}], "
                f"got {tuple(latents.shape)}"
            )
        new = TinyCache(
            task=cache.task,
            task_index=cache.task_index,
            latents=[*cache.latents, *latents.detach().to(dtype)],
            state=cache.state,
            actions=list(cache.actions),
        )
        if state is not None:
            s = torch.as_tensor(state, dtype=dtype).reshape(-1, cfg.state_dim)[-1]
            new.state = self.net.normalize_state(s)
        if executed_actions is not None:
            new.actions.append(torch.as_tensor(executed_actions, dtype=torch.float32))
        # the last `history` frames, oldest first; at episode start the first frame is repeated,
        # as in training (frame indices before 0 are clamped to 0)
        frames = new.latents[-cfg.history :]
        frames = [frames[0]] * (cfg.history - len(frames)) + frames
        new.history = torch.stack(frames)[None]
        state_in = new.state if new.state is not None else torch.zeros(cfg.state_dim, dtype=dtype)
        past = self._past_actions(new).to(dtype)
        new.ctx = self.net.context(torch.tensor([new.task_index]), state_in[None], past[None])
        new.history_map, _ = self.net.video.encode_history(new.history, new.ctx)
        return new

    def _past_actions(self, cache: TinyCache) -> Tensor:
        """[L, A] the last L executed actions, zero-padded in front (zeros at episode start)."""
        cfg = self.cfg
        past = torch.zeros(cfg.chunk_length, cfg.action_dim)
        if cache.actions:
            recent = torch.cat(cache.actions)[-cfg.chunk_length :]
            past[cfg.chunk_length - len(recent) :] = recent
        return past

    def _require(self, cache: TinyCache) -> tuple[Tensor, Tensor, Tensor]:
        """(history, history_map, ctx) of `cache`, which must hold a committed frame."""
        if cache.history is None:
            raise RuntimeError("commit at least one real frame before sampling")
        # `commit` sets the three together
        assert cache.history_map is not None and cache.ctx is not None
        return cache.history, cache.history_map, cache.ctx

    def stack_caches(self, caches: Sequence[TinyCache]) -> TinyCache:
        """`CacheStacking`: the flows' conditioning of each cache as one batch (row n from
        caches[n]); the flows' `expand` to N keeps rows as they are when N is the stack's size.
        The stack is for sampling only: committing to it is refused."""
        parts = [self._require(c) for c in caches]
        if not parts or len({c.task_index for c in caches}) != 1:
            raise ValueError("stack_caches takes caches of one task")
        return TinyCache(
            task=caches[0].task,
            task_index=caches[0].task_index,
            history=torch.cat([h for h, _, _ in parts]),
            history_map=torch.cat([m for _, m, _ in parts]),
            ctx=torch.cat([c for _, _, c in parts]),
            stacked=True,
        )

    # -- the two flows ----------------------------------------------------------------------
    def video_velocity(self, cache: TinyCache, x: Tensor, sigma: float) -> Tensor:
        _, history_map, ctx = self._require(cache)
        n, dtype = x.shape[0], history_map.dtype
        hist = (history_map.expand(n, -1, -1, -1), ctx.expand(n, -1))
        sig = torch.full((n,), float(sigma), dtype=dtype)
        return self.net.video(x.to(dtype), sig, hist).to(x.dtype)

    @torch.no_grad()
    def prepare_actions(self, cache: TinyCache, video: Tensor) -> TinyActionCondition:
        history, _, ctx = self._require(cache)
        n = video.shape[0]
        feature = self.net.action.encode(
            history.expand(n, -1, -1, -1, -1),
            video.to(history.dtype),
            ctx.expand(n, -1),
        )
        return TinyActionCondition(feature=feature)

    def action_velocity(self, condition: TinyActionCondition, x: Tensor, sigma: float) -> Tensor:
        n, dtype = x.shape[0], condition.feature.dtype
        sig = torch.full((n,), float(sigma), dtype=dtype)
        return self.net.action(x.to(dtype), sig, condition.feature).to(x.dtype)
