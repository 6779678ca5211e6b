"""What crosses the robot boundary: camera images into one canvas frame, and actions between the
model's normalized space and robot units (LingBot-VA's quantile normalization)."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from wcd.wam.lingbot.config import LingBotConfig


def compose_canvas(config: LingBotConfig, images: dict[str, np.ndarray]) -> np.ndarray:
    """One frame's camera images (uint8 [H_i, W_i, 3] each, any size) -> the canvas
    [*frame_size, 3]: each camera resized bilinearly as LingBot-VA resizes it, then tiled."""
    h, w = config.frame_size
    canvas = torch.zeros(3, h, w)
    for i, (key, size) in enumerate(zip(config.cameras, config.camera_sizes(), strict=True)):
        img = np.asarray(images[key])
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3 or min(img.shape) < 1:
            raise ValueError(f"camera {key!r} must be uint8 [H, W, 3], got {img.dtype} {img.shape}")
        x = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1)[None].float()
        x = torch.nn.functional.interpolate(x, size=size, mode="bilinear", align_corners=False)
        top, left = config.camera_origin(i)
        canvas[:, top : top + size[0], left : left + size[1]] = x[0]
    return canvas.round().clamp(0, 255).to(torch.uint8).permute(1, 2, 0).numpy()


def canvas_frames(frames: np.ndarray | Tensor, frame_shape: tuple[int, ...]) -> Tensor:
    """Checked canvas frames as a uint8 tensor [T, *frame_shape]."""
    x = torch.as_tensor(np.asarray(frames))
    if x.ndim != 4 or tuple(x.shape[1:]) != frame_shape or x.dtype != torch.uint8:
        raise ValueError(
            f"frames must be uint8 [T, {', '.join(map(str, frame_shape))}], "
            f"got {x.dtype} {tuple(x.shape)}"
        )
    return x


ZERO_SPAN = 1e-8
"""The span a channel whose q01 equals its q99 gets (LeRobot's unnormalizer's eps)."""


def _quantiles(config: LingBotConfig) -> tuple[Tensor, Tensor] | None:
    """(q01, q99 - q01 + eps) [A_active] of the active channels, or None without quantiles."""
    if config.action_q01 is None or config.action_q99 is None:
        return None
    idx = list(config.action_channels)
    q01 = torch.tensor(config.action_q01, dtype=torch.float64)[idx]
    q99 = torch.tensor(config.action_q99, dtype=torch.float64)[idx]
    span = q99 - q01 + config.action_span_eps  # LingBot-VA's quantile normalization
    return q01, torch.where(span == 0, torch.full_like(span, ZERO_SPAN), span)


def to_robot_units(config: LingBotConfig, actions: np.ndarray) -> np.ndarray:
    """[..., A_active] normalized actions -> robot units (identity without quantiles)."""
    q = _quantiles(config)
    if q is None:
        return actions
    lo, span = (t.numpy() for t in q)
    return ((np.asarray(actions, np.float64) + 1.0) / 2.0 * span + lo).astype(np.float32)


def from_robot_units(config: LingBotConfig, actions: np.ndarray) -> np.ndarray:
    """Inverse of `to_robot_units` (for the executed actions a robot reports)."""
    q = _quantiles(config)
    if q is None:
        return actions
    lo, span = (t.numpy() for t in q)
    return ((np.asarray(actions, np.float64) - lo) / span * 2.0 - 1.0).astype(np.float32)
