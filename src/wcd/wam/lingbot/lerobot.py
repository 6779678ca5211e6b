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

Tested against LeRobot's own ``select_action`` loop: three consecutive chunks from the same
noise give the same latents and actions (`tests/wam/test_lingbot_lerobot.py`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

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
