"""Expert styles: the label's bend, its draw, and its record in a collected dataset."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from wcd.data import format as fmt
from wcd.data.collection import CollectConfig, check_root, collect, style_rng
from wcd.data.rollout import run_expert_episode
from wcd.data.styles import PLAIN, ExpertStyle, StyleConfig, draw_style
from wcd.envs.metaworld import EnvConfig, MetaWorldEnv


def test_plain_style_leaves_labels_bit_identical() -> None:
    label = np.array([0.3, -1.0, 0.123456789, 1.0], dtype=np.float32)
    out = PLAIN.apply(label, 0)
    assert out.dtype == np.float32
    assert np.array_equal(out, label)


def test_detour_fades_and_speed_scales_only_the_hand() -> None:
    style = ExpertStyle(detour=(0.4, -0.2, 0.1), decay=10.0, speed=0.5)
    label = np.array([0.2, 0.2, 0.2, -0.7], dtype=np.float32)
    first = style.apply(label, 0)
    np.testing.assert_allclose(first, [0.1 + 0.4, 0.1 - 0.2, 0.1 + 0.1, -0.7], atol=1e-6)
    later = style.apply(label, 10)
    np.testing.assert_allclose(
        later[:3], 0.1 + np.exp(-1.0) * np.array([0.4, -0.2, 0.1]), atol=1e-6
    )
    assert later[3] == pytest.approx(-0.7)  # the gripper is the expert's own
    # saturated labels stay in the action box
    big = ExpertStyle(detour=(1.0, 1.0, 1.0), speed=1.0).apply(np.ones(4, np.float32), 0)
    assert big.max() == 1.0


def test_draw_is_seeded_and_within_its_ranges() -> None:
    cfg = StyleConfig(detour=0.8, decay=20.0, slowdown=0.2)
    a = [draw_style(cfg, style_rng(s)) for s in range(50)]
    assert a == [draw_style(cfg, style_rng(s)) for s in range(50)]
    strengths = np.array([np.linalg.norm(s.detour) for s in a])
    speeds = np.array([s.speed for s in a])
    assert strengths.min() >= 0.4 - 1e-9 and strengths.max() <= 0.8 + 1e-9
    assert speeds.min() >= 0.8 and speeds.max() <= 1.0
    assert len({s.detour for s in a}) == 50  # every episode its own style
    # the vertical part is halved on average: approaches differ across the table
    vertical = np.abs([s.detour[2] for s in a]).mean()
    horizontal = np.abs([s.detour[:2] for s in a]).mean()
    assert vertical < 0.8 * horizontal
    # a config that varies nothing draws the plain expert and consumes no randomness
    rng = style_rng(0)
    assert draw_style(StyleConfig(), rng) == PLAIN
    assert rng.random() == style_rng(0).random()


@pytest.mark.parametrize(
    "kwargs", [{"detour": -0.1}, {"decay": 0.0}, {"slowdown": 1.0}, {"detour": float("nan")}]
)
def test_bad_style_configs_are_refused(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="style"):
        StyleConfig(**kwargs)


def test_a_styled_episode_labels_a_different_path_to_the_same_goal() -> None:
    env = MetaWorldEnv("reach", config=EnvConfig(image=False))
    try:
        plain = run_expert_episode(env, seed=5, scene="easy")
        style = ExpertStyle(detour=(0.8, 0.0, 0.0), decay=20.0, speed=0.9)
        styled = run_expert_episode(env, seed=5, scene="easy", style=style)
    finally:
        env.close()
    assert plain.success and styled.success
    assert styled.style == style and plain.style == PLAIN
    # without noise the labels are the executed actions; the detour bends the first ones
    np.testing.assert_array_equal(styled.actions, styled.expert_actions)
    assert styled.expert_actions[0, 0] > plain.expert_actions[0, 0] + 0.5
    gap = np.abs(styled.states[:20, :3] - plain.states[:20, :3]).max()
    assert gap > 0.01  # more than a centimetre apart on the way


def test_collection_records_each_style_and_accepts_folders_from_before_styles(
    tmp_path: Path,
) -> None:
    cfg = CollectConfig(
        tasks="reach",
        episodes=2,
        hard_fraction=0.0,
        seed=4,
        style=StyleConfig(detour=0.8, slowdown=0.2),
    )
    root = tmp_path / "ds"
    report = collect(cfg, root, workers=0, progress=False)
    assert report.complete
    episodes = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    styles = [json.loads(e["wcd.style"]) for e in episodes]
    assert len(styles) == 2 and styles[0] != styles[1]
    for row, recorded in zip(episodes, styles, strict=True):
        expected = draw_style(cfg.style, style_rng(row["wcd.seed"]))
        assert recorded == expected.to_json()
    assert fmt.read_json(root / fmt.WCD_META)["style"]["detour"] == 0.8

    # a folder collected before the style field existed resumes as the plain expert's
    old = tmp_path / "old"
    (old / "meta").mkdir(parents=True)
    record = json.loads((root / fmt.COLLECT_CONFIG).read_text())
    del record["style"]
    plain_cfg = CollectConfig(tasks="reach", episodes=2, hard_fraction=0.0, seed=4)
    (old / fmt.COLLECT_CONFIG).write_text(json.dumps(record))
    assert check_root(old, plain_cfg) == "resume"
    with pytest.raises(fmt.DatasetError, match="style"):
        check_root(old, cfg)
    # and one from before a nested field existed (the environment's observation names)
    record = json.loads((root / fmt.COLLECT_CONFIG).read_text())
    del record["env"]["observation_names"]
    (old / fmt.COLLECT_CONFIG).write_text(json.dumps(record))
    assert check_root(old, cfg) == "resume"
    record["env"]["width"] = 32  # a nested field that differs is still refused
    (old / fmt.COLLECT_CONFIG).write_text(json.dumps(record))
    with pytest.raises(fmt.DatasetError, match="fields differ: env"):
        check_root(old, cfg)
