"""Privileged branching: every candidate executed from one simulator state, and nothing leaks."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

from wcd.envs.chunk import ChunkResult
from wcd.planner import Planner, PlannerConfig
from wcd.rollout.agents import PlannerAgent, make_env
from wcd.rollout.branching import BranchHindsight, branch_prefix, chunk_progress
from wcd.rollout.loop import run_episode
from wcd.wam.tiny import REFERENCE_DIR, load_model

pytestmark = pytest.mark.skipif(
    not (REFERENCE_DIR / "model.safetensors").exists(), reason="needs the reference TinyWAM"
)


@pytest.fixture(scope="module")
def wam():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield load_model()
    torch.set_num_threads(threads)


class Recording:
    """The environment, recording the chunks the episode really executed."""

    def __init__(self, env: Any) -> None:
        self.env, self.chunks = env, []

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def step_chunk(self, actions, render_at=None) -> ChunkResult:
        chunk = self.env.step_chunk(actions, render_at)
        self.chunks.append(chunk)
        return chunk


def chunk(rewards: list[float], success_at: int | None = None) -> ChunkResult:
    n = len(rewards)
    successes = np.zeros(n, bool)
    if success_at is not None:
        successes[success_at] = True
    return ChunkResult(
        frames=np.zeros((n, 0, 0, 3), np.uint8),
        states=np.zeros((n, 4), np.float32),
        rewards=np.asarray(rewards),
        successes=successes,
        terminated=False,
        truncated=False,
    )


def test_chunk_progress_puts_success_first_then_the_reward_at_the_chunks_end() -> None:
    assert chunk_progress(chunk([0.0, 0.1], success_at=0)) > chunk_progress(chunk([9.0, 9.9]))
    assert chunk_progress(chunk([5.0, 2.0])) < chunk_progress(chunk([0.0, 3.0]))  # the end counts
    assert chunk_progress(chunk([1.0, 1e6])) < 1.0  # no reward outweighs a success


@pytest.mark.integration
def test_the_progress_oracle_executes_the_candidate_that_made_the_most_progress(wam) -> None:
    env = Recording(make_env(wam, "drawer-close", max_steps=40))
    hook = BranchHindsight(env.env, wam)
    planner = Planner(wam, PlannerConfig(n_candidates=4, selector="oracle-progress", seed=3))
    agent = PlannerAgent(planner, hindsight=hook)
    run_episode(agent, env, seed=11, scene="hard")
    assert len(agent.decisions) == len(env.chunks) == 5
    for d, real, log in zip(agent.decisions, env.chunks, hook.log, strict=True):
        progress = d.record.scores["progress"]
        assert d.record.chosen == int(np.argmax(progress))
        # branching is bitwise: what the chosen branch made is what the episode then made
        assert progress[d.record.chosen] == chunk_progress(real)
        assert log["chunk_reward"][d.record.chosen] == real.rewards[-1]
        # and the executed candidate's hindsight error is the planner's own backward error
        assert d.record.scores["hindsight"][d.record.chosen] == pytest.approx(
            d.record.backward_error, rel=1e-9
        )
    # the candidates do differ in what they achieve, or the oracle would choose nothing
    assert any(len(set(log["chunk_reward"])) > 1 for log in hook.log)
    env.close()


@pytest.mark.integration
def test_branch_prefix_finishes_every_branch_and_leaves_the_state_where_it_was(wam) -> None:
    env = make_env(wam, "reach", max_steps=40)
    res = branch_prefix(wam, env, seed=12345, scene="hard", prefix=2, n=3)
    assert res is not None and res.prefix == 2
    assert len(res.hindsight) == len(res.success) == len(res.steps) == 3
    assert all(s > 16 for s in res.steps)  # two Base chunks of 8 before the branch point
    # the same call again gives the same branches: nothing of one run leaked into the next
    again = branch_prefix(wam, env, seed=12345, scene="hard", prefix=2, n=3)
    assert again == res
    assert branch_prefix(wam, env, seed=12345, scene="hard", prefix=50, n=3) is None
    env.close()
