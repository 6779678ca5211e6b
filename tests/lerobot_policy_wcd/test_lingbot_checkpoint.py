"""``--policy.type=wcd`` over a LeRobot LingBot-VA checkpoint folder, with LeRobot's own classes.

A tiny random LingBot-VA is saved as ``lerobot-train`` saves one: the policy's config and
weights, its pre- and postprocessor with action quantiles, and a ``wan_pretrained_path`` folder
holding a tiny Wan VAE, a tiny UMT5 text encoder and a tokenizer (diffusers' and transformers'
own ``save_pretrained``; nothing is downloaded). The plugin must load it through LeRobot,
compose the batch's cameras, plan, and serve actions in the robot's units exactly as LeRobot's
postprocessor would map the model's. Skipped where LeRobot's LingBot-VA is not installed
(Python >= 3.12, ``lerobot[lingbot-va]``; ``scripts/check_lerobot_eval.sh`` runs it).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

pytest.importorskip(
    "lerobot.policies.lingbot_va.modeling_lingbot_va",
    reason="LeRobot 0.6's LingBot-VA is not installed (Python >= 3.12, lerobot[lingbot-va])",
)
pytest.importorskip("diffusers", reason="LeRobot's lingbot-va extra is not installed")

import wcd.envs  # noqa: F401  (the headless GL backend, before diffusers' imports)
from tests.wam.test_lingbot_lerobot import tiny_config
from wcd.testing.lingbot import tiny_wan_vae

TEXT = 32  # the tiny configuration's text_dim
Q01, Q99 = [-1.0, -2.0, -0.5, 0.25], [1.0, 2.0, 0.5, 0.25]  # the last channel's span is 0


def _wan_folder(root: Path) -> Path:
    """vae/, text_encoder/ and tokenizer/ as LeRobot's `_ensure_frozen_modules` loads them."""
    from transformers import T5TokenizerFast, UMT5Config, UMT5EncoderModel

    torch.manual_seed(0)
    tiny_wan_vae(48).save_pretrained(root / "vae")
    UMT5EncoderModel(
        UMT5Config(vocab_size=64, d_model=TEXT, d_kv=8, d_ff=64, num_layers=1, num_heads=2)
    ).save_pretrained(root / "text_encoder")
    # a T5 (unigram) vocabulary of a few words, in T5's order: pad, eos, unk, then words
    words = ["\u2581open", "\u2581the", "\u2581drawer", "\u2581close", "\u2581"]
    vocab = [("<pad>", 0.0), ("</s>", 0.0), ("<unk>", 0.0), *((w, -1.0) for w in words)]
    T5TokenizerFast(vocab=vocab, extra_ids=0).save_pretrained(root / "tokenizer")
    return root


def save_tiny_checkpoint(root: Path) -> Path:
    """Save the tiny random LingBot-VA checkpoint under `root` (``root/ckpt``, with its
    ``root/wan`` folder); returns the checkpoint folder. `scripts/check_lerobot_eval.sh` runs
    ``lerobot-eval --policy.backbone`` on it."""
    from lerobot.policies.lingbot_va.modeling_lingbot_va import LingBotVAPolicy
    from lerobot.policies.lingbot_va.processor_lingbot_va import (
        make_lingbot_va_pre_post_processors,
    )

    config = tiny_config(wan_pretrained_path=str(_wan_folder(root / "wan")))
    torch.manual_seed(1)
    LingBotVAPolicy(config).save_pretrained(root / "ckpt")
    stats = {"action": {"q01": torch.tensor(Q01), "q99": torch.tensor(Q99)}}
    for pipeline in make_lingbot_va_pre_post_processors(config, stats):
        pipeline.save_pretrained(root / "ckpt")
    return root / "ckpt"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_tiny_checkpoint(tmp_path_factory.mktemp("lingbot"))


