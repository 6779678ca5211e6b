"""LingBot-VA as LeRobot 0.6 ships it (`lerobot.policies.lingbot_va`), behind the same adapter.

LeRobot's port keeps LingBot-VA's transformer (`WanTransformer3DModel`, its attention layers and
RoPE grid) and helpers (`get_mesh_id`, `data_seq_to_patch`) in `lerobot/policies/lingbot_va/
utils.py`, so `LingBotWAM` takes them as it takes the original repository's: only where the
modules come from differs. `lingbot_from_lerobot` builds the adapter over a `LingBotVAPolicy`
(its transformer, the VAE it loaded, its text encoder) with the configuration read from the
policy's own: chunking, both schedules, guidance, the attention window and the cameras.

    from lerobot.policies.lingbot_va.modeling_lingbot_va import LingBotVAPolicy
    policy = LingBotVAPolicy.from_pretrained("path/to/checkpoint")
    wam = lingbot_from_lerobot(policy)
    planner = Planner(wam, PlannerConfig(n_candidates=8))

    wam = lingbot_from_lerobot_checkpoint("path/to/checkpoint")   # and its action statistics

A LeRobot checkpoint keeps the action's quantiles apart from the policy, in the unnormalizer
step of its ``policy_postprocessor.json`` (over the used channels only); the second form reads
them (`lerobot_action_quantiles`), so the adapter serves actions in the robot's units exactly as
LeRobot's postprocessor makes them.

Tested against LeRobot's own ``select_action`` loop: three consecutive chunks from the same
noise give the same latents and actions (`tests/wam/test_lingbot_lerobot.py`).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from torch import Tensor

from wcd.wam.lingbot.adapter import LingBotWAM
from wcd.wam.lingbot.config import LingBotConfig
from wcd.wam.lingbot.source import LingBotModules

LAYOUTS = {"width_concat": "width", "robotwin_tshape": "robotwin_tshape"}
"""LeRobot's camera layouts -> the adapter's."""


def lerobot_modules() -> LingBotModules:
    """The LingBot-VA helpers of the installed LeRobot (ImportError without it)."""
    try:
        from lerobot.policies.lingbot_va import utils
    except ImportError as exc:
        raise ImportError(
            "LeRobot's LingBot-VA was not found: pip install 'lerobot[lingbot-va]>=0.6.1' "
            "(Python >= 3.12)"
        ) from exc
    return LingBotModules(
        model=utils,
        get_mesh_id=utils.get_mesh_id,
        data_seq_to_patch=utils.data_seq_to_patch,
        source=Path(utils.__file__).parent,
    )


def lingbot_config_from_lerobot(config: Any, **overrides: Any) -> LingBotConfig:
    """The adapter's `LingBotConfig` for a LeRobot `LingBotVAConfig` (`overrides` win)."""
    layout = LAYOUTS.get(config.camera_layout)
    if layout is None:
        raise ValueError(f"unknown LeRobot camera layout {config.camera_layout!r}")
    fields: dict[str, Any] = {
        "height": int(config.height),
        "width": int(config.width),
        "frames": int(config.frame_chunk_size),
        "action_per_frame": int(config.action_per_frame),
        "action_channels": tuple(int(c) for c in config.used_action_channel_ids),
        "video_steps": int(config.num_inference_steps),
        "video_shift": float(config.snr_shift),
        "action_steps": int(config.action_num_inference_steps),
        "action_shift": float(config.action_snr_shift),
        "guidance_scale": float(config.guidance_scale),
        "action_guidance_scale": float(config.action_guidance_scale),
        "attn_window": int(config.attn_window),
        "cameras": tuple(config.obs_cam_keys),
        "layout": layout,
        "hflip": bool(getattr(config, "image_hflip", False)),
    }
    fields.update(overrides)
    return LingBotConfig(**fields)


def lingbot_from_lerobot(
    policy: Any,
    text_encoder: Callable[[str], Tensor] | None = None,
    **overrides: Any,
) -> LingBotWAM:
    """`LingBotWAM` over a LeRobot `LingBotVAPolicy`'s transformer and VAE.

    Args:
        policy: the LeRobot policy (weights loaded; its VAE and text encoder are loaded here
            as LeRobot loads them, from its `wan_pretrained_path`, unless already present).
        text_encoder: prompt -> [Lt, text_dim] (default: the policy's UMT5 encoder).
        overrides: `LingBotConfig` fields to set otherwise (the action quantiles, ...).
    """
    config = policy.config
    if text_encoder is None or "vae" not in getattr(policy, "_frozen", {}):
        policy._ensure_frozen_modules()
    vae = policy._frozen["vae"]
    if text_encoder is None:
        length = int(config.max_sequence_length)

        def encode(prompt: str) -> Tensor:
            return policy._get_t5_prompt_embeds(prompt, length)[0]

        text_encoder = encode
    return LingBotWAM(
        policy.transformer,
        vae,
        text_encoder,
        lingbot_config_from_lerobot(config, **overrides),
        modules=lerobot_modules(),
        name="lingbot-va:lerobot",
    )


