"""The training losses of a TinyWAM, one per stage.

Autoencoder: reconstruction MSE in [-1, 1] pixel units. WAM: flow matching in the native sigma
convention, x_sigma = (1 - sigma) x + sigma eps with target v = eps - x, sigma drawn uniformly
and passed through the inference schedule's shift, for the video flow and the action flow.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from wcd.flow import shift_sigma
from wcd.wam.tiny.batches import Windows
from wcd.wam.tiny.model import TinyWAMNet


def detail_weights(x: Tensor, strength: float) -> Tensor:
    """Per-pixel loss weights [B, 1, H, W] of frames x [B, 3, H, W] that favour fine detail.

    A plain MSE lets a 64x64 autoencoder drop the objects a task is about: a puck or a goal
    marker covers a few pixels of a frame that is mostly table, so forgetting it costs almost
    nothing. The weight is 1 + strength * d / mean(d), where d is the frame's local contrast
    (its distance from a 3x3 box blur, averaged over colour channels and dilated by 3x3): high
    on edges and small objects, low on flat background. Each frame's weights average
    1 + strength, so `strength` sets how much of the loss goes to detail.
    """
    if strength == 0:
        return torch.ones_like(x[:, :1])
    d = (x - F.avg_pool2d(x, 3, stride=1, padding=1, count_include_pad=False)).abs()
    d = F.max_pool2d(d.mean(1, keepdim=True), 3, stride=1, padding=1)
    d = d / d.mean(dim=(2, 3), keepdim=True).clamp_min(1e-6)
    return 1.0 + strength * d


def ae_loss(net: TinyWAMNet, frames: Tensor, detail: float = 0.0) -> Tensor:
    """Reconstruction MSE in [-1, 1] units of uint8 frames [B, H, W, 3], weighted towards
    detail by `detail_weights` (a plain MSE at detail = 0)."""
    x = frames.permute(0, 3, 1, 2).float() / 127.5 - 1.0
    err = (net.decoder(net.encoder(x)) - x).square()
    if detail == 0:
        return err.mean()
    w = detail_weights(x, detail)
    return (err * w).mean() / w.mean()


def wam_losses(
    net: TinyWAMNet, w: Windows, g: torch.Generator, cond_noise: float
) -> tuple[Tensor, Tensor]:
    """(video flow loss, action flow loss): MSE of the predicted v against eps - x."""
    cfg = net.cfg
    b = w.task.shape[0]
    ctx = net.context(w.task, net.normalize_state(w.state), w.past_actions)

    sv = shift_sigma(torch.rand(b, generator=g, dtype=torch.float64), cfg.video_shift).float()
    eps_v = torch.randn(w.future.shape, generator=g)
    sig = sv.view(b, 1, 1, 1, 1)
    xv = (1 - sig) * w.future + sig * eps_v
    v = net.video(xv, sv, net.video.encode_history(w.history, ctx))
    video_loss = F.mse_loss(v, eps_v - w.future)

    sa = shift_sigma(torch.rand(b, generator=g, dtype=torch.float64), cfg.action_shift).float()
    eps_a = torch.randn(w.actions.shape, generator=g)
    sig = sa.view(b, 1, 1)
    xa = (1 - sig) * w.actions + sig * eps_a
    future = w.future + cond_noise * torch.randn(w.future.shape, generator=g)
    feature = net.action.encode(w.history, future, ctx)
    va = net.action(xa, sa, feature)
    action_loss = F.mse_loss(va, eps_a - w.actions)
    return video_loss, action_loss
