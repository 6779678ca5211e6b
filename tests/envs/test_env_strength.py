"""Scene strength: hard@S scales every hard-scene range, 1 is the standard hard scene."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import wcd.envs as E
from wcd.base.scenes import scene_name, scene_strength
from wcd.envs.randomize import HardSceneConfig


def test_scene_names_round_trip_and_bad_names_are_refused() -> None:
    assert [scene_strength(s) for s in ("easy", "hard", "hard@1.5", "hard@0")] == [0, 1, 1.5, 0]
    assert [scene_name(x) for x in (0.0, 1.0, 2.5)] == ["easy", "hard", "hard@2.5"]
    for bad in ("medium", "hard@", "hard@-1", "hard@nan", "hard@inf", "Hard"):
        with pytest.raises(ValueError, match="hard@S"):
            scene_strength(bad)


def test_strength_one_is_the_standard_config_and_ranges_widen_monotonically() -> None:
    cfg = HardSceneConfig()
    assert cfg.at_strength(1.0) is cfg
    zero = cfg.at_strength(0.0)
    assert zero.light_intensity == (1.0, 1.0) and zero.camera_shift == 0.0
    assert zero.distractor_count == (0, 0) and zero.blur_sigma == (0.0, 0.0)
    widths = []
    for s in (0.5, 1.0, 2.0, 3.0):
        c = cfg.at_strength(s)
        widths.append(
            (
                c.light_intensity[1] - c.light_intensity[0],
                c.tint,
                c.camera_shift,
                c.camera_rotation,
                c.distractor_count[1],
                c.blur_sigma[1],
            )
        )
    for weaker, stronger in itertools.pairwise(widths):
        assert all(a <= b for a, b in zip(weaker, stronger, strict=True))
        assert weaker != stronger
    two = cfg.at_strength(2.0)
    assert two.camera_shift == pytest.approx(0.06) and two.distractor_count == (2, 6)
    assert two.light_intensity[0] > 0  # lights never go out
    with pytest.raises(ValueError, match="strength"):
        cfg.at_strength(-0.5)


def test_a_stronger_scene_draws_more_distractors_and_records_its_strength() -> None:
    env = E.MetaWorldEnv("reach", config=E.EnvConfig(strongest=3.0))
    try:
        standard = [
            env.reset(seed=s, options={"scene": "hard"})[1]["randomization"] for s in range(8)
        ]
        strong = [
            env.reset(seed=s, options={"scene": "hard@3"})[1]["randomization"] for s in range(8)
        ]
        easy = env.reset(seed=0, options={"scene": "hard@0"})[1]["randomization"]
    finally:
        env.close()
    assert all("strength" not in r for r in standard)  # the standard records are unchanged
    assert all(r["strength"] == 3.0 for r in strong)
    n_standard = np.mean([len(r.get("distractors", [])) for r in standard])
    n_strong = np.mean([len(r.get("distractors", [])) for r in strong])
    assert n_strong > n_standard + 2
    shift = np.mean([np.abs(r["camera"]["shift"]).max() for r in strong])
    assert shift > np.mean([np.abs(r["camera"]["shift"]).max() for r in standard])
    assert easy["scene"] == "easy"


def test_a_scene_stronger_than_the_environment_was_built_for_is_refused() -> None:
    env = E.MetaWorldEnv("reach")
    try:
        with pytest.raises(ValueError, match="strongest"):
            env.reset(seed=0, options={"scene": "hard@2"})
        env.reset(seed=0, options={"scene": "hard@0.5"})  # weaker is fine
    finally:
        env.close()
    with pytest.raises(ValueError, match="strongest"):
        E.EnvConfig(strongest=0.5)
