"""TinyWAM: a small causal video-action World Action Model that trains and runs on a CPU.

It is a miniature of LingBot-VA's structure (a visual latent space, a video flow that imagines the
next K latent frames from a causal history, an action flow that decodes the action chunk from the
imagined future), sized for 64x64 Meta-World frames:

    E, D      conv autoencoder, frame [64, 64, 3] uint8 <-> latent [C=4, 8, 8], standardized
    history   the last `history` real latent frames, the proprioception at the last one, the last
              chunk of executed actions, and the task (a learned embedding over the training tasks)
    video     z_hat [K, C, 8, 8] ~ q_v(. | history): a FiLM-conditioned conv ResNet on the 8x8 grid,
              future frames stacked as channels beside the history frames
    actions   a [L, A] ~ q_a(. | z_hat, history): a conv encoder of (history, z_hat) computed once
              per candidate batch (inverse dynamics), then a residual MLP flow head

Both flows are flow matching in the native sigma convention of `wcd.flow` (sigma = 1 noise,
x_sigma = (1 - sigma) x + sigma eps, the network predicts v = eps - x) with shifted schedules.
Latent frame k of a chunk is the frame observed after action k * stride - 1 of the chunk
(K = 2, stride = 4: after the 4th and the 8th action of an 8-action chunk).

The file reads top to bottom: config, building blocks, autoencoder, the two flows, and the module
that holds them all. `TinyWAM`, the `wcd.wam.WorldActionModel` over it, is in
`wcd.wam.tiny.backbone`; saving and loading are in `wcd.wam.tiny.checkpoint`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

# ----------------------------------------------------------------------------------- config


@dataclass(frozen=True)
class TinyWAMConfig:
    """Architecture of a TinyWAM (saved beside its weights as JSON)."""

    tasks: tuple[str, ...] = ("reach",)
    """Training tasks; the task embedding has one row per task, in this order."""
    image_size: int = 64
    """Frames are image_size x image_size RGB."""
    latent_channels: int = 4
    """C, channels of a latent frame (the grid is image_size / 8 on a side)."""
    ae_widths: tuple[int, ...] = (16, 32, 64, 96)
    """Channels of the autoencoder at 64x64 (decoder only), 32x32, 16x16 and 8x8; narrow at high
    resolution because the decoder's last layers dominate the cost of training."""
    frames: int = 2
    """K, latent frames imagined per chunk."""
    stride: int = 4
    """Control steps between consecutive latent frames; the action chunk is K * stride long."""
    history: int = 2
    """Real latent frames (stride apart) the flows are conditioned on."""
    action_dim: int = 4
    """A, the action dimension."""
    state_dim: int = 4
    """S, the proprioception dimension (hand xyz and gripper opening)."""
    cond_dim: int = 128
    """Width of the conditioning vector (task, proprioception, past actions, sigma)."""
    video_width: int = 96
    """Channels of the video flow's ResNet."""
    video_blocks: int = 4
    """FiLM ResNet blocks of the video flow."""
    action_width: int = 512
    """Hidden width of the action flow's MLP head and its visual feature."""
    action_blocks: int = 3
    """Residual MLP blocks of the action flow's head."""
    video_steps: int = 10
    """Euler steps of the video flow at inference."""
    video_shift: float = 3.0
    """Timestep shift of the video schedule (spends more steps near the noise end)."""
    action_steps: int = 10
    """Euler steps of the action flow at inference."""
    action_shift: float = 1.0
    """Timestep shift of the action schedule."""

    @property
    def latent_size(self) -> int:
        """Side of the latent grid (the autoencoder halves the image three times)."""
        return self.image_size // 8

    @property
    def chunk_length(self) -> int:
        """L = K * stride control steps per action chunk."""
        return self.frames * self.stride

    @property
    def latent_shape(self) -> tuple[int, int, int, int]:
        """(K, C, H, W) of one imagined chunk."""
        s = self.latent_size
        return (self.frames, self.latent_channels, s, s)


# --------------------------------------------------------------------------- building blocks


def sigma_embedding(sigma: Tensor, dim: int) -> Tensor:
    """Sinusoidal features of sigma [N] -> [N, dim] (frequencies 1 .. 1000 on sigma in [0, 1])."""
    half = dim // 2
    freqs = torch.exp(torch.linspace(0.0, math.log(1000.0), half, dtype=sigma.dtype))
    arg = sigma[:, None] * freqs[None] * math.pi
    return torch.cat([arg.sin(), arg.cos()], dim=1)


def _groups(ch: int) -> int:
    return 8 if ch % 8 == 0 else 1


