"""The server uses what a backbone declares (spec fields, optional protocols) and nothing else:
declared robot-action transforms and cameras are applied, an undeclared look-alike attribute is
ignored, and a backbone that declares nothing gets the documented defaults."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest
import torch

from tests.serve.conftest import TASK, observation, planner_config, session
from wcd.serve import BackgroundServer, PolicyClient, ServerConfig
from wcd.serve.session import ProtocolError, Session
from wcd.testing import GaussianFlowWAM
from wcd.wam.protocol import (
    ObservationComposer,
    RobotActionTransform,
    WAMSpec,
    WorldActionModel,
)


class Delegate:
    """A backbone that forwards the six protocol members to another one and declares nothing
    more; it records the executed actions each commit receives."""

    def __init__(self, inner: WorldActionModel, spec: WAMSpec | None = None) -> None:
        self.inner = inner
        self._spec = spec or inner.spec
        self.executed: list[np.ndarray | None] = []

    @property
    def spec(self) -> WAMSpec:
        return self._spec

    def reset(self, task: str) -> Any:
        return self.inner.reset(task)

    def encode(self, frames: Any) -> torch.Tensor:
        return self.inner.encode(frames)

    def commit(self, cache: Any, latents: Any, state: Any, executed_actions: Any) -> Any:
        self.executed.append(
            None if executed_actions is None else torch.as_tensor(executed_actions).clone().numpy()
        )
        return self.inner.commit(cache, latents, state, executed_actions)

    def video_velocity(self, cache: Any, x: torch.Tensor, sigma: float) -> torch.Tensor:
        return self.inner.video_velocity(cache, x, sigma)

    def prepare_actions(self, cache: Any, video: torch.Tensor) -> Any:
        return self.inner.prepare_actions(cache, video)

    def action_velocity(self, condition: Any, x: torch.Tensor, sigma: float) -> torch.Tensor:
        return self.inner.action_velocity(condition, x, sigma)


def robot(a: np.ndarray) -> np.ndarray:
    return (2.0 * np.asarray(a, np.float64) + 0.5).astype(np.float32)


class RobotUnits(Delegate, RobotActionTransform):
    """Declares an affine map between its actions and the robot's."""

    def to_robot_actions(self, actions: np.ndarray) -> np.ndarray:
        return robot(actions)

    def from_robot_actions(self, actions: np.ndarray) -> np.ndarray:
        return ((np.asarray(actions, np.float64) - 0.5) / 2.0).astype(np.float32)


class LookAlike(Delegate):
    """Carries attributes named like capabilities without declaring any: half of
    RobotActionTransform, cameras without a composer, frame facts outside its spec."""

    frame_dtype = np.float32
    frames_per_latent = 4
    observation_keys = ("cam_high",)

    def to_robot_actions(self, actions: np.ndarray) -> np.ndarray:
        return robot(actions)


class TwoCameras(Delegate, ObservationComposer):
    """Declares two cameras of any size of at least 64 x 32, tiled side by side."""

    @property
    def observation_keys(self) -> tuple[str, ...]:
        return ("left", "right")

    def compose_observation(self, images: dict[str, np.ndarray]) -> np.ndarray:
        parts = [images[k][:64, :32] for k in self.observation_keys]
        if any(p.shape[:2] != (64, 32) for p in parts):
            raise ValueError("each camera needs at least 64 x 32 pixels")
        return np.concatenate(parts, axis=1)


def first_infer(s: Session, **extra: Any) -> dict[str, Any]:
    s.handle({"type": "reset", "task": TASK, "seed": 3})
    return s.handle({"type": "infer", "observation": observation(), **extra})


def test_declared_robot_action_transform_maps_replies_and_executed_actions(wam) -> None:
    plain, units = Delegate(wam), RobotUnits(wam)
    a = first_infer(session(plain), return_candidates=True)
    s = session(units)
    b = first_infer(s, return_candidates=True)
    assert b["chosen"] == a["chosen"]
    np.testing.assert_allclose(b["actions"], robot(a["actions"]), atol=1e-6)
    np.testing.assert_allclose(b["candidates"], robot(a["candidates"]), atol=1e-6)
    # executed actions come back in robot units and reach the backbone in its own
    s.handle(
        {"type": "feedback", "observation": observation(1, 2), "executed_actions": b["actions"][:5]}
    )
    np.testing.assert_allclose(units.executed[-1], a["actions"][:5], atol=1e-6)

    # LingBot-VA's dialect: the [A, F, N] action reply and the executed 'state' too
    k, per = wam.spec.frames_per_chunk, wam.spec.chunk_length // wam.spec.frames_per_chunk

    def lingbot(model: Delegate) -> tuple[Session, np.ndarray]:
        s = session(model)
        assert s.handle({"reset": True, "prompt": TASK, "seed": 4}) == {}
        ret = s.handle({"obs": {"observation.images.cam_high": observation()["image"]}})
        return s, ret["action"]

    (_, a), (s, b) = lingbot(plain), lingbot(units)
    assert b.shape == (4, k + 1, per)  # the zero frame in front of the first chunk
    np.testing.assert_allclose(b[:, 1:], robot(a[:, 1:]), atol=1e-6)
    frames = [{"observation.images.cam_high": f} for f in observation(2, 2)["image"]]
    s.handle({"compute_kv_cache": True, "obs": frames, "state": b})
    executed = a[:, 1:].transpose(1, 2, 0).reshape(-1, 4)
    np.testing.assert_allclose(units.executed[-1], executed, atol=1e-6)


