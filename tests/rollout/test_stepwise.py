"""`wcd_client.stepwise`: one observation per control step gives the agent the calls that the
chunk loop gives it (the real simulator, the reference TinyWAM, WCD's planner)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import wcd.envs as E
from wcd.planner import Planner, PlannerConfig
from wcd.rollout.agents import PlannerAgent, make_env
from wcd.rollout.loop import run_episode
from wcd.wam.tiny import load_model
from wcd_client.stepwise import StepwiseAgent

pytestmark = pytest.mark.integration  # Meta-World in a loop

STEPS = 24


def _chunk_loop(task: str, seed: int) -> list[str]:
    wam = load_model()
    agent = PlannerAgent(Planner(wam, PlannerConfig(n_candidates=4, selector="wcd", seed=1)))
    env = make_env(wam, task, max_steps=STEPS, terminate_on_success=False)
    try:
        run_episode(agent, env, seed, "hard")
    finally:
        env.close()
    return [_comparable(d.record.to_dict()) for d in agent.decisions]


def _comparable(record: dict) -> str:
    """A decision's record without its timings (they differ between any two runs), as JSON
    (NaN, which the record holds for scores not computed, compares equal there)."""
    return json.dumps({k: v for k, v in record.items() if k != "timings"}, sort_keys=True)


def _step_loop(task: str, seed: int) -> tuple[list[str], int]:
    wam = load_model()
    agent = PlannerAgent(Planner(wam, PlannerConfig(n_candidates=4, selector="wcd", seed=1)))
    driver = StepwiseAgent(agent)
    env = make_env(wam, task, max_steps=STEPS, terminate_on_success=False)
    try:
        obs, _ = env.reset(seed=seed, options={"scene": "hard"})
        for _ in range(STEPS):
            action = driver.step(task, seed, obs["image"], obs["state"])
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
        chunks = driver.chunks
        # the host ends the episode: the last chunk is not observed
        driver.reset()
    finally:
        env.close()
    return [_comparable(d.record.to_dict()) for d in agent.decisions], chunks


def test_a_step_driven_episode_makes_the_chunk_loops_decisions() -> None:
    expected = _chunk_loop("drawer-open", 11)
    got, chunks = _step_loop("drawer-open", 11)
    # STEPS / chunk length decisions; the step loop observes all but the last chunk
    assert chunks == len(expected) and len(got) == chunks - 1
    assert got == expected[: len(got)]  # scores, choices and the audit of the real frames
    efforts = json.loads(got[0])["scores"]["effort"]
    assert len(set(efforts)) == len(efforts)  # the candidates do differ: no trivial equality


def test_bad_inputs_are_refused_before_the_agent_sees_them() -> None:
    driver = StepwiseAgent(PlannerAgent(Planner(load_model(), PlannerConfig(n_candidates=2))))
    image = np.zeros((64, 64, 3), np.uint8)
    with pytest.raises(ValueError, match="uint8"):
        driver.step("reach", 0, image.astype(np.float32), np.zeros(4))
    with pytest.raises(ValueError, match="finite"):
        driver.step("reach", 0, image, np.array([0.0, np.nan, 0.0, 0.0]))
    assert not driver.started
    action = driver.step("reach", 0, image, np.zeros(4))
    assert action.shape == (4,) and np.isfinite(action).all() and driver.started
    assert E.CAMERAS  # the simulator package was importable: the GL backend was chosen


def test_a_first_chunk_that_holds_the_observation_runs_without_frame_0s_actions() -> None:
    """`HeldFrame` on its own (LingBot-VA, whose spec holds the observation, cannot run in CI;
    `tests/lerobot_policy_wcd/test_lingbot_checkpoint.py` runs it through the plugin)."""
    from types import SimpleNamespace

    from wcd.rollout.agents import HeldFrame

    chunk = np.arange(16, dtype=np.float32).reshape(8, 2)
    holds = HeldFrame(SimpleNamespace(spec=SimpleNamespace(first_chunk_holds_observation=True)), 4)
    np.testing.assert_array_equal(holds.first_chunk(chunk), chunk[4:])
    # what ran goes back behind frame 0's actions, once: later chunks are committed as run
    np.testing.assert_array_equal(holds.executed(chunk[4:7]), chunk[:7])
    np.testing.assert_array_equal(holds.executed(chunk[:3]), chunk[:3])
    plain = HeldFrame(SimpleNamespace(spec=SimpleNamespace(first_chunk_holds_observation=False)), 4)
    np.testing.assert_array_equal(plain.first_chunk(chunk), chunk)
    np.testing.assert_array_equal(plain.executed(chunk[:5]), chunk[:5])
