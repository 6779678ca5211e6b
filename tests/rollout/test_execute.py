"""The episode loop: key-frame execution, the loop's bookkeeping and its equivalence with the
loops it replaced (episode lines recorded at commit f019312)."""

from __future__ import annotations

import numpy as np
import pytest

import wcd.envs as E
from wcd.rollout.loop import Agent, execute


@pytest.mark.integration
def test_key_frame_execution_renders_only_key_frames_and_matches_full_rendering() -> None:
    full, key = E.MetaWorldEnv("push"), E.MetaWorldEnv("push")
    full.reset(seed=5, options={"scene": "hard"})
    key.reset(seed=5, options={"scene": "hard"})
    actions = np.random.default_rng(1).uniform(-1, 1, size=(8, 4)).astype(np.float32)
    ref = full.step_chunk(actions)
    out = execute(key, actions, Agent(stride=4, frames=2))
    chunk, frames, states = out.chunk, out.key_frames, out.key_states
    assert np.array_equal(out.executed, actions)
    assert chunk.frame_steps.tolist() == [3, 7] and chunk.frames.shape[0] == 2
    assert np.array_equal(frames, ref.frames[[3, 7]]) and np.array_equal(states, ref.states[[3, 7]])
    assert np.array_equal(chunk.rewards, ref.rewards)
    with pytest.raises(KeyError, match=r"actions \[0\]"):
        chunk.frames_after([0])
    # the next chunk starts from the same state: unrendered steps changed nothing
    more = np.random.default_rng(2).uniform(-1, 1, size=(8, 4)).astype(np.float32)
    assert np.array_equal(full.step_chunk(more).states, key.step_chunk(more).states)


@pytest.mark.integration
def test_key_frame_execution_keeps_the_frame_where_the_episode_ended() -> None:
    full = E.MetaWorldEnv("reach", max_steps=6)
    key = E.MetaWorldEnv("reach", max_steps=6)
    full.reset(seed=3)
    key.reset(seed=3)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(8, 4)).astype(np.float32)
    ref = full.step_chunk(actions)
    out = execute(key, actions, Agent(stride=4, frames=2))
    chunk, frames = out.chunk, out.key_frames
    assert np.array_equal(out.executed, actions[:6])
    # the budget ends the chunk at action 5: key frame 3, then the last observation
    assert chunk.n == 6 and chunk.truncated and chunk.frame_steps.tolist() == [3, 5]
    assert frames.shape[0] == 1 and np.array_equal(frames[0], ref.frames[3])
    assert np.array_equal(key.render(), ref.frames[5])
