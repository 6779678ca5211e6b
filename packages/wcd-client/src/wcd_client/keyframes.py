"""Which of the frames observed along an executed chunk are the chunk's key frames (the episode
loop's choice, `wcd_client.loop`; wcd re-exports it as `wcd.base.keyframes`)."""

from __future__ import annotations


def check_per_latent(per_latent: int, stride: int) -> None:
    """A ValueError unless 1 <= per_latent <= stride (a latent frame's real frames lie within
    its stride)."""
    if not 1 <= per_latent <= stride:
        raise ValueError(f"per_latent must be in [1, stride={stride}], got {per_latent}")


def key_frame_indices(n: int, stride: int, frames: int, per_latent: int = 1) -> list[int]:
    """Indices, among the n frames observed along an executed chunk, of the real frames that the
    K imagined latent frames stand for (one every `stride` control steps); when the episode ended
    before the first key frame, the last observed frame stands in.

    A backbone whose latent frame stands for `per_latent` real frames (LingBot-VA's causal VAE:
    4) gets, for each latent frame, the `per_latent` frames that end at its key frame; then an
    episode that ended before the first whole group gives none ([])."""
    check_per_latent(per_latent, stride)
    ends = [k * stride - 1 for k in range(1, frames + 1) if k * stride - 1 < n]
    if per_latent == 1:
        return ends or [n - 1]
    return [i for end in ends for i in range(end - per_latent + 1, end + 1)]


def lingbot_capture_every(per: int) -> int:
    """How many actions apart LingBot-VA's client captures a frame while it executes a latent
    frame of `per` actions: every `per` // 4 (its VAE compresses 4 frames into one latent
    frame), at least every action. A latent frame's last capture is its key frame."""
    return max(1, per // 4)
