"""The calibration rule, protocol files, and sweeps that run a protocol."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from wcd.base.scenes import scene_name
from wcd.eval.calibrate import CalibrateConfig, counts_by_level
from wcd.eval.config import SweepConfig, episode_seed, groups
from wcd.eval.protocol import (
    choose_level,
    isotonic_decreasing,
    load_protocol,
    protocol_from_counts,
    write_protocol,
)
from wcd.eval.sweep import run_sweep

LEVELS = (0.0, 0.5, 1.0, 2.0)


def test_isotonic_regression_pools_rises_into_their_weighted_mean() -> None:
    assert isotonic_decreasing([0.9, 0.5, 0.7, 0.1], [10, 10, 10, 10]) == pytest.approx(
        [0.9, 0.6, 0.6, 0.1]
    )
    # weights: the rise is pooled toward the heavier level
    assert isotonic_decreasing([0.2, 0.8], [30, 10]) == pytest.approx([0.35, 0.35])
    assert isotonic_decreasing([1.0, 0.5, 0.0], [1, 1, 1]) == [1.0, 0.5, 0.0]


def test_the_level_nearest_half_inside_the_target_band_wins() -> None:
    # 95 %, 60 %, 45 %, 10 %: 60 and 45 are in [35, 65]; 45 is nearer 50
    assert choose_level(list(LEVELS), [19, 12, 9, 2], [20] * 4) == 2
    # equally near: the lower level
    assert choose_level(list(LEVELS), [19, 11, 9, 2], [20] * 4) == 1
    # nothing in [35, 65] but 70 % in [25, 75]
    assert choose_level([0.0, 1.0], [20, 14], [20, 20]) == 1
    # never in [25, 75]: left out
    assert choose_level(list(LEVELS), [20, 20, 19, 18], [20] * 4) is None
    assert choose_level(list(LEVELS), [2, 1, 0, 0], [20] * 4) is None
    # a noisy rise is smoothed before choosing: 30 % then 50 % pools to 40 % at both levels
    assert choose_level([0.0, 1.0], [6, 10], [20, 20]) == 0
    with pytest.raises(ValueError, match="increasing"):
        choose_level([1.0, 0.0], [1, 1], [2, 2])


def test_protocol_from_counts_keeps_lists_and_round_trips(tmp_path: Path) -> None:
    counts = {
        "reach": [(20, 20), (19, 20), (11, 20), (3, 20)],
        "push": [(1, 20), (0, 20), (0, 20), (0, 20)],
    }
    protocol = protocol_from_counts(counts, LEVELS, backbone={"weights_sha256": "abc"})
    assert set(protocol.tasks) == {"reach"} and set(protocol.excluded) == {"push"}
    assert protocol.tasks["reach"].level == 1.0 and protocol.scene_for("reach") == "hard"
    assert "easy 1/20" in protocol.excluded["push"]
    with pytest.raises(KeyError, match="push"):
        protocol.scene_for("push")
    path = write_protocol(protocol, tmp_path / "p.json")
    data = json.loads(path.read_text())
    lo, hi = data["tasks"]["reach"]["interval"]
    assert lo < 0.55 < hi and data["tasks"]["reach"]["rate"] == 0.55
    back = load_protocol(path)
    assert back.tasks == protocol.tasks and back.digest() == protocol.digest()
    assert back.excluded == protocol.excluded


def _entry(fields: str, counts: bool = True) -> str:
    """A protocol file whose one task's entry has `fields` (and valid counts unless `counts` is
    False; a level of 1 where `fields` gives none)."""
    extra = ', "successes": 5, "episodes": 10' if counts else ""
    level = "" if '"level"' in fields else '"level": 1, '
    return f'{{"format": "wcd-protocol/1", "tasks": {{"reach": {{{level}{fields}{extra}}}}}}}'


@pytest.mark.parametrize(
    "content, match",
    [
        ("not json", "not JSON"),
        ('{"format": "other"}', "not a wcd-protocol"),
        ('{"format": "wcd-protocol/1", "tasks": {}}', "keeps no task"),
        (
            '{"format": "wcd-protocol/1", "tasks": {"reach": {"level": 1, "episodes": 2,'
            ' "successes": 5}}}',
            "bad entry",
        ),
        ('{"format": "wcd-protocol/1", "tasks": ["reach"]}', "must map each task"),
        ('{"format": "wcd-protocol/1", "tasks": {"reach": 1.0}}', "needs level"),
        (_entry('"level": true'), "finite level and whole counts"),
        (_entry('"successes": 2.9, "episodes": 3.7', counts=False), "whole counts"),
        (_entry('"successes": "2", "episodes": 3', counts=False), "whole counts"),
        (_entry('"level": 1.0, "scene": "easy"'), "not its level's"),
        (_entry('"level": 1.0, "lvl": 2'), "unknown fields"),
    ],
)
def test_bad_protocol_files_are_refused(tmp_path: Path, content: str, match: str) -> None:
    path = tmp_path / "p.json"
    path.write_text(content)
    with pytest.raises(ValueError, match=match):
        load_protocol(path)
    with pytest.raises(FileNotFoundError, match="wcd calibrate"):
        load_protocol(tmp_path / "missing.json")


def test_a_sweep_that_would_run_nothing_or_a_group_twice_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="N >= 2"):
        SweepConfig(variants=("base", "wcd"), n=(1,))
    SweepConfig(variants=("base",), n=(1,))  # Base alone needs no N
    with pytest.raises(ValueError, match="variants lists a value twice"):
        SweepConfig(variants=("wcd", "wcd"))
    with pytest.raises(ValueError, match="n lists a value twice"):
        SweepConfig(n=(8, 8))
    with pytest.raises(ValueError, match="scenes lists a value twice"):
        SweepConfig(scenes=("hard", "hard"))
    # a protocol whose tasks are named otherwise than the backbone's keeps none of them
    counts = {"drawer_close": [(10, 20), (0, 20)]}
    path = write_protocol(protocol_from_counts(counts, (0.0, 2.0)), tmp_path / "p.json")
    sweep = SweepConfig(tasks="drawer-close", scenes=("protocol",), protocol=str(path))
    with pytest.raises(ValueError, match="runs no episode"):
        run_sweep(sweep, tmp_path / "run", workers=0, progress=False)
    assert not (tmp_path / "run" / "sweep.json").exists()


def test_sweeps_name_scenes_by_strength_and_take_protocols_whole(tmp_path: Path) -> None:
    SweepConfig(scenes=("easy", "hard@1.5"))
    with pytest.raises(ValueError, match="hard@S"):
        SweepConfig(scenes=("medium",))
    with pytest.raises(ValueError, match="as 'hard'"):
        SweepConfig(scenes=("hard@1",))  # one name per scene: episode seeds follow the name
    with pytest.raises(ValueError, match="go together"):
        SweepConfig(scenes=("protocol",))
    counts = {"reach": [(20, 20), (10, 20)], "push": [(0, 20), (0, 20)]}
    path = write_protocol(protocol_from_counts(counts, (0.0, 2.0)), tmp_path / "p.json")
    with pytest.raises(ValueError, match="go together"):
        SweepConfig(protocol=str(path))
    sweep = SweepConfig(tasks="reach,push", scenes=("protocol", "easy"), protocol=str(path))
    got = {(g.task, g.scene) for g in groups(sweep, ("reach", "push"))}
    # push is left out of the protocol's scene only
    assert got == {("reach", "protocol"), ("reach", "easy"), ("push", "easy")}
    assert sweep.env_scene("reach", "protocol") == "hard@2"
    assert sweep.env_scene("push", "easy") == "easy"
    assert sweep.strongest == 2.0
    # a file rewritten in the same process is read again, not served from the cache
    counts = {"reach": [(10, 20), (0, 20)], "push": [(10, 20), (0, 20)]}
    write_protocol(protocol_from_counts(counts, (0.0, 2.0)), path)
    assert sweep.env_scene("reach", "protocol") == "easy"
    assert {(g.task, g.scene) for g in groups(sweep, ("reach", "push"))} >= {("push", "protocol")}
    # the protocol's path counts in the fingerprint; a sweep without one keeps its old print
    assert sweep.fingerprint() != SweepConfig(tasks="reach,push", scenes=("easy",)).fingerprint()
    assert "protocol" not in json.dumps(
        __import__("wcd.config", fromlist=["stored_dict"]).stored_dict(SweepConfig())
    )


def test_calibration_seeds_are_apart_from_evaluation_and_testbed_seeds() -> None:
    from wcd.testbed.config import TestbedConfig

    cal = CalibrateConfig(tasks="reach,push", episodes=50)
    sweep = cal.sweep()
    tasks = ("reach", "push")
    seeds = {
        episode_seed(sweep, t, scene_name(lv), 0, i)
        for t in tasks
        for lv in cal.levels
        for i in range(cal.episodes)
    }
    assert len(seeds) == len(tasks) * len(cal.levels) * cal.episodes
    evaluation = SweepConfig(tasks="reach,push", scenes=("easy", "hard"), seed_groups=4)
    eval_seeds = {
        episode_seed(evaluation, t, s, g, i)
        for t in tasks
        for s in ("easy", "hard")
        for g in range(4)
        for i in range(500)
    }
    testbed = {
        TestbedConfig(split=split).episode_seed(t, s, i)
        for split in ("tune", "test")
        for t in tasks
        for s in ("easy", "hard")
        for i in range(500)
    }
    assert not seeds & eval_seeds and not seeds & testbed
    # Base only, nothing that reads a selector
    assert sweep.variants == ("base",) and not sweep.score_all and not sweep.hindsight_all


def test_counts_by_level_reads_base_lines_only() -> None:
    cal = CalibrateConfig(tasks="reach", levels=(0.0, 1.0), episodes=2)
    lines = [
        {"variant": "base", "task": "reach", "scene": "easy", "success": True},
        {"variant": "base", "task": "reach", "scene": "easy", "success": False},
        {"variant": "base", "task": "reach", "scene": "hard", "success": True},
        {"variant": "wcd", "task": "reach", "scene": "hard", "success": True},
        {"variant": "base", "task": "reach", "scene": "hard@3", "success": True},
    ]
    assert counts_by_level(lines, cal, ("reach",)) == {"reach": [(1, 2), (1, 1)]}
