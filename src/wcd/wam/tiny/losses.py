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


def ae_loss(net: TinyWAMNet, frames: Tensor) -> Tensor:
    """Reconstruction MSE in [-1, 1] units of uint8 frames [B, H, W, 3]."""
    x = frames.permute(0, 3, 1, 2).float() / 127.5 - 1.0
    return F.mse_loss(net.decoder(net.encoder(x)), x)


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
