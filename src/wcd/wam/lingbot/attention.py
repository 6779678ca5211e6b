"""Attention of N candidates over one shared, functional history, in LingBot-VA's layers."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import torch
import torch.utils.checkpoint
from torch import Tensor, nn


def _rope(x: Tensor, freqs: Tensor) -> Tensor:
    """Rotate x [B, L, heads, d] by complex frequencies [B, L, 1, d/2] (pairs of channels)."""
    pairs = torch.view_as_complex(x.to(torch.float64).reshape(*x.shape[:3], -1, 2))
    return torch.view_as_real(pairs * freqs).flatten(3).to(x.dtype)


ATTENTION_CHUNK_ELEMENTS = 2**27
"""Largest attention-score tensor (elements) computed at once; heads are processed in groups
beyond it (RoboTwin at N = 8 with guidance: a few heads per group, about 0.5 GB of float32)."""


def shared_history_attention(
    q: Tensor,
    history: tuple[Tensor, Tensor] | None,
    local: tuple[Tensor, Tensor],
    max_elements: int = ATTENTION_CHUNK_ELEMENTS,
) -> Tensor:
    """softmax(q [k_hist; k_local]^T / sqrt(d)) [v_hist; v_local], without repeating the history.

    Args:
        q: [B, L, h, d] queries, B = G * M (G history rows, each shared by M candidates, rows
            ordered [group 0 x M, group 1 x M, ...]).
        history: keys and values [G, T, h, d] shared within each group, or None.
        local: keys and values [B, T', h, d] of each row's own tokens.
        max_elements: bound on the score tensor computed at once (heads are grouped to fit).

    Returns:
        [B, L, h, d] in q's dtype.
    """
    b, length, heads, _ = q.shape
    keys = local[0].shape[1] + (0 if history is None else history[0].shape[1])
    per = max(1, min(heads, max_elements // max(1, b * length * keys)))
    if per >= heads:
        return _attention(q, history, local)
    parts = []
    for h0 in range(0, heads, per):
        sl = slice(h0, h0 + per)
        hist = None if history is None else (history[0][:, :, sl], history[1][:, :, sl])
        parts.append(_attention(q[:, :, sl], hist, (local[0][:, :, sl], local[1][:, :, sl])))
    return torch.cat(parts, dim=2)


def _attention(
    q: Tensor, history: tuple[Tensor, Tensor] | None, local: tuple[Tensor, Tensor]
) -> Tensor:
    """`shared_history_attention` over all the heads it is given at once."""
    dtype = q.dtype
    acc = torch.promote_types(dtype, torch.float32)  # softmax statistics in >= float32
    q = q.to(acc)
    scale = 1.0 / math.sqrt(q.shape[-1])
    k_l, v_l = local[0].to(acc), local[1].to(acc)
    s_l = torch.einsum("blhd,bthd->bhlt", q, k_l) * scale
    if history is None or history[0].shape[1] == 0:
        return torch.einsum("bhlt,bthd->blhd", torch.softmax(s_l, dim=-1), v_l).to(dtype)
    k_h, v_h = history[0].to(acc), history[1].to(acc)
    g = k_h.shape[0]
    b, length, heads, d = q.shape
    if b % g:
        raise ValueError(f"{b} query rows cannot share {g} history rows")
    qg = q.reshape(g, b // g, length, heads, d)
    s_h = torch.einsum("gmlhd,gthd->gmhlt", qg, k_h).reshape(b, heads, length, -1) * scale
    m = torch.maximum(s_l.amax(-1, keepdim=True), s_h.amax(-1, keepdim=True)).detach()
    p_l, p_h = torch.exp(s_l - m), torch.exp(s_h - m)
    denom = p_l.sum(-1) + p_h.sum(-1)  # [B, h, L]
    out_l = torch.einsum("bhlt,bthd->blhd", p_l, v_l)
    out_h = torch.einsum(
        "gmhlt,gthd->gmlhd", p_h.reshape(g, b // g, heads, length, -1), v_h
    ).reshape(b, length, heads, d)
    out = (out_l + out_h) / denom.permute(0, 2, 1).unsqueeze(-1).to(out_l.dtype)
    return out.to(dtype)


def _checkpointed_attention(
    q: Tensor, k_h: Tensor | None, v_h: Tensor | None, k_l: Tensor, v_l: Tensor
) -> Tensor:
    history = None if k_h is None or v_h is None else (k_h, v_h)
    return shared_history_attention(q, history, (k_l, v_l))


@dataclass
class LayerContext:
    """What one self-attention layer sees during one functional forward pass."""

    history: tuple[Tensor, Tensor] | None
    """Shared keys and values [G, T, h, d]."""
    extra: tuple[Tensor, Tensor] | None = None
    """Per-row keys and values [B, T', h, d] placed before the row's own tokens."""
    record: list[tuple[Tensor, Tensor]] | None = None
    """When a list: the layer appends its new tokens' keys and values (detached)."""

    @property
    def recorded(self) -> tuple[Tensor, Tensor]:
        """The keys and values [B, L, h, d] the layer recorded during a pass (record=[])."""
        assert self.record is not None, "the pass did not record"
        return self.record[0]


class SharedHistoryAttention:
    """Takes over the forward pass of one of LingBot-VA's self-attention layers (`WanAttention`)
    without changing the module: its weights, names and state-dict keys stay as they are, so
    checkpoints load and save unchanged. With a context set, the layer attends functionally to
    our history; without one it runs its original forward (LingBot-VA's own cache path)."""

    def __init__(self, module: nn.Module) -> None:
        self.module = module
        self.context: LayerContext | None = None
        self._original = module.forward
        module.forward = self.forward  # an instance attribute: nn.Module.__call__ finds it first
        module._wcd_shared_history = self  # type: ignore[assignment]

    @classmethod
    def install(cls, module: nn.Module) -> SharedHistoryAttention:
        """The controller of `module`, installed once."""
        existing = getattr(module, "_wcd_shared_history", None)
        return existing if isinstance(existing, cls) else cls(module)

    def forward(
        self,
        q: Tensor,
        k: Tensor,
        v: Tensor,
        rotary_emb: Tensor | None,
        update_cache: int = 0,
        cache_name: str = "pos",
    ) -> Tensor:
        ctx = self.context
        if ctx is None:
            return self._original(
                q, k, v, rotary_emb, update_cache=update_cache, cache_name=cache_name
            )
        # LingBot-VA's WanAttention: its submodules are looked up by name, untyped
        a: Any = self.module
        query = a.norm_q(a.to_q(q)).unflatten(2, (a.heads, -1))
        key = a.norm_k(a.to_k(k)).unflatten(2, (a.heads, -1))
        value = a.to_v(v).unflatten(2, (a.heads, -1))
        if rotary_emb is not None:
            query, key = _rope(query, rotary_emb), _rope(key, rotary_emb)
        if ctx.record is not None:
            ctx.record.append((key.detach(), value.detach()))
        if ctx.extra is not None:
            local = (torch.cat([ctx.extra[0], key], 1), torch.cat([ctx.extra[1], value], 1))
        else:
            local = (key, value)
        if torch.is_grad_enabled() and query.requires_grad:
            # the divergence's VJP: recompute this layer's attention in the backward pass
            # instead of keeping its probabilities for every layer at once
            hist = ctx.history if ctx.history is not None else (None, None)
            out = torch.utils.checkpoint.checkpoint(
                _checkpointed_attention, query, *hist, *local, use_reentrant=False
            )
        else:
            out = shared_history_attention(query, ctx.history, local)
        out = out.flatten(2, 3).type_as(query)
        return a.to_out[1](a.to_out[0](out))


@contextlib.contextmanager
def attending(
    layers: Sequence[SharedHistoryAttention], contexts: Sequence[LayerContext]
) -> Iterator[None]:
    """Set one context per layer for a forward pass, and clear them all afterwards (also when the
    pass raises, so that the layers never keep a stale history)."""
    for layer, ctx in zip(layers, contexts, strict=True):
        layer.context = ctx
    try:
        yield
    finally:
        for layer in layers:
            layer.context = None
