"""The backbone protocol's declared facts and optional capabilities."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from wcd.flow import FlowSchedule
from wcd.testing import GaussianFlowWAM
from wcd.wam.protocol import ObservationComposer, RobotActionTransform, WAMSpec


def spec(**fields) -> WAMSpec:
    base = dict(
        name="s",
        latent_shape=(2, 4, 1, 1),
        action_shape=(4, 2),
        frame_shape=(64, 64, 3),
        video_schedule=FlowSchedule(4),
        action_schedule=FlowSchedule(4),
    )
    return WAMSpec(**{**base, **fields})


def test_spec_defaults_frame_dtype_by_frame_shape_and_one_frame_per_latent() -> None:
    image = spec()
    assert image.frame_dtype is None and image.frame_numpy_dtype == np.uint8
    assert image.frames_per_latent == 1 and image.camera is None
    vector = spec(frame_shape=(4,))
    assert vector.frame_numpy_dtype == np.float32
    # the default follows the frame shape, also through dataclasses.replace
    assert replace(image, frame_shape=(4,)).frame_numpy_dtype == np.float32


def test_spec_takes_declared_facts_and_refuses_bad_ones() -> None:
    s = spec(frame_dtype="float16", frames_per_latent=4, camera="corner")
    assert s.frame_numpy_dtype == np.float16
    assert s.frames_per_latent == 4 and s.camera == "corner"
    with pytest.raises(ValueError, match="frames_per_latent"):
        spec(frames_per_latent=0)
    with pytest.raises(ValueError, match="frame_dtype"):
        spec(frame_dtype="no-such-dtype")
    assert spec(rendering=(("fast_render", False),)).rendering == (("fast_render", False),)
    with pytest.raises(ValueError, match="unknown rendering settings 'shadows'"):
        spec(rendering=(("shadows", False),))


class Transform:
    def to_robot_actions(self, actions: np.ndarray) -> np.ndarray:
        return actions

    def from_robot_actions(self, actions: np.ndarray) -> np.ndarray:
        return actions


class HalfTransform:
    def to_robot_actions(self, actions: np.ndarray) -> np.ndarray:
        return actions


class Composer:
    observation_keys = ("left", "right")

    def compose_observation(self, images: dict[str, np.ndarray]) -> np.ndarray:
        return images["left"]


class KeysOnly:
    observation_keys = ("left",)


def test_a_capability_is_the_whole_protocol_or_none() -> None:
    assert isinstance(Transform(), RobotActionTransform)
    assert not isinstance(HalfTransform(), RobotActionTransform)
    assert isinstance(Composer(), ObservationComposer)
    assert not isinstance(KeysOnly(), ObservationComposer)
    plain = GaussianFlowWAM(torch.zeros(1, 4), 1.0)
    assert not isinstance(plain, RobotActionTransform | ObservationComposer)
