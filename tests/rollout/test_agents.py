"""The in-process agents' environment: `make_env` renders what the backbone was trained on."""

from __future__ import annotations

import pytest
import torch

from wcd.rollout.agents import BaseAgent, make_env
from wcd.rollout.loop import run_episode
from wcd.wam.tiny.backbone import TinyWAM
from wcd.wam.tiny.model import TinyWAMConfig, TinyWAMNet


def _tiny(image_size: int) -> TinyWAM:
    """An untrained TinyWAM of the given frame size (the rendering is under test, not its skill)."""
    torch.manual_seed(0)
    net = TinyWAMNet(TinyWAMConfig(tasks=("reach",), image_size=image_size))
    return TinyWAM(net, camera="corner4")


@pytest.mark.integration
def test_a_backbone_trained_on_larger_frames_is_rendered_at_its_size() -> None:
    wam = _tiny(96)
    env = make_env(wam, "reach", max_steps=16)
    obs, _ = env.reset(seed=0)
    assert obs["image"].shape == (96, 96, 3) and env.config.camera == "corner4"
    result = run_episode(BaseAgent(wam), env, seed=0, scene="easy")
    assert result.steps == 16  # two chunks encoded and planned at 96x96


@pytest.mark.integration
def test_an_explicit_size_or_camera_overrides_the_backbones() -> None:
    env = make_env(_tiny(96), "reach", width=64, height=64, camera="corner3")
    obs, _ = env.reset(seed=0)
    assert obs["image"].shape == (64, 64, 3) and env.config.camera == "corner3"