def test_the_action_quantiles_are_read_and_map_as_lerobots_postprocessor(
    checkpoint: Path,
) -> None:
    from lerobot.processor import PolicyProcessorPipeline
    from lerobot.processor.converters import (
        policy_action_to_transition,
        transition_to_policy_action,
    )

    from wcd.wam.lingbot.lerobot import lerobot_action_quantiles, lingbot_from_lerobot_checkpoint

    q01, q99 = lerobot_action_quantiles(checkpoint)
    assert q01 == pytest.approx(Q01) and q99 == pytest.approx(Q99)
    wam = lingbot_from_lerobot_checkpoint(checkpoint, device="cpu")
    post = PolicyProcessorPipeline.from_pretrained(
        checkpoint,
        "policy_postprocessor.json",
        to_transition=policy_action_to_transition,
        to_output=transition_to_policy_action,
    )
    model = np.random.default_rng(0).uniform(-1, 1, (6, 4)).astype(np.float32)
    theirs = post(torch.from_numpy(model)).numpy()
    ours = wam.to_robot_actions(model)
    assert np.abs(theirs - model).max() > 0.1  # not the identity
    np.testing.assert_allclose(ours, theirs, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(wam.from_robot_actions(ours)[:, :3], model[:, :3], atol=1e-5)


def _batch(image: np.ndarray, task: str) -> dict[str, Any]:
    return {
        "observation.image": torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255.0,
        "task": [task],
    }


def test_the_plugin_plans_over_the_checkpoint_in_robot_units(checkpoint: Path) -> None:
    from lerobot_policy_wcd.configuration_wcd import WCDConfig
    from lerobot_policy_wcd.modeling_wcd import WCDPolicy, load_backbone
    from wcd.planner import Planner, PlannerConfig
    from wcd.rollout.agents import PlannerAgent

    policy = WCDPolicy(WCDConfig(backbone=str(checkpoint), n_candidates=2, seed=4, device="cpu"))
    frames = np.random.default_rng(1).integers(0, 256, (13, 64, 64, 3), dtype=np.uint8)
    task = "open the drawer"
    policy.reset()
    served = torch.cat([policy.select_action(_batch(f, task)) for f in frames])
    assert served.shape == (13, 4) and torch.isfinite(served).all()
    assert len(policy.wcd.decisions) >= 2  # the first chunk was audited, a second chosen

    # the first chunk is a planner's over the same composed frame, mapped to robot units
    wam = load_backbone(str(checkpoint), "cpu")
    agent = PlannerAgent(Planner(wam, PlannerConfig(n_candidates=2, selector="wcd", seed=4)))
    first = wam.compose_observation({"observation.image": frames[0]})
    model_units = agent.start(task, 4, first, np.zeros(0, np.float32))
    expected = wam.to_robot_actions(model_units)
    k = len(expected)
    np.testing.assert_allclose(served[:k].numpy(), expected, rtol=1e-5, atol=1e-5)
    assert np.abs(expected - model_units).max() > 0.1


def test_lerobots_image_hflip_flips_each_camera_before_composing(checkpoint: Path) -> None:
    from lerobot.configs.policies import PreTrainedConfig

    from wcd.wam.lingbot.lerobot import lingbot_config_from_lerobot, lingbot_from_lerobot_checkpoint

    config = PreTrainedConfig.from_pretrained(str(checkpoint))
    assert lingbot_config_from_lerobot(config).hflip is False
    config.image_hflip = True
    assert lingbot_config_from_lerobot(config).hflip is True
    flipped = lingbot_from_lerobot_checkpoint(checkpoint, device="cpu", hflip=True)
    image = np.random.default_rng(2).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    mirrored = np.ascontiguousarray(image[:, ::-1])
    got = flipped.compose_observation({"observation.image": image})
    flipped_back = lingbot_from_lerobot_checkpoint(checkpoint, device="cpu")
    want = flipped_back.compose_observation({"observation.image": mirrored})
    np.testing.assert_array_equal(got, want)
    assert not np.array_equal(got, flipped_back.compose_observation({"observation.image": image}))
