"""LingBot-VA's streaming VAE encoding of canvas frames, with the state kept functionally.

LingBot-VA streams its causal VAE through an episode (`WanVAEStreamingWrapper`): every causal
convolution keeps the last frames it saw, so a chunk's latents depend on all the frames before
it. `StreamingVAE` encodes the cameras in LingBot-VA's groups, each group one batch with one
streaming state, and returns the advanced state instead of keeping it.
"""

from __future__ import annotations

from typing import Any, cast

import torch
from torch import Tensor, nn

from wcd.wam.lingbot.config import LingBotConfig

EncoderState = tuple[tuple[Any, ...], ...]
"""Per camera group, each causal convolution's cached frames, in the encoder's order."""


def _patchify(x: Tensor, patch: int | None) -> Tensor:
    """[B, C, T, H, W] -> [B, C p p, T, H / p, W / p]: the Wan2.2 VAE's input patching (its
    config's patch_size p; diffusers applies it inside `encode`, the streaming encoder here)."""
    if not patch or patch == 1:
        return x
    b, c, t, h, w = x.shape
    x = x.view(b, c, t, h // patch, patch, w // patch, patch).permute(0, 1, 6, 4, 2, 3, 5)
    return x.reshape(b, c * patch * patch, t, h // patch, w // patch)


class StreamingVAE:
    """The encoder of a diffusers AutoencoderKLWan, run chunk by chunk over canvas frames.

    Args:
        vae: the AutoencoderKLWan (its encoder, quant_conv and `config.latents_mean/std`).
        config: the camera layout and sizes of the canvas.
        channels: C, the latent channels of the transformer's input.
    """

    def __init__(self, vae: nn.Module, config: LingBotConfig, channels: int) -> None:
        # diffusers' VAE: its submodules and config are looked up by name, untyped
        self.vae: Any = cast(Any, vae)
        self.config = config
        self.channels = channels
        self.latents_mean = torch.tensor(self.vae.config.latents_mean, dtype=torch.float32)
        self.latents_std = torch.tensor(self.vae.config.latents_std, dtype=torch.float32)

    def encode(self, frames: Tensor, state: EncoderState | None) -> tuple[Tensor, EncoderState]:
        """Canvas frames uint8 [T, *frame_size, 3] and the VAE state per camera group (None:
        fresh) -> (latents [T', C, h, w] tiled as the canvas, the advanced state)."""
        cfg = self.config
        # LingBot-VA's scaling to [-1, 1], op for op
        clip = frames.permute(3, 0, 1, 2)[None].float() / 255.0 * 2.0 - 1.0  # [1, 3, T, H, W]
        sizes = cfg.camera_sizes()
        groups = cfg.camera_groups()
        states = state if state is not None else (None,) * len(groups)
        parts: dict[int, Tensor] = {}
        advanced = []
        for group, group_state in zip(groups, states, strict=True):
            crops = []
            for i in group:
                top, left = cfg.camera_origin(i)
                crops.append(clip[..., top : top + sizes[i][0], left : left + sizes[i][1]])
            mu, group_state = self._chunk(torch.cat(crops), group_state)
            advanced.append(group_state)
            for j, i in enumerate(group):
                parts[i] = mu[j : j + 1]
        latents = torch.zeros(1, self.channels, parts[0].shape[2], *cfg.latent_size)
        for i, size in enumerate(sizes):
            top, left = cfg.camera_origin(i)
            top, left = top // 16, left // 16
            latents[..., top : top + size[0] // 16, left : left + size[1] // 16] = parts[i]
        return latents[0].permute(1, 0, 2, 3).contiguous(), tuple(advanced)

    def _chunk(self, clip: Tensor, state: tuple[Any, ...] | None) -> tuple[Tensor, tuple[Any, ...]]:
        """Clips [B, 3, T, H, W] in [-1, 1] through the VAE's encoder with its feature cache:
        -> (normalized mean latents [B, C, T', h, w], float32 on the CPU, the new feature cache).

        The encoder only ever replaces entries of the list it is given, so running it on a copy
        leaves `state` valid for another call (the cache stays functional)."""
        vae = self.vae
        p = next(vae.parameters())
        x = _patchify(clip.to(p.device, p.dtype), getattr(vae.config, "patch_size", None))
        feat = list(state) if state is not None else [None] * self._convs()
        enc = vae.quant_conv(vae.encoder(x, feat_cache=feat, feat_idx=[0]))
        mu = enc.chunk(2, dim=1)[0]
        mean = self.latents_mean.to(mu.device).view(1, -1, 1, 1, 1)
        inv_std = (1.0 / self.latents_std).to(mu.device).view(1, -1, 1, 1, 1)
        return ((mu.float() - mean) * inv_std).cpu(), tuple(feat)

    def _convs(self) -> int:
        """Causal convolutions in the VAE's encoder: the length of its feature cache."""
        counts = getattr(self.vae, "_cached_conv_counts", None)
        if counts and "encoder" in counts:
            return int(counts["encoder"])
        return sum(type(m).__name__ == "WanCausalConv3d" for m in self.vae.encoder.modules())
