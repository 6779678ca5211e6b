"""Which of the frames observed along an executed chunk are the chunk's key frames: the episode
loop's rule, defined with the loop in `wcd_client.keyframes` (the `wcd-client` distribution)."""

from __future__ import annotations

from wcd_client.keyframes import key_frame_indices

__all__ = ["key_frame_indices"]
