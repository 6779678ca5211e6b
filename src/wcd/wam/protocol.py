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

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor

from wcd.base.rendering import rendering_options
from wcd.flow import FlowSchedule, FlowTrace

Cache = Any
"""A backbone's causal cache C_m; opaque to WCD. `commit` returns a new one."""

ActionCondition = Any
"""Whatever a backbone computes once per candidate batch to condition its action flow on the
imagined videos (LingBot-VA: the predicted video written into the KV cache)."""


@dataclass(frozen=True)
class WAMSpec:
    """Static facts about a backbone that the planner, the scores, the server and the episode
    runners rely on. Optional behaviour is declared by implementing `RobotActionTransform` or
    `ObservationComposer`."""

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
    frame_dtype: str | None = None
    """NumPy dtype name of the frames `encode` takes, e.g. "uint8". The server refuses
    observation images of another dtype and announces this one in its metadata. None: uint8 for
    image frames [H, W, 3], float32 for any other frame shape (see `frame_numpy_dtype`)."""
    frames_per_latent: int = 1
    """Real frames the backbone encodes into one latent frame (LingBot-VA's Wan VAE: 4). The
    server then takes up to K * frames_per_latent frames per feedback and leaves grouping them to
    `encode`. 1: one real key frame per latent frame."""
    camera: str | None = None
    """The camera the backbone's training frames came from (e.g. a Meta-World camera name);
    episode runners render observations with it. None: unknown, the runner's own default."""
    rendering: tuple[tuple[str, Any], ...] = ()
    """How those frames were rendered beside the camera: (name, value) pairs of
    `wcd.base.rendering.RENDERING_FIELDS` (e.g. ``("fast_render", False)``); episode runners
    render observations with them. Empty: the runner's own defaults."""
    imagines_ahead: bool = False
    """Whether an imagined chunk and its actions may be committed to a copy of the cache like
    real observations without proprioception (the backbone keeps the last), so that the next
    chunk is imagined from it: what the lookahead rules need (`wcd.scores.lookahead`)."""
    first_chunk_holds_observation: bool = False
    """Whether latent frame 0 of an episode's first chunk is the initial observation itself
    (LingBot-VA pins it), so that the first chunk imagines K - 1 new frames and its actions for
    frame 0 are never executed. The server then needs no padding of the first reply."""

    def __post_init__(self) -> None:
        if self.frames_per_latent < 1:
            raise ValueError(f"frames_per_latent must be >= 1, got {self.frames_per_latent}")
        rendering_options(dict(self.rendering))  # a wrong name or value fails here
        if self.frame_dtype is not None:
            try:
                np.dtype(self.frame_dtype)
            except TypeError:
                raise ValueError(f"frame_dtype {self.frame_dtype!r} is no NumPy dtype") from None

    @property
    def frame_numpy_dtype(self) -> np.dtype:
        """The dtype of one real frame: `frame_dtype`, or its default for `frame_shape`."""
        if self.frame_dtype is not None:
            return np.dtype(self.frame_dtype)
        return np.dtype(np.uint8 if len(self.frame_shape) == 3 else np.float32)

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

    Anything more a backbone offers is declared: static facts in its `spec` (fields with
    defaults), optional behaviour by implementing the whole of `RobotActionTransform` or
    `ObservationComposer` (checked with isinstance; half a protocol counts as none). The built-in
    backbones name the protocols they implement among their base classes.
    """

    @property
    def spec(self) -> WAMSpec: ...

    def reset(self, task: str) -> Cache:
        """A fresh episode cache for `task` (the instruction or task name)."""
        ...

    def encode(self, frames: np.ndarray | Tensor) -> Tensor:
        """E: real frames [T, *frame_shape] -> latents [T', C, H, W], in the space of z_hat
        (T' = T / spec.frames_per_latent; one frame gives one latent frame). Each call on its
        own, keeping no state. A backbone whose encoder carries state from chunk to chunk (a
        causal video VAE) implements `StreamingEncoder` too: an episode's observations are
        encoded with `encode_observation`, which passes that state through the cache."""
        ...

    def commit(
        self,
        cache: Cache,
        latents: Tensor,
        state: Tensor | None,
        executed_actions: Tensor | None,
    ) -> Cache:
        """The cache after real observations arrive: latents [T, C, H, W] from
        `encode_observation` (with the cache it returned: a streaming encoder's state is then
        already past them), state [T, S] or None, and the actions executed before them
        ([L', A], None at episode start). Real observations replace the imagination, as in
        LingBot-VA. A chunk's latents line up with its imagined frames z_hat[:T]; a backbone
        that conditions its first chunk on the initial observation (LingBot-VA holds it as
        frame 0) returns it in front of the first chunk's latents."""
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


@runtime_checkable
class StreamingEncoder(Protocol):
    """Optional backbone behaviour: its encoder E carries state through an episode (LingBot-VA's
    causal Wan VAE keeps the last frames of every causal convolution), so a chunk's latents
    depend on the frames before it, and encoding the chunk's frames on their own gives others.

    The state lives in the backbone's cache and is as functional as the rest of it: `reset`
    starts it, `encode_stream` returns a cache with it advanced (the history unchanged), `commit`
    carries it on. Whoever runs an episode encodes each real frame once, in order, through
    `encode_observation`, uses those latents for anything else too (the audit), and commits them
    to the cache it returned. A backbone without it needs nothing: `encode_observation` calls
    `encode` and hands the cache back unchanged.
    """

    def encode_stream(self, cache: Cache, frames: np.ndarray | Tensor) -> tuple[Tensor, Cache]:
        """E of the episode's next real frames [T, *frame_shape] -> (latents [T', C, H, W], as
        `commit` takes them; the cache with the encoder state advanced past the frames). `cache`
        itself stays valid and unchanged."""
        ...


def encode_observation(
    model: WorldActionModel, cache: Cache, frames: np.ndarray | Tensor
) -> tuple[Tensor, Cache]:
    """E of an episode's next real frames [T, *frame_shape] -> (latents [T', C, H, W], the cache
    to commit them to): `encode_stream` for a `StreamingEncoder`, else `encode` and `cache`."""
    if isinstance(model, StreamingEncoder):
        return model.encode_stream(cache, frames)
    return model.encode(frames), cache


@runtime_checkable
class RobotActionTransform(Protocol):
    """Optional backbone behaviour: its actions live in units of its own (LingBot-VA: quantile
    normalized to [-1, 1]) and differ from what the robot executes.

    The server maps every action chunk it replies with (chosen and candidates) through
    `to_robot_actions`, and every executed action a client reports through `from_robot_actions`
    before the planner sees it. A backbone without it: actions cross the boundary unchanged.
    """

    def to_robot_actions(self, actions: np.ndarray) -> np.ndarray:
        """Backbone actions [..., A] -> robot units [..., A] (float32)."""
        ...

    def from_robot_actions(self, actions: np.ndarray) -> np.ndarray:
        """Robot units [..., A] -> backbone actions [..., A]; the inverse of `to_robot_actions`."""
        ...


@runtime_checkable
class ObservationComposer(Protocol):
    """Optional backbone behaviour: it builds its frame from several cameras itself (LingBot-VA
    resizes and tiles them into one canvas).

    The server then reads the cameras named by `observation_keys` from each observation map
    (uint8 [H, W, 3] or [T, H, W, 3] each, any size), announces them in its metadata, and passes
    each frame's images to `compose_observation`. A backbone without it: the server reads the
    images under its configured image keys, each already of `spec.frame_shape`.
    """

    @property
    def observation_keys(self) -> tuple[str, ...]:
        """The camera keys `compose_observation` reads, in the backbone's order."""
        ...

    def compose_observation(self, images: dict[str, np.ndarray]) -> np.ndarray:
        """One frame's camera images {key: uint8 [H_i, W_i, 3]} -> one frame of
        `spec.frame_shape`; raises ValueError for an image it cannot use."""
        ...


@runtime_checkable
class CacheStacking(Protocol):
    """Optional backbone behaviour: several caches stacked into one whose row n conditions row
    n of a batch, so that candidates branched into caches of their own (the imagined
    lookahead) are sampled in one batch instead of one by one."""

    def stack_caches(self, caches: Sequence[Cache]) -> Cache:
        """One cache for a batch of len(caches) rows, row n conditioned on caches[n]; sampling
        with it takes exactly that many candidates."""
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
