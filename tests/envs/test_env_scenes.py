"""Hard scenes: seeded, switchable per factor, visibly different, and the expert still succeeds."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import wcd.envs as E
from wcd.data.rollout import run_expert_episode
from wcd.envs.randomize import draw_scene


def _hard_image(env: E.MetaWorldEnv, seed: int) -> tuple[np.ndarray, dict]:
    obs, info = env.reset(seed=seed, options={"scene": "hard"})
    return obs["image"], info["randomization"]


@pytest.mark.integration
def test_same_seed_same_scene_across_instances_and_different_seeds_differ() -> None:
    a, b = E.MetaWorldEnv("push"), E.MetaWorldEnv("push")
    img_a, rec_a = _hard_image(a, 7)
    _hard_image(b, 99)  # b has shown another scene first: applying must not depend on history
    img_b, rec_b = _hard_image(b, 7)
    assert rec_a == rec_b and np.array_equal(img_a, img_b)
    img_c, rec_c = _hard_image(b, 8)
    assert rec_c != rec_a
    assert np.abs(img_c.astype(int) - img_a.astype(int)).mean() > 5


def test_hard_scene_changes_the_image_and_easy_scene_is_restored() -> None:
    env = E.MetaWorldEnv("drawer-open")
    easy = env.reset(seed=3)[0]["image"].astype(int)
    diffs = [np.abs(_hard_image(env, 3 + 100 * k)[0].astype(int) - easy).mean() for k in range(4)]
    # mean absolute difference over all pixels and channels, in 0..255 units
    assert min(diffs) > 10, diffs
    again = env.reset(seed=3)[0]["image"].astype(int)
    assert np.array_equal(again, easy)


@pytest.mark.integration
@pytest.mark.parametrize("factor", ["lights", "table", "floor", "camera", "distractors", "blur"])
def test_each_factor_alone_is_recorded_and_changes_the_image(factor: str) -> None:
    off = {f: False for f in ("lights", "table", "floor", "camera", "distractors", "blur")}
    hard = E.HardSceneConfig(
        **{**off, factor: True},
        texture_prob=1.0,
        distractor_count=(3, 3),
        blur_sigma=(1.0, 1.5),
    )
    env = E.MetaWorldEnv("reach", hard=hard)
    easy = env.reset(seed=1)[0]["image"].astype(int)
    img, rec = _hard_image(env, 1)
    drawn = {k for k in rec if k not in ("scene", "seed")}
    assert drawn == {"blur_sigma" if factor == "blur" else factor}
    assert np.abs(img.astype(int) - easy).sum() > 0
    # a factor switched off leaves the other factors' draws unchanged for the same seed
    full = draw_scene(E.HardSceneConfig(), 1)
    key = "blur_sigma" if factor == "blur" else factor
    alone = draw_scene(hard, 1)
    if factor in ("lights", "camera"):
        assert alone[key] == full[key]


def test_ranges_are_respected() -> None:
    cfg = E.HardSceneConfig(light_intensity=(0.9, 1.1), camera_fovy=1.0, distractor_count=(2, 2))
    for seed in range(20):
        rec = draw_scene(cfg, seed)
        assert 0.9 <= rec["lights"]["intensity"] <= 1.1
        assert abs(rec["camera"]["fovy_deg"]) <= 1.0
        assert len(rec["distractors"]) <= 2
    with pytest.raises(ValueError, match="low, high"):
        E.HardSceneConfig(blur_sigma=(1.0, 0.0))


@pytest.mark.integration
@pytest.mark.parametrize("task", ["pick-place", "door-open"])
def test_expert_still_succeeds_in_hard_scenes(task: str) -> None:
    env = E.MetaWorldEnv(task, max_steps=300)
    wins = [run_expert_episode(env, seed=s, scene="hard").success for s in range(3)]
    assert all(wins)
    assert env.scene_record["scene"] == "hard"


def test_distractors_are_visual_only() -> None:
    """A hard scene's physics equals the easy scene's: same states under the same actions."""
    cfg = dataclasses.replace(E.EnvConfig(), image=False)
    easy, hard = E.MetaWorldEnv("push", config=cfg), E.MetaWorldEnv("push", config=cfg)
    _, a = easy.reset(seed=5)
    _, b = hard.reset(seed=5, options={"scene": "hard"})
    assert len(hard.scene_record["distractors"]) >= 1
    rng = np.random.default_rng(0)
    for _ in range(30):
        act = rng.uniform(-1, 1, 4)
        a = easy.step(act)[4]
        b = hard.step(act)[4]
    assert np.array_equal(a["privileged_obs"], b["privileged_obs"])