POSTPROCESSOR = "policy_postprocessor.json"
"""The file of a LeRobot checkpoint that names its postprocessor's steps and state files."""


def lerobot_action_quantiles(checkpoint: str | Path) -> tuple[list[float], list[float]]:
    """(q01, q99), each [n_used], of the action's quantile unnormalizer in a LeRobot checkpoint.

    Raises:
        FileNotFoundError: no postprocessor file or state file.
        ValueError: the postprocessor has no QUANTILES unnormalizer of the action, or its
            statistics are missing, of different lengths, or not finite.
    """
    from safetensors.numpy import load_file

    folder = Path(checkpoint)
    path = folder / POSTPROCESSOR
    if not path.exists():
        raise FileNotFoundError(f"{folder} has no {POSTPROCESSOR} (not a LeRobot checkpoint?)")
    steps = json.loads(path.read_text()).get("steps", [])
    for step in steps:
        config = step.get("config", {})
        if step.get("registry_name") != "unnormalizer_processor":
            continue
        if config.get("norm_map", {}).get("ACTION") != "QUANTILES" or not step.get("state_file"):
            continue
        state = load_file(str(folder / step["state_file"]))
        if "action.q01" not in state or "action.q99" not in state:
            raise ValueError(f"{folder}: the action unnormalizer holds no q01/q99")
        q01, q99 = state["action.q01"].astype(float), state["action.q99"].astype(float)
        if q01.shape != q99.shape or q01.ndim != 1:
            raise ValueError(f"{folder}: q01 {q01.shape} and q99 {q99.shape} differ")
        if not (np.isfinite(q01).all() and np.isfinite(q99).all()):
            raise ValueError(f"{folder}: the action quantiles are not finite")
        return q01.tolist(), q99.tolist()
    raise ValueError(f"{path} has no QUANTILES unnormalizer of the action")


def lingbot_from_lerobot_checkpoint(
    checkpoint: str | Path,
    text_encoder: Callable[[str], Tensor] | None = None,
    device: str | None = None,
    **overrides: Any,
) -> LingBotWAM:
    """`LingBotWAM` over the LeRobot LingBot-VA checkpoint folder `checkpoint` (what
    ``save_pretrained`` and ``lerobot-train`` write), serving actions in the robot's units from
    the checkpoint's own action quantiles.

    Args:
        checkpoint: the folder (config.json of type ``lingbot_va``, the weights, the
            postprocessor). Its VAE and text encoder load from its ``wan_pretrained_path``.
        text_encoder: as for `lingbot_from_lerobot`.
        device: the policy's device (None: the checkpoint's).
        overrides: `LingBotConfig` fields to set otherwise.
    """
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.lingbot_va.modeling_lingbot_va import LingBotVAPolicy

    config = PreTrainedConfig.from_pretrained(str(checkpoint))
    if getattr(config, "type", None) != "lingbot_va":
        raise ValueError(f"{checkpoint} is a {config.type!r} checkpoint, not a LingBot-VA one")
    if device is not None:
        config.device = device
    policy = LingBotVAPolicy.from_pretrained(str(checkpoint), config=config)
    q01, q99 = lerobot_action_quantiles(checkpoint)
    used = [int(c) for c in config.used_action_channel_ids]
    if len(q01) != len(used):
        raise ValueError(f"{checkpoint}: {len(q01)} action quantiles for {len(used)} used channels")
    full01, full99 = [0.0] * int(config.action_dim), [0.0] * int(config.action_dim)
    for i, channel in enumerate(used):  # the adapter indexes the full action vector
        full01[channel], full99[channel] = q01[i], q99[i]
    fields = {
        "action_q01": tuple(full01),
        "action_q99": tuple(full99),
        "action_span_eps": 0.0,
        **overrides,
    }
    return lingbot_from_lerobot(policy, text_encoder, **fields)
