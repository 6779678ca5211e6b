"""Building a `LingBotWAM` from a released LingBot-VA checkpoint, with its UMT5 prompt encoder."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import torch
from torch import Tensor

from wcd.wam.lingbot.adapter import LingBotWAM
from wcd.wam.lingbot.config import LingBotConfig
from wcd.wam.lingbot.source import import_lingbot


def umt5_text_encoder(
    checkpoint: str | os.PathLike[str], device: str = "cpu", dtype: torch.dtype = torch.bfloat16
) -> Callable[[str], Tensor]:
    """LingBot-VA's prompt encoder from `<checkpoint>/text_encoder` and `<checkpoint>/tokenizer`:
    UMT5, 512 tokens, the embeddings past the prompt's length zeroed (needs `transformers`)."""
    from transformers import T5TokenizerFast, UMT5EncoderModel

    root = Path(checkpoint)
    tokenizer = T5TokenizerFast.from_pretrained(str(root / "tokenizer"))
    encoder = UMT5EncoderModel.from_pretrained(str(root / "text_encoder"), torch_dtype=dtype)
    encoder = encoder.to(device).eval().requires_grad_(False)

    @torch.no_grad()
    def encode(prompt: str) -> Tensor:
        tokens = tokenizer(
            [" ".join(prompt.split())],
            padding="max_length",
            max_length=512,
            truncation=True,
            add_special_tokens=True,
            return_attention_mask=True,
            return_tensors="pt",
        )
        mask = tokens.attention_mask.to(device)
        out = encoder(tokens.input_ids.to(device), mask).last_hidden_state[0]
        length = int(mask.sum())
        out[length:] = 0  # as LingBot-VA: padding positions carry zeros
        return out

    return encode


def load_lingbot(
    checkpoint: str | os.PathLike[str],
    config: LingBotConfig | None = None,
    *,
    source: str | os.PathLike[str] | None = None,
    device: str = "cuda",
    dtype: torch.dtype = torch.bfloat16,
    text_encoder: Callable[[str], Tensor] | None = None,
) -> LingBotWAM:
    """A `LingBotWAM` from a released checkpoint folder (``transformer/``, ``vae/``,
    ``text_encoder/``, ``tokenizer/``, e.g. robbyant/lingbot-va-posttrain-robotwin).

    The transformer is loaded directly (no FSDP) in `dtype`, frozen, with torch SDPA attention;
    the VAE in float32 on the same device; the prompt encoder is LingBot-VA's UMT5 unless
    `text_encoder` is given. Needs a GPU for the released 5B model."""
    from diffusers import AutoencoderKLWan

    lb = import_lingbot(source)
    root = Path(checkpoint)
    transformer = lb.model.WanTransformer3DModel.from_pretrained(
        str(root / "transformer"), torch_dtype=dtype, attn_mode="torch"
    )
    transformer = transformer.to(device).eval().requires_grad_(False)
    vae = AutoencoderKLWan.from_pretrained(str(root / "vae"), torch_dtype=torch.float32).to(device)
    text = text_encoder or umt5_text_encoder(root, device=device, dtype=dtype)
    return LingBotWAM(transformer, vae, text, config, modules=lb, name=f"lingbot-va:{root.name}")
