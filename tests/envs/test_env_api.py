"""The Gymnasium API of the Meta-World environment: registration, spaces, seeding, budget."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import wcd.envs as E


def test_gymnasium_make_every_mt50_id_is_registered() -> None:
    for task in E.MT50:
        assert E.env_id(task) in gymnasium.registry
    env = gymnasium.make("wcd/MetaWorld-reach-v0", width=32, height=24)
    obs, info = env.reset(seed=3)
    assert obs["image"].shape == (24, 32, 3) and obs["image"].dtype == np.uint8
    assert obs["state"].shape == (4,) and obs["state"].dtype == np.float32
    assert info["instruction"] == E.instruction("reach") and info["seed"] == 3
    assert env.observation_space.contains(obs)
    obs, reward, *_, info = env.step(env.action_space.sample())
    assert isinstance(reward, float) and "is_success" in info
    env.close()


@pytest.mark.integration
def test_gymnasium_env_checker_passes() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any complaint of the checker fails the test
        warnings.filterwarnings("ignore", message=".*alternative render modes.*")
        check_env(E.MetaWorldEnv("reach"))


@pytest.mark.integration
def test_same_seed_same_initial_state_across_instances_different_seeds_differ() -> None:
    a, b = E.MetaWorldEnv("pick-place"), E.MetaWorldEnv("pick-place")
    obs_a, info_a = a.reset(seed=11)
    obs_b, info_b = b.reset(seed=11)
    assert np.array_equal(info_a["privileged_obs"], info_b["privileged_obs"])
    assert np.array_equal(obs_a["image"], obs_b["image"])
    _, info_c = b.reset(seed=12)
    # object and goal placement (indices 4:7 object, -3: goal) move with the seed
    assert not np.allclose(info_a["privileged_obs"][-3:], info_c["privileged_obs"][-3:])


def test_step_budget_truncates_and_success_terminates() -> None:
    env = E.MetaWorldEnv("reach", image=False, max_steps=5)
    env.reset(seed=0)
    done = [env.step(np.zeros(4))[3] for _ in range(5)]
    assert done == [False] * 4 + [True]
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(4))

    env = E.MetaWorldEnv("reach", image=False, max_steps=200)
    expert = E.make_expert("reach")
    _, info = env.reset(seed=0)
    for _ in range(200):
        _, _, terminated, truncated, info = env.step(expert(info["privileged_obs"]))
        if terminated or truncated:
            break
    assert terminated and info["is_success"] and env.steps < 200


def test_unknown_task_and_camera_are_clear_errors() -> None:
    with pytest.raises(E.UnknownTaskError, match="unknown Meta-World task 'pick-plcae'"):
        E.MetaWorldEnv("pick-plcae")
    with pytest.raises(ValueError, match="unknown camera 'front'"):
        E.MetaWorldEnv("reach", camera="front")
    assert E.resolve_tasks("mt10") == E.MT10 and len(E.resolve_tasks("mt50")) == 50
    assert E.resolve_tasks("reach-v3, push") == ("reach", "push")


@pytest.mark.integration
def test_chunk_executor_returns_the_frames_seen_after_each_action() -> None:
    a, b = E.MetaWorldEnv("push"), E.MetaWorldEnv("push")
    a.reset(seed=5)
    b.reset(seed=5)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(6, 4)).astype(np.float32)
    res = a.step_chunk(actions)
    assert res.frames.shape == (6, 64, 64, 3) and res.n == 6 and not res.done
    for k, action in enumerate(actions):
        obs, reward, *_ = b.step(action)
        assert np.array_equal(obs["image"], res.frames[k])
        assert reward == res.rewards[k]


@pytest.mark.integration
def test_goal_marker_is_visible_and_sized() -> None:
    on = E.MetaWorldEnv("reach", camera="corner3")
    off = E.MetaWorldEnv("reach", camera="corner3", goal_marker=False)
    img_on = on.reset(seed=2)[0]["image"].astype(int)
    img_off = off.reset(seed=2)[0]["image"].astype(int)
    changed = np.abs(img_on - img_off).sum(-1) > 60
    # a 4 cm sphere covers several pixels at 64x64; the bare 2 cm site about one
    assert changed.sum() >= 6


# ------------------------------------------------------------- registration by the book


def _wrappers(env: gymnasium.Env) -> list[type]:
    out = []
    while isinstance(env, gymnasium.Wrapper):
        out.append(type(env))
        env = env.env
    return out


def test_registered_ids_have_the_step_budget_and_the_passive_checker() -> None:
    spec = gymnasium.spec("wcd/MetaWorld-reach-v0")
    assert spec.max_episode_steps == E.EnvConfig().max_steps == 300
    assert not spec.disable_env_checker
    env = gymnasium.make("wcd/MetaWorld-reach-v0", image=False)
    wrappers = _wrappers(env)
    assert gymnasium.wrappers.PassiveEnvChecker in wrappers
    assert gymnasium.wrappers.TimeLimit in wrappers
    # the TimeLimit wrapper and the environment's own budget end the episode at the same step
    env.reset(seed=0)
    truncated = [env.step(np.zeros(4, np.float32))[3] for _ in range(300)]
    assert truncated == [False] * 299 + [True]
    assert env.unwrapped.steps == 300
    env.close()


@pytest.mark.integration
def test_made_environments_render_only_when_asked() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a complaint of the passive checker fails the test
        plain = gymnasium.make("wcd/MetaWorld-reach-v0", width=16, height=16)
        assert plain.render_mode is None
        obs, _ = plain.reset(seed=1)
        assert obs["image"].shape == (16, 16, 3)  # the observation keeps its image
        rgb = gymnasium.make("wcd/MetaWorld-reach-v0", width=16, height=16, render_mode="rgb_array")
        assert rgb.render_mode == "rgb_array"
        obs_rgb, _ = rgb.reset(seed=1)
        frame = rgb.render()
        assert isinstance(frame, np.ndarray) and np.array_equal(frame, obs_rgb["image"])
        assert plain.render() is None
    # a directly built environment renders, as wcd's own episode loop expects
    assert E.MetaWorldEnv("reach").render_mode == "rgb_array"
    with pytest.raises(ValueError, match="render_mode"):
        E.MetaWorldEnv("reach", render_mode="human")


@pytest.mark.integration
def test_lerobot_observation_names() -> None:
    lerobot = gymnasium.make(
        "wcd/MetaWorld-push-v0", width=32, height=24, observation_names="lerobot"
    )
    wcd_env = gymnasium.make("wcd/MetaWorld-push-v0", width=32, height=24)
    assert set(lerobot.observation_space.spaces) == {"pixels", "agent_pos"}
    obs, _ = lerobot.reset(seed=4)
    ref, _ = wcd_env.reset(seed=4)
    assert set(obs) == {"pixels", "agent_pos"} and lerobot.observation_space.contains(obs)
    assert np.array_equal(obs["pixels"], ref["image"])
    assert np.array_equal(obs["agent_pos"], ref["state"])
    action = np.full(4, 0.5, np.float32)
    obs, *_ = lerobot.step(action)
    ref, *_ = wcd_env.step(action)
    assert np.array_equal(obs["pixels"], ref["image"])
    # the chunk executor reads the same names
    env = E.MetaWorldEnv("push", observation_names="lerobot", width=32, height=24)
    env.reset(seed=4)
    chunk = env.step_chunk(np.zeros((3, 4), np.float32), render_at=[0])
    assert chunk.frames.shape == (2, 24, 32, 3) and chunk.states.shape == (3, 4)
    with pytest.raises(ValueError, match="observation_names"):
        E.MetaWorldEnv("push", observation_names="gym")


@pytest.mark.integration
def test_gymnasium_env_checker_passes_on_made_and_lerobot_named_environments() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=".*alternative render modes.*")
        check_env(gymnasium.make("wcd/MetaWorld-reach-v0", render_mode="rgb_array").unwrapped)
        check_env(E.MetaWorldEnv("reach", observation_names="lerobot"))
        check_env(gymnasium.make("wcd/MetaWorld-reach-v0").unwrapped, skip_render_check=True)
