"""The backbone protocol: everything WCD needs from a World Action Model, and nothing more.

A WAM controls a robot chunk by chunk. At decision step m it holds a causal cache C_m (the real
latent observations and executed actions so far). From it, one flow imagines a future chunk of K
latent frames z_hat, and a second flow decodes the action chunk from z_hat (inverse dynamics).
Both flows are flow matching in the native sigma convention of `wcd.flow`.

WCD owns the Euler loops (`wcd.wam.sampling`): a backbone exposes its two velocity fields, the
encoder E and the cache bookkeeping. That is what lets WCD record traces and compute the video
divergence during sampling (fused surprisal) for any backbone, and keeps candidate noise an
explicit input, so the same seed gives the same candidates.

Shapes used throughout:
    N candidates; latent chunk D = spec.latent_shape = (K, C, H, W) (H = W = 1 for vector latents);
    action chunk spec.action_shape = (L, A): L control steps of A-dimensional actions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor

from wcd.flow import FlowSchedule, FlowTrace

Cache = Any
"""A backbone's causal cache C_m; opaque to WCD. `commit` returns a new one."""

ActionCondition = Any
"""Whatever a backbone computes once per candidate batch to condition its action flow on the
imagined videos (LingBot-VA: the predicted video written into the KV cache)."""


@dataclass(frozen=True)
class WAMSpec:
    """Static facts about a backbone that the planner and the scores rely on."""

    name: str
    """A short name for logs and server metadata."""
    latent_shape: tuple[int, int, int, int]
    """(K, C, H, W): one imagined chunk of K latent frames."""
    action_shape: tuple[int, int]
    """(L, A): control steps per chunk and action dimension."""
    frame_shape: tuple[int, ...]
    """Shape of one real observation frame as `encode` takes it, e.g. (64, 64, 3) uint8 RGB."""
    video_schedule: FlowSchedule
    """Euler schedule of the video flow."""
    action_schedule: FlowSchedule
    """Euler schedule of the action flow."""
    state_dim: int = 0
    """Proprioception size committed with each frame (0 if the backbone takes none)."""

    @property
    def frames_per_chunk(self) -> int:
        """K: real key frames observed per executed chunk, one per imagined latent frame."""
        return self.latent_shape[0]

    @property
    def chunk_length(self) -> int:
        """L: control steps per action chunk."""
        return self.action_shape[0]


@dataclass(frozen=True)
class Observation:
    """Real observations, as the robot or simulator delivers them."""

    frames: np.ndarray | Tensor
    """[T, *spec.frame_shape] camera frames (T >= 1)."""
    state: np.ndarray | Tensor | None = None
    """[T, spec.state_dim] proprioception at those frames, or None."""


@runtime_checkable
class WorldActionModel(Protocol):
    """A frozen WAM as WCD sees it. The built-in WAM and the LingBot-VA adapter implement it.

    Contract for the velocity fields: they are batched over candidates, row n of the output
    depends on row n of the input only (no cross-candidate interaction), and `video_velocity` is
    differentiable in x (no in-place writes into persistent state on that path), so that one
    vector-Jacobian product gives every candidate's own Hutchinson divergence estimate.
    """

    @property
    def spec(self) -> WAMSpec: ...

    def reset(self, task: str) -> Cache:
        """A fresh episode cache for `task` (the instruction or task name)."""
        ...

    def encode(self, frames: np.ndarray | Tensor) -> Tensor:
        """E: real frames [T, *frame_shape] -> latents [T, C, H, W], in the space of z_hat."""
        ...

    def commit(
        self,
        cache: Cache,
        latents: Tensor,
        state: Tensor | None,
        executed_actions: Tensor | None,
    ) -> Cache:
        """The cache after real observations arrive: latents [T, C, H, W] from `encode`, state
        [T, S] or None, and the actions executed before them ([L', A], None at episode start).
        Real observations replace the imagination, as in LingBot-VA."""
        ...

    def video_velocity(self, cache: Cache, x: Tensor, sigma: float) -> Tensor:
        """v(x, sigma | C) for x [N, K, C, H, W] -> [N, K, C, H, W]; differentiable in x."""
        ...

    def prepare_actions(self, cache: Cache, video: Tensor) -> ActionCondition:
        """Condition the action flow on imagined videos [N, K, C, H, W] (computed once)."""
        ...

    def action_velocity(self, condition: ActionCondition, x: Tensor, sigma: float) -> Tensor:
        """v(a, sigma | z_hat, C) for x [N, L, A] -> [N, L, A]."""
        ...


@dataclass
class Candidates:
    """N future-action candidates sampled from one cache."""

    video: Tensor
    """[N, K, C, H, W] imagined latent chunks z_hat."""
    actions: Tensor
    """[N, L, A] decoded action chunks."""
    video_trace: FlowTrace
    """Video denoising trace (states kept when surprisal replay or effort needs them)."""
    action_trace: FlowTrace
    """Action denoising trace (states kept: path effort uses them)."""

    @property
    def n(self) -> int:
        return int(self.video.shape[0])

    def select(self, index: int | list[int]) -> Candidates:
        """A subset of candidates; an int keeps a batch of one."""
        idx = [index] if isinstance(index, int) else list(index)
        t = torch.as_tensor(idx, dtype=torch.long)
        return Candidates(
            video=self.video[t],
            actions=self.actions[t],
            video_trace=self.video_trace.select(t),
            action_trace=self.action_trace.select(t),
        )


def check_latents(name: str, x: Tensor, shape: tuple[int, ...]) -> None:
    """Raise a ValueError naming `name` unless x is [N, *shape] with N >= 1 and finite."""
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.ndim != len(shape) + 1 or tuple(x.shape[1:]) != tuple(shape):
        raise ValueError(
            f"{name} must have shape [N, {', '.join(map(str, shape))}], got {tuple(x.shape)}"
        )
    if x.shape[0] < 1:
        raise ValueError(f"{name} must hold at least one candidate (N >= 1), got N = 0")
    if not torch.isfinite(x).all():
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
