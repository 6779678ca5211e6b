"""LingBot-VA behind the backbone protocol: N candidates over one shared history.

LingBot-VA (Robbyant/lingbot-va, Apache-2.0) is installed separately; this module imports its
model code from the folder named by ``WCD_LINGBOT_SRC`` (a checkout of the repository) and never
contains any of it.

    wam = LingBotWAM(transformer, vae, text_encoder, LingBotConfig())   # any WanTransformer3DModel
    planner = Planner(wam, PlannerConfig(n_candidates=8))

How the protocol maps onto LingBot-VA's inference (`wan_va_server.VA_Server`):

- **History.** LingBot-VA keeps a KV cache inside every self-attention layer and writes into it
  in place. Here the cache is ours and functional: per layer, the keys (after RoPE) and values of
  every committed token, ``[G, T, heads, head_dim]`` with G = 2 rows (prompt, empty prompt) when
  video guidance is on, else 1. `commit` returns a new cache; nothing is ever written in place,
  so the video velocity is differentiable in x with no side effect (the divergence's VJPs).
- **Sharing.** The N candidates' queries attend to the shared history without copying it N
  times: the history part of the attention is computed with the candidates folded into the query
  axis, the local part (each candidate's own tokens) per candidate, and the two are merged with
  their log-sum-exp weights. That is exactly a softmax over [history, local] keys, the attention
  LingBot-VA computes over its valid cache slots.
- **Video flow.** ``v = v_uncond + g (v_cond - v_uncond)`` over a [cond x N, uncond x N] batch,
  t = 1000 sigma for every frame of the chunk, 3-D RoPE positions continuing the history.
- **Action flow.** `prepare_actions` runs the clean imagined video of every candidate through
  the transformer once (t = 0) and keeps its keys and values as that candidate's local context:
  LingBot-VA's "predicted video written to the cache during the action pass", per candidate and
  dropped afterwards. Actions are [L = F * N_per_frame, A] in the model's normalized space, A =
  the active channels.
- **Encoding.** LingBot-VA streams its causal VAE through an episode (`WanVAEStreamingWrapper`):
  every causal convolution keeps the last frames it saw, so a chunk's latents depend on all the
  frames before it. `encode_stream` (the protocol's `StreamingEncoder`) does the same with that
  state kept in the cache: the initial observation alone (one latent frame), then each chunk's
  real frames in one call (4 per latent frame), the cameras batched as LingBot-VA batches them.
  `encode` encodes frames as the start of a fresh episode and keeps no state.
- **First chunk.** As in LingBot-VA, the initial observation is no history of its own: `commit`
  holds its latent as frame 0 of the first chunk, which enters every pass of that chunk clean
  (t = 0), and the first action frame is held at zero the same way. WCD owns the Euler loops, so
  a held frame gets the velocity that lands on it, (x - z) / sigma. The first chunk thus brings
  F - 1 new latent frames; `encode_stream` puts the held one in front of them so that the real
  chunk lines up with the imagined one, and `commit` writes the whole chunk at frames 0..F-1
  (`_compute_kv_cache`'s ``init_latent`` in front of the encoded key frames).
- **Commit.** Real latents are run through the transformer at t = 0 and their keys and values
  appended, then the executed actions (`compute_kv_cache`'s order: video, then action). Real
  observations replace the imagination. The oldest tokens beyond the attention window drop.

Difference from LingBot-VA's server, on purpose: action guidance above 1 doubles the action
batch, at 1 it runs the prompt branch only.
"""

from __future__ import annotations

import contextlib
import importlib.util
import math
import os
import sys
import types
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.utils.checkpoint
from torch import Tensor, nn

from wcd.flow import FlowSchedule
from wcd.wam.protocol import (
    ObservationComposer,
    RobotActionTransform,
    StreamingEncoder,
    WAMSpec,
)

ENV_VAR = "WCD_LINGBOT_SRC"
"""Environment variable naming a checkout of github.com/Robbyant/lingbot-va."""

CameraLayout = Literal["width", "robotwin_tshape"]

ROBOTWIN_ACTION_CHANNELS = (*range(0, 7), 28, *range(7, 14), 29)
"""LingBot-VA's active channels of its 30-D action vector on RoboTwin (and Franka)."""


# ------------------------------------------------------------------------------ importing


def lingbot_source(path: str | os.PathLike[str] | None = None) -> Path | None:
    """The LingBot-VA checkout (`path`, else $WCD_LINGBOT_SRC) if it holds the model code."""
    root = path if path is not None else os.environ.get(ENV_VAR)
    if not root:
        return None
    root = Path(root)
    return root if (root / "wan_va" / "modules" / "model.py").is_file() else None


