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


def test_forked_base_agents_each_commit_the_held_first_frame_actions() -> None:
    """A backbone whose first chunk holds the observation (LingBot-VA; a spec stand-in here,
    as it cannot run in CI): every branch forked at the first decision commits the held frame-0
    actions in front of what it executed, not only the first branch to observe."""
    from types import SimpleNamespace

    import numpy as np

    from wcd.rollout.agents import BaseAgent

    spec = SimpleNamespace(
        chunk_length=8, frames_per_chunk=2, frames_per_latent=1, first_chunk_holds_observation=True
    )
    base = BaseAgent(SimpleNamespace(spec=spec))  # type: ignore[arg-type]
    chunk = np.arange(32, dtype=np.float32).reshape(8, 4)
    executed = base.held.first_chunk(chunk)
    assert executed.shape == (4, 4)
    a, b = base.fork(), base.fork()
    for agent in (a, b, base):
        np.testing.assert_array_equal(agent.held.executed(executed), chunk)
