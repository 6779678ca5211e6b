"""The LeRobot plugin's planner side, without LeRobot: batches in LeRobot's layout, the real
simulator and the reference TinyWAM."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import wcd.envs as E
from lerobot_policy_wcd.core import LeRobotPlanner, frame_from_batch, task_resolver
from wcd.planner import Planner, PlannerConfig
from wcd.rollout.agents import PlannerAgent, make_env
from wcd.rollout.loop import run_episode
from wcd.wam.tiny import load_model

CONFIG = PlannerConfig(n_candidates=4, selector="wcd", seed=3)


def _batch(obs: dict[str, np.ndarray], task: str) -> dict:
    """What LeRobot's `preprocess_observation` and batching make of an observation."""
    image = torch.from_numpy(obs["image"]).permute(2, 0, 1)[None].float() / 255.0
    return {
        "observation.image": image,
        "observation.state": torch.from_numpy(obs["state"])[None],
        "task": [task],
    }


def _records(agent: PlannerAgent) -> list[str]:
    return [
        json.dumps({k: v for k, v in d.record.to_dict().items() if k != "timings"}, sort_keys=True)
        for d in agent.decisions
    ]


def test_tasks_resolve_from_names_instructions_and_descriptions() -> None:
    resolve = task_resolver(("reach", "drawer-open"), {"drawer-open-v3": "Open a drawer."})
    assert resolve("reach") == resolve("reach-v3") == resolve(E.instruction("reach")) == "reach"
    assert resolve("Open a drawer.") == resolve(" open a drawer. ") == "drawer-open"
    with pytest.raises(ValueError, match="none of the backbone's tasks"):
        resolve("push")
    with pytest.raises(ValueError, match="none of the backbone's tasks"):
        resolve("Stack the blocks.")


def test_a_description_several_tasks_share_names_the_one_the_backbone_knows() -> None:
    """LeRobot 0.6.1 describes push-v3 and push-back-v3 alike ("Push the puck to a goal"), and
    lists push-back first."""
    shared = {"push-back-v3": "Push the puck to a goal", "push-v3": "Push the puck to a goal"}
    assert task_resolver(("reach", "push"), shared)("Push the puck to a goal") == "push"
    assert task_resolver(("push-back",), shared)("push the puck to a goal") == "push-back"
    with pytest.raises(ValueError, match="describes several of the backbone's tasks"):
        task_resolver(("push", "push-back"), shared)("Push the puck to a goal")
    with pytest.raises(ValueError, match="none of the backbone's tasks"):
        task_resolver(("reach",), shared)("Push the puck to a goal")


def test_frames_come_back_exact_and_other_sizes_are_resized_or_refused() -> None:
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    as_float = torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255.0
    np.testing.assert_array_equal(frame_from_batch(as_float, (64, 64, 3), False), image)
    np.testing.assert_array_equal(
        frame_from_batch(torch.from_numpy(image)[None], (64, 64, 3), False), image
    )
    big = torch.from_numpy(np.kron(image, np.ones((3, 3, 1), np.uint8)))[None]  # 192 x 192
    np.testing.assert_array_equal(frame_from_batch(big, (64, 64, 3), True), image)  # area
    with pytest.raises(ValueError, match="64x64 frames"):
        frame_from_batch(big, (64, 64, 3), False)
    with pytest.raises(ValueError, match=r"\[1, \.\.\.\]"):
        frame_from_batch(torch.zeros(2, 3, 64, 64), (64, 64, 3), True)
    with pytest.raises(ValueError, match="non-finite"):
        frame_from_batch(torch.full((1, 3, 64, 64), float("nan")), (64, 64, 3), True)
    # pixels in 0-255 as floats: refused, not clamped to a white frame
    with pytest.raises(ValueError, match=r"must lie in \[0, 1\]"):
        frame_from_batch(as_float * 255.0, (64, 64, 3), False)
    overshoot = frame_from_batch(as_float * 1.005, (64, 64, 3), False)  # a resize's: clamped
    assert overshoot.dtype == np.uint8 and overshoot.max() == 255


def _chunk_loop(wam, task: str, seed: int, steps: int) -> PlannerAgent:
    agent = PlannerAgent(Planner(wam, CONFIG))
    env = make_env(wam, task, max_steps=steps, terminate_on_success=False)
    try:
        run_episode(agent, env, seed, "easy")
    finally:
        env.close()
    return agent


@pytest.mark.integration
def test_select_action_makes_the_chunk_loops_decisions() -> None:
    wam = load_model()
    task, seed, steps = "drawer-open", 5, 24
    expected = _records(_chunk_loop(wam, task, seed, steps))
    policy = LeRobotPlanner(wam, CONFIG, task_resolver(tuple(wam.tasks)))
    policy.episode_seed = seed  # the chunk loop seeds the planner with the episode seed
    env = make_env(wam, task, max_steps=steps, terminate_on_success=False)
    try:
        obs, _ = env.reset(seed=seed, options={"scene": "easy"})
        for _ in range(steps):
            action = policy.select_action(_batch(obs, E.instruction(task)))
            assert action.shape == (1, 4) and action.dtype == torch.float32
            obs, *_ = env.step(action[0].numpy())
    finally:
        env.close()
    got = _records(policy.agent)
    assert len(got) == len(expected) - 1  # the last chunk runs unobserved
    assert got == expected[: len(got)]  # scores, choices and audits


