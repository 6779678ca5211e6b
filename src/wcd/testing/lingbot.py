"""LingBot-VA's own transformer and diffusers' Wan VAE in a tiny random configuration.

A real LingBot-VA backbone (its attention, caches and two flows) small enough for a CPU: what the
adapter's tests and `wcd bench latency` run when LingBot-VA's source is present
(`wcd.wam.lingbot.lingbot_source`). The weights are random and the text encoder is a seeded
stand-in for UMT5, so only the structure and the cost are LingBot-VA's, not its behaviour.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import torch

from wcd.base.seeds import derive_seed

CHANNELS = 8
"""Latent channels of the tiny configuration."""
TEXT_DIM = 16
"""Width of the stand-in text embeddings."""


def text_encoder(prompt: str) -> torch.Tensor:
    """A deterministic stand-in for UMT5: [6, TEXT_DIM] per prompt."""
    g = torch.Generator().manual_seed(derive_seed("text", prompt))
    return torch.randn(6, TEXT_DIM, generator=g)


def tiny_wan_vae(channels: int, mean: float = 0.0, std: float = 1.0) -> Any:
    """A tiny random Wan2.2-style VAE (diffusers' `AutoencoderKLWan`): residual, 2x2
    patchified input, 16x spatial and 4x temporal compression, `channels` latent channels with
    latent statistics `mean` and `std`. Needs diffusers."""
    from diffusers import AutoencoderKLWan

    return AutoencoderKLWan(
        base_dim=8,
        z_dim=channels,
        dim_mult=[1, 2, 2, 2],
        num_res_blocks=1,
        temperal_downsample=[False, True, True],
        is_residual=True,
        in_channels=12,
        out_channels=12,
        patch_size=2,
        scale_factor_spatial=16,
        latents_mean=[mean] * channels,
        latents_std=[std] * channels,
    )


def tiny_random_lingbot(
    guidance: float = 3.0,
    dtype: torch.dtype = torch.float32,
    seed: int = 0,
    channels: int = CHANNELS,
    **config: Any,
) -> Any:
    """A `LingBotWAM` over a 2-layer LingBot-VA transformer and a tiny Wan2.2-style VAE, on
    32 x 64 frames; `config` overrides fields of its `LingBotConfig`. Needs LingBot-VA's source
    and the `lingbot` extra (diffusers, einops)."""
    from wcd.wam.lingbot import LingBotConfig, LingBotWAM, import_lingbot

    lb = import_lingbot()
    torch.manual_seed(seed)
    transformer = lb.model.WanTransformer3DModel(
        patch_size=[1, 2, 2],
        num_attention_heads=2,
        attention_head_dim=12,
        in_channels=channels,
        out_channels=channels,
        action_dim=6,
        text_dim=TEXT_DIM,
        freq_dim=32,
        ffn_dim=48,
        num_layers=2,
        cross_attn_norm=True,
        rope_max_seq_len=64,
        attn_mode="torch",
    ).to(dtype)
    vae = tiny_wan_vae(channels, mean=0.1, std=2.0)
    cfg = LingBotConfig(
        height=32,
        width=64,
        frames=2,
        action_per_frame=4,
        frames_per_latent=4,
        action_channels=(0, 1, 2, 5),
        video_steps=3,
        action_steps=3,
        guidance_scale=guidance,
        attn_window=8,
    )
    cfg = replace(cfg, **config)
    return LingBotWAM(transformer, vae, text_encoder, cfg, modules=lb)
