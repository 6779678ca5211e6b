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


@pytest.mark.integration
def test_the_backbone_is_rendered_as_its_training_frames_were() -> None:
    """A backbone trained on multisampled frames without the goal sphere (LeRobot's view) is
    observed that way, not with the environment's fast defaults."""
    import numpy as np

    from wcd.envs import MetaWorldEnv

    torch.manual_seed(0)
    net = TinyWAMNet(TinyWAMConfig(tasks=("reach",)))
    wam = TinyWAM(net, camera="corner4", rendering={"fast_render": False, "goal_marker": False})
    env = make_env(wam, "reach")
    assert (env.config.fast_render, env.config.goal_marker) == (False, False)
    obs, _ = env.reset(seed=0)
    same = MetaWorldEnv("reach", camera="corner4", fast_render=False, goal_marker=False)
    np.testing.assert_array_equal(obs["image"], same.reset(seed=0)[0]["image"])
    default, _ = make_env(TinyWAM(net, camera="corner4"), "reach").reset(seed=0)
    assert np.abs(default["image"].astype(int) - obs["image"]).mean() > 1.0  # another view
    # an explicit option still wins
    assert make_env(wam, "reach", fast_render=True).config.fast_render is True


@pytest.mark.integration
def test_collected_rendering_travels_through_training_to_the_episode_runner(
    tmp_path, capsys
) -> None:
    """`wcd collect` with LeRobot's rendering, `wcd train`, `load_model`: `make_env` renders
    the collection's settings."""
    import json

    from wcd.cli import main
    from wcd.data.reader import DemoDataset
    from wcd.wam.tiny.checkpoint import load_model

    data, run = tmp_path / "ds", tmp_path / "run"
    collect = ["collect", "--root", str(data), "--collect.tasks", "reach"]
    collect += ["--collect.episodes", "2", "--collect.env.fast_render", "false"]
    collect += ["--collect.env.goal_marker_size", "0.05", "--workers", "0", "--no_progress"]
    assert main(collect) == 0
    expected = {
        "fast_render": False,
        "goal_marker": True,
        "goal_marker_size": 0.05,
        "goal_marker_rgba": (0.1, 0.9, 0.1, 1.0),
    }
    assert DemoDataset(data).rendering == expected
    train = ["train", "--data", str(data), "--out", str(run), "--train.ae_steps", "2"]
    train += ["--train.wam_steps", "2", "--no_progress"]
    assert main(train) == 0
    saved = json.loads((run / "config.json").read_text())["dataset"]["rendering"]
    assert saved["fast_render"] is False and saved["goal_marker_size"] == 0.05
    wam = load_model(run)
    assert dict(wam.spec.rendering) == expected
    env = make_env(wam, "reach")
    assert (env.config.fast_render, env.config.goal_marker_size) == (False, 0.05)