@pytest.mark.integration
def test_a_chunk_run_unobserved_is_audited_on_its_last_key_frame_only() -> None:
    wam = load_model()
    task, seed = "drawer-open", 5
    length = wam.spec.action_shape[0]
    reference = _chunk_loop(wam, task, seed, 2 * length)
    first = json.loads(_records(reference)[0])
    policy = LeRobotPlanner(wam, CONFIG, task_resolver(tuple(wam.tasks)))
    policy.episode_seed = seed
    env = make_env(wam, task, max_steps=2 * length, terminate_on_success=False)
    try:
        obs, _ = env.reset(seed=seed, options={"scene": "easy"})
        planned = PlannerAgent(Planner(wam, CONFIG)).start(task, seed, obs["image"], obs["state"])
        chunk = policy.predict_action_chunk(_batch(obs, task))
        for action in chunk[0]:
            obs, *_ = env.step(action.numpy())
        policy.select_action(_batch(obs, task))  # the observation after the whole chunk
    finally:
        env.close()
    assert chunk.shape == (1, length, 4)
    np.testing.assert_array_equal(chunk[0].numpy(), planned)
    audit = json.loads(_records(policy.agent)[0])
    assert audit["chosen"] == first["chosen"]
    errors = audit["frame_errors"]
    assert np.isnan(errors[0])  # never observed: masked, not compared with the wrong frame
    # the same imagined and real frame (the real one encoded alone, not in a batch of two:
    # float sums in another order)
    assert errors[-1] == pytest.approx(first["frame_errors"][-1], rel=1e-5)


def test_batches_of_several_episodes_or_without_features_are_refused() -> None:
    policy = LeRobotPlanner(load_model(), PlannerConfig(n_candidates=2), task_resolver(("reach",)))
    batch = {
        "observation.image": torch.zeros(2, 3, 64, 64),
        "observation.state": torch.zeros(2, 4),
        "task": ["reach", "reach"],
    }
    with pytest.raises(ValueError, match=r"--eval\.batch_size=1"):
        policy.select_action(batch)
    with pytest.raises(KeyError, match=r"observation\.state"):
        policy.select_action({"observation.image": torch.zeros(1, 3, 64, 64), "task": ["reach"]})
    one = {
        "observation.image": torch.zeros(1, 3, 64, 64),
        "observation.state": torch.zeros(1, 3),
        "task": ["reach"],
    }
    with pytest.raises(ValueError, match="states of 4"):
        policy.select_action(one)


class _TwoCamerasInRobotUnits:
    """The reference TinyWAM behind the two optional behaviours LingBot-VA has: actions in
    units of its own (robot = 2 x model + 0.25) and a frame composed from two cameras (the
    left half of one beside the right half of the other). LingBot-VA itself cannot run in CI
    (its source and weights are absent); `scripts/check_lerobot_eval.sh` runs the plugin over
    LeRobot's LingBot-VA (`tests/lerobot_policy_wcd/test_lingbot_checkpoint.py`)."""

    observation_keys = ("observation.images.left", "observation.images.right")

    def __init__(self) -> None:
        self.inner = load_model()
        self.composed: list[np.ndarray] = []

    def __getattr__(self, name: str):
        return getattr(self.inner, name)

    def to_robot_actions(self, actions: np.ndarray) -> np.ndarray:
        return (2.0 * np.asarray(actions) + 0.25).astype(np.float32)

    def from_robot_actions(self, actions: np.ndarray) -> np.ndarray:
        return ((np.asarray(actions) - 0.25) / 2.0).astype(np.float32)

    def compose_observation(self, images: dict[str, np.ndarray]) -> np.ndarray:
        assert list(images) == list(self.observation_keys)
        left, right = (images[k] for k in self.observation_keys)
        frame = np.concatenate([left[:, :32], right[:, 32:]], axis=1)
        self.composed.append(frame)
        return frame


def test_a_backbone_in_its_own_units_is_served_in_the_robots() -> None:
    wam = _TwoCamerasInRobotUnits()
    policy = LeRobotPlanner(wam, CONFIG, task_resolver(tuple(wam.tasks)))
    planned = PlannerAgent(Planner(wam, CONFIG))
    rng = np.random.default_rng(0)
    left, right = (rng.integers(0, 256, (1, 64, 64, 3), dtype=np.uint8) for _ in range(2))
    state = rng.normal(size=(1, wam.spec.state_dim)).astype(np.float32)
    batch = {
        "observation.images.left": torch.from_numpy(left),
        "observation.images.right": torch.from_numpy(right).permute(0, 3, 1, 2).float() / 255.0,
        "observation.state": torch.from_numpy(state),
        "task": ["reach"],
    }
    chunk = policy.predict_action_chunk(batch)
    composed = np.concatenate([left[0, :, :32], right[0, :, 32:]], axis=1)
    np.testing.assert_array_equal(wam.composed[0], composed)
    # the same decision from the composed frame, in the model's units, mapped to the robot's
    model_units = planned.start("reach", CONFIG.seed, composed, state[0])
    np.testing.assert_allclose(chunk[0].numpy(), 2.0 * model_units + 0.25, rtol=1e-6)
    missing = {k: v for k, v in batch.items() if k != "observation.images.right"}
    policy.reset()
    with pytest.raises(KeyError, match=r"observation\.images\.right"):
        policy.select_action(missing)