class ResBlock(nn.Module):
    """Pre-norm conv residual block, optionally modulated by FiLM (scale, shift) from a vector.

    GroupNorm normalizes each sample on its own, so candidates in one batch never interact."""

    def __init__(self, ch: int, cond_dim: int = 0) -> None:
        super().__init__()
        self.norm1 = nn.GroupNorm(_groups(ch), ch)
        self.conv1 = nn.Conv2d(ch, ch, 3, padding=1)
        self.norm2 = nn.GroupNorm(_groups(ch), ch)
        self.conv2 = nn.Conv2d(ch, ch, 3, padding=1)
        self.film = nn.Linear(cond_dim, 2 * ch) if cond_dim else None
        if self.film is not None:
            # start as an unmodulated block: scale 1, shift 0
            nn.init.zeros_(self.film.weight)
            nn.init.zeros_(self.film.bias)

    def forward(self, x: Tensor, cond: Tensor | None = None) -> Tensor:
        """x [N, ch, H, W], cond [N, cond_dim] -> [N, ch, H, W]."""
        h = self.norm1(x)
        if self.film is not None and cond is not None:
            scale, shift = self.film(cond)[:, :, None, None].chunk(2, dim=1)
            h = h * (1 + scale) + shift
        h = self.conv1(F.silu(h))
        h = self.conv2(F.silu(self.norm2(h)))
        return x + h


