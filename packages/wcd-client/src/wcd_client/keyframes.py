"""Which of the frames observed along an executed chunk are the chunk's key frames (the episode
loop's choice, `wcd_client.loop`; wcd re-exports it as `wcd.base.keyframes`)."""

from __future__ import annotations


def key_frame_indices(n: int, stride: int, frames: int) -> list[int]:
    """Indices, among the n frames observed along an executed chunk, of the real frames that the
    K imagined latent frames stand for (one every `stride` control steps); when the episode ended
    before the first key frame, the last observed frame stands in."""
    idx = [k * stride - 1 for k in range(1, frames + 1) if k * stride - 1 < n]
    return idx or [n - 1]