def _load_file(name: str, path: Path) -> types.ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot import {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@contextlib.contextmanager
def _flash_attn_stub() -> Iterator[None]:
    """LingBot-VA's model file imports flash-attn at module load even when attention runs through
    torch SDPA. Without flash-attn, offer a stand-in for the import only (calling it raises), and
    take it out of sys.modules afterwards so that nothing else mistakes it for the real one."""
    if importlib.util.find_spec("flash_attn") or importlib.util.find_spec("flash_attn_interface"):
        yield
        return
    stub = types.ModuleType("flash_attn")

    def flash_attn_func(*args: Any, **kwargs: Any) -> Any:
        raise RuntimeError("flash-attn is not installed; build the model with attn_mode='torch'")

    stub.flash_attn_func = flash_attn_func  # type: ignore[attr-defined]
    sys.modules["flash_attn"] = stub
    try:
        yield
    finally:
        sys.modules.pop("flash_attn", None)


@dataclass(frozen=True)
class LingBotModules:
    """The parts of LingBot-VA the adapter uses (imported from the user's checkout)."""

    model: types.ModuleType
    """wan_va/modules/model.py: WanTransformer3DModel, WanAttention, ..."""
    get_mesh_id: Callable[..., Tensor]
    """wan_va/utils/utils.py: 3-D RoPE grid ids of a video or action chunk."""
    data_seq_to_patch: Callable[..., Tensor]
    """wan_va/utils/utils.py: video output tokens -> [B, C, F, H, W]."""
    source: Path


_MODULES: dict[Path, LingBotModules] = {}


def import_lingbot(path: str | os.PathLike[str] | None = None) -> LingBotModules:
    """Import LingBot-VA's model and helpers from its checkout (needs diffusers and einops).

    The files are loaded by path, not as the `wan_va` package, whose __init__ chain pulls in
    transformers, the text encoder and distributed set-up that the adapter does not need.
    """
    root = lingbot_source(path)
    if root is None:
        raise ImportError(
            f"LingBot-VA's source was not found: set {ENV_VAR} to a checkout of "
            "github.com/Robbyant/lingbot-va (the folder holding wan_va/)"
        )
    if root not in _MODULES:
        with _flash_attn_stub():
            model = _load_file("wcd_lingbot_va_model", root / "wan_va" / "modules" / "model.py")
        utils = _load_file("wcd_lingbot_va_utils", root / "wan_va" / "utils" / "utils.py")
        _MODULES[root] = LingBotModules(
            model=model,
            get_mesh_id=utils.get_mesh_id,
            data_seq_to_patch=utils.data_seq_to_patch,
            source=root,
        )
    return _MODULES[root]


# ------------------------------------------------------------------------------ config


@dataclass(frozen=True)
class LingBotConfig:
    """The chunking, schedules and guidance of a LingBot-VA deployment (RoboTwin by default)."""

    height: int = 256
    """Frame height in pixels (the VAE compresses 16x)."""
    width: int = 320
    """Frame width in pixels."""
    frames: int = 2
    """F, latent frames per chunk (frame_chunk_size)."""
    action_per_frame: int = 16
    """Actions (control steps) per latent frame."""
    frames_per_latent: int = 4
    """Real frames per latent frame (the VAE's temporal compression)."""
    action_channels: tuple[int, ...] = ROBOTWIN_ACTION_CHANNELS
    """Active channels of the model's action vector, in the order the robot uses them."""
    video_steps: int = 25
    """Euler steps of the video flow."""
    video_shift: float = 5.0
    """Timestep shift of the video flow."""
    action_steps: int = 50
    """Euler steps of the action flow."""
    action_shift: float = 1.0
    """Timestep shift of the action flow."""
    guidance_scale: float = 5.0
    """Text classifier-free guidance of the video flow (empty negative prompt)."""
    action_guidance_scale: float = 1.0
    """Text guidance of the action flow."""
    attn_window: int = 72
    """LingBot-VA's attention window: the history keeps attn_window / 2 chunks of tokens."""
    state_dim: int = 0
    """Proprioception size (LingBot-VA takes none)."""
    action_q01: tuple[float, ...] | None = None
    """Per-channel 1st percentiles of the robot's actions over the model's full action vector
    (LingBot-VA's norm_stat q01); with action_q99, maps the model's [-1, 1] to robot units at the
    server boundary. None: actions are served in the model's normalized space."""
    action_q99: tuple[float, ...] | None = None
    """Per-channel 99th percentiles (LingBot-VA's norm_stat q99)."""
    cameras: tuple[str, ...] = ("observation.images.cam_high",)
    """Observation keys of the cameras, in LingBot-VA's order (obs_cam_keys)."""
    layout: CameraLayout = "width"
    """How camera latents are tiled: width (side by side, every camera height x width) or
    robotwin_tshape (the first camera height x width below the others at half size, side by
    side; RoboTwin: cam_high below the two wrist cameras)."""

    def __post_init__(self) -> None:
        if self.height % 32 or self.width % 32:
            raise ValueError("height and width must be multiples of 32 (16x VAE, 2x2 patches)")
        if min(self.frames, self.action_per_frame, self.frames_per_latent) < 1:
            raise ValueError("frames, action_per_frame and frames_per_latent must be >= 1")
        if not self.cameras:
            raise ValueError("at least one camera")
        if self.layout == "robotwin_tshape" and (len(self.cameras) != 3 or self.height % 64):
            raise ValueError("robotwin_tshape takes 3 cameras and a height divisible by 64")

    def camera_sizes(self) -> list[tuple[int, int]]:
        """(height, width) in pixels each camera is resized to, in `cameras` order."""
        if self.layout == "robotwin_tshape":
            half = (self.height // 2, self.width // 2)
            return [(self.height, self.width), half, half]
        return [(self.height, self.width)] * len(self.cameras)

    @property
    def frame_size(self) -> tuple[int, int]:
        """(height, width) of the canvas the cameras are tiled into (one frame)."""
        if self.layout == "robotwin_tshape":
            return self.height * 3 // 2, self.width
        return self.height, self.width * len(self.cameras)

    @property
    def latent_size(self) -> tuple[int, int]:
        """(h, w) of one latent frame: the canvas / 16."""
        h, w = self.frame_size
        return h // 16, w // 16


# ------------------------------------------------------------------------------ attention


def _rope(x: Tensor, freqs: Tensor) -> Tensor:
    """Rotate x [B, L, heads, d] by complex frequencies [B, L, 1, d/2] (pairs of channels)."""
    pairs = torch.view_as_complex(x.to(torch.float64).reshape(*x.shape[:3], -1, 2))
    return torch.view_as_real(pairs * freqs).flatten(3).to(x.dtype)


ATTENTION_CHUNK_ELEMENTS = 2**27
"""Largest attention-score tensor (elements) computed at once; heads are processed in groups
beyond it (RoboTwin at N = 8 with guidance: a few heads per group, about 0.5 GB of float32)."""


def shared_history_attention(
    q: Tensor,
    history: tuple[Tensor, Tensor] | None,
    local: tuple[Tensor, Tensor],
    max_elements: int = ATTENTION_CHUNK_ELEMENTS,
) -> Tensor:
    """softmax(q [k_hist; k_local]^T / sqrt(d)) [v_hist; v_local], without repeating the history.

    Args:
        q: [B, L, h, d] queries, B = G * M (G history rows, each shared by M candidates, rows
            ordered [group 0 x M, group 1 x M, ...]).
        history: keys and values [G, T, h, d] shared within each group, or None.
        local: keys and values [B, T', h, d] of each row's own tokens.
        max_elements: bound on the score tensor computed at once (heads are grouped to fit).

    Returns:
        [B, L, h, d] in q's dtype.
    """
    b, length, heads, _ = q.shape
    keys = local[0].shape[1] + (0 if history is None else history[0].shape[1])
    per = max(1, min(heads, max_elements // max(1, b * length * keys)))
    if per >= heads:
        return _attention(q, history, local)
    parts = []
    for h0 in range(0, heads, per):
        sl = slice(h0, h0 + per)
        hist = None if history is None else (history[0][:, :, sl], history[1][:, :, sl])
        parts.append(_attention(q[:, :, sl], hist, (local[0][:, :, sl], local[1][:, :, sl])))
    return torch.cat(parts, dim=2)


def _attention(
    q: Tensor, history: tuple[Tensor, Tensor] | None, local: tuple[Tensor, Tensor]
) -> Tensor:
    """`shared_history_attention` over all the heads it is given at once."""
    dtype = q.dtype
    acc = torch.promote_types(dtype, torch.float32)  # softmax statistics in >= float32
    q = q.to(acc)
    scale = 1.0 / math.sqrt(q.shape[-1])
    k_l, v_l = local[0].to(acc), local[1].to(acc)
    s_l = torch.einsum("blhd,bthd->bhlt", q, k_l) * scale
    if history is None or history[0].shape[1] == 0:
        return torch.einsum("bhlt,bthd->blhd", torch.softmax(s_l, dim=-1), v_l).to(dtype)
    k_h, v_h = history[0].to(acc), history[1].to(acc)
    g = k_h.shape[0]
    b, length, heads, d = q.shape
    if b % g:
        raise ValueError(f"{b} query rows cannot share {g} history rows")
    qg = q.reshape(g, b // g, length, heads, d)
    s_h = torch.einsum("gmlhd,gthd->gmhlt", qg, k_h).reshape(b, heads, length, -1) * scale
    m = torch.maximum(s_l.amax(-1, keepdim=True), s_h.amax(-1, keepdim=True)).detach()
    p_l, p_h = torch.exp(s_l - m), torch.exp(s_h - m)
    denom = p_l.sum(-1) + p_h.sum(-1)  # [B, h, L]
    out_l = torch.einsum("bhlt,bthd->blhd", p_l, v_l)
    out_h = torch.einsum(
        "gmhlt,gthd->gmlhd", p_h.reshape(g, b // g, heads, length, -1), v_h
    ).reshape(b, length, heads, d)
    out = (out_l + out_h) / denom.permute(0, 2, 1).unsqueeze(-1).to(out_l.dtype)
    return out.to(dtype)


def _checkpointed_attention(
    q: Tensor, k_h: Tensor | None, v_h: Tensor | None, k_l: Tensor, v_l: Tensor
) -> Tensor:
    history = None if k_h is None or v_h is None else (k_h, v_h)
    return shared_history_attention(q, history, (k_l, v_l))


@dataclass
class _LayerContext:
    """What one self-attention layer sees during one functional forward pass."""

    history: tuple[Tensor, Tensor] | None
    """Shared keys and values [G, T, h, d]."""
    extra: tuple[Tensor, Tensor] | None = None
    """Per-row keys and values [B, T', h, d] placed before the row's own tokens."""
    record: list[tuple[Tensor, Tensor]] | None = None
    """When a list: the layer appends its new tokens' keys and values (detached)."""


class SharedHistoryAttention:
    """Takes over the forward pass of one of LingBot-VA's self-attention layers (`WanAttention`)
    without changing the module: its weights, names and state-dict keys stay as they are, so
    checkpoints load and save unchanged. With a context set, the layer attends functionally to
    our history; without one it runs its original forward (LingBot-VA's own cache path)."""

    def __init__(self, module: nn.Module) -> None:
        self.module = module
        self.context: _LayerContext | None = None
        self._original = module.forward
        module.forward = self.forward  # an instance attribute: nn.Module.__call__ finds it first
        module._wcd_shared_history = self  # type: ignore[assignment]

    @classmethod
    def install(cls, module: nn.Module) -> SharedHistoryAttention:
        """The controller of `module`, installed once."""
        existing = getattr(module, "_wcd_shared_history", None)
        return existing if isinstance(existing, cls) else cls(module)

    def forward(
        self,
        q: Tensor,
        k: Tensor,
        v: Tensor,
        rotary_emb: Tensor | None,
        update_cache: int = 0,
        cache_name: str = "pos",
    ) -> Tensor:
        ctx = self.context
        if ctx is None:
            return self._original(
                q, k, v, rotary_emb, update_cache=update_cache, cache_name=cache_name
            )
        a = self.module
        query = a.norm_q(a.to_q(q)).unflatten(2, (a.heads, -1))
        key = a.norm_k(a.to_k(k)).unflatten(2, (a.heads, -1))
        value = a.to_v(v).unflatten(2, (a.heads, -1))
        if rotary_emb is not None:
            query, key = _rope(query, rotary_emb), _rope(key, rotary_emb)
        if ctx.record is not None:
            ctx.record.append((key.detach(), value.detach()))
        if ctx.extra is not None:
            local = (torch.cat([ctx.extra[0], key], 1), torch.cat([ctx.extra[1], value], 1))
        else:
            local = (key, value)
        if torch.is_grad_enabled() and query.requires_grad:
            # the divergence's VJP: recompute this layer's attention in the backward pass
            # instead of keeping its probabilities for every layer at once
            hist = ctx.history if ctx.history is not None else (None, None)
            out = torch.utils.checkpoint.checkpoint(
                _checkpointed_attention, query, *hist, *local, use_reentrant=False
            )
        else:
            out = shared_history_attention(query, ctx.history, local)
        out = out.flatten(2, 3).type_as(query)
        return a.to_out[1](a.to_out[0](out))


# ------------------------------------------------------------------------------ the backbone


def _patchify(x: Tensor, patch: int | None) -> Tensor:
    """[B, C, T, H, W] -> [B, C p p, T, H / p, W / p]: the Wan2.2 VAE's input patching (its
    config's patch_size p; diffusers applies it inside `encode`, the streaming encoder here)."""
    if not patch or patch == 1:
        return x
    b, c, t, h, w = x.shape
    x = x.view(b, c, t, h // patch, patch, w // patch, patch).permute(0, 1, 6, 4, 2, 3, 5)
    return x.reshape(b, c * patch * patch, t, h // patch, w // patch)


@dataclass
class LingBotCache:
    """One episode's history: per layer, the keys and values of every committed token."""

    task: str
    prompt: Tensor
    """[1, Lt, D] text embedding of the instruction."""
    negative: Tensor | None
    """[1, Lt, D] embedding of the empty prompt (video guidance), or None."""
    keys: tuple[Tensor, ...] = ()
    """Per layer [G, T, h, d] (empty before the first commit)."""
    values: tuple[Tensor, ...] = ()
    """Per layer [G, T, h, d]."""
    next_frame: int = 0
    """RoPE frame index of the next latent frame (LingBot-VA's frame_st_id)."""
    chunk_tokens: tuple[int, ...] = ()
    """Tokens added by each commit, oldest first (for the sliding window)."""
    encoder: tuple[tuple[Any, ...], ...] | None = None
    """The streaming VAE's state per camera group (each causal convolution's cached frames, in
    the encoder's order; never written in place), or None before the first observation."""
    pinned: Tensor | None = None
    """[C, h, w] the initial observation's latent, held as frame 0 of the first chunk until that
    chunk is committed (LingBot-VA's ``init_latent``); None afterwards."""

    @property
    def tokens(self) -> int:
        return 0 if not self.keys else int(self.keys[0].shape[1])

    def history(self, layer: int, rows: int) -> tuple[Tensor, Tensor] | None:
        if not self.keys:
            return None
        return self.keys[layer][:rows], self.values[layer][:rows]


@dataclass
class LingBotActionCondition:
    """The imagined videos' keys and values per layer ([B, Lv, h, d]), for the action flow."""

    cache: LingBotCache
    video_kv: list[tuple[Tensor, Tensor]] = field(default_factory=list)
    rows: int = 1


class LingBotWAM(RobotActionTransform, ObservationComposer, StreamingEncoder):
    """A `wcd.wam.WorldActionModel` over LingBot-VA's `WanTransformer3DModel` and Wan VAE.

    Declares uint8 canvas frames and `frames_per_latent` real frames per latent frame in its
    spec; serves actions in robot units (`RobotActionTransform`, LingBot-VA's quantiles) and
    composes its frame from the configured cameras (`ObservationComposer`); streams its VAE
    through an episode as LingBot-VA does (`StreamingEncoder`).

    Args:
        transformer: a WanTransformer3DModel (frozen here; `SharedHistoryAttention` takes over
            its self-attention layers' forward passes, leaving the modules and weights as they are).
        vae: a diffusers AutoencoderKLWan (its `encode`, `config.latents_mean/std`).
        text_encoder: prompt -> [Lt, text_dim] embedding (LingBot-VA: UMT5-XXL, 512 tokens).
        config: chunking, schedules and guidance.
        modules: the imported LingBot-VA helpers (default: `import_lingbot()`).
        name: the name in `spec`.
    """

    def __init__(
        self,
        transformer: nn.Module,
        vae: nn.Module,
        text_encoder: Callable[[str], Tensor],
        config: LingBotConfig | None = None,
        modules: LingBotModules | None = None,
        name: str = "lingbot-va",
    ) -> None:
        self.lb = modules or import_lingbot()
        self.config = cfg = config or LingBotConfig()
        self.transformer = transformer.eval().requires_grad_(False)
        self.vae = vae.eval().requires_grad_(False)
        self.text_encoder = text_encoder
        # the input embedding's dtype: later LingBot-VA versions keep some modules in float32
        self.dtype = transformer.patch_embedding_mlp.weight.dtype
        # guidance mixing and attention run at least in float32 (bf16 weights on a GPU)
        self.acc = torch.promote_types(self.dtype, torch.float32)
        # the planner works on CPU tensors; the model may live on a GPU: move at the boundary
        self.device = transformer.patch_embedding_mlp.weight.device
        self.layers: list[SharedHistoryAttention] = []
        for block in transformer.blocks:
            self.layers.append(SharedHistoryAttention.install(block.attn1))
        tcfg = transformer.config
        self.channels = int(tcfg.in_channels)
        self.patch = tuple(int(p) for p in tcfg.patch_size)
        self.model_action_dim = int(tcfg.action_dim)
        if max(cfg.action_channels) >= self.model_action_dim:
            raise ValueError("action_channels index past the model's action_dim")
        h, w = cfg.latent_size
        if h % self.patch[1] or w % self.patch[2]:
            raise ValueError(f"the latent grid {h}x{w} must divide by the patch size {self.patch}")
        self.video_cfg = cfg.guidance_scale > 1
        self.action_cfg = cfg.action_guidance_scale > 1
        n_act = cfg.frames * cfg.action_per_frame
        video_tokens = cfg.frames * h * w // (self.patch[1] * self.patch[2])
        self.max_tokens = (cfg.attn_window // 2) * (video_tokens + n_act)
        self.latents_mean = torch.tensor(vae.config.latents_mean, dtype=torch.float32)
        self.latents_std = torch.tensor(vae.config.latents_std, dtype=torch.float32)
        self._spec = WAMSpec(
            name=name,
            latent_shape=(cfg.frames, self.channels, h, w),
            action_shape=(n_act, len(cfg.action_channels)),
            frame_shape=(*cfg.frame_size, 3),
            video_schedule=FlowSchedule(cfg.video_steps, cfg.video_shift),
            action_schedule=FlowSchedule(cfg.action_steps, cfg.action_shift),
            state_dim=cfg.state_dim,
            frame_dtype="uint8",
            # the server takes K * this many frames per feedback and `encode` groups them
            frames_per_latent=cfg.frames_per_latent,
            first_chunk_holds_observation=True,
        )

    @property
    def spec(self) -> WAMSpec:
        return self._spec

    def _quantiles(self) -> tuple[Tensor, Tensor] | None:
        cfg = self.config
        if cfg.action_q01 is None or cfg.action_q99 is None:
            return None
        idx = list(cfg.action_channels)
        q01 = torch.tensor(cfg.action_q01, dtype=torch.float64)[idx]
        q99 = torch.tensor(cfg.action_q99, dtype=torch.float64)[idx]
        return q01, q99 - q01 + 1e-6  # LingBot-VA's quantile normalization, eps included

    def to_robot_actions(self, actions: np.ndarray) -> np.ndarray:
        """[..., A_active] normalized actions -> robot units (identity without quantiles)."""
        q = self._quantiles()
        if q is None:
            return actions
        lo, span = (t.numpy() for t in q)
        return ((np.asarray(actions, np.float64) + 1.0) / 2.0 * span + lo).astype(np.float32)

    def from_robot_actions(self, actions: np.ndarray) -> np.ndarray:
        """Inverse of `to_robot_actions` (for the executed actions a robot reports)."""
        q = self._quantiles()
        if q is None:
            return actions
        lo, span = (t.numpy() for t in q)
        return ((np.asarray(actions, np.float64) - lo) / span * 2.0 - 1.0).astype(np.float32)

    # -- functional forward -----------------------------------------------------------------
    @contextlib.contextmanager
    def _contexts(self, contexts: list[_LayerContext]) -> Iterator[None]:
        for layer, ctx in zip(self.layers, contexts, strict=True):
            layer.context = ctx
        try:
            yield
        finally:
            for layer in self.layers:
                layer.context = None

    def _forward(
        self,
        x: Tensor,
        timesteps: Tensor,
        grid: Tensor,
        text: Tensor,
        action_mode: bool,
        contexts: list[_LayerContext],
    ) -> Tensor:
        """One transformer pass over x ([B, C, F, H, W] video or [B, A, F, N, 1] actions)."""
        inputs = {
            "noisy_latents": x.to(self.dtype),
            "timesteps": timesteps.to(torch.float32),
            "grid_id": grid,
            "text_emb": text.to(self.dtype),
        }
        with self._contexts(contexts):
            return self.transformer(inputs, update_cache=0, action_mode=action_mode)

    def _grid(self, b: int, frames: int, start: int, action: bool) -> Tensor:
        cfg = self.config
        if action:
            g = self.lb.get_mesh_id(frames, cfg.action_per_frame, 1, 1, 1, start, action=True)
        else:
            h, w = cfg.latent_size
            g = self.lb.get_mesh_id(frames, h // self.patch[1], w // self.patch[2], 0, 1, start)
        return g[None].expand(b, -1, -1).to(self.device)

    def _text(self, cache: LingBotCache, m: int, rows: int) -> Tensor:
        parts = [cache.prompt.expand(m, -1, -1)]
        if rows == 2:
            assert cache.negative is not None
            parts.append(cache.negative.expand(m, -1, -1))
        return torch.cat(parts)

    def _video_pass(
        self,
        cache: LingBotCache,
        video: Tensor,
        sigma: float,
        rows: int,
        record: bool = False,
        start: int | None = None,
        pinned: bool = False,
    ) -> tuple[Tensor, list[_LayerContext]]:
        """Video tokens of video [M, C, F, H, W] for `rows` text branches -> output [rows M, ...].
        `pinned`: frame 0 is the held initial observation and enters clean (t = 0)."""
        m, f = video.shape[0], video.shape[2]
        x = video.to(self.device).repeat(rows, 1, 1, 1, 1)
        t = torch.full((rows * m, f), 1000.0 * sigma, device=self.device)
        if pinned:
            t[:, 0] = 0.0
        grid = self._grid(rows * m, f, cache.next_frame if start is None else start, False)
        ctxs = [
            _LayerContext(history=cache.history(i, rows), record=[] if record else None)
            for i in range(len(self.layers))
        ]
        out = self._forward(x, t, grid, self._text(cache, m, rows), False, ctxs)
        return out, ctxs

    def _to_patch(self, tokens: Tensor, frames: int) -> Tensor:
        h, w = self.config.latent_size
        return self.lb.data_seq_to_patch(
            self.patch, tokens, frames, h, w, batch_size=tokens.shape[0]
        )

    def _actions_in(self, actions: Tensor, frames: int) -> Tensor:
        """[B, frames * N, A_active] -> the model's [B, A, frames, N, 1], inactive channels zero."""
        cfg = self.config
        b = actions.shape[0]
        full = actions.new_zeros(b, frames * cfg.action_per_frame, self.model_action_dim)
        full = full.index_copy(2, torch.tensor(cfg.action_channels, device=full.device), actions)
        return full.reshape(b, frames, cfg.action_per_frame, -1).permute(0, 3, 1, 2)[..., None]

    # -- protocol -----------------------------------------------------------------------------
    @torch.no_grad()
    def reset(self, task: str) -> LingBotCache:
        prompt = torch.as_tensor(self.text_encoder(task)).to(self.device, self.dtype)[None]
        negative = None
        if self.video_cfg or self.action_cfg:
            negative = torch.as_tensor(self.text_encoder("")).to(self.device, self.dtype)[None]
        return LingBotCache(task=task, prompt=prompt, negative=negative)

    @property
    def observation_keys(self) -> tuple[str, ...]:
        """The camera keys `compose_observation` reads."""
        return self.config.cameras

    def compose_observation(self, images: dict[str, np.ndarray]) -> np.ndarray:
        """One frame's camera images (uint8 [H_i, W_i, 3] each, any size) -> the canvas
        [*frame_size, 3]: each camera resized bilinearly as LingBot-VA resizes it, then tiled."""
        cfg = self.config
        h, w = cfg.frame_size
        canvas = torch.zeros(3, h, w)
        for i, (key, size) in enumerate(zip(cfg.cameras, cfg.camera_sizes(), strict=True)):
            img = np.asarray(images[key])
            if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3 or min(img.shape) < 1:
                raise ValueError(
                    f"camera {key!r} must be uint8 [H, W, 3], got {img.dtype} {img.shape}"
                )
            x = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1)[None].float()
            x = torch.nn.functional.interpolate(x, size=size, mode="bilinear", align_corners=False)
            top, left = self._camera_origin(i)
            canvas[:, top : top + size[0], left : left + size[1]] = x[0]
        return canvas.round().clamp(0, 255).to(torch.uint8).permute(1, 2, 0).numpy()

    def _camera_origin(self, i: int) -> tuple[int, int]:
        """Top-left pixel of camera i in the canvas."""
        cfg = self.config
        if cfg.layout == "robotwin_tshape":
            return (cfg.height // 2, 0) if i == 0 else (0, (i - 1) * (cfg.width // 2))
        return 0, i * cfg.width

    def _frames(self, frames: np.ndarray | Tensor) -> Tensor:
        """Checked canvas frames as a uint8 tensor [T, *frame_size, 3]."""
        x = torch.as_tensor(np.asarray(frames))
        if x.ndim != 4 or tuple(x.shape[1:]) != self.spec.frame_shape or x.dtype != torch.uint8:
            raise ValueError(
                f"frames must be uint8 [T, {', '.join(map(str, self.spec.frame_shape))}], "
                f"got {x.dtype} {tuple(x.shape)}"
            )
        return x

    @torch.no_grad()
    def encode(self, frames: np.ndarray | Tensor) -> Tensor:
        """Canvas frames uint8 [T, *frame_size, 3] -> latents [T', C, h, w], encoded as the start
        of a fresh episode (no state kept). T = 1 gives one latent frame; otherwise T must be a
        multiple of frames_per_latent (T' = T / frames_per_latent): the causal VAE first sees
        frame 0 alone, as it sees an episode's initial observation, and that latent is dropped.
        An episode's observations are encoded with `encode_stream`, which carries the state."""
        x = self._frames(frames)
        t, r = x.shape[0], self.config.frames_per_latent
        if t > 1 and t % r:
            raise ValueError(f"encode takes 1 frame or a multiple of {r} frames, got {t}")
        first, state = self._encode_frames(x[:1], None)
        if t == 1:
            return first
        return self._encode_frames(x, state)[0]

    @torch.no_grad()
    def encode_stream(
        self, cache: LingBotCache, frames: np.ndarray | Tensor
    ) -> tuple[Tensor, LingBotCache]:
        """E of the episode's next canvas frames uint8 [T, *frame_size, 3], as LingBot-VA's
        streaming VAE encodes them: -> (latents [T', C, h, w], the cache with the VAE state
        advanced past the frames; the history is unchanged and `cache` stays valid).

        The first call of an episode takes the initial observation, T = 1 (the causal VAE
        encodes its first frame alone). Later calls take whole latent frames, T a multiple of
        frames_per_latent, T' = T / frames_per_latent; while the initial latent is held as frame
        0 of the first chunk (committed, not yet followed by a chunk), it is put in front, so
        T' = 1 + T / frames_per_latent and the latents line up with the imagined chunk."""
        x = self._frames(frames)
        t, r = x.shape[0], self.config.frames_per_latent
        if cache.encoder is None and t != 1:
            raise ValueError(
                f"an episode's first observation is one frame (the causal VAE encodes it alone), "
                f"got {t}"
            )
        if cache.encoder is not None and (t < r or t % r):
            raise ValueError(
                f"after the first observation, encode a multiple of {r} frames, got {t}"
            )
        latents, state = self._encode_frames(x, cache.encoder)
        if cache.pinned is not None:
            latents = torch.cat([cache.pinned[None], latents])
        return latents, replace(cache, encoder=state)

    def _camera_groups(self) -> list[list[int]]:
        """Cameras encoded together, as one batch with one streaming state, as LingBot-VA
        groups them: robotwin_tshape, the head camera and then the two (half-size) wrist cameras;
        width, all the cameras."""
        if self.config.layout == "robotwin_tshape":
            return [[0], [1, 2]]
        return [list(range(len(self.config.cameras)))]

    def _encode_frames(
        self, frames: Tensor, state: tuple[tuple[Any, ...], ...] | None
    ) -> tuple[Tensor, tuple[tuple[Any, ...], ...]]:
        """Canvas frames uint8 [T, *frame_size, 3] and the VAE state per camera group (None:
        fresh) -> (latents [T', C, h, w] tiled as the canvas, the advanced state)."""
        cfg = self.config
        # LingBot-VA's scaling to [-1, 1], op for op
        clip = frames.permute(3, 0, 1, 2)[None].float() / 255.0 * 2.0 - 1.0  # [1, 3, T, H, W]
        sizes = cfg.camera_sizes()
        groups = self._camera_groups()
        states = state if state is not None else (None,) * len(groups)
        parts: dict[int, Tensor] = {}
        advanced = []
        for group, group_state in zip(groups, states, strict=True):
            crops = []
            for i in group:
                top, left = self._camera_origin(i)
                crops.append(clip[..., top : top + sizes[i][0], left : left + sizes[i][1]])
            mu, group_state = self._vae_chunk(torch.cat(crops), group_state)
            advanced.append(group_state)
            for j, i in enumerate(group):
                parts[i] = mu[j : j + 1]
        latents = torch.zeros(1, self.channels, parts[0].shape[2], *cfg.latent_size)
        for i, size in enumerate(sizes):
            top, left = self._camera_origin(i)
            top, left = top // 16, left // 16
            latents[..., top : top + size[0] // 16, left : left + size[1] // 16] = parts[i]
        return latents[0].permute(1, 0, 2, 3).contiguous(), tuple(advanced)

    def _vae_chunk(
        self, clip: Tensor, state: tuple[Any, ...] | None
    ) -> tuple[Tensor, tuple[Any, ...]]:
        """Clips [B, 3, T, H, W] in [-1, 1] through the VAE's encoder with its feature cache:
        -> (normalized mean latents [B, C, T', h, w], float32 on the CPU, the new feature cache).

        The encoder only ever replaces entries of the list it is given, so running it on a copy
        leaves `state` valid for another call (the cache stays functional)."""
        vae = self.vae
        p = next(vae.parameters())
        x = _patchify(clip.to(p.device, p.dtype), getattr(vae.config, "patch_size", None))
        feat = list(state) if state is not None else [None] * self._encoder_convs()
        enc = vae.quant_conv(vae.encoder(x, feat_cache=feat, feat_idx=[0]))
        mu = enc.chunk(2, dim=1)[0]
        mean = self.latents_mean.to(mu.device).view(1, -1, 1, 1, 1)
        inv_std = (1.0 / self.latents_std).to(mu.device).view(1, -1, 1, 1, 1)
        return ((mu.float() - mean) * inv_std).cpu(), tuple(feat)

    def _encoder_convs(self) -> int:
        """Causal convolutions in the VAE's encoder: the length of its feature cache."""
        counts = getattr(self.vae, "_cached_conv_counts", None)
        if counts and "encoder" in counts:
            return int(counts["encoder"])
        return sum(type(m).__name__ == "WanCausalConv3d" for m in self.vae.encoder.modules())

    @torch.no_grad()
    def commit(
        self,
        cache: LingBotCache,
        latents: Tensor,
        state: Tensor | None,
        executed_actions: Tensor | None,
    ) -> LingBotCache:
        """Append the real latents [T, C, h, w] and then the executed actions [L', A] (zero-padded
        to whole latent frames) to the history; returns a new cache.

        The initial observation (nothing committed yet, no executed actions, T = 1) is held as
        frame 0 of the first chunk instead, as LingBot-VA conditions its first chunk on it. The
        first chunk's latents must then begin with it, as `encode_stream` returns them, and are
        written together at frames 0..T-1."""
        cfg = self.config
        if latents.ndim != 4 or tuple(latents.shape[1:]) != self.spec.latent_shape[1:]:
            raise ValueError(
                f"latents must be [T, {self.spec.latent_shape[1:]}], got {tuple(latents.shape)}"
            )
        if not cache.keys and cache.pinned is None and executed_actions is None:
            if latents.shape[0] != 1:
                raise ValueError(
                    f"the initial observation is one latent frame, got {latents.shape[0]}"
                )
            return replace(cache, pinned=latents[0].detach().to("cpu", torch.float32).clone())
        if cache.pinned is not None and not torch.equal(
            latents[0].detach().to("cpu", torch.float32), cache.pinned
        ):
            raise ValueError(
                "the first chunk's latents must begin with the initial observation's, which is "
                "its frame 0: encode the chunk's frames with encode_stream"
            )
        rows = 2 if (self.video_cfg or self.action_cfg) else 1
        video = latents.permute(1, 0, 2, 3)[None].to(self.dtype)  # [1, C, T, h, w]
        start = cache.next_frame
        _, ctxs = self._video_pass(cache, video, 0.0, rows, record=True, start=start)
        new_kv = [c.record[0] for c in ctxs]  # type: ignore[index]
        cache = replace(self._append(cache, new_kv, latents.shape[0]), pinned=None)
        if executed_actions is not None:
            a = torch.as_tensor(executed_actions, dtype=torch.float32).to(self.device)
            per = cfg.action_per_frame
            frames = max(1, math.ceil(a.shape[0] / per))
            padded = a.new_zeros(frames * per, a.shape[1])
            padded[: a.shape[0]] = a
            # the chunk's actions belong to the latent frames just committed (same RoPE frames)
            act_start = start + latents.shape[0] - frames
            x = self._actions_in(padded[None], frames).repeat(rows, 1, 1, 1, 1)
            grid = self.lb.get_mesh_id(frames, per, 1, 1, 1, act_start, action=True)
            grid = grid[None].expand(rows, -1, -1).to(self.device)
            t = torch.zeros(rows, frames, device=self.device)
            actxs = [
                _LayerContext(history=cache.history(i, rows), record=[])
                for i in range(len(self.layers))
            ]
            self._forward(x, t, grid, self._text(cache, 1, rows), True, actxs)
            cache = self._append(cache, [c.record[0] for c in actxs], 0)  # type: ignore[index]
        return cache

    def _append(
        self, cache: LingBotCache, kv: list[tuple[Tensor, Tensor]], frames: int
    ) -> LingBotCache:
        """A new cache with kv appended (new tensors: the old cache stays valid) and the oldest
        commits dropped beyond the attention window."""
        added = int(kv[0][0].shape[1])
        if cache.keys:
            keys = [torch.cat([k0, k1], 1) for k0, (k1, _) in zip(cache.keys, kv, strict=True)]
            values = [torch.cat([v0, v1], 1) for v0, (_, v1) in zip(cache.values, kv, strict=True)]
        else:
            keys, values = [k for k, _ in kv], [v for _, v in kv]
        chunks = [*cache.chunk_tokens, added]
        total = sum(chunks)
        while total > self.max_tokens and len(chunks) > 1:
            total -= chunks.pop(0)
        drop = int(keys[0].shape[1]) - total
        if drop:
            keys = [k[:, drop:] for k in keys]
            values = [v[:, drop:] for v in values]
        return replace(
            cache,
            keys=tuple(keys),
            values=tuple(values),
            next_frame=cache.next_frame + frames,
            chunk_tokens=tuple(chunks),
        )

    def _require(self, cache: LingBotCache) -> None:
        if not cache.keys and cache.pinned is None:
            raise RuntimeError("commit at least one real frame before sampling")

    @staticmethod
    def _pin(cache: LingBotCache, x: Tensor) -> Tensor:
        """x [N, F, C, h, w] with frame 0 replaced by the held initial latent (first chunk)."""
        if cache.pinned is None:
            return x
        z = cache.pinned.to(x.device, x.dtype)[None, None].expand(x.shape[0], 1, -1, -1, -1)
        return torch.cat([z, x[:, 1:]], 1)

    @staticmethod
    def _held_velocity(x: Tensor, target: Tensor | float, sigma: float) -> Tensor:
        """(x - target) / sigma: the velocity whose Euler steps land a held frame exactly on its
        value at sigma = 0, whatever x holds (the flow of a point mass there)."""
        return (x - target) / sigma if sigma > 0 else torch.zeros_like(x)

    def video_velocity(self, cache: LingBotCache, x: Tensor, sigma: float) -> Tensor:
        """v(x, sigma | C) for x [N, F, C, h, w], guided; differentiable in x, writes nothing.
        On the first chunk, frame 0 is the held initial latent z: the model sees z there, clean,
        and its velocity is (x_0 - z) / sigma."""
        self._require(cache)
        n, f = x.shape[0], x.shape[1]
        rows = 2 if self.video_cfg else 1
        pinned = cache.pinned is not None
        video = self._pin(cache, x).permute(0, 2, 1, 3, 4)
        out, _ = self._video_pass(cache, video, sigma, rows, pinned=pinned)
        v = self._to_patch(out, f).to(self.acc)  # [rows N, C, F, h, w]
        if rows == 2:
            cond, uncond = v[:n], v[n:]
            v = uncond + self.config.guidance_scale * (cond - uncond)
        v = v.permute(0, 2, 1, 3, 4).to(x.device, x.dtype)
        if pinned:
            z = cache.pinned.to(x.device, x.dtype)  # type: ignore[union-attr]
            v = torch.cat([self._held_velocity(x[:, :1], z, sigma), v[:, 1:]], 1)
        return v

    @torch.no_grad()
    def prepare_actions(self, cache: LingBotCache, video: Tensor) -> LingBotActionCondition:
        """Run each candidate's clean imagined video [N, F, C, h, w] once (t = 0) and keep its
        keys and values as that candidate's context for the action flow."""
        self._require(cache)
        rows = 2 if self.action_cfg else 1
        video = self._pin(cache, video).permute(0, 2, 1, 3, 4)
        _, ctxs = self._video_pass(cache, video, 0.0, rows, record=True)
        return LingBotActionCondition(
            cache=cache,
            video_kv=[c.record[0] for c in ctxs],
            rows=rows,  # type: ignore[index]
        )

    def action_velocity(self, condition: LingBotActionCondition, x: Tensor, sigma: float) -> Tensor:
        """v(a, sigma | z_hat, C) for x [N, L, A_active] (the model's normalized space). On the
        first chunk the actions of latent frame 0 are held at zero (LingBot-VA's action_cond):
        the model sees them so, clean, and their velocity is x / sigma."""
        cache, rows, cfg = condition.cache, condition.rows, self.config
        n, per = x.shape[0], cfg.action_per_frame
        pinned = cache.pinned is not None
        a = x.to(self.device, self.acc)
        if pinned:
            a = torch.cat([torch.zeros_like(a[:, :per]), a[:, per:]], 1)
        inp = self._actions_in(a, cfg.frames).repeat(rows, 1, 1, 1, 1)
        t = torch.full((rows * n, cfg.frames), 1000.0 * sigma, device=self.device)
        if pinned:
            t[:, 0] = 0.0
        grid = self._grid(rows * n, cfg.frames, cache.next_frame, True)
        ctxs = [
            _LayerContext(history=cache.history(i, rows), extra=condition.video_kv[i])
            for i in range(len(self.layers))
        ]
        out = self._forward(inp, t, grid, self._text(cache, n, rows), True, ctxs).to(self.acc)
        if rows == 2:
            cond, uncond = out[:n], out[n:]
            out = uncond + cfg.action_guidance_scale * (cond - uncond)
        # [N, F * per, A_model] -> the active channels, in order
        out = out[..., torch.tensor(cfg.action_channels, device=out.device)].to(x.device, x.dtype)
        if pinned:
            out = torch.cat([self._held_velocity(x[:, :per], 0.0, sigma), out[:, per:]], 1)
        return out


# ------------------------------------------------------------------------------ loading


def umt5_text_encoder(
    checkpoint: str | os.PathLike[str], device: str = "cpu", dtype: torch.dtype = torch.bfloat16
) -> Callable[[str], Tensor]:
    """LingBot-VA's prompt encoder from `<checkpoint>/text_encoder` and `<checkpoint>/tokenizer`:
    UMT5, 512 tokens, the embeddings past the prompt's length zeroed (needs `transformers`)."""
    from transformers import T5TokenizerFast, UMT5EncoderModel

    root = Path(checkpoint)
    tokenizer = T5TokenizerFast.from_pretrained(str(root / "tokenizer"))
    encoder = UMT5EncoderModel.from_pretrained(str(root / "text_encoder"), torch_dtype=dtype)
    encoder = encoder.to(device).eval().requires_grad_(False)

    @torch.no_grad()
    def encode(prompt: str) -> Tensor:
        tokens = tokenizer(
            [" ".join(prompt.split())],
            padding="max_length",
            max_length=512,
            truncation=True,
            add_special_tokens=True,
            return_attention_mask=True,
            return_tensors="pt",
        )
        mask = tokens.attention_mask.to(device)
        out = encoder(tokens.input_ids.to(device), mask).last_hidden_state[0]
        length = int(mask.sum())
        out[length:] = 0  # as LingBot-VA: padding positions carry zeros
        return out

    return encode


def load_lingbot(
    checkpoint: str | os.PathLike[str],
    config: LingBotConfig | None = None,
    *,
    source: str | os.PathLike[str] | None = None,
    device: str = "cuda",
    dtype: torch.dtype = torch.bfloat16,
    text_encoder: Callable[[str], Tensor] | None = None,
) -> LingBotWAM:
    """A `LingBotWAM` from a released checkpoint folder (``transformer/``, ``vae/``,
    ``text_encoder/``, ``tokenizer/``, e.g. robbyant/lingbot-va-posttrain-robotwin).

    The transformer is loaded directly (no FSDP) in `dtype`, frozen, with torch SDPA attention;
    the VAE in float32 on the same device; the prompt encoder is LingBot-VA's UMT5 unless
    `text_encoder` is given. Needs a GPU for the released 5B model."""
    from diffusers import AutoencoderKLWan

    lb = import_lingbot(source)
    root = Path(checkpoint)
    transformer = lb.model.WanTransformer3DModel.from_pretrained(
        str(root / "transformer"), torch_dtype=dtype, attn_mode="torch"
    )
    transformer = transformer.to(device).eval().requires_grad_(False)
    vae = AutoencoderKLWan.from_pretrained(str(root / "vae"), torch_dtype=torch.float32).to(device)
    text = text_encoder or umt5_text_encoder(root, device=device, dtype=dtype)
    return LingBotWAM(transformer, vae, text, config, modules=lb, name=f"lingbot-va:{root.name}")
