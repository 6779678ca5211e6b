"""The adapter's functional episode cache: per layer, the keys and values of the committed
tokens, shared by the N candidates, and the imagined videos' keys and values for the action
flow."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import torch
from torch import Tensor

from wcd.wam.lingbot.encoder import EncoderState


@dataclass
class LingBotCache:
    """One episode's history: per layer, the keys and values of every committed token."""

    task: str
    prompt: Tensor
    """[1, Lt, D] text embedding of the instruction."""
    negative: Tensor | None
    """[1, Lt, D] embedding of the empty prompt (video guidance), or None."""
    keys: tuple[Tensor, ...] = ()
    """Per layer [G, T, h, d] (empty before the first commit)."""
    values: tuple[Tensor, ...] = ()
    """Per layer [G, T, h, d]."""
    next_frame: int = 0
    """RoPE frame index of the next latent frame (LingBot-VA's frame_st_id)."""
    chunk_tokens: tuple[int, ...] = ()
    """Tokens added by each commit, oldest first (for the sliding window)."""
    encoder: EncoderState | None = None
    """The streaming VAE's state per camera group (each causal convolution's cached frames, in
    the encoder's order; never written in place), or None before the first observation."""
    pinned: Tensor | None = None
    """[C, h, w] the initial observation's latent, held as frame 0 of the first chunk until that
    chunk is committed (LingBot-VA's ``init_latent``); None afterwards."""

    @property
    def tokens(self) -> int:
        return 0 if not self.keys else int(self.keys[0].shape[1])

    def history(self, layer: int, rows: int) -> tuple[Tensor, Tensor] | None:
        if not self.keys:
            return None
        return self.keys[layer][:rows], self.values[layer][:rows]

    def text(self, m: int, rows: int) -> Tensor:
        """[rows M, Lt, D]: the prompt for M queries, then the empty prompt for M if rows = 2."""
        parts = [self.prompt.expand(m, -1, -1)]
        if rows == 2:
            assert self.negative is not None
            parts.append(self.negative.expand(m, -1, -1))
        return torch.cat(parts)

    def pin(self, x: Tensor) -> Tensor:
        """x [N, F, C, h, w] with frame 0 replaced by the held initial latent (first chunk)."""
        if self.pinned is None:
            return x
        z = self.pinned.to(x.device, x.dtype)[None, None].expand(x.shape[0], 1, -1, -1, -1)
        return torch.cat([z, x[:, 1:]], 1)

    def append(self, kv: list[tuple[Tensor, Tensor]], frames: int, max_tokens: int) -> LingBotCache:
        """A new cache with kv (per layer [G, T', h, d]) appended over `frames` latent frames (new
        tensors: this cache stays valid) and the oldest commits dropped beyond max_tokens."""
        added = int(kv[0][0].shape[1])
        if self.keys:
            keys = [torch.cat([k0, k1], 1) for k0, (k1, _) in zip(self.keys, kv, strict=True)]
            values = [torch.cat([v0, v1], 1) for v0, (_, v1) in zip(self.values, kv, strict=True)]
        else:
            keys, values = [k for k, _ in kv], [v for _, v in kv]
        chunks = [*self.chunk_tokens, added]
        total = sum(chunks)
        while total > max_tokens and len(chunks) > 1:
            total -= chunks.pop(0)
        drop = int(keys[0].shape[1]) - total
        if drop:
            keys = [k[:, drop:] for k in keys]
            values = [v[:, drop:] for v in values]
        return replace(
            self,
            keys=tuple(keys),
            values=tuple(values),
            next_frame=self.next_frame + frames,
            chunk_tokens=tuple(chunks),
        )


@dataclass
class LingBotActionCondition:
    """The imagined videos' keys and values per layer ([B, Lv, h, d]), for the action flow."""

    cache: LingBotCache
    video_kv: list[tuple[Tensor, Tensor]] = field(default_factory=list)
    rows: int = 1