class MLPBlock(nn.Module):
    """Pre-norm residual MLP block: x + W2 silu(W1 LN(x))."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.fc1 = nn.Linear(dim, dim)
        self.fc2 = nn.Linear(dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        return x + self.fc2(F.silu(self.fc1(self.norm(x))))


# ------------------------------------------------------------------------------ autoencoder


class Encoder(nn.Module):
    """E: frames in [-1, 1], [N, 3, 64, 64] -> raw latents [N, C, 8, 8]."""

    def __init__(self, cfg: TinyWAMConfig) -> None:
        super().__init__()
        _, w1, w2, w3 = cfg.ae_widths
        self.net = nn.Sequential(
            nn.Conv2d(3, w1, 4, stride=2, padding=1),
            nn.SiLU(),
            nn.Conv2d(w1, w2, 4, stride=2, padding=1),
            nn.SiLU(),
            nn.Conv2d(w2, w3, 4, stride=2, padding=1),
            ResBlock(w3),
            nn.SiLU(),
            nn.Conv2d(w3, cfg.latent_channels, 3, padding=1),
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class Decoder(nn.Module):
    """D: raw latents [N, C, 8, 8] -> frames in [-1, 1] (unclamped), [N, 3, 64, 64]."""

    def __init__(self, cfg: TinyWAMConfig) -> None:
        super().__init__()
        w0, w1, w2, w3 = cfg.ae_widths
        self.net = nn.Sequential(
            nn.Conv2d(cfg.latent_channels, w3, 3, padding=1),
            ResBlock(w3),
            nn.SiLU(),
            nn.ConvTranspose2d(w3, w2, 4, stride=2, padding=1),
            nn.SiLU(),
            nn.ConvTranspose2d(w2, w1, 4, stride=2, padding=1),
            nn.SiLU(),
            nn.ConvTranspose2d(w1, w0, 4, stride=2, padding=1),
            nn.SiLU(),
            nn.Conv2d(w0, 3, 3, padding=1),
        )

    def forward(self, z: Tensor) -> Tensor:
        return self.net(z)


# ------------------------------------------------------------------------------------ flows


class Context(nn.Module):
    """The sigma-free conditioning of both flows: task, proprioception and past actions -> [N, d]."""

    def __init__(self, cfg: TinyWAMConfig) -> None:
        super().__init__()
        d = cfg.cond_dim
        self.task = nn.Embedding(len(cfg.tasks), d)
        self.mlp = nn.Sequential(
            nn.Linear(cfg.state_dim + cfg.chunk_length * cfg.action_dim, d),
            nn.SiLU(),
            nn.Linear(d, d),
        )

    def forward(self, task: Tensor, state: Tensor, past_actions: Tensor) -> Tensor:
        """task [N] long, state [N, S] (standardized), past_actions [N, L, A] -> [N, d]."""
        return self.task(task) + self.mlp(torch.cat([state, past_actions.flatten(1)], dim=1))


class VideoFlow(nn.Module):
    """v(x, sigma | history): x [N, K, C, s, s] -> [N, K, C, s, s].

    The first convolution is linear in its input, so it is split into a part on the noisy future
    and a part on the history; the history part is computed once per cache (`encode_history`)."""

    def __init__(self, cfg: TinyWAMConfig) -> None:
        super().__init__()
        c, w, d = cfg.latent_channels, cfg.video_width, cfg.cond_dim
        self.cfg = cfg
        self.in_future = nn.Conv2d(cfg.frames * c, w, 3, padding=1)
        self.in_history = nn.Conv2d(cfg.history * c, w, 3, padding=1, bias=False)
        self.sigma_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.blocks = nn.ModuleList(ResBlock(w, d) for _ in range(cfg.video_blocks))
        self.out_norm = nn.GroupNorm(_groups(w), w)
        self.out = nn.Conv2d(w, cfg.frames * c, 3, padding=1)
        # the untrained flow predicts v = 0; training starts from a quiet field
        nn.init.zeros_(self.out.weight)
        assert self.out.bias is not None
        nn.init.zeros_(self.out.bias)

    def encode_history(self, history: Tensor, ctx: Tensor) -> tuple[Tensor, Tensor]:
        """history [N, H, C, s, s], ctx [N, d] -> (feature map [N, w, s, s], ctx [N, d])."""
        return self.in_history(history.flatten(1, 2)), ctx

    def forward(self, x: Tensor, sigma: Tensor, hist: tuple[Tensor, Tensor]) -> Tensor:
        """x [N, K, C, s, s], sigma [N], hist from `encode_history` (batch N or 1)."""
        fmap, ctx = hist
        cond = F.silu(ctx + self.sigma_mlp(sigma_embedding(sigma, self.cfg.cond_dim)))
        h = self.in_future(x.flatten(1, 2)) + fmap
        for block in self.blocks:
            h = block(h, cond)
        return self.out(F.silu(self.out_norm(h))).view_as(x)


class ActionFlow(nn.Module):
    """Inverse dynamics: v(a, sigma | z_hat, history) for a [N, L, A].

    `encode` turns (history frames, imagined frames, context) into one feature per candidate; it
    does not depend on sigma, so it runs once per candidate batch and only the MLP head runs at
    each Euler step."""

    def __init__(self, cfg: TinyWAMConfig) -> None:
        super().__init__()
        c, w, d = cfg.latent_channels, cfg.action_width, cfg.cond_dim
        s = cfg.latent_size
        self.cfg = cfg
        self.conv = nn.Sequential(
            nn.Conv2d((cfg.history + cfg.frames) * c, 64, 3, padding=1),
            ResBlock(64),
            nn.SiLU(),
            nn.Conv2d(64, 128, 4, stride=2, padding=1),
            ResBlock(128),
            nn.SiLU(),
            nn.Conv2d(128, 128, 4, stride=2, padding=1),
            nn.SiLU(),
        )
        self.visual = nn.Linear(128 * (s // 4) ** 2 + d, w)
        la = cfg.chunk_length * cfg.action_dim
        self.inp = nn.Linear(la + w + d, w)
        self.blocks = nn.ModuleList(MLPBlock(w) for _ in range(cfg.action_blocks))
        self.out_norm = nn.LayerNorm(w)
        self.out = nn.Linear(w, la)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def encode(self, history: Tensor, video: Tensor, ctx: Tensor) -> Tensor:
        """history [N, H, C, s, s], video [N, K, C, s, s], ctx [N, d] -> feature [N, w]."""
        h = self.conv(torch.cat([history.flatten(1, 2), video.flatten(1, 2)], dim=1))
        return F.silu(self.visual(torch.cat([h.flatten(1), ctx], dim=1)))

    def forward(self, x: Tensor, sigma: Tensor, feature: Tensor) -> Tensor:
        """x [N, L, A], sigma [N], feature [N, w] -> v [N, L, A]."""
        emb = sigma_embedding(sigma, self.cfg.cond_dim)
        h = self.inp(torch.cat([x.flatten(1), feature, emb], dim=1))
        for block in self.blocks:
            h = block(h)
        return self.out(F.silu(self.out_norm(h))).view_as(x)


class TinyWAMNet(nn.Module):
    """All trainable parts of a TinyWAM and the data statistics that standardize its inputs.

    Buffers (saved with the weights): `latent_mean`, `latent_std` [C] standardize the raw encoder
    output so that the flows see roughly unit-variance latents; `state_mean`, `state_std` [S]
    standardize proprioception."""

    latent_mean: Tensor
    latent_std: Tensor
    state_mean: Tensor
    state_std: Tensor

    def __init__(self, cfg: TinyWAMConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg)
        self.decoder = Decoder(cfg)
        self.context = Context(cfg)
        self.video = VideoFlow(cfg)
        self.action = ActionFlow(cfg)
        c, s = cfg.latent_channels, cfg.state_dim
        self.register_buffer("latent_mean", torch.zeros(c))
        self.register_buffer("latent_std", torch.ones(c))
        self.register_buffer("state_mean", torch.zeros(s))
        self.register_buffer("state_std", torch.ones(s))

    # pixels <-> standardized latents
    def encode(self, frames: Tensor) -> Tensor:
        """frames uint8 [N, H, W, 3] -> standardized latents [N, C, s, s]."""
        x = frames.permute(0, 3, 1, 2).to(self.latent_mean.dtype) / 127.5 - 1.0
        z = self.encoder(x)
        return (z - self.latent_mean[:, None, None]) / self.latent_std[:, None, None]

    def decode(self, latents: Tensor) -> Tensor:
        """standardized latents [N, C, s, s] -> frames uint8 [N, H, W, 3]."""
        z = latents * self.latent_std[:, None, None] + self.latent_mean[:, None, None]
        x = self.decoder(z.to(self.latent_mean.dtype)).clamp(-1.0, 1.0)
        return ((x + 1.0) * 127.5).round().to(torch.uint8).permute(0, 2, 3, 1)

    def normalize_state(self, state: Tensor) -> Tensor:
        return (state - self.state_mean) / self.state_std

    def parameter_counts(self) -> dict[str, int]:
        """Parameters per part: autoencoder, video flow (with context), action flow."""
        count = lambda m: sum(p.numel() for p in m.parameters())
        return {
            "autoencoder": count(self.encoder) + count(self.decoder),
            "context": count(self.context),
            "video_flow": count(self.video),
            "action_flow": count(self.action),
        }
