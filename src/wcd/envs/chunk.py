"""Execute an action chunk and return what the camera saw along it.

`ChunkResult`, what the episode loop gets for a chunk, is defined with the loop in
`wcd_client.loop` (numpy only: a robot driver returns one too) and imported here.
"""

from __future__ import annotations

from collections.abc import Collection
from typing import Protocol

import numpy as np

from wcd_client.loop import ChunkResult

__all__ = ["ChunkResult", "execute_chunk"]


class _Env(Protocol):
    image_key: str
    """The observation's key of the camera image."""
    state_key: str
    """The observation's key of the proprioception."""

    def step(
        self, action: np.ndarray, *, render: bool = True
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]: ...

    def camera_image(self) -> np.ndarray | None: ...


def execute_chunk(
    env: _Env, actions: np.ndarray, render_at: Collection[int] | None = None
) -> ChunkResult:
    """Step `env` through `actions` [K, 4], stopping early if the episode ends.

    Returns the frame observed after every executed action (frame 0 after action 0), so that a
    world model's imagined chunk can be compared frame by frame with what really happened.

    Args:
        env: the environment.
        actions: [K, action_dim].
        render_at: render only after these action indices, and after the last executed action
            (the next decision's observation); None renders every step. Rendering is most of
            a step's cost, and a planner only looks at its key frames.
    """
    actions = np.asarray(actions, dtype=np.float32)
    if actions.ndim != 2:
        raise ValueError(f"actions must be [K, action_dim], got shape {actions.shape}")
    frames, frame_steps, states, rewards, successes, infos = [], [], [], [], [], []
    terminated = truncated = False
    for i, action in enumerate(actions):
        render = render_at is None or i in render_at
        obs, reward, terminated, truncated, info = env.step(action, render=render)
        if env.image_key in obs:
            frames.append(obs[env.image_key])
            frame_steps.append(i)
        states.append(obs[env.state_key])
        rewards.append(reward)
        successes.append(bool(info.get("is_success", False)))
        infos.append(info)
        if terminated or truncated:
            break
    if render_at is not None and (not frame_steps or frame_steps[-1] != len(states) - 1):
        # the last executed step's frame is the next observation: draw it if it was skipped
        # (whatever the render mode: the frames are observations here, not a rendering)
        image = env.camera_image()
        if image is not None:
            frames.append(image)
            frame_steps.append(len(states) - 1)
    return ChunkResult(
        frames=np.stack(frames) if frames else np.zeros((len(states), 0, 0, 3), np.uint8),
        states=np.stack(states).astype(np.float32),
        rewards=np.asarray(rewards, dtype=np.float64),
        successes=np.asarray(successes, dtype=bool),
        terminated=bool(terminated),
        truncated=bool(truncated),
        infos=infos,
        frame_steps=None if render_at is None else np.asarray(frame_steps, dtype=np.int64),
    )
