"""wcd's LingBot-VA adapter over LeRobot 0.6's `LingBotVAPolicy`, against LeRobot's own loop.

A tiny random LingBot-VA is built with LeRobot's classes (no download: a tiny random Wan VAE,
the text encoder replaced by fixed prompt embeddings). LeRobot's ``select_action`` runs three
consecutive chunks while its noise draws are recorded; the adapter, given the same noise, the
same observations and the executed chunks, must give the same imagined latents and actions.
Skipped where LeRobot's LingBot-VA is not installed (Python >= 3.12, ``lerobot[lingbot-va]``;
``scripts/check_lerobot_eval.sh`` runs it).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

pytest.importorskip(
    "lerobot.policies.lingbot_va.modeling_lingbot_va",
    reason="LeRobot 0.6's LingBot-VA is not installed (Python >= 3.12, lerobot[lingbot-va])",
)

import wcd.envs  # noqa: F401  (the headless GL backend, before diffusers' imports)
from wcd.testing.lingbot import tiny_wan_vae
from wcd.wam.lingbot.lerobot import lingbot_config_from_lerobot, lingbot_from_lerobot
from wcd.wam.protocol import encode_observation
from wcd.wam.sampling import propose

FRAMES, PER_FRAME, SIZE, CHANNELS = 2, 4, 32, (0, 1, 2, 3)


def tiny_config(**fields: Any) -> Any:
    """A tiny LeRobot `LingBotVAConfig` on one 32 x 32 camera, 4 of 8 action channels used,
    2 latent frames of 4 actions a chunk, 3 flow steps; `fields` set others."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.lingbot_va.configuration_lingbot_va import LingBotVAConfig

    return LingBotVAConfig(
        num_attention_heads=2,
        attention_head_dim=24,  # three even RoPE parts
        num_layers=2,
        ffn_dim=64,
        text_dim=32,
        freq_dim=32,
        action_dim=8,
        used_action_channel_ids=list(CHANNELS),
        dtype="float32",
        device="cpu",
        obs_cam_keys=["observation.image"],
        height=SIZE,
        width=SIZE,
        frame_chunk_size=FRAMES,
        action_per_frame=PER_FRAME,
        num_inference_steps=3,
        action_num_inference_steps=3,
        guidance_scale=1.0,
        action_guidance_scale=1.0,
        max_sequence_length=8,
        attn_window=8,
        input_features={
            "observation.image": PolicyFeature(type=FeatureType.VISUAL, shape=(3, SIZE, SIZE))
        },
        **fields,
    )


def _tiny_policy() -> tuple[Any, torch.Tensor]:
    from lerobot.policies.lingbot_va.modeling_lingbot_va import LingBotVAPolicy
    from lerobot.policies.lingbot_va.utils import WanVAEStreamingWrapper

    torch.manual_seed(0)
    config = tiny_config(save_predicted_video=True)
    policy = LingBotVAPolicy(config)
    vae = tiny_wan_vae(48).eval()  # LeRobot's latents have 48 channels
    policy._frozen = {"vae": vae, "streaming_vae": WanVAEStreamingWrapper(vae)}
    return policy, torch.randn(1, config.max_sequence_length, config.text_dim)


def test_the_configuration_is_read_from_lerobots() -> None:
    policy, _ = _tiny_policy()
    cfg = lingbot_config_from_lerobot(policy.config, guidance_scale=2.0)
    assert (cfg.frames, cfg.action_per_frame, cfg.height, cfg.width) == (2, 4, SIZE, SIZE)
    assert cfg.action_channels == CHANNELS and cfg.cameras == ("observation.image",)
    assert (cfg.video_steps, cfg.video_shift, cfg.action_shift) == (3, 5.0, 0.05)
    assert cfg.guidance_scale == 2.0 and cfg.attn_window == 8 and cfg.layout == "width"


def test_three_chunks_equal_lerobots_own_loop() -> None:
    policy, prompt = _tiny_policy()
    frames = np.random.default_rng(0).integers(0, 256, (21, SIZE, SIZE, 3), dtype=np.uint8)

    def batch(i: int) -> dict[str, Any]:
        image = torch.from_numpy(frames[i]).permute(2, 0, 1)[None].float() / 255.0
        return {"observation.image": image, "task": ["task"]}

    # LeRobot's loop: frame 0 conditions the first chunk ((F - 1) x 4 actions), every later
    # observation is a key frame, a chunk is predicted when the queue runs dry
    draws: list[torch.Tensor] = []
    randn = torch.randn

    def recording(*args: Any, **kwargs: Any) -> torch.Tensor:
        x = randn(*args, **kwargs)
        draws.append(x.clone())
        return x

    policy.reset()
    policy._prompt_embeds, policy._negative_prompt_embeds = prompt.clone(), None
    theirs_actions: list[torch.Tensor] = []
    theirs_latents: list[torch.Tensor] = []
    torch.randn = recording  # type: ignore[assignment]
    try:
        for i in range(20):
            seen = getattr(policy, "last_predicted_latents", None)
            theirs_actions.append(policy.select_action(batch(i))[0].clone())
            if policy.last_predicted_latents is not seen:
                theirs_latents.append(policy.last_predicted_latents[0].clone())
    finally:
        torch.randn = randn  # type: ignore[assignment]
    assert [tuple(d.shape) for d in draws] == [(1, 48, 2, 2, 2), (1, 8, 2, 4, 1)] * 3

    # the adapter over the same transformer and VAE, fed the same noise and frames
    wam = lingbot_from_lerobot(policy, text_encoder=lambda _: prompt[0])
    cache = wam.reset("task")
    latents, cache = encode_observation(wam, cache, frames[:1])
    cache = wam.commit(cache, latents, None, None)
    spans = [(1, 5), (5, 13), (13, 21)]  # the frames observed while each chunk ran
    served = [(0, 4), (4, 12), (12, 20)]  # the actions LeRobot served of each chunk
    for k, ((a, b), (s, e)) in enumerate(zip(spans, served, strict=True)):
        video_noise = draws[2 * k].permute(0, 2, 1, 3, 4)  # [1, F, C, h, w]
        action_noise = draws[2 * k + 1][:, list(CHANNELS)].squeeze(-1).flatten(2).transpose(1, 2)
        candidates = propose(wam, cache, video_noise, action_noise, keep_video_states=False)
        ours_latents = candidates.video[0]
        ours_actions = candidates.actions[0]
        mine = ours_actions[PER_FRAME:] if k == 0 else ours_actions  # LeRobot drops frame 0's
        theirs = torch.stack(theirs_actions[s:e])
        expected = theirs_latents[k].permute(1, 0, 2, 3)  # [F, C, h, w]
        scale_v, scale_a = expected.abs().max().item(), theirs.abs().max().item()
        assert scale_v > 0.1 and scale_a > 0.1  # not trivially zero
        assert (ours_latents - expected).abs().max().item() < 1e-4 * max(1.0, scale_v), k
        assert (mine - theirs).abs().max().item() < 1e-4 * max(1.0, scale_a), k
        latents, cache = encode_observation(wam, cache, frames[a:b])
        cache = wam.commit(cache, latents, None, ours_actions)  # LeRobot feeds its whole chunk