def test_lookalike_attributes_are_ignored_and_the_defaults_apply(wam) -> None:
    plain, look = Delegate(wam), LookAlike(wam)
    assert not isinstance(look, RobotActionTransform | ObservationComposer)
    s = session(look)
    assert s.metadata() == session(plain).metadata()
    meta = s.metadata()
    assert meta["frames_per_latent"] == 1
    assert meta["observation"]["image"] == {"shape": [64, 64, 3], "dtype": "|u1"}
    assert "cam_high" not in meta["observation"]
    a = first_infer(session(plain))
    b = first_infer(s)
    np.testing.assert_array_equal(b["actions"], a["actions"])  # not mapped by to_robot_actions
    executed = np.full((3, 4), 0.25, np.float32)
    s.handle({"type": "feedback", "observation": observation(1, 2), "executed_actions": executed})
    np.testing.assert_array_equal(look.executed[-1], executed)
    # K * frames_per_latent of the spec (1), not the attribute (4), bounds a feedback
    s.handle({"type": "infer"})
    with pytest.raises(ProtocolError, match="at most 2 key frames"):
        s.handle({"type": "feedback", "observation": observation(2, 3)})


def test_a_backbone_declaring_nothing_gets_float_vector_frames() -> None:
    gauss = GaussianFlowWAM(torch.zeros(1, 4), 1.0, frames=2)
    meta = session(gauss).metadata()
    assert meta["observation"] == {"image": {"shape": [2], "dtype": "<f4"}}
    assert meta["frames_per_latent"] == 1


def test_declared_frame_facts_in_the_spec_are_used(wam) -> None:
    wide = Delegate(wam, replace(wam.spec, frames_per_latent=2))
    s = session(wide)
    assert s.metadata()["frames_per_latent"] == 2
    first_infer(s)
    with pytest.raises(ProtocolError, match="at most 4 key frames"):
        s.handle({"type": "feedback", "observation": observation(1, 5)})
    f16 = Delegate(wam, replace(wam.spec, frame_dtype="float16"))
    assert session(f16).metadata()["observation"]["image"]["dtype"] == "<f2"
    s = session(f16)
    s.handle({"type": "reset", "task": TASK})
    with pytest.raises(ProtocolError, match="dtype float16"):
        s.handle({"type": "infer", "observation": observation()})


def test_declared_cameras_are_read_and_composed(wam) -> None:
    cams = TwoCameras(wam)
    s = session(cams)
    meta = s.metadata()
    assert meta["observation"] == {
        "left": {"shape": [-1, -1, 3], "dtype": "|u1"},
        "right": {"shape": [-1, -1, 3], "dtype": "|u1"},
        "state": {"shape": [4], "dtype": "<f4"},
    }
    obs = observation()
    rng = np.random.default_rng(5)
    left = rng.integers(0, 256, (80, 40, 3), dtype=np.uint8)
    right = rng.integers(0, 256, (70, 50, 3), dtype=np.uint8)
    left[:64, :32], right[:64, :32] = obs["image"][:, :32], obs["image"][:, 32:]
    s.handle({"type": "reset", "task": TASK, "seed": 3})
    with pytest.raises(ProtocolError, match="camera 'right'"):
        s.handle({"type": "infer", "observation": {"left": left, "state": obs["state"]}})
    with pytest.raises(ProtocolError, match="64 x 32"):
        small = {"left": left, "right": right[:10], "state": obs["state"]}
        s.handle({"type": "infer", "observation": small})
    b = s.handle(
        {"type": "infer", "observation": {"left": left, "right": right, "state": obs["state"]}}
    )
    # the composed frame is the plain backbone's frame: the same choice
    a = first_infer(session(Delegate(wam)))
    assert b["chosen"] == a["chosen"]
    np.testing.assert_array_equal(b["actions"], a["actions"])


def test_served_actions_are_in_the_declared_robot_units(wam) -> None:
    units = RobotUnits(wam)
    expected = first_infer(session(Delegate(wam)))
    with BackgroundServer(units, ServerConfig(port=0), planner_config(3)) as srv:  # noqa: SIM117
        with PolicyClient(port=srv.port) as client:
            assert client.metadata == session(Delegate(wam)).metadata()
            client.reset(TASK, seed=3)
            obs = observation()
            reply = client.infer(obs["image"], obs["state"])
            assert reply["chosen"] == expected["chosen"]
            np.testing.assert_allclose(reply["actions"], robot(expected["actions"]), atol=1e-6)
            client.feedback(observation(1, 2)["image"], executed=reply["actions"][:4])
            np.testing.assert_allclose(units.executed[-1], expected["actions"][:4], atol=1e-6)
