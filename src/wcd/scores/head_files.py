"""A learned head on disk: NAME.safetensors (the weights) and NAME.json beside it.

The JSON names its format, describes the head (shapes, task names, config, accuracy) and holds
the weights' SHA-256, so that a pair from two different saves is refused. Both files are written
atomically, the JSON last: a reader never pairs it with other weights. The demonstration-progress
head (`wcd.scores.demo_progress`) and the verifier (`wcd.scores.verifier`) are stored this way;
both record the weights digest of the backbone they learned from (`check_backbone_weights`).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from safetensors import SafetensorError
from safetensors.torch import load as load_tensors
from safetensors.torch import save as save_tensors
from torch import Tensor

from wcd.base.atomic import atomic_write, atomic_write_json

SUFFIX = ".safetensors"


def head_files(path: str | Path, what: str) -> tuple[Path, Path]:
    """The weights file and the JSON beside it of the head file `path` (NAME.safetensors);
    `what` names the head in errors."""
    weights = Path(path)
    if weights.suffix != SUFFIX:
        raise ValueError(f"a {what} file ends in {SUFFIX}, got {weights}")
    return weights, weights.with_suffix(".json")


def write_head(path: str | Path, what: str, tensors: dict[str, Tensor], meta: dict) -> None:
    """Write `tensors` to `path` and `meta` (plus the weights' digest) to the JSON beside it."""
    weights, meta_path = head_files(path, what)
    payload = save_tensors({k: v.detach().contiguous().clone() for k, v in tensors.items()})
    atomic_write(weights, payload)
    atomic_write_json(meta_path, {**meta, "weights_sha256": hashlib.sha256(payload).hexdigest()})


def read_head(path: str | Path, what: str, format_: str) -> tuple[dict[str, Tensor], dict]:
    """The tensors and JSON of the head at `path`, checked to be one save of format `format_`;
    FileNotFoundError or a ValueError naming what is wrong."""
    weights, meta_path = head_files(path, what)
    for p in (weights, meta_path):
        if not p.exists():
            raise FileNotFoundError(f"no {what} at {weights} ({p.name} missing)")
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{meta_path} is not a {what}'s JSON: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != format_:
        raise ValueError(f"{meta_path} is not a {what} ({format_})")
    payload = weights.read_bytes()
    if hashlib.sha256(payload).hexdigest() != meta.get("weights_sha256"):
        raise ValueError(f"{weights} are not the weights {meta_path} describes (another save?)")
    try:
        tensors = load_tensors(payload)
    except SafetensorError as exc:
        raise ValueError(
            f"{weights} does not hold the {what} {meta_path} describes: {exc}"
        ) from None
    return tensors, meta


def check_backbone_weights(trained_on: str | None, model: Any, what: str) -> None:
    """Refuse a head learned on the latents of the backbone with weights `trained_on` (sha256)
    for `model` if it was loaded from other weights: two trainings of one architecture have
    latents of the same shape and the same tasks, but not the same latent space. Either digest
    unknown (None): nothing to check. `what` names the head in the error."""
    mine = getattr(model, "weights_sha256", None)
    if trained_on and mine and trained_on != mine:
        raise ValueError(
            f"the {what} learned the latents of the backbone with weights sha256 "
            f"{trained_on[:12]}...; {model.spec.name} has {mine[:12]}...: train one on this "
            "backbone"
        )
