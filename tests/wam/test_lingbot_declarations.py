"""What the LingBot-VA adapter declares, checked without LingBot-VA's checkout: its constructor
only reads the transformer's and VAE's configurations, so stand-ins for them are enough."""

from __future__ import annotations

import types

import numpy as np
import pytest
import torch
from torch import nn

from wcd.online.store import TaskStateStore
from wcd.planner import PlannerConfig
from wcd.scores.features import feature_dims
from wcd.serve.session import Session
from wcd.wam.lingbot import LingBotConfig, LingBotWAM
from wcd.wam.protocol import ObservationComposer, RobotActionTransform, WorldActionModel


def stand_in(config: LingBotConfig) -> LingBotWAM:
    """A LingBotWAM over a transformer without blocks and a VAE without weights."""
    transformer = nn.Module()
    transformer.patch_embedding_mlp = nn.Linear(2, 2)
    transformer.blocks = nn.ModuleList()
    transformer.config = types.SimpleNamespace(in_channels=8, patch_size=(1, 2, 2), action_dim=30)
    vae = nn.Module()
    vae.config = types.SimpleNamespace(latents_mean=[0.0] * 8, latents_std=[1.0] * 8)
    return LingBotWAM(
        transformer,
        vae,
        lambda prompt: torch.zeros(3, 4),
        config,
        modules=types.SimpleNamespace(),  # type: ignore[arg-type]
    )


ROBOTWIN = LingBotConfig(
    cameras=("cam_high", "cam_left", "cam_right"),
    layout="robotwin_tshape",
    action_q01=tuple(-float(i) for i in range(30)),
    action_q99=tuple(float(i) + 1 for i in range(30)),
)


def test_the_adapter_declares_its_frames_and_capabilities() -> None:
    wam = stand_in(ROBOTWIN)
    assert isinstance(wam, WorldActionModel)
    assert isinstance(wam, RobotActionTransform) and isinstance(wam, ObservationComposer)
    spec = wam.spec
    assert spec.frame_dtype == "uint8" and spec.frame_numpy_dtype == np.uint8
    assert spec.frames_per_latent == ROBOTWIN.frames_per_latent == 4
    assert spec.frame_shape == (384, 320, 3)
    assert wam.observation_keys == ROBOTWIN.cameras
    a = np.random.default_rng(0).uniform(-1, 1, spec.action_shape).astype(np.float32)
    assert wam.from_robot_actions(wam.to_robot_actions(a)) == pytest.approx(a, abs=1e-5)


def test_the_server_metadata_of_the_adapter_names_its_cameras() -> None:
    wam = stand_in(ROBOTWIN)
    cfg = PlannerConfig(n_candidates=2)
    session = Session(wam, cfg, TaskStateStore(cfg.predictor, feature_dims(wam.spec)))
    meta = session.metadata()
    assert meta["observation"] == {
        key: {"shape": [-1, -1, 3], "dtype": "|u1"} for key in ROBOTWIN.cameras
    }
    assert meta["frames_per_latent"] == 4
    rng = np.random.default_rng(1)
    images = {k: rng.integers(0, 256, (50, 70, 3), dtype=np.uint8) for k in ROBOTWIN.cameras}
    # the session composes each frame through the adapter
    frames = session._composed(images)
    assert frames.shape == (1, 384, 320, 3)
    assert np.array_equal(frames[0], wam.compose_observation(images))
    # actions cross the boundary in robot units, both ways
    a = rng.uniform(-1, 1, wam.spec.action_shape).astype(np.float32)
    assert np.array_equal(session._to_robot(a), wam.to_robot_actions(a))
    assert np.array_equal(session._from_robot(a), wam.from_robot_actions(a))
