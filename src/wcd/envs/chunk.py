"""Execute an action chunk and return what the camera saw along it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np


class _Env(Protocol):
    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]: ...


@dataclass
class ChunkResult:
    """The outcome of executing up to K actions; n = how many ran before the episode ended."""

    frames: np.ndarray
    """uint8 [n, H, W, 3]: frame i is observed after action i ([n, 0, 0, 3] without images)."""
    states: np.ndarray
    """float32 [n, 4]: proprioception after each action."""
    rewards: np.ndarray
    """float64 [n]."""
    successes: np.ndarray
    """bool [n]: ``info['is_success']`` after each action."""
    terminated: bool
    """The episode ended on success."""
    truncated: bool
    """The episode ran out of its step budget."""
    infos: list[dict[str, Any]] = field(default_factory=list)
    """The step infos."""

    @property
    def n(self) -> int:
        """Number of actions executed."""
        return len(self.rewards)

    @property
    def done(self) -> bool:
        """Whether the episode is over."""
        return self.terminated or self.truncated


def execute_chunk(env: _Env, actions: np.ndarray) -> ChunkResult:
    """Step `env` through `actions` [K, 4], stopping early if the episode ends.

    Returns the frame observed after every executed action (frame 0 after action 0), so that a
    world model's imagined chunk can be compared frame by frame with what really happened.
    """
    actions = np.asarray(actions, dtype=np.float32)
    if actions.ndim != 2:
        raise ValueError(f"actions must be [K, action_dim], got shape {actions.shape}")
    frames, states, rewards, successes, infos = [], [], [], [], []
    terminated = truncated = False
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        if "image" in obs:
            frames.append(obs["image"])
        states.append(obs["state"])
        rewards.append(reward)
        successes.append(bool(info.get("is_success", False)))
        infos.append(info)
        if terminated or truncated:
            break
    return ChunkResult(
        frames=np.stack(frames) if frames else np.zeros((len(states), 0, 0, 3), np.uint8),
        states=np.stack(states).astype(np.float32),
        rewards=np.asarray(rewards, dtype=np.float64),
        successes=np.asarray(successes, dtype=bool),
        terminated=bool(terminated),
        truncated=bool(truncated),
        infos=infos,
    )
