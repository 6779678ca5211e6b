"""`LingBotWAM`: LingBot-VA's transformer and Wan VAE behind the backbone protocol, over a
functional cache (`LingBotCache`) shared by the N candidates."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any, cast

import numpy as np
import torch
from torch import Tensor, nn

from wcd.flow import FlowSchedule
from wcd.wam.lingbot.attention import LayerContext, SharedHistoryAttention, attending
from wcd.wam.lingbot.cache import LingBotActionCondition, LingBotCache
from wcd.wam.lingbot.config import LingBotConfig
from wcd.wam.lingbot.encoder import StreamingVAE
from wcd.wam.lingbot.robot import canvas_frames, compose_canvas, from_robot_units, to_robot_units
from wcd.wam.lingbot.source import LingBotModules, import_lingbot
from wcd.wam.protocol import (
    ObservationComposer,
    RobotActionTransform,
    StreamingEncoder,
    WAMSpec,
)


def _guide(out: Tensor, n: int, rows: int, scale: float) -> Tensor:
    """Classifier-free guidance of outputs [rows n, ...] ordered [cond x n, uncond x n]:
    uncond + scale (cond - uncond); a single branch (rows = 1) as it is."""
    if rows != 2:
        return out
    cond, uncond = out[:n], out[n:]
    return uncond + scale * (cond - uncond)


def _held_velocity(x: Tensor, target: Tensor | float, sigma: float) -> Tensor:
    """(x - target) / sigma: the velocity whose Euler steps land a held frame exactly on its
    value at sigma = 0, whatever x holds (the flow of a point mass there)."""
    return (x - target) / sigma if sigma > 0 else torch.zeros_like(x)


class LingBotWAM(RobotActionTransform, ObservationComposer, StreamingEncoder):
    """A `wcd.wam.WorldActionModel` over LingBot-VA's `WanTransformer3DModel` and Wan VAE.

    Declares uint8 canvas frames and `frames_per_latent` real frames per latent frame in its
    spec; serves actions in robot units (`RobotActionTransform`, LingBot-VA's quantiles) and
    composes its frame from the configured cameras (`ObservationComposer`); streams its VAE
    through an episode as LingBot-VA does (`StreamingEncoder`).

    Args:
        transformer: a WanTransformer3DModel (frozen here; `SharedHistoryAttention` takes over
            its self-attention layers' forward passes, leaving the modules and weights as they are).
        vae: a diffusers AutoencoderKLWan (its encoder, `config.latents_mean/std`).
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
        # LingBot-VA's model is imported by path at run time, so its attributes have no static
        # types: the adapter reads them by name
        self.transformer: Any = cast(Any, transformer).eval().requires_grad_(False)
        self.vae: Any = cast(Any, vae).eval().requires_grad_(False)
        self.text_encoder = text_encoder
        embedding = self.transformer.patch_embedding_mlp.weight
        # the input embedding's dtype: later LingBot-VA versions keep some modules in float32
        self.dtype: torch.dtype = embedding.dtype
        # guidance mixing and attention run at least in float32 (bf16 weights on a GPU)
        self.acc = torch.promote_types(self.dtype, torch.float32)
        # the planner works on CPU tensors; the model may live on a GPU: move at the boundary
        self.device: torch.device = embedding.device
        self.layers = [SharedHistoryAttention.install(b.attn1) for b in self.transformer.blocks]
        tcfg = self.transformer.config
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
        self.vae_encoder = StreamingVAE(self.vae, cfg, self.channels)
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

    # -- the robot boundary -------------------------------------------------------------------
    def to_robot_actions(self, actions: np.ndarray) -> np.ndarray:
        """[..., A_active] normalized actions -> robot units (identity without quantiles)."""
        return to_robot_units(self.config, actions)

    def from_robot_actions(self, actions: np.ndarray) -> np.ndarray:
        """Inverse of `to_robot_actions` (for the executed actions a robot reports)."""
        return from_robot_units(self.config, actions)

    @property
    def observation_keys(self) -> tuple[str, ...]:
        """The camera keys `compose_observation` reads."""
        return self.config.cameras

    def compose_observation(self, images: dict[str, np.ndarray]) -> np.ndarray:
        """One frame's camera images (uint8 [H_i, W_i, 3] each, any size) -> the canvas
        [*frame_size, 3]: each camera resized bilinearly as LingBot-VA resizes it, then tiled
        (flipped left to right first where the configuration says `hflip`)."""
        if self.config.hflip:
            images = {k: np.ascontiguousarray(np.asarray(v)[:, ::-1]) for k, v in images.items()}
        return compose_canvas(self.config, images)

    # -- functional forward -----------------------------------------------------------------
    def _forward(
        self,
        x: Tensor,
        timesteps: Tensor,
        grid: Tensor,
        text: Tensor,
        action_mode: bool,
        contexts: list[LayerContext],
    ) -> Tensor:
        """One transformer pass over x ([B, C, F, H, W] video or [B, A, F, N, 1] actions)."""
        inputs = {
            "noisy_latents": x.to(self.dtype),
            "timesteps": timesteps.to(torch.float32),
            "grid_id": grid,
            "text_emb": text.to(self.dtype),
        }
        with attending(self.layers, contexts):
            return self.transformer(inputs, update_cache=0, action_mode=action_mode)

    def _grid(self, b: int, frames: int, start: int, action: bool) -> Tensor:
        """[b, 3, L] RoPE grid ids of a video or action chunk starting at latent frame `start`."""
        cfg = self.config
        if action:
            g = self.lb.get_mesh_id(frames, cfg.action_per_frame, 1, 1, 1, start, action=True)
        else:
            h, w = cfg.latent_size
            g = self.lb.get_mesh_id(frames, h // self.patch[1], w // self.patch[2], 0, 1, start)
        return g[None].expand(b, -1, -1).to(self.device)

    def _timesteps(self, b: int, frames: int, sigma: float, pinned: bool) -> Tensor:
        """[b, frames] the transformer's timesteps, 1000 sigma; `pinned`: frame 0 held clean."""
        t = torch.full((b, frames), 1000.0 * sigma, device=self.device)
        if pinned:
            t[:, 0] = 0.0
        return t

    def _contexts(
        self,
        cache: LingBotCache,
        rows: int,
        record: bool,
        extra: list[tuple[Tensor, Tensor]] | None = None,
    ) -> list[LayerContext]:
        """Per layer: the cache's history for `rows` text branches, the per-row `extra` keys and
        values, and a list to record into when `record`."""
        return [
            LayerContext(
                history=cache.history(i, rows),
                extra=None if extra is None else extra[i],
                record=[] if record else None,
            )
            for i in range(len(self.layers))
        ]

    def _video_pass(
        self,
        cache: LingBotCache,
        video: Tensor,
        sigma: float,
        rows: int,
        record: bool = False,
        start: int | None = None,
        pinned: bool = False,
    ) -> tuple[Tensor, list[LayerContext]]:
        """Video tokens of video [M, C, F, H, W] for `rows` text branches -> output [rows M, ...].
        `pinned`: frame 0 is the held initial observation and enters clean (t = 0)."""
        m, f = video.shape[0], video.shape[2]
        x = video.to(self.device).repeat(rows, 1, 1, 1, 1)
        t = self._timesteps(rows * m, f, sigma, pinned)
        grid = self._grid(rows * m, f, cache.next_frame if start is None else start, False)
        ctxs = self._contexts(cache, rows, record)
        return self._forward(x, t, grid, cache.text(m, rows), False, ctxs), ctxs

    def _action_pass(
        self,
        cache: LingBotCache,
        actions: Tensor,
        frames: int,
        sigma: float,
        rows: int,
        start: int,
        *,
        record: bool = False,
        extra: list[tuple[Tensor, Tensor]] | None = None,
        pinned: bool = False,
    ) -> tuple[Tensor, list[LayerContext]]:
        """Action tokens of actions [M, frames * N, A_active] (on the model's device) for `rows`
        text branches -> output [rows M, frames * N, A_model]. `extra`: per layer, each row's
        imagined video keys and values; `pinned`: latent frame 0's actions enter clean."""
        m = actions.shape[0]
        x = self._actions_in(actions, frames).repeat(rows, 1, 1, 1, 1)
        t = self._timesteps(rows * m, frames, sigma, pinned)
        grid = self._grid(rows * m, frames, start, True)
        ctxs = self._contexts(cache, rows, record, extra)
        return self._forward(x, t, grid, cache.text(m, rows), True, ctxs), ctxs

    def _to_patch(self, tokens: Tensor, frames: int) -> Tensor:
        """Video output tokens [B, L, C p p] -> [B, C, frames, h, w]."""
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

    @torch.no_grad()
    def encode(self, frames: np.ndarray | Tensor) -> Tensor:
        """Canvas frames uint8 [T, *frame_size, 3] -> latents [T', C, h, w], encoded as the start
        of a fresh episode (no state kept). T = 1 gives one latent frame; otherwise T must be a
        multiple of frames_per_latent (T' = T / frames_per_latent): the causal VAE first sees
        frame 0 alone, as it sees an episode's initial observation, and that latent is dropped.
        An episode's observations are encoded with `encode_stream`, which carries the state."""
        x = canvas_frames(frames, self.spec.frame_shape)
        t, r = x.shape[0], self.config.frames_per_latent
        if t > 1 and t % r:
            raise ValueError(f"encode takes 1 frame or a multiple of {r} frames, got {t}")
        first, state = self.vae_encoder.encode(x[:1], None)
        if t == 1:
            return first
        return self.vae_encoder.encode(x, state)[0]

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
        x = canvas_frames(frames, self.spec.frame_shape)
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
        latents, state = self.vae_encoder.encode(x, cache.encoder)
        if cache.pinned is not None:
            latents = torch.cat([cache.pinned[None], latents])
        return latents, replace(cache, encoder=state)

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
        cache = cache.append([c.recorded for c in ctxs], latents.shape[0], self.max_tokens)
        cache = replace(cache, pinned=None)
        if executed_actions is not None:
            a = torch.as_tensor(executed_actions, dtype=torch.float32).to(self.device)
            per = cfg.action_per_frame
            frames = max(1, math.ceil(a.shape[0] / per))
            padded = a.new_zeros(frames * per, a.shape[1])
            padded[: a.shape[0]] = a
            # the chunk's actions belong to the latent frames just committed (same RoPE frames)
            act_start = start + latents.shape[0] - frames
            _, actxs = self._action_pass(
                cache, padded[None], frames, 0.0, rows, act_start, record=True
            )
            cache = cache.append([c.recorded for c in actxs], 0, self.max_tokens)
        return cache

    def _require(self, cache: LingBotCache) -> None:
        if not cache.keys and cache.pinned is None:
            raise RuntimeError("commit at least one real frame before sampling")

    def video_velocity(self, cache: LingBotCache, x: Tensor, sigma: float) -> Tensor:
        """v(x, sigma | C) for x [N, F, C, h, w], guided; differentiable in x, writes nothing.
        On the first chunk, frame 0 is the held initial latent z: the model sees z there, clean,
        and its velocity is (x_0 - z) / sigma."""
        self._require(cache)
        n, f = x.shape[0], x.shape[1]
        rows = 2 if self.video_cfg else 1
        video = cache.pin(x).permute(0, 2, 1, 3, 4)
        out, _ = self._video_pass(cache, video, sigma, rows, pinned=cache.pinned is not None)
        v = self._to_patch(out, f).to(self.acc)  # [rows N, C, F, h, w]
        v = _guide(v, n, rows, self.config.guidance_scale)
        v = v.permute(0, 2, 1, 3, 4).to(x.device, x.dtype)
        if cache.pinned is not None:
            z = cache.pinned.to(x.device, x.dtype)
            v = torch.cat([_held_velocity(x[:, :1], z, sigma), v[:, 1:]], 1)
        return v

    @torch.no_grad()
    def prepare_actions(self, cache: LingBotCache, video: Tensor) -> LingBotActionCondition:
        """Run each candidate's clean imagined video [N, F, C, h, w] once (t = 0) and keep its
        keys and values as that candidate's context for the action flow."""
        self._require(cache)
        rows = 2 if self.action_cfg else 1
        video = cache.pin(video).permute(0, 2, 1, 3, 4)
        _, ctxs = self._video_pass(cache, video, 0.0, rows, record=True)
        return LingBotActionCondition(cache=cache, video_kv=[c.recorded for c in ctxs], rows=rows)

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
        out, _ = self._action_pass(
            cache,
            a,
            cfg.frames,
            sigma,
            rows,
            cache.next_frame,
            extra=condition.video_kv,
            pinned=pinned,
        )
        out = _guide(out.to(self.acc), n, rows, cfg.action_guidance_scale)
        # [N, F * per, A_model] -> the active channels, in order
        out = out[..., torch.tensor(cfg.action_channels, device=out.device)].to(x.device, x.dtype)
        if pinned:
            out = torch.cat([_held_velocity(x[:, :per], 0.0, sigma), out[:, per:]], 1)
        return out
